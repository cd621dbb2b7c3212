"""EKF line-SLAM consistency on seeded simulations: a room of walls with known ground truth, lines simulated from
the true pose with noise drawn from each line's own R, odometry with noise drawn from the filter's motion model."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from slam_core import LineSet
from slam_core.ekf import EkfConfig, EkfSlam, ViewCone, motion_noise
from slam_core.geometry import compose, wrap_angle

# Walls (x0, y0, x1, y1) [m]: a 12 x 10 m room with two interior walls at distinct orientations.
WALLS = np.array(
    [
        [-6.0, -5.0, 6.0, -5.0],
        [6.0, -5.0, 6.0, 5.0],
        [6.0, 5.0, -6.0, 5.0],
        [-6.0, 5.0, -6.0, -5.0],
        [-1.0, 3.5, 2.5, 2.0],
        [-4.5, -1.0, -3.0, -3.5],
    ]
)
MAX_RANGE = 9.0  # [m]
# Odometry ~5 % of distance and ~0.5 deg per step: with much noisier odometry the EKF's linearisation at the prior
# (the known EKF-SLAM inconsistency) pushes the NEES above its bounds, which is a property of the EKF, not a bug.
CONFIG = EkfConfig(
    motion_k_d=0.0005,
    motion_k_theta=0.0005,
    motion_k_d_theta=0.00005,
    var_floor_rho=0.0,
    var_floor_alpha=0.0,
    prune_miss_limit=0,
)
STEP = 0.2  # [m] per scan
STEPS_PER_LOOP = 60  # a circle of radius STEP * 60 / (2 pi) ~ 1.9 m


def line_noise(distance):
    """R of a simulated line: worse with distance (variances), slightly correlated."""
    s_rho, s_alpha = 0.01 + 0.004 * distance, 0.004 + 0.002 * distance
    return np.array([[s_rho**2, 0.2 * s_rho * s_alpha], [0.2 * s_rho * s_alpha, s_alpha**2]])


def simulate_lines(pose, rng):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rot_t = np.array([[c, s], [-s, c]])
    rho, alpha, cov, ends = [], [], [], []
    for w in WALLS:
        p0 = rot_t @ (w[:2] - pose[:2])
        p1 = rot_t @ (w[2:] - pose[:2])
        d = p1 - p0
        t = np.clip(-p0.dot(d) / d.dot(d), 0.0, 1.0)
        closest = np.linalg.norm(p0 + t * d)
        if closest > MAX_RANGE:
            continue
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        r = n.dot(p0)
        if r < 0:
            n, r = -n, -r
        R = line_noise(closest)
        z = np.array([r, math.atan2(n[1], n[0])]) + np.linalg.cholesky(R) @ rng.standard_normal(2)
        if z[0] < 0:
            z = np.array([-z[0], z[1] + np.pi])
        rho.append(z[0])
        alpha.append(wrap_angle(z[1]))
        cov.append(R)
        ends.append([p0, p1])
    k = len(rho)
    return LineSet(
        np.array(rho),
        np.array(alpha),
        np.array(cov).reshape(k, 2, 2),
        np.array(ends).reshape(k, 2, 2),
        np.full(k, 100),
        np.zeros(k),
    )


def run(seed, steps, config=CONFIG):
    """Returns per-step (true pose, filter pose, filter P_rr, dead-reckoning pose) after each predict+observe."""
    rng = np.random.default_rng(seed)
    truth = np.array([0.0, -2.0, 0.0])
    dead = truth.copy()
    slam = EkfSlam(config, initial_pose=truth)
    view = ViewCone(0.0, 0.0, 0.0, math.pi, MAX_RANGE)
    slam.observe(simulate_lines(truth, rng), view=view)
    out = []
    u_true = np.array([STEP, 0.0, 2 * math.pi / STEPS_PER_LOOP])
    Q = motion_noise(config, u_true)
    for _ in range(steps):
        truth = compose(truth, u_true)
        u = u_true + np.sqrt(np.diag(Q)) * rng.standard_normal(3)
        dead = compose(dead, u)
        slam.predict(u)
        slam.observe(simulate_lines(truth, rng), view=view)
        out.append((truth, slam.pose, slam.pose_covariance, dead))
    return out


def test_average_pose_nees_inside_95_percent_bounds():
    num_runs, steps = 50, 90
    nees = np.zeros((num_runs, steps))
    for k in range(num_runs):
        for t, (truth, est, P, _) in enumerate(run(seed=k, steps=steps)):
            e = est - truth
            e[2] = wrap_angle(e[2])
            nees[k, t] = e @ np.linalg.solve(P, e)
    anees = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * num_runs) / num_runs
    inside = np.mean((anees >= lo) & (anees <= hi))
    assert inside >= 0.9, (lo, hi, anees.round(2))
    # Over the whole run the time-averaged NEES is near its expectation 3 (neither over- nor under-confident).
    assert 2.4 < anees.mean() < 3.6


def test_filter_error_bounded_while_odometry_drifts():
    steps = 4 * STEPS_PER_LOOP
    filt, dead = [], []
    for seed in range(100, 110):
        truth, est, _, dr = run(seed=seed, steps=steps)[-1]
        filt.append(np.linalg.norm(est[:2] - truth[:2]))
        dead.append(np.linalg.norm(dr[:2] - truth[:2]))
    assert np.mean(filt) < 0.2 * np.mean(dead), (np.mean(filt), np.mean(dead))
    assert max(filt) < 0.15


@pytest.mark.parametrize("association", ["nearest_neighbour", "jcbb"])
def test_map_has_one_feature_per_wall(association):
    cfg = EkfConfig(**dict(CONFIG.__dict__, association=association))
    rng = np.random.default_rng(7)
    truth = np.array([0.0, -2.0, 0.0])
    slam = EkfSlam(cfg, initial_pose=truth)
    u_true = np.array([STEP, 0.0, 2 * math.pi / STEPS_PER_LOOP])
    Q = motion_noise(cfg, u_true)
    for _ in range(2 * STEPS_PER_LOOP):
        truth = compose(truth, u_true)
        slam.predict(u_true + np.sqrt(np.diag(Q)) * rng.standard_normal(3))
        slam.observe(simulate_lines(truth, rng))
    assert slam.num_features == len(WALLS)
    f = slam.features()
    # Each feature lies within 5 cm / 1 deg of a true wall line.
    for rho, alpha in zip(f.rho, f.alpha):
        errs = []
        for w in WALLS:
            d = w[2:] - w[:2]
            n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            r = n.dot(w[:2])
            if r < 0:
                n, r = -n, -r
            alpha_error = abs(wrap_angle(alpha - math.atan2(n[1], n[0])))
            errs.append(max(abs(rho - r) / 0.05, alpha_error / math.radians(1)))
        assert min(errs) < 1.0
