"""The motion check (ekf/motion_check): odometry as a nominal/outlier mixture, decided by a scan match; and the
heading noise estimated online from scan matches of turning scans (ekf/motion_adapt).

A SICK-like scanner (180 beams over 180 deg, 1 scan per step) in a room; the robot drives and spins ~40 deg per
scan, as on the Orebro log. One spin step's odometry heading is off by a few degrees, ~9x the modelled sigma of
sick_lms.yaml (k_theta 1e-4: 0.5 deg per such step): the nominal filter cannot pair the scan's lines, and its
heading stays wrong; with the check the scan match measures the increment, the chi^2 test rejects the odometry and
the predict is redone. Without an outlier the check changes nothing (the same trajectory, bit for bit)."""

import math

import numpy as np
import pytest
from ekf_rgbd_slam import package_path
from ekf_rgbd_slam.config import load_config
from ekf_rgbd_slam.pipeline import ScanInput, SlamPipeline
from ekf_rgbd_slam.sim.sensors import cast_rays
from slam_core.geometry import wrap_angle

# A 12 x 8 m room with a partition, a pillar and a cabinet: enough walls in every direction for lines and a match.
WORLD = np.array(
    [
        [-6, -4, 6, -4],
        [6, -4, 6, 4],
        [6, 4, -6, 4],
        [-6, 4, -6, -4],
        [-2, 4, -2, 1.5],
        [2.5, -4, 2.5, -1.5],
        [0.5, 0.5, 1.3, 0.5],
        [1.3, 0.5, 1.3, 1.1],
        [1.3, 1.1, 0.5, 1.1],
        [0.5, 1.1, 0.5, 0.5],
        [-4.5, -2.5, -3.0, -2.5],
        [-3.0, -2.5, -3.0, -3.2],
    ],
    dtype=float,
)
N_BEAMS, ANGLE_MIN, INCREMENT, RANGE_MAX = 181, -math.pi / 2, math.pi / 180, 50.0


def compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])])


def route():
    """True increments: forward, a full spin in 40 deg steps, forward again, another spin."""
    steps = [(0.3, 0.0, 0.0)] * 4 + [(0.05, 0.0, math.radians(40))] * 9 + [(0.3, 0.0, 0.0)] * 4
    return [np.array(s) for s in steps + [(0.05, 0.0, math.radians(-40))] * 9]


def run(motion_check, outlier, seed=0, adapt_samples=0, turn_scale=1.0, backend=False):
    """The filter's poses, the true ones and the pipeline; outlier: (step, heading error [rad]) added to that
    odometry step; adapt_samples > 0: ekf/motion_adapt with that many samples; turn_scale: the odometry's turns are
    the true ones times this (a wheel-base error); backend: with the keyframe back end."""
    ekf = {
        "motion_check": motion_check,
        "motion_adapt": adapt_samples > 0,
        "motion_adapt_min_samples": max(adapt_samples, 1),
    }
    config, _ = load_config(
        {"backend": {"enabled": backend, "loop_closure": False}, "ekf": ekf},
        yaml_path=package_path("config", "sick_lms.yaml"),
    )
    pipeline = SlamPipeline(config)
    rng = np.random.default_rng(seed)
    truth = np.array([-3.5, 0.5, 0.2])
    odom = truth.copy()
    estimates, truths = [], []
    for k, u in enumerate([np.zeros(3)] + route()):
        truth = compose(truth, u)
        u_odom = u + [rng.normal(0, 0.003), rng.normal(0, 0.003), rng.normal(0, 0.002)] if k else u
        u_odom = u_odom * [1.0, 1.0, turn_scale]
        if outlier and k == outlier[0]:
            u_odom = u_odom + [0.0, 0.0, outlier[1]]
        odom = compose(odom, u_odom)
        angles = truth[2] + ANGLE_MIN + INCREMENT * np.arange(N_BEAMS)
        ranges = cast_rays(truth[:2], angles, WORLD, RANGE_MAX) + rng.normal(0, 0.01, N_BEAMS)
        scan = ScanInput(float(k), ranges.astype(np.float32), ANGLE_MIN, INCREMENT, 0.1, RANGE_MAX)
        result = pipeline.process_scan(scan, odom)
        assert result.status == "processed"
        estimates.append(np.array(result.pose))
        truths.append(truth)
    return np.array(estimates), np.array(truths), pipeline


def heading_errors(estimates, truths):
    # Map frame = the first odometry pose = the first true pose.
    return np.degrees(np.abs([wrap_angle(e[2] - t[2]) for e, t in zip(estimates, truths)]))


@pytest.mark.parametrize("step, error_deg", [(7, 4.0), (10, -5.0)])
def test_a_heading_outlier_is_caught_by_the_scan_match(step, error_deg):
    outlier = (step, math.radians(error_deg))
    nominal, truths, nominal_run = run(False, outlier)
    checked, _, checked_run = run(True, outlier)
    slam_nominal, slam_checked = nominal_run.slam, checked_run.slam
    err_nominal, err_checked = heading_errors(nominal, truths), heading_errors(checked, truths)
    after = slice(step, None)
    assert slam_nominal.num_motion_outliers == 0
    assert slam_checked.num_motion_outliers >= 1
    assert err_nominal[after].max() > 0.5 * abs(error_deg)
    assert err_checked[after].max() < 1.0
    # Measured (seed 0): nominal 4.1 / 5.1 deg, checked 0.22 / 0.21 deg; position 0.020 / 0.058 m vs 0.009 m.
    pos_checked = np.hypot(*(checked - truths)[:, :2].T)[after].max()
    assert pos_checked < 0.03


def test_without_an_outlier_the_check_changes_nothing():
    nominal, truths, _ = run(False, None)
    checked, _, checked_run = run(True, None)
    np.testing.assert_array_equal(checked, nominal)
    assert checked_run.slam.num_motion_outliers == 0
    assert heading_errors(checked, truths).max() < 1.0


def test_the_heading_noise_estimate_follows_the_odometry():
    """Odometry that over-reads every turn by 6 % (2.4 deg per 40 deg step, ~5x the modelled sigma): the estimate
    (from 2 samples on: motion_adapt_min_samples 2) rises to the observed error and the filter follows the turns; with
    the turns right it stays at the configured value and changes nothing."""
    configured = load_config({}, yaml_path=package_path("config", "sick_lms.yaml"))[0].ekf.motion_k_theta
    bad_off, truths, _ = run(False, None, turn_scale=1.06)
    bad_on, _, bad_run = run(False, None, adapt_samples=2, turn_scale=1.06)
    slam = bad_run.slam
    # (2.4 deg)^2 / 0.70 rad = 2.5e-3 rad^2/rad per sample, over the median of chi^2(1): ~5e-3 (measured 4.7e-3).
    assert 2e-3 < slam.motion_k_theta_estimate < 1.5e-2 and slam.num_motion_checks >= 10
    # Measured (seed 0): max heading error 21.8 deg without the estimate, 2.2 deg with it (before it is in).
    assert heading_errors(bad_off, truths).max() > 10.0
    assert heading_errors(bad_on, truths).max() < 3.0 and heading_errors(bad_on, truths)[-1] < 0.5
    good_off, _, _ = run(False, None)
    good_on, _, good_run = run(False, None, adapt_samples=2)
    slam = good_run.slam
    assert slam.motion_k_theta_estimate == configured and slam.num_motion_checks >= 10
    np.testing.assert_array_equal(good_on, good_off)


def heading_variance_per_radian(pipeline):
    """The back end's odometry factors of the spins' keyframes: heading variance over |turn| [rad^2/rad]."""
    state = pipeline.backend.export_state()
    turn = np.abs(state["kf_odometry"][1:, 2])
    spins = turn > math.radians(20)
    return state["kf_odometry_covariance"][1:, 2, 2][spins] / turn[spins]


def test_the_back_end_takes_the_estimated_heading_noise():
    """One model of the odometry: the back end's odometry factors carry the heading noise the filter estimated
    (ekf/motion_adapt), not the configured one the odometry disproved; with the turns right, the configured one."""
    _, _, bad_run = run(False, None, adapt_samples=2, turn_scale=1.06, backend=True)
    estimate = bad_run.slam.motion_k_theta_estimate
    assert estimate > 2e-3
    per_radian = heading_variance_per_radian(bad_run)
    # The first spin's first keyframes come before the estimate (2 samples); the second spin's all after it.
    assert per_radian[-5:].min() > 0.9 * estimate
    _, _, good_run = run(False, None, adapt_samples=2, backend=True)
    configured = good_run.slam.motion_k_theta_estimate
    good = heading_variance_per_radian(good_run)
    assert configured <= good.min() and good.max() < 2 * configured  # plus k_d_theta d and the floor
