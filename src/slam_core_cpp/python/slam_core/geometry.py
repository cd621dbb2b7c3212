"""SE(2) pose algebra (the C++ core's, so the math lives in one place). Poses are [x, y, theta] ([m], [m], [rad])."""
import numpy as np

from slam_core import _core

wrap_angle = _core.wrap_angle


def compose(a, b):
    """a (+) b: pose b, expressed in a's frame, composed onto a."""
    return _core.compose(np.asarray(a, dtype=float), np.asarray(b, dtype=float))


def inverse(a):
    """(-)a."""
    return _core.inverse(np.asarray(a, dtype=float))


def between(a, b):
    """(-)a (+) b: the motion from a to b in a's frame (an odometry increment)."""
    return _core.between(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
