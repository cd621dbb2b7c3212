"""Hostile input below the ROS level (issue 15): bounded grid work, a core that refuses poison and stays unchanged,
per-cause rate limiting, named one-line errors for bad files and output places, and save sets that survive kill -9."""

import math
import os
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from slam_core import LineSet
from slam_core.ekf import EkfConfig, EkfSlam
from slam_core.grid import GridConfig, OccupancyGrid
from slam_core.lines import LineExtractor, LineExtractorConfig, fit_line_tls

from ekf_rgbd_slam import bagio, carmen, outdir, saveset
from ekf_rgbd_slam.config import SlamConfig, load_config
from ekf_rgbd_slam.ratelimit import RateLimitedLog, cause_of
from ekf_rgbd_slam.pipeline import ScanInput, SlamPipeline
from ekf_rgbd_slam.typed_config import ConfigError

FAN = (-math.pi / 2, math.pi / 180)  # 181 beams over 180 deg


# --- items 1-3: the grid ---------------------------------------------------------------------------------------------


def free_cells(grid):
    return int(np.sum(grid.to_ros_data() == 0))


def test_one_long_beam_walks_only_the_grid():
    """Was 70 s: 181 beams of 1e7 m under max_urange 1e9. Now the cells inside the grid are freed, nothing else."""
    pose = (0.01, 0.02, 0.0)  # off the cell corners: no beam grazes a cell boundary
    grid = OccupancyGrid(GridConfig(max_urange=1e9))
    result = grid.integrate_scan(pose, np.full(181, 1e7), *FAN, 0.1, 1e9)
    assert result.growth_refused and not result.grown
    assert grid.info[:2] == (400, 400) and grid.info.origin_x == -10.0  # refused at once: the configured extent
    # The same cells as beams that end just past the grid's corner (15 m > 10 sqrt(2) m).
    short = OccupancyGrid(GridConfig(max_urange=15.0, max_cells=400 * 400))
    assert short.integrate_scan(pose, np.full(181, 1e7), *FAN, 0.1, 1e9).growth_refused
    assert free_cells(grid) > 40000
    np.testing.assert_array_equal(grid.to_ros_data(), short.to_ros_data())


@pytest.mark.parametrize("reading", [5e17, 1e29, 3e38])
def test_absurd_beams_leave_the_grid_usable(reading):
    """A beam of >= 5e17 m used to overflow the cell index (origin 4.6e17, nothing integrated after)."""
    grid = OccupancyGrid(GridConfig(max_urange=1e30))
    grid.integrate_scan((0.0, 0.0, 0.0), np.full(181, reading), *FAN, 0.1, 1e30)
    info = grid.info
    assert abs(info.origin_x) <= 10.0 and abs(info.origin_y) <= 10.0 and info.width * info.height <= 400 * 400
    before = free_cells(grid)
    grid.integrate_scan((0.0, 0.0, math.pi), np.full(181, 5.0), *FAN, 0.1, 1e30)
    assert free_cells(grid) > before + 5000  # the next, sane scan is integrated


def test_clipped_walk_frees_the_same_cells_as_a_grid_that_grew():
    """The beams' part inside a grid that may not grow is walked exactly as in a grid that grew around them."""
    ranges = 3.0 + 25.0 * np.abs(np.sin(np.arange(181) * 0.1))
    pose = (1.0, -2.0, 0.3)
    small = OccupancyGrid(GridConfig(max_urange=40.0, max_cells=400 * 400))
    large = OccupancyGrid(GridConfig(max_urange=40.0, max_cells=1 << 24))
    assert small.integrate_scan(pose, ranges, *FAN, 0.1, 50.0).growth_refused
    assert large.integrate_scan(pose, ranges, *FAN, 0.1, 50.0).grown
    clipped = small.to_ros_data().reshape(400, 400)  # the configured extent, -10 .. 10 m
    assert np.sum(clipped == 0) > 20000
    info = large.info
    grown = large.to_ros_data().reshape(info.height, info.width)
    # The two boxes on the same cell lattice: compare where they overlap; the clipped one saw nothing elsewhere.
    ox, oy = int(round((-10.0 - info.origin_x) / 0.05)), int(round((-10.0 - info.origin_y) / 0.05))
    x0, y0, x1, y1 = max(ox, 0), max(oy, 0), min(ox + 400, info.width), min(oy + 400, info.height)
    assert (x1 - x0) * (y1 - y0) > 400 * 200
    np.testing.assert_array_equal(clipped[y0 - oy : y1 - oy, x0 - ox : x1 - ox], grown[y0:y1, x0:x1])
    outside = np.ones_like(clipped, dtype=bool)
    outside[y0 - oy : y1 - oy, x0 - ox : x1 - ox] = False
    assert (clipped[outside] == -1).all()


def test_sensor_outside_a_full_grid_still_frees_what_its_beams_cross():
    grid = OccupancyGrid(GridConfig(max_cells=400 * 400, grow_margin=2.5))
    # A full box first: a 360 deg scan whose box (+-7.9 m and the 2.5 m margin) exceeds max_cells leaves the
    # configured extent of 400 x 400 cells as the box.
    assert grid.integrate_scan((0.01, 0.02, 0.0), np.full(360, 7.9), -math.pi, math.pi / 180, 0.1, 40.0).growth_refused
    before, walls = free_cells(grid), np.sum(grid.to_ros_data() == 100)
    result = grid.integrate_scan((15.0, 0.0, math.pi), np.full(181, 30.0), *FAN, 0.1, 40.0)
    assert result.growth_refused and grid.info[:2] == (400, 400)
    assert free_cells(grid) > before + 100 and np.sum(grid.to_ros_data() == 100) <= walls


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(resolution=1e-300),
        dict(resolution=1.7976931348623157e308),
        dict(grow_margin=1e300),
        dict(max_urange=math.inf),
    ],
)
def test_grid_config_extremes_are_named_errors(kwargs):
    with pytest.raises(ValueError, match=list(kwargs)[0]):
        OccupancyGrid(GridConfig(**kwargs))


# --- item 10: the core refuses poison, unchanged ---------------------------------------------------------------------


def lines_at(rho, alpha, var=1e-4):
    n = len(rho)
    cov = np.tile(np.eye(2) * var, (n, 1, 1))
    ends = np.array(
        [
            [
                [r * math.cos(a) - math.sin(a), r * math.sin(a) + math.cos(a)],
                [r * math.cos(a) + math.sin(a), r * math.sin(a) - math.cos(a)],
            ]
            for r, a in zip(rho, alpha)
        ]
    )
    return LineSet(
        np.array(rho, float), np.array(alpha, float), cov, ends.reshape(n, 2, 2), np.full(n, 20), np.zeros(n)
    )


@pytest.fixture
def mapped_filter():
    slam = EkfSlam(EkfConfig(min_observations=1))
    slam.observe(lines_at([2.0, 3.0], [0.0, 1.6]))
    slam.predict([0.1, 0.0, 0.05])
    slam.observe(lines_at([1.9, 3.0], [-0.05, 1.55]))
    assert slam.num_features == 2
    return slam


def assert_unchanged(slam, before):
    after = slam.get_snapshot()
    for name, value in before.items():
        np.testing.assert_array_equal(after[name], value, err_msg=name)


@pytest.mark.parametrize("u", [(1e200, 0.0, 0.0), (0.0, 2e9, 0.0), (0.0, 0.0, 1e6), (math.nan, 0.0, 0.0)])
def test_predict_refuses_absurd_increments_unchanged(mapped_filter, u):
    before = mapped_filter.get_snapshot()
    with pytest.raises(ValueError, match="predict"):
        mapped_filter.predict(u)
    assert_unchanged(mapped_filter, before)


def test_predict_refuses_leaving_the_mappable_world():
    slam = EkfSlam(EkfConfig(motion_k_d=0.0, motion_k_theta=0.0, motion_k_d_theta=0.0))
    for _ in range(100):  # to x = 1e8 m: still allowed
        slam.predict((1e6, 0.0, 0.0))
    before = slam.get_snapshot()
    with pytest.raises(ValueError, match="beyond 1e8 m"):
        slam.predict((1e6, 1e6, 0.0))
    assert_unchanged(slam, before)


def test_pipeline_keeps_the_motion_of_a_scan_whose_lines_the_filter_refuses():
    warn = Collect()
    pipeline = SlamPipeline(SlamConfig(), notice=warn)
    pipeline.process_scan(wall_scan(0.0), (0.0, 0.0, 0.0))
    hopeless = pipeline.extractor.extract  # lines whose covariance is far beyond what the filter takes

    def extract(*args, **kwargs):
        lines = hopeless(*args, **kwargs)
        return LineSet(lines.rho, lines.alpha, lines.covariance * 1e12, *lines[3:])

    pipeline.extractor.extract = extract
    result = pipeline.process_scan(wall_scan(0.1), (0.5, 0.0, 0.0))
    assert result.status == "processed" and len(result.lines) == 0
    assert pipeline.pose[0] == pytest.approx(0.5) and pipeline.slam.num_tentative >= 1
    assert (
        len(warn.lines) == 1
        and "lines are not used: observe: line 0: measurement covariance R beyond var" in warn.lines[0]
    )


@pytest.mark.parametrize("var", [1e300, 1e7])
def test_observe_refuses_a_hopeless_line_covariance_unchanged(mapped_filter, var):
    """A line covariance of 1e300 made P indefinite a few scans later."""
    before = mapped_filter.get_snapshot()
    with pytest.raises(ValueError, match="beyond var"):
        mapped_filter.observe(lines_at([5.0], [2.5], var=var))
    assert_unchanged(mapped_filter, before)


def poisoned(snapshot, how):
    s = {k: np.array(v) for k, v in snapshot.items()}
    if how == "indefinite":
        s["covariance"] = s["covariance"].copy()
        s["covariance"][3, 4] = s["covariance"][4, 3] = 10.0
    elif how == "duplicate ids":
        s["feature_ids"] = np.array([s["feature_ids"][0]] * 2)
    elif how == "negative counters":
        s["feature_misses"] = np.array([-1, 0])
    elif how == "negative scan_count":
        s["scan_count"] = np.array(-5)
    elif how == "complex":
        s["state"] = s["state"] + 1j
    elif how == "next_id 2^63-1":
        s["next_id"] = np.array(2**63 - 1)
    elif how == "fractional ids":
        s["feature_ids"] = s["feature_ids"] + 0.5
    elif how == "huge P":
        s["covariance"] = s["covariance"] * 1e300
    return s


@pytest.mark.parametrize(
    "how",
    [
        "indefinite",
        "duplicate ids",
        "negative counters",
        "negative scan_count",
        "complex",
        "next_id 2^63-1",
        "fractional ids",
        "huge P",
    ],
)
def test_set_snapshot_refuses_poison_unchanged(mapped_filter, how):
    target = EkfSlam(mapped_filter.config)
    target.observe(lines_at([4.0], [0.7]))
    before = target.get_snapshot()
    with pytest.raises(ValueError):
        target.set_snapshot(poisoned(mapped_filter.get_snapshot(), how))
    assert_unchanged(target, before)


def test_load_refuses_a_poisoned_file_by_name(mapped_filter, tmp_path):
    path = tmp_path / "bad.ekf.npz"
    arrays = poisoned(mapped_filter.get_snapshot(), "indefinite")
    arrays["config_json"] = np.array("{}")
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match="positive semi-definite"):
        EkfSlam.load(path)
    path.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.ekf.npz: not a saved EkfSlam filter"):
        EkfSlam.load(path)


def test_saved_filter_is_0644_and_loads(mapped_filter, tmp_path):
    old = os.umask(0o022)
    try:
        mapped_filter.save(tmp_path / "f.ekf.npz")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "f.ekf.npz").st_mode) == 0o644
    assert EkfSlam.load(tmp_path / "f.ekf.npz").num_features == 2


def test_fit_line_tls_refuses_coordinates_its_sums_cannot_hold():
    """Returned NaN past ~1e154 m."""
    with pytest.raises(ValueError, match="1e12 m"):
        fit_line_tls(np.array([[1e200, 0.0], [1e200, 1.0], [1e200, 2.0]]))
    line = fit_line_tls(np.array([[1e11, 0.0], [1e11, 1.0], [1e11, 2.0]]))
    assert np.all(np.isfinite(line.covariance)) and line.rho[0] == pytest.approx(1e11)


def test_ransac_iterations_are_bounded():
    """2^31 - 1 iterations took 38 s per scan."""
    with pytest.raises(ValueError, match="ransac_max_iterations"):
        LineExtractor(LineExtractorConfig(method="ransac", ransac_max_iterations=2**31 - 1))


# --- items 3, 4, 7: the pipeline and its warnings ----------------------------------------------------------------


def wall_scan(stamp, n=181, **changes):
    bearings = FAN[0] + FAN[1] * np.arange(n)
    with np.errstate(divide="ignore"):
        ranges = np.where(np.cos(bearings) > 0.2, 4.0 / np.maximum(np.cos(bearings), 1e-9), np.inf)
    scan = ScanInput(stamp, ranges.astype(np.float32), FAN[0], FAN[1], 0.1, 30.0)
    return scan._replace(**changes)


class Collect:
    def __init__(self):
        self.lines = []
        self.log = RateLimitedLog(self.lines.append, period=60.0)

    def __call__(self, key, message):
        self.log(key, message)


def run(pipeline, scans_and_odometry, warn):
    """Feed the pipeline as the front-end does: a ValueError is a rejected scan, warned with its cause."""
    for scan, odom in scans_and_odometry:
        try:
            pipeline.process_scan(scan, odom)
        except ValueError as err:
            warn("rejected: " + cause_of(err), "scan at %.3f rejected: %s" % (scan.stamp, err))


def test_huge_odometry_jump_is_one_named_warning_and_mapping_goes_on():
    warn = Collect()
    pipeline = SlamPipeline(SlamConfig(), notice=warn)
    odometry = [(0.01 * k, 0.0, 0.0) for k in range(10)] + [(2e9 + 0.01 * k, 0.0, 0.0) for k in range(10, 40)]
    run(pipeline, [(wall_scan(0.1 * k), o) for k, o in enumerate(odometry)], warn)
    jumps = [line for line in warn.lines if "odometry jumped" in line]
    assert len(jumps) == 1 and "re-anchored" in jumps[0]
    assert pipeline.processed_count == 39  # only the scan at the jump is lost
    assert abs(pipeline.pose[0]) < 1.0  # the map pose did not jump
    snapshot = pipeline.slam.get_snapshot()
    EkfSlam(pipeline.config.ekf).set_snapshot(snapshot)  # the filter stays loadable
    assert math.isfinite(pipeline.slam.entropy)


def test_growth_refusal_is_warned_naming_max_cells():
    warn = Collect()
    config = load_config(
        {
            "grid": {"max_cells": 400 * 400 + 1},
            "temporalUpdate": 0.0,  # every scan
            "backend": {"enabled": False},
        }
    )[0]  # (with it, only keyframes)
    pipeline = SlamPipeline(config, notice=warn)
    run(pipeline, [(wall_scan(0.1 * k), (0.0 if k < 3 else 1e4, 0.0, 0.0)) for k in range(8)], warn)
    refused = [line for line in warn.lines if "grid/max_cells = 160001" in line]
    # The three scans at the origin fit in the box; the five 10 km away would grow it past max_cells.
    assert len(refused) == 1 and pipeline.grid_growth_refused == 5
    assert warn.log.counts["grid_growth_refused"] == 5


def test_a_full_map_is_warned_naming_max_features():
    warn = Collect()
    config = load_config({"ekf": {"max_features": 1, "min_observations": 1}})[0]
    pipeline = SlamPipeline(config, notice=warn)
    bearings = FAN[0] + FAN[1] * np.arange(181)
    with np.errstate(divide="ignore"):
        room = np.minimum(np.abs(3.0 / np.cos(bearings)), np.abs(2.0 / np.sin(bearings))).astype(np.float32)
    for k in range(5):
        pipeline.process_scan(ScanInput(0.1 * k, room, FAN[0], FAN[1], 0.1, 30.0), (0.0, 0.0, 0.0))
    assert pipeline.slam.num_features == 1 and pipeline.lines_refused_max_features >= 2
    full = [line for line in warn.lines if "ekf/max_features = 1" in line]
    assert len(full) == 1 and warn.log.counts["ekf_max_features"] >= 1


def room_scans(count, **kw):
    bearings = FAN[0] + FAN[1] * np.arange(181)
    with np.errstate(divide="ignore"):
        room = np.minimum(np.abs(3.0 / np.cos(bearings)), np.abs(2.0 / np.sin(bearings))).astype(np.float32)
    return [ScanInput(0.1 * k, room, FAN[0], FAN[1], 0.1, 30.0) for k in range(count)]


def test_an_update_beyond_double_precision_is_warned_and_weakened_not_dropped():
    # A prior of 1e12 m^2 (what absurd odometry leaves) against lines of R ~1e-4: the EKF redoes the update with a
    # noise floor (P stays PSD) and the pipeline says so, naming the pose's variance.
    warn = Collect()
    config = load_config({"ekf": {"min_observations": 1}, "backend": {"enabled": False}})[0]
    pipeline = SlamPipeline(config, notice=warn)
    scans = room_scans(4)
    for scan in scans[:3]:
        pipeline.process_scan(scan, (0.0, 0.0, 0.0))
    assert pipeline.slam.num_noise_floor_updates == 0 and pipeline.slam.num_features >= 2
    snapshot = pipeline.slam.get_snapshot()
    P = snapshot["covariance"].copy()
    P[:3, :] = 0.0
    P[:, :3] = 0.0
    P[:3, :3] = np.diag([1e12, 3e12, 310.0])
    snapshot.update(covariance=P)
    pipeline.slam.set_snapshot(snapshot)
    pipeline.process_scan(scans[3], (0.0, 0.0, 0.0))
    assert pipeline.slam.num_noise_floor_updates == 1
    floored = [line for line in warn.lines if "too wide for double precision" in line]
    assert len(floored) == 1 and "3e+12 m^2" in floored[0] and warn.log.counts["ekf_noise_floor"] == 1
    Q = pipeline.slam.covariance
    assert np.linalg.eigvalsh(0.5 * (Q + Q.T)).min() >= -1e-9 * max(1.0, np.abs(Q).max())
    assert pipeline.cap_metrics()["ekf_noise_floor_updates"] == 1


def test_a_full_tentative_list_is_warned_naming_max_tentative():
    warn = Collect()
    config = load_config({"ekf": {"max_tentative": 1, "min_observations": 3}, "backend": {"enabled": False}})[0]
    pipeline = SlamPipeline(config, notice=warn)
    for scan in room_scans(2):
        pipeline.process_scan(scan, (0.0, 0.0, 0.0))
    assert pipeline.lines_refused_max_tentative >= 2
    assert [line for line in warn.lines if "ekf/max_tentative = 1" in line]
    assert pipeline.cap_metrics()["dropped_by_cap"]["ekf/max_tentative"] == pipeline.lines_refused_max_tentative


def test_a_full_path_is_warned_naming_path_max_poses():
    warn = Collect()
    config = load_config({"output": {"path_max_poses": 3}})[0]
    pipeline = SlamPipeline(config, notice=warn)
    for scan in room_scans(7):
        pipeline.process_scan(scan, (0.0, 0.0, 0.0))
    pipeline.finish_step()
    assert len(pipeline.trajectory) == 3 and pipeline.poses_dropped_path_max == 4
    assert [line for line in warn.lines if "output/path_max_poses = 3" in line]
    caps = pipeline.cap_metrics()
    assert caps["dropped_by_cap"]["output/path_max_poses"] == 4
    assert 0 < caps["grid_cells_allocated"] <= 4 * 64 * 64 and caps["grid_cells_published"] > 0  # one small room


def test_every_kind_of_bad_scan_is_reported_with_its_own_key():
    """35 bad scans of 7 kinds gave 5 warnings; range_min > range_max, NaN angle_min, 10 000 beams never showed."""
    kinds = {
        "range_min > range_max": dict(range_min=5.0, range_max=1.0),
        "nan angle_min": dict(angle_min=math.nan),
        "zero increment": dict(angle_increment=0.0),
        "inf range_max": dict(range_max=math.inf),
        "negative range_min": dict(range_min=-1.0),
        "degrees": dict(angle_increment=1.0),
        "too many beams": dict(ranges=np.ones(200000, np.float32)),
    }
    warn = Collect()
    pipeline = SlamPipeline(SlamConfig(), notice=warn)
    scans = [(wall_scan(0.0), (0.0, 0.0, 0.0))]
    for k in range(35):
        changes = list(kinds.values())[k % 7]
        scans.append((wall_scan(0.1 * (k + 1), **changes), (0.0, 0.0, 0.0)))
    run(pipeline, scans, warn)
    causes = [key for key in warn.log.counts if key.startswith("rejected")]
    assert len(causes) == 7, causes
    assert all(count == 5 for key, count in warn.log.counts.items() if key.startswith("rejected"))
    assert len(warn.lines) == 7
    warn.log.flush()
    assert sum(line.startswith("4 similar suppressed, the last: scan at ") for line in warn.lines) == 7


def test_rate_limited_log_counts_what_it_suppressed():
    lines = []
    log = RateLimitedLog(lines.append, period=0.05)
    for _ in range(4):
        log("a", "problem a")
    time.sleep(0.06)
    log("a", "problem a")
    assert lines == ["problem a", "problem a (3 similar suppressed)"]
    assert log.table() == {"a": 5} and log.total == 5


def test_watchdog_names_where_a_slow_step_spent_its_time():
    from ekf_rgbd_slam.watchdog import StepWatchdog

    lines = []
    watchdog = StepWatchdog(0.05, RateLimitedLog(lines.append))
    step = watchdog.start(12.5, 640)
    with step.phase("tf wait"):
        pass
    with step.phase("map update"):
        time.sleep(0.1)
    watchdog.finish(step, "grid 400 x 400 cells")
    fast = watchdog.start(13.0, 640)
    watchdog.finish(fast, "grid 400 x 400 cells")
    assert len(lines) == 1 and "input at 12.500 took" in lines[0] and "over input/step_budget = 0.05 s" in lines[0]
    assert "mostly map update" in lines[0] and "640 beams/pixels, grid 400 x 400 cells" in lines[0]


def test_no_map_when_every_scan_was_rejected():
    pipeline = SlamPipeline(SlamConfig())
    with pytest.raises(ValueError):
        pipeline.process_scan(wall_scan(0.0, angle_increment=0.0), (0.0, 0.0, 0.0))
    assert pipeline.occupancy() is None


# --- items 5, 6: bad files and output places -------------------------------------------------------------------------


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="ekf.gate_confidence: expected a finite number"):
        load_config({"ekf": {"gate_confidence": math.nan}})
    with pytest.raises(ConfigError, match="extractor: ransac_max_iterations"):
        load_config({"extractor": {"ransac_max_iterations": 2**31 - 1}})
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff")
    with pytest.raises(ConfigError, match="binary.yaml: not a text"):
        load_config({}, str(binary))


def test_offline_param_with_a_python_tag_is_a_one_line_error(capsys):
    from ekf_rgbd_slam import offline

    code = offline.main(["nope.bag", "--param", "ekf.gate_confidence=!!python/object:os.system x"])
    err = capsys.readouterr().err
    assert code == 2 and "--param ekf.gate_confidence" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "where, why",
    [
        ("missing/sub/o.bag", "does not exist"),
        ("", "is a folder"),
        ("/proc/o.bag", "cannot write in /proc"),
        ("afile/o.bag", "is a file, not a folder"),
    ],
)
def test_converter_output_checked_before_reading(tmp_path, where, why, capsys):
    (tmp_path / "afile").write_text("x")
    log = tmp_path / "x.log"
    log.write_text("ODOM 0 0 0 0 0 0 1.0 h 1.0\n")
    out = where if where.startswith("/") else str(tmp_path / where)
    assert carmen.main([str(log), out, "--no-progress"]) == 2
    assert why in capsys.readouterr().err


@pytest.mark.parametrize(
    "content, message",
    [
        (
            b"ODOM 0 0 0 0 0 0 1.0 h 1.0\nODOM 0 0 \xff\xfe 0 0 0 2.0 h 2.0\n",
            "x.log:2: not text: byte 0xff at column 10",
        ),
        (b"ODOM 0 0 0 0 0 0 inf h 1.0\n", "ipc_timestamp) is 'inf', outside ROS time"),
        (b"ODOM 0 0 0 0 0 0 1e30 h 1.0\n", "ipc_timestamp) is '1e30', outside ROS time"),
    ],
)
def test_bad_carmen_logs_are_one_line_errors(tmp_path, content, message):
    log = tmp_path / "x.log"
    log.write_bytes(content)
    proc = subprocess.run(
        [sys.executable, "-m", "ekf_rgbd_slam.carmen", str(log), str(tmp_path / "o.bag")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "o.bag").exists()


def test_stale_converter_temp_removed_at_next_start(tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / (".o.bag.%d.abcd.tmp" % dead.pid)  # mapio.atomic_path's name
    stale.write_bytes(b"half a bag")
    log = tmp_path / "x.log"
    log.write_text("ODOM 0 0 0 0 0 0 1.0 h 1.0\nODOM 0.1 0 0 0 0 0 2.0 h 2.0\n")
    assert carmen.main([str(log), str(tmp_path / "o.bag"), "--no-progress"]) == 0
    assert not stale.exists() and (tmp_path / "o.bag").exists()


@pytest.fixture
def small_bag(tmp_path):
    log = tmp_path / "small.log"
    with open(log, "w") as f:
        for k in range(20):
            f.write(
                "FLASER 30 %s 0 0 0 %.2f 0 0 %.3f host %.3f\n"
                % (" ".join(["2.0"] * 30), 0.05 * k, 1 + 0.1 * k, 1 + 0.1 * k)
            )
    bag = tmp_path / "small.bag"
    carmen.write_bag(carmen.read_log(str(log)), str(bag))
    return bag


def test_empty_bag_is_called_empty(tmp_path):
    from rosbags.rosbag1 import Writer

    with Writer(tmp_path / "empty.bag"):
        pass
    with pytest.raises(bagio.BagEmptyError, match="a valid bag with no messages"):
        bagio.open_bag(str(tmp_path / "empty.bag"))


def test_rosrecord_bag_named_with_the_fix(tmp_path):
    old = tmp_path / "old.bag"
    old.write_bytes(b"#ROSRECORD V1.2\n" + b"\0" * 100)
    with pytest.raises(bagio.BagVersionError, match=r"old format 1.2 \(#ROSRECORD.*rosbag fix"):
        bagio.open_bag(str(old))


def test_damaged_record_is_skipped_with_its_topic(small_bag):
    raw = bytearray(small_bag.read_bytes())
    with bagio.open_bag(str(small_bag), base_frame="base_link") as bag:
        good = sum(isinstance(ev, bagio.ScanEvent) for ev in bag.messages())
    # The LaserScan's ranges length field: 30 beams of float32 -> a huge count, so the message cannot decode.
    count = (30).to_bytes(4, "little") + b"\x00\x00\x00\x40"  # 30 ranges, then the first (2.0f)
    pos = raw.index(count)
    raw[pos + 3] = 0x7F
    small_bag.write_bytes(bytes(raw))
    with bagio.open_bag(str(small_bag), base_frame="base_link") as bag:
        events = list(bag.messages())
    bad = [ev for ev in events if isinstance(ev, bagio.BadRecordEvent)]
    assert len(bad) == 1 and bad[0].topic == "/scan"
    assert sum(isinstance(ev, bagio.ScanEvent) for ev in events) == good - 1


def test_the_2010_bag_is_read_through_ros_rosbag(shared_data):
    with bagio.open_bag(str(shared_data / "bags" / "laser_scan_matcher_demo.bag")) as bag:
        assert bag.reader_name.startswith("rosbag") and "index size mismatch" in bag.reader_name
        scans = [ev for ev in bag.messages() if isinstance(ev, bagio.ScanEvent)]
        window = [ev for ev in bag.messages(start=bag.start_time + 10.0, end=bag.start_time + 11.0)]
    assert len(scans) == 360 and bag.duration == pytest.approx(35.8, abs=0.1)
    assert 9 <= len(window) <= 11
    assert all(np.isfinite(ev.range_max) for ev in scans)


@pytest.mark.parametrize(
    "where, why", [("/proc/out", "cannot write in /proc"), ("afile/out", "is a file"), ("afile", "is not a folder")]
)
def test_offline_output_checked_before_mapping(tmp_path, where, why, capsys):
    from ekf_rgbd_slam import offline

    (tmp_path / "afile").write_text("x")
    out = where if where.startswith("/") else str(tmp_path / where)
    t0 = time.monotonic()
    code = offline.main([str(tmp_path / "never_read.bag"), "--out", out, "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and why in err and "never_read" not in err  # refused before the bag is even opened
    assert time.monotonic() - t0 < 60


# --- item 8: save sets ---------------------------------------------------------------------------------------------


def write_generation(prefix, generation):
    return saveset.write_set(
        prefix,
        {
            suffix: (lambda path, s=suffix: open(path, "w").write("%s %d\n" % (s, generation)))
            for suffix in (".pgm", ".yaml", ".ekf.npz")
        },
    )


def generations(prefix):
    return {open(prefix + s).read().split()[1] for s in (".pgm", ".yaml", ".ekf.npz")}


def test_save_set_is_complete_with_a_manifest_and_0644(tmp_path):
    prefix = str(tmp_path / "map")
    written = write_generation(prefix, 1)
    assert sorted(os.path.basename(p) for p in written) == ["map.ekf.npz", "map.manifest.json", "map.pgm", "map.yaml"]
    assert saveset.check_set(prefix) == [] and generations(prefix) == {"1"}
    assert all(stat.S_IMODE(os.stat(p).st_mode) == saveset.file_mode() for p in written)
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(p) for p in written)  # no temp, no journal


def test_save_interrupted_between_renames_is_completed_by_recover(tmp_path, monkeypatch):
    prefix = str(tmp_path / "map")
    write_generation(prefix, 1)
    real_replace = os.replace
    calls = []

    def dying_replace(src, dst):
        calls.append(dst)
        if len(calls) == 3:  # journal committed, then the first target renamed: the process "dies" here
            raise KeyboardInterrupt
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", dying_replace)
    with pytest.raises(KeyboardInterrupt):
        write_generation(prefix, 2)
    monkeypatch.setattr(os, "replace", real_replace)
    assert len(generations(prefix)) == 2  # a mixed set on disk ...
    done = saveset.recover(str(tmp_path))
    assert any("completed the interrupted save" in line for line in done)
    assert generations(prefix) == {"2"} and saveset.check_set(prefix) == []  # ... until recover() completes it


KILL_LOOP = """
import sys
from ekf_rgbd_slam import saveset
prefix = sys.argv[1]
for generation in range(1, 100000):
    saveset.write_set(prefix, {s: (lambda path, s=s: open(path, "w").write("%s %d\\n" % (s, generation) * 20000))
                               for s in (".pgm", ".yaml", ".ekf.npz")})
"""


def test_kill_9_during_save_loops_leaves_consistent_sets(tmp_path):
    """Issue: temp files left in 2 of 6 rounds, a mixed set in 2 of 6. Now: after recover(), one whole generation."""
    prefix = str(tmp_path / "map")
    rng = np.random.default_rng(15)
    mixed_before_recover = 0
    for round_ in range(8):
        proc = subprocess.Popen([sys.executable, "-c", KILL_LOOP, prefix])
        time.sleep(0.3 + 0.4 * rng.random())
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        if os.path.exists(prefix + saveset.MANIFEST_SUFFIX):
            mixed_before_recover += len(generations(prefix)) > 1
        saveset.recover(str(tmp_path))
        assert saveset.check_set(prefix) == [], round_
        assert len(generations(prefix)) == 1
        leftovers = [n for n in os.listdir(tmp_path) if n.endswith(".tmp") or n.endswith(".journal")]
        assert leftovers == [], leftovers


def test_only_the_newest_backups_are_kept(tmp_path):
    for k in range(7):
        write_generation(str(tmp_path / ("backup_2026_%03d" % k)), k)
    write_generation(str(tmp_path / "other"), 0)
    saveset.keep_newest(str(tmp_path / "backup_"), 3)
    assert sorted(os.listdir(tmp_path)) == sorted(
        "%s%s" % (name, suffix)
        for name in ("backup_2026_004", "backup_2026_005", "backup_2026_006", "other")
        for suffix in (".pgm", ".yaml", ".ekf.npz", ".manifest.json")
    )


def test_remove_stale_spares_running_processes(tmp_path):
    mine = tmp_path / (".x.%d.abc.tmp" % os.getpid())
    dead = subprocess.Popen(["true"])
    dead.wait()
    theirs = tmp_path / (".x.%d.abc.tmp" % dead.pid)
    mine.write_text("")
    theirs.write_text("")
    assert outdir.remove_stale(str(tmp_path), outdir.TEMP_FILE) == [theirs.name]
    assert mine.exists()
