"""SE(2) pose algebra (the C++ core's, so the math lives in one place). Poses are [x, y, theta] ([m], [m], [rad]).

One angle convention everywhere: angles are wrapped to (-pi, pi] (the core's wrap_angle; +pi stays +pi, -pi becomes
+pi). The functions take one pose (3,) / one angle, or arrays of them (K, 3) / any shape, handled element by
element by the same core functions (no second implementation in NumPy).
"""

import numpy as np

from slam_core import _core

_wrap_each = np.frompyfunc(_core.wrap_angle, 1, 1)


def wrap_angle(angle):
    """angle [rad] wrapped to (-pi, pi]: a float for a scalar, a float array of the same shape for an array."""
    if np.ndim(angle) == 0:
        return _core.wrap_angle(float(angle))
    return _wrap_each(np.asarray(angle, dtype=float)).astype(float)


def _rowwise(fn, a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.ndim == 1 and b.ndim == 1:
        return fn(a, b)
    a, b = np.broadcast_arrays(np.atleast_2d(a), np.atleast_2d(b))
    return np.array([fn(p, q) for p, q in zip(a, b)]).reshape(-1, 3)


def compose(a, b):
    """a (+) b: pose b, expressed in a's frame, composed onto a ((3,) poses or (K, 3) rows)."""
    return _rowwise(_core.compose, a, b)


def inverse(a):
    """(-)a."""
    return _core.inverse(np.asarray(a, dtype=float))


def between(a, b):
    """(-)a (+) b: the motion from a to b in a's frame (an odometry increment; (3,) poses or (K, 3) rows)."""
    return _rowwise(_core.between, a, b)
