"""Fixed-map smoothing (ekf_rgbd_slam.smoothing): Jacobians, the banded solve, and a synthetic room where the map
is known and odometry drifts: the smoothed trajectory must be far closer to the truth than dead reckoning."""
import collections
import math

import numpy as np
import pytest

from ekf_rgbd_slam import smoothing
from ekf_rgbd_slam.scoring import wrap_angle
from slam_core.ekf import EkfConfig, measurement_model
from slam_core.geometry import between, compose

Observation = collections.namedtuple("Observation", "matched_feature_ids matched_z matched_covariance merged_ids")
FeatureSet = collections.namedtuple("FeatureSet", "ids rho alpha covariance extents")


def numeric_jacobian(f, x, eps=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(len(x)):
        d = np.zeros_like(x)
        d[i] = eps
        diff = np.asarray(f(x + d)) - np.asarray(f(x - d))
        diff[-1] = wrap_angle(diff[-1]) if len(diff) == 3 else diff[-1]
        cols.append(diff / (2 * eps))
    return np.stack(cols, axis=1)


def test_between_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    for _ in range(50):
        a, b = rng.uniform(-5, 5, 3), rng.uniform(-5, 5, 3)
        e, A, B = smoothing._between_and_jacobians(a[None], b[None])
        np.testing.assert_allclose(e[0], between(a, b), atol=1e-12)
        np.testing.assert_allclose(A[0], numeric_jacobian(lambda v: between(v, b), a), atol=1e-6)
        np.testing.assert_allclose(B[0], numeric_jacobian(lambda v: between(a, v), b), atol=1e-6)


@pytest.mark.parametrize("through", [False, True])
def test_line_residual_matches_the_filter_model_and_its_jacobian(through):
    """r = z - h(x, m) with h the core's measurement model (rho >= 0); near-opposite normals compare flipped."""
    rng = np.random.default_rng(2)
    for _ in range(50):
        x = rng.uniform(-3, 3, 3)
        m = np.array([rng.uniform(0.5, 6), rng.uniform(-math.pi, math.pi)])
        h = np.asarray(measurement_model(x, m)[0])
        z = h + rng.normal(0, 0.01, 2)
        if through:  # the same line with the opposite normal (a line through, or close to, the robot)
            z = np.array([-z[0], wrap_angle(z[1] + math.pi)])
        r, J, J_m = smoothing._line_residuals(x[None], m[None], z[None])
        expected = np.array([z[0] - h[0], wrap_angle(z[1] - h[1])])
        if through:
            expected = np.array([z[0] + h[0], wrap_angle(z[1] - h[1] - math.pi)])
        np.testing.assert_allclose(r[0], expected, atol=1e-9)

        def residual(v):
            return smoothing._line_residuals(v[None], m[None], z[None])[0][0]
        np.testing.assert_allclose(J[0], numeric_jacobian(lambda v: np.append(residual(v), 0.0), x)[:2], atol=1e-6)


def test_banded_form_solves_like_the_dense_matrix():
    from scipy.linalg import solveh_banded
    rng = np.random.default_rng(3)
    T = 7
    M = rng.normal(size=(3 * T, 3 * T))
    band = np.abs(np.subtract.outer(np.arange(3 * T) // 3, np.arange(3 * T) // 3)) <= 1
    dense = (M @ M.T + 3 * T * np.eye(3 * T)) * band
    diag = np.stack([dense[3 * k:3 * k + 3, 3 * k:3 * k + 3] for k in range(T)])
    upper = np.stack([dense[3 * k:3 * k + 3, 3 * k + 3:3 * k + 6] for k in range(T - 1)])
    b = rng.normal(size=3 * T)
    np.testing.assert_allclose(solveh_banded(smoothing._to_band(diag, upper), b), np.linalg.solve(dense, b),
                               rtol=1e-9, atol=1e-12)


def room(rng, steps=120):
    """A 6 m x 4 m room (4 walls), a loop around its middle, drifting odometry, noisy lines of the visible walls."""
    walls = np.array([[3.0, 0.0], [2.0, 0.5 * math.pi], [3.0, math.pi], [2.0, -0.5 * math.pi]])  # (rho, alpha)
    truth = [np.array([-1.5, -1.0, 0.0])]
    for k in range(1, steps):
        turn = 2 * math.pi / steps * 1.0
        truth.append(compose(truth[-1], np.array([0.08, 0.0, turn])))
    truth = np.array(truth)
    R = np.diag([0.02 ** 2, math.radians(1.0) ** 2])
    log = smoothing.MatchLog()
    odometry = [truth[0]]
    for k in range(steps):
        u = None
        if k:
            u = between(truth[k - 1], truth[k]) + np.array([0.004, 0.0, 0.01]) + rng.normal(0, [0.002, 0.002, 0.003])
            odometry.append(compose(odometry[-1], u))
        ids, zs = [], []
        for j, m in enumerate(walls):
            z = np.asarray(measurement_model(truth[k], m)[0]) + rng.multivariate_normal([0, 0], R)
            ids.append(j)
            zs.append(z)
        log.add(u, Observation(np.array(ids), np.array(zs), np.repeat(R[None], len(ids), 0), np.zeros((0, 2), int)))
    features = FeatureSet(np.arange(4), walls[:, 0], walls[:, 1], np.repeat(np.eye(2)[None] * 1e-8, 4, 0),
                          np.zeros((4, 2, 2)))
    return truth, np.array(odometry), log, features


def position_rmse(a, b):
    return float(np.sqrt(np.mean(np.sum((a[:, :2] - b[:, :2]) ** 2, axis=1))))


def test_smoothing_pulls_a_drifting_trajectory_onto_the_map():
    rng = np.random.default_rng(4)
    truth, odometry, log, features = room(rng)
    config = EkfConfig(motion_k_d=1e-3, motion_k_theta=1e-3, motion_k_d_theta=1e-3)
    result = smoothing.smooth_trajectory(odometry, log, features, config)
    assert position_rmse(odometry, truth) > 0.2  # the drift is real
    assert position_rmse(result.poses, truth) < 0.03, position_rmse(result.poses, truth)
    heading = np.abs(wrap_angle(result.poses[:, 2] - truth[:, 2]))
    assert np.degrees(heading).max() < 2.0
    assert result.cost_final < 0.1 * result.cost_initial
    assert result.matches_used == 4 * len(truth)


def test_features_gone_from_the_map_drop_out_and_merged_ones_follow():
    rng = np.random.default_rng(5)
    truth, odometry, log, features = room(rng, steps=40)
    # Feature 3 was merged into a feature 7 that is in the final map; feature 2 was pruned.
    log.merged_into[3] = 7
    final = FeatureSet(np.array([0, 1, 7]), features.rho[[0, 1, 3]], features.alpha[[0, 1, 3]],
                       features.covariance[:3], features.extents[:3])
    result = smoothing.smooth_trajectory(odometry, log, final, EkfConfig(motion_k_d=1e-3, motion_k_theta=1e-3))
    assert result.matches_used == 3 * len(truth)
    assert position_rmse(result.poses, truth) < 0.05


def test_pose_count_must_match_the_log():
    truth, odometry, log, features = room(np.random.default_rng(6), steps=10)
    with pytest.raises(ValueError, match="10 logged scans"):
        smoothing.smooth_trajectory(odometry[:5], log, features, EkfConfig())
