"""The global search (global_search.py) on synthetic maps: the office world's walls as the landmark
map (one line per wall segment, its extent the segment) and as the grid, LDS-class scans cast in
it (the simulator's sensor, seeded noise), odometry exact. It finds the pose from no guess; in a
room symmetric under a half turn it does not answer (either answer may be the wrong one) until a
scan breaks the symmetry.
"""

import math
import os

import numpy as np
import pytest

from slam_core.geometry import wrap_angle
from slam_core.grid import GridInfo
from slam_core.lines import LineExtractor

from ekf_rgbd_slam import global_search
from ekf_rgbd_slam.config import MapConfig, config_dir, load_config
from ekf_rgbd_slam.map_scoring import segments_raster
from ekf_rgbd_slam.sim.sensors import RangeSensor
from ekf_rgbd_slam.sim.simulator import load_sim_config
from ekf_rgbd_slam.sim.world import load_world

LDS = load_sim_config("lds").sensor
EXTRACTOR = LineExtractor(load_config({}, os.path.join(config_dir(), "lds.yaml"))[0].extractor)
MOUNT = (LDS.mount[0], LDS.mount[1], LDS.mount[3], False)


def line_map(segments):
    """(rho, alpha, extents) of wall segments (N, 4), rho >= 0."""
    a, b = segments[:, :2], segments[:, 2:]
    d = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    n = np.column_stack([-d[:, 1], d[:, 0]])
    rho = np.einsum("nd,nd->n", n, a)
    n[rho < 0] *= -1.0
    return np.abs(rho), np.arctan2(n[:, 1], n[:, 0]), np.stack([a, b], axis=1)


def occupancy(segments, inside):
    """The walls' cells occupied, cells inside the box (x0, y0, x1, y1) free, the rest unknown."""
    raster = segments_raster(segments, 0.05)
    h, w = raster.mask.shape
    x = raster.origin_x + (np.arange(w) + 0.5) * 0.05
    y = raster.origin_y + (np.arange(h) + 0.5) * 0.05
    free = (x[None, :] > inside[0]) & (x[None, :] < inside[2]) & (y[:, None] > inside[1]) & (y[:, None] < inside[3])
    data = np.where(raster.mask, 100, np.where(free, 0, -1)).astype(np.int8)
    return data.ravel(), GridInfo(w, h, 0.05, raster.origin_x, raster.origin_y)


def search_for(segments, inside, path, seed=0, **config):
    """The search's result after a window of scans taken at the poses of path (K, 3)."""
    rho, alpha, extents = line_map(segments)
    search = global_search.GlobalSearch(MapConfig(**config), rho, alpha, extents, occupancy(segments, inside))
    sensor = RangeSensor(LDS, np.random.default_rng(seed))
    window = global_search.ScanWindow(len(path))
    for pose in path:
        scan = sensor.measure(pose, segments)
        lines = EXTRACTOR.extract(
            scan.ranges, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max, sensor_pose=MOUNT[:3]
        )
        points = global_search.beam_points(
            scan.ranges, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max, MOUNT, 4
        )
        # odometry = the true poses here
        window.add(pose, lines.rho, lines.alpha, lines.endpoints, points)
    return search.search(window)


def straight(x, y, theta, n=15, step=0.08):
    return np.array([(x + k * step * math.cos(theta), y + k * step * math.sin(theta), theta) for k in range(n)])


@pytest.mark.parametrize(
    "start,n", [((7.0, 4.0, 1.0), 15), ((13.0, 7.5, math.pi), 40), ((16.0, 11.0, -2.0), 15), ((2.0, 12.0, 0.3), 15)]
)
def test_finds_the_pose_in_the_office_from_no_guess(start, n):
    """Rooms: 1.1 m of driving; the corridor (only its two parallel walls in view): 3 m."""
    world = load_world("office")
    path = straight(*start, n=n)
    result = search_for(world.segments_at_height(LDS.mount[2]), (0.0, 0.0, 20.0, 15.0), path)
    assert result.pose is not None, result
    error = np.hypot(*(result.pose[:2] - path[-1, :2]))
    print(
        "office from %s: error %.3f m, %.4f rad, score %.2f, evidence %.1f, %d hypotheses"
        % (start, error, wrap_angle(result.pose[2] - path[-1, 2]), result.score, result.evidence, result.hypotheses)
    )
    assert error < 0.1 and abs(wrap_angle(result.pose[2] - path[-1, 2])) < 0.05
    assert result.evidence >= MapConfig().global_margin


def rectangle(w, h):
    return np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], dtype=float)


def test_refuses_to_answer_in_a_room_symmetric_under_a_half_turn():
    """A 6 m x 3 m room with two pillars placed point-symmetrically: the pose and its half turn
    about the centre explain every beam equally; an answer would be a coin toss."""
    room = np.vstack([rectangle(6.0, 3.0), [[1.0, 0.0, 1.0, 0.6]], [[5.0, 3.0, 5.0, 2.4]]])
    path = straight(2.0, 1.5, 0.3, n=12)
    result = search_for(room, (0.0, 0.0, 6.0, 3.0), path)
    print("symmetric: score %.2f, evidence %.1f" % (result.score, result.evidence))
    assert result.pose is None
    assert result.score >= MapConfig().global_min_score  # it saw the room well: both hypotheses fit
    assert result.evidence < MapConfig().global_margin
    # a cabinet against the south wall breaks the symmetry: now it answers, and right
    broken = np.vstack([room, [[3.0, 0.0, 3.0, 0.6], [3.0, 0.6, 3.6, 0.6], [3.6, 0.6, 3.6, 0.0]]])
    result = search_for(broken, (0.0, 0.0, 6.0, 3.0), path)
    print("broken symmetry: score %.2f, evidence %.1f" % (result.score, result.evidence))
    assert result.pose is not None
    assert np.hypot(*(result.pose[:2] - path[-1, :2])) < 0.1
