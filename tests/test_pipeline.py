"""SlamPipeline without ROS: deferring the second half of a step (what the node does to publish the estimate first)
changes when the covariance, the map and the grid are updated, not what they become."""

import math

import numpy as np
import pytest

from ekf_rgbd_slam.config import load_config
from ekf_rgbd_slam.pipeline import ScanInput, SlamPipeline


def room_scan(stamp, x, half=2.0, beams=360):
    """A 360-beam scan from (x, 0), heading 0, inside the square room |x|, |y| <= half."""
    angles = -math.pi + np.arange(beams) * (2 * math.pi / beams)
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (half - x) / c, np.where(c < 0, (-half - x) / c, np.inf))
        ty = np.where(s > 0, half / s, np.where(s < 0, -half / s, np.inf))
    return ScanInput(stamp, np.minimum(tx, ty).astype(np.float32), -math.pi, 2 * math.pi / beams, 0.05, 10.0)


def run(defer):
    config, _ = load_config({"linearUpdate": 0.0, "angularUpdate": 0.0, "backend": {"enabled": False}})
    pipeline = SlamPipeline(config)
    snapshots = []
    for k in range(6):
        x = 0.05 * k
        result = pipeline.process_scan(room_scan(0.1 * k, x), (x, 0.0, 0.0), defer=defer)
        assert result.status == "processed" and result.grid_updated
        if defer:
            assert result.observation is None and pipeline.slam.observe_pending
            before = pipeline.grid.to_ros_data().copy()
            finished = pipeline.finish_step()
            assert finished.observation is not None and not pipeline.slam.observe_pending
            np.testing.assert_array_equal(finished.pose, result.pose)
            assert finished.seconds >= result.seconds
            assert pipeline.finish_step() is None
            if k == 0:
                assert not np.any(before == 100), "nothing may be in the grid before the first integration"
        snapshots.append((pipeline.grid.to_ros_data().copy(), pipeline.slam.get_snapshot()))
    return pipeline, snapshots


def test_deferred_step_gives_the_same_map_and_filter():
    immediate, a = run(False)
    deferred, b = run(True)
    for (grid_a, ekf_a), (grid_b, ekf_b) in zip(a, b):
        np.testing.assert_array_equal(grid_a, grid_b)
        for name in ekf_a:
            np.testing.assert_array_equal(ekf_a[name], ekf_b[name], err_msg=name)
    assert (a[-1][0] == 100).sum() > 100 and len(a[-1][1]["feature_ids"]) >= 3
    np.testing.assert_array_equal(np.array(immediate.trajectory), np.array(deferred.trajectory))


def test_calls_that_need_the_map_finish_a_deferred_step():
    config, _ = load_config({})
    pipeline = SlamPipeline(config)
    pipeline.process_scan(room_scan(0.0, 0.0), (0.0, 0.0, 0.0), defer=True)
    data, _ = pipeline.occupancy()
    assert pipeline.pending_step is None and (np.asarray(data) == 100).sum() > 100
    pipeline.process_scan(room_scan(0.1, 0.02), (0.02, 0.0, 0.0), defer=True)
    assert pipeline.optimized_trajectory() is not None and pipeline.pending_step is None
    pipeline.process_scan(room_scan(0.2, 0.04), (0.04, 0.0, 0.0), defer=True)
    result = pipeline.process_scan(room_scan(0.3, 0.06), (0.06, 0.0, 0.0))  # finishes the one before first
    assert result.observation is not None and len(pipeline.optimized_trajectory()) == len(pipeline.trajectory) == 4


@pytest.mark.parametrize("bad", ["one_beam", "zero_increment"])
@pytest.mark.parametrize("first", [False, True])
def test_a_refused_scan_changes_nothing(bad, first):
    """A scan refused before the filter's update (no field of view, no beam directions) leaves the filter as it was:
    not even predicted (the robot moved 0.3 m and turned by it), odometry, time, trajectory and grid untouched; the
    next scan's increment covers the motion since the last scan used, so the same filter results as if the refused
    scan had never come. As the first scan: no grid made from it either."""
    config, _ = load_config({"backend": {"enabled": False}})

    def state(p):
        grid = None if p.grid is None else (tuple(p.grid.info), p.grid.to_ros_data().tolist())
        odom = None if p.last_odom is None else p.last_odom.tolist()
        return (p.slam.get_snapshot(), odom, p.last_stamp, list(p.trajectory), p.max_urange, grid, p.processed_count)

    with_refusal, without = SlamPipeline(config), SlamPipeline(config)
    for pipeline in (with_refusal, without):
        for k in range(0 if first else 4):
            pipeline.process_scan(room_scan(0.1 * k, 0.0), (0.0, 0.0, 0.0))
    before = state(with_refusal)
    good = room_scan(0.5, 0.3)
    scan = good._replace(ranges=good.ranges[:1]) if bad == "one_beam" else good._replace(angle_increment=0.0)
    with pytest.raises(ValueError, match="view cone" if bad == "one_beam" else "angle_increment"):
        with_refusal.process_scan(scan, (0.3, 0.0, 0.3))
    after = state(with_refusal)
    for name in before[0]:
        np.testing.assert_array_equal(before[0][name], after[0][name], err_msg=name)
    assert after[1:] == before[1:]
    for pipeline in (with_refusal, without):
        result = pipeline.process_scan(room_scan(0.6, 0.35), (0.35, 0.0, 0.0))
        assert result.status == "processed"
    a, b = with_refusal.slam.get_snapshot(), without.slam.get_snapshot()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("bad", ["one_beam", "zero_increment"])
def test_a_scan_the_filter_refuses_leaves_the_pipeline_working(bad):
    """A one-beam scan has no field of view (the filter refuses its view) and a zero increment no beam directions
    (the extractor refuses it): ValueError before the filter's update, nothing left pending, the next scan is
    processed and matched."""
    config, _ = load_config({})
    pipeline = SlamPipeline(config)
    for k in range(4):  # past min_observations: the walls are state features
        pipeline.process_scan(room_scan(0.1 * k, 0.0), (0.0, 0.0, 0.0))
    good = room_scan(0.5, 0.0)
    scan = good._replace(ranges=good.ranges[:1]) if bad == "one_beam" else good._replace(angle_increment=0.0)
    with pytest.raises(ValueError, match="view cone" if bad == "one_beam" else "angle_increment"):
        pipeline.process_scan(scan, (0.0, 0.0, 0.0), defer=True)
    assert not pipeline.slam.observe_pending and pipeline.pending_step is None
    result = pipeline.process_scan(room_scan(0.6, 0.02), (0.02, 0.0, 0.0))
    assert result.status == "processed" and len(result.observation.matched_lines) >= 3
