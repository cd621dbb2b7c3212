"""Odometry heading calibration: the fit (ekf_rgbd_slam.odometry_calibration), scripts/calibrate_odometry on a
simulated bag whose odometry over-reads its track width, and input/odometry_turn_gain, _heading_drift in the
pipeline."""

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ekf_rgbd_slam import odometry_calibration as oc
from ekf_rgbd_slam.config import config_dir, load_config
from ekf_rgbd_slam.sim.recorder import record_bag
from ekf_rgbd_slam.sim.robot import OdometryNoiseConfig
from ekf_rgbd_slam.sim.simulator import load_sim_config


def synthetic_pairs(gain, drift, n=300, outliers=0, seed=0):
    rng = np.random.default_rng(seed)
    dth = rng.uniform(-0.6, 0.6, n)
    dist = rng.uniform(0.0, 0.5, n)
    scans = gain * dth + drift * dist + rng.normal(0.0, 0.005, n)
    scans[:outliers] += rng.choice([-1.0, 1.0], outliers) * rng.uniform(0.2, 0.5, outliers)  # wrong matches
    return [oc.HeadingPair(*row) for row in zip(dth, dist, scans)]


@settings(max_examples=30, deadline=None)
@given(gain=st.floats(0.9, 1.1), drift=st.floats(-0.01, 0.01), outliers=st.integers(0, 45), seed=st.integers(0, 2**16))
def test_fit_recovers_turn_gain_and_drift_through_wrong_matches(gain, drift, outliers, seed):
    fit = oc.fit_heading_model(synthetic_pairs(gain, drift, outliers=outliers, seed=seed))
    # 300 pairs with 5 mrad noise: standard errors ~0.0006 (gain) and ~0.0017 rad/m (drift); 15 % wrong matches
    # (0.2-0.5 rad off) must not move them by more than a few of those
    assert abs(fit.turn_gain - gain) < 0.004
    assert abs(fit.heading_drift - drift) < 0.008
    assert fit.sigma_turn_gain < 0.002
    assert fit.pairs == 300 and fit.pairs_used <= 300 - outliers + 10
    assert 0.003 < fit.residual_sigma < 0.008


def test_a_least_squares_fit_would_be_pulled_by_the_wrong_matches():
    # (what the Huber weights are for: the plain fit of the same pairs is off by far more than the tolerance above)
    pairs = synthetic_pairs(1.0, 0.0, outliers=45, seed=3)
    p = np.asarray(pairs)
    A = np.column_stack([p[:, 0], p[:, 1]])
    plain = np.linalg.lstsq(A, p[:, 2] - p[:, 0], rcond=None)[0]
    fit = oc.fit_heading_model(pairs)
    assert abs(plain[1]) > 2 * abs(fit.heading_drift) and abs(plain[1]) > 0.02


def test_fit_refuses_pairs_that_cannot_tell_turn_gain_from_drift():
    with pytest.raises(ValueError, match="at least 3"):
        oc.fit_heading_model([oc.HeadingPair(0.1, 0.1, 0.1)] * 2)
    straight = [oc.HeadingPair(0.0, d, 0.001 * d) for d in np.linspace(0.1, 1.0, 20)]
    with pytest.raises(ValueError, match="turn and drive"):
        oc.fit_heading_model(straight)
    nan = [oc.HeadingPair(math.nan, 0.1, 0.1)] * 10
    with pytest.raises(ValueError, match="usable"):
        oc.fit_heading_model(nan)


def test_corrected_increment():
    u = oc.corrected_increment([0.3, 0.4, 0.2], 0.95, 0.01)
    assert np.allclose(u, [0.3, 0.4, 0.95 * 0.2 + 0.01 * 0.5])
    assert np.array_equal(oc.corrected_increment([0.3, 0.4, 0.2], 1.0, 0.0), [0.3, 0.4, 0.2])


def test_config_bounds():
    load_config({"input": {"odometry_turn_gain": 0.96, "odometry_heading_drift": -0.002}})
    for bad in ({"odometry_turn_gain": 0.0}, {"odometry_turn_gain": math.nan}, {"odometry_heading_drift": 0.5}):
        with pytest.raises(ValueError, match="odometry_"):
            load_config({"input": bad})


@pytest.fixture(scope="module")
def biased_bag(tmp_path_factory):
    """The office route (LDS, 360 deg) with odometry that takes the track width 4 % too wide (so it under-reads
    every turn by 4 %) and the left wheel 0.4 % long (a heading drift while driving straight)."""
    path = str(tmp_path_factory.mktemp("calib") / "biased.bag")
    noise = OdometryNoiseConfig(left_scale_error=0.004, right_scale_error=0.0, track_width_error=0.04)
    config = dataclasses.replace(load_sim_config("lds"), odometry_noise=noise, duration=120.0)
    record_bag(config, path)
    return path, config


def test_calibrate_odometry_measures_a_simulated_track_width_error(biased_bag, tmp_path, capsys):
    path, sim = biased_bag
    out = tmp_path / "fit.json"
    png = tmp_path / "fit.png"
    rc = oc.main(
        [
            path,
            "--config",
            "%s/lds.yaml" % config_dir(),
            "--base-frame",
            "base_footprint",
            "--json",
            str(out),
            "--png",
            str(png),
            "--no-progress",
        ]
    )
    assert rc == 0
    fit = json.loads(out.read_text())
    # odometry dtheta = (d_r - d_l (1.004)) / (1.04 W): true turns read 1/1.04 short, and a straight metre turns the
    # odometry by -0.004 / W rad (W: the robot's track width), which the calibration must add back
    width = sim.robot.track_width
    assert fit["turn_gain"] == pytest.approx(1.04, abs=0.01)
    assert fit["heading_drift"] == pytest.approx(0.004 / 1.04 / width, abs=0.004)
    assert png.stat().st_size > 10000
    text = capsys.readouterr().out
    assert "odometry_turn_gain: %s" % round(fit["turn_gain"], 5) in text


@pytest.mark.parametrize("gain, drift", [(1.0, 0.0), (0.96, 0.0), (1.0, 0.002), (1.04, -0.003)])
def test_the_pipeline_predicts_with_the_corrected_odometry(gain, drift):
    """Scans without a return (nothing to correct the heading with): the filter's pose is the odometry's, with
    every increment's heading change times the gain plus the drift per metre."""
    from slam_core.geometry import compose

    from ekf_rgbd_slam.pipeline import ScanInput, SlamPipeline

    config, _ = load_config(
        {"backend": {"enabled": False}, "input": {"odometry_turn_gain": gain, "odometry_heading_drift": drift}}
    )
    pipeline = SlamPipeline(config)
    odom = np.zeros(3)
    ranges = np.full(181, np.inf, dtype=np.float32)
    step = np.array([0.2, 0.0, 0.1])  # 20 cm and 0.1 rad a scan
    for k in range(21):
        result = pipeline.process_scan(ScanInput(float(k), ranges, -math.pi / 2, math.pi / 180, 0.1, 30.0), odom)
        assert result.status == "processed"
        odom = compose(odom, step)
    # 20 increments after the first scan: 2 rad of odometry turn and 4 m driven
    assert result.pose[2] == pytest.approx(oc.wrap(gain * 2.0 + drift * 4.0), abs=1e-9)
