"""SlamPipeline without ROS: deferring the grid integration (what the node does to publish the estimate first)
changes when the grid is written, not what is in it."""
import math

import numpy as np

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
    config, _ = load_config({"linearUpdate": 0.0, "angularUpdate": 0.0})
    pipeline = SlamPipeline(config)
    snapshots = []
    for k in range(6):
        x = 0.05 * k
        result = pipeline.process_scan(room_scan(0.1 * k, x), (x, 0.0, 0.0), defer_grid=defer)
        assert result.status == "processed" and result.grid_updated
        if defer:
            assert pipeline.pending_grid is not None
            before = pipeline.grid.to_ros_data().copy()
            pipeline.integrate_pending_grid()
            assert pipeline.pending_grid is None
            if k == 0:
                assert not np.any(before == 100), "nothing may be in the grid before the first integration"
        snapshots.append(pipeline.grid.to_ros_data().copy())
    return pipeline, snapshots


def test_deferred_grid_integration_gives_the_same_map():
    immediate, a = run(False)
    deferred, b = run(True)
    for grid_a, grid_b in zip(a, b):
        np.testing.assert_array_equal(grid_a, grid_b)
    assert (a[-1] == 100).sum() > 100
    np.testing.assert_allclose(np.array(immediate.trajectory), np.array(deferred.trajectory))


def test_occupancy_integrates_a_pending_scan():
    config, _ = load_config({})
    pipeline = SlamPipeline(config)
    pipeline.process_scan(room_scan(0.0, 0.0), (0.0, 0.0, 0.0), defer_grid=True)
    data, _ = pipeline.occupancy()
    assert pipeline.pending_grid is None and (np.asarray(data) == 100).sum() > 100
