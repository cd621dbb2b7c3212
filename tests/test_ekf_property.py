"""Property tests: long random predict/observe sequences keep the filter finite, P symmetric PSD, angles wrapped,
rho >= 0 (bounded number of examples)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from slam_core import LineSet
from slam_core.ekf import EkfConfig, EkfSlam, ViewCone

finite = dict(allow_nan=False, allow_infinity=False)
increment = st.tuples(st.floats(-0.5, 0.5, **finite), st.floats(-0.2, 0.2, **finite), st.floats(-1.0, 1.0, **finite))
line = st.tuples(
    st.floats(-5.0, 8.0, **finite),
    st.floats(-4.0, 4.0, **finite),
    st.floats(-1e-3, 1e-3, **finite),
    st.floats(0.0, 3.0, **finite),
)
step = st.tuples(increment, st.lists(line, max_size=6))


def make_lines(rows):
    n = len(rows)
    rho = np.array([r[0] for r in rows], float)
    alpha = np.array([r[1] for r in rows], float)
    cov = np.array([[[1e-4 + abs(r[2]), 0.5 * r[2]], [0.5 * r[2], 1e-4 + abs(r[2])]] for r in rows]).reshape(n, 2, 2)
    ends = np.zeros((n, 2, 2))
    for i, (rh, al, _, half) in enumerate(rows):
        foot = rh * np.array([math.cos(al), math.sin(al)])
        t = np.array([-math.sin(al), math.cos(al)])
        ends[i] = [foot - half * t, foot + half * t]
    return LineSet(rho, alpha, cov, ends, np.full(n, 20), np.zeros(n))


@settings(max_examples=40, deadline=None)
@given(
    steps=st.lists(step, min_size=1, max_size=40),
    association=st.sampled_from(["nearest_neighbour", "jcbb"]),
    min_obs=st.integers(1, 3),
)
def test_random_sequences_keep_the_filter_healthy(steps, association, min_obs):
    slam = EkfSlam(
        EkfConfig(
            association=association,
            min_observations=min_obs,
            prune_miss_limit=3,
            max_features=20,
            initial_sigma_xy=0.05,
        )
    )
    view = ViewCone(0.0, 0.0, 0.0, math.radians(120), 6.0)
    for u, rows in steps:
        slam.predict(np.array(u))
        slam.observe(make_lines(rows), view=view)
        x, P = slam.state, slam.covariance
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(P))
        np.testing.assert_array_equal(P, P.T)
        assert np.linalg.eigvalsh(P).min() >= -1e-9 * max(1.0, np.abs(P).max())
        angles = np.concatenate([[x[2]], x[4::2]])
        assert np.all(angles > -math.pi) and np.all(angles <= math.pi)
        assert np.all(x[3::2] >= 0.0)
        assert slam.num_features <= 20
