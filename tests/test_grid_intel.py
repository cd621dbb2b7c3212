"""Occupancy grid on the real Intel lab log: built from the reference trajectory, the map explains the scans that
made it; built from the drifting odometry it does not. Metric: the fraction of hits (r <= max_urange, every 5th
scan) that land within one cell of an occupied cell of the final map."""

import numpy as np
import pytest

from ekf_rgbd_slam.trajectory import read_tum
from slam_core.grid import GridConfig, OccupancyGrid

MAX_URANGE = 25.0  # [m]
RANGE_MAX = 50.0  # [m] the SICK's max_range; the log's ~81 m readings are no-returns


def build_and_score(records, poses):
    grid = OccupancyGrid(GridConfig(max_urange=MAX_URANGE))
    grown = 0
    for (angle_min, inc, ranges, _), pose in zip(records, poses):
        grown += grid.integrate_scan(tuple(pose), ranges, angle_min, inc, 0.0, RANGE_MAX).grown
    info = grid.info
    data = grid.to_ros_data()
    occupied = (data == 100).reshape(info.height, info.width)
    near = occupied.copy()  # dilated by one cell (8-neighbourhood)
    near[1:] |= occupied[:-1]
    near[:-1] |= occupied[1:]
    near[:, 1:] |= near[:, :-1].copy()
    near[:, :-1] |= near[:, 1:].copy()
    explained = total = 0
    for (angle_min, inc, ranges, _), (x, y, theta) in list(zip(records, poses))[::5]:
        hit = (ranges > 0) & (ranges <= MAX_URANGE)
        heading = theta + angle_min + inc * np.nonzero(hit)[0]
        ix = np.floor((x + ranges[hit] * np.cos(heading) - info.origin_x) / info.resolution).astype(int)
        iy = np.floor((y + ranges[hit] * np.sin(heading) - info.origin_y) / info.resolution).astype(int)
        explained += int(near[iy, ix].sum())
        total += int(hit.sum())
    return explained / total, grown, set(np.unique(data)), info


@pytest.fixture(scope="module")
def intel(shared_data, intel_carmen_log):
    """(angle_min, angle_increment, ranges float32, odometry pose) per ROBOTLASER1 record; the reference poses."""
    records = [
        (rec.start_angle, rec.angular_res, np.array(rec.ranges, dtype=np.float32), tuple(rec.robot_pose))
        for rec in intel_carmen_log.lasers
    ]
    reference = read_tum(str(shared_data / "reference" / "intel-lab.tum")).poses
    assert len(records) == len(reference) == 2672
    return records, reference


def test_reference_trajectory_map_explains_its_scans_and_odometry_does_not(intel):
    records, reference = intel
    odometry = np.array([r[3] for r in records])
    ref_score, ref_grown, values, info = build_and_score(records, reference)
    odo_score, _, _, _ = build_and_score(records, odometry)
    assert values == {-1, 0, 100}
    assert ref_grown >= 1  # the lab (~40 m across) leaves the initial +-10 m
    assert 30.0 < info.width * info.resolution < 60.0 and 30.0 < info.height * info.resolution < 60.0
    # Measured: 0.93 with the reference, 0.58 with the odometry.
    assert ref_score > 0.9
    assert odo_score < 0.7
