"""Map scorer (ekf_rgbd_slam.map_scoring): synthetic rooms whose answer is known, plus the Intel reference grid."""

import json
import math

import numpy as np
import pytest

from conftest import SHARED_DATA
from ekf_rgbd_slam import carmen, map_scoring as ms, mapio
from ekf_rgbd_slam.sim.world import World, WorldConfig
from ekf_rgbd_slam.trajectory import Trajectory2D, read_tum, write_tum

RES = 0.05  # [m]
# A 12 m x 8 m room with an inner wall and a pillar (segments x0, y0, x1, y1 [m]).
ROOM = np.array(
    [
        [0, 0, 12, 0],
        [12, 0, 12, 8],
        [12, 8, 0, 8],
        [0, 8, 0, 0],
        [6, 0, 6, 5],
        [9, 3, 10, 3],
        [10, 3, 10, 4],
        [10, 4, 9, 4],
        [9, 4, 9, 3],
    ],
    dtype=float,
)


def transform(pose, xy):
    """Points (N, 2) given in the frame `pose` (x, y, theta) -> the outer frame."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([c * xy[:, 0] - s * xy[:, 1] + x, s * xy[:, 0] + c * xy[:, 1] + y])


def inverse(pose):
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return (-c * x - s * y, s * x - c * y, -th)


def segments_in(pose, seg):
    """Segments given in the outer frame, expressed in the frame `pose`."""
    inv = inverse(pose)
    return np.hstack([transform(inv, seg[:, :2]), transform(inv, seg[:, 2:])])


def reference_path():
    """A loop through the room, 200 poses, stamps 0.1 s apart."""
    t = np.linspace(0.0, 2.0 * math.pi, 200, endpoint=False)
    xy = np.column_stack([3.0 + 1.5 * np.cos(t), 4.0 + 2.5 * np.sin(t)])
    return Trajectory2D(100.0 + 0.1 * np.arange(len(t)), np.column_stack([xy, t + 0.5 * math.pi]))


def trajectory_in(pose, traj):
    """The trajectory expressed in the frame `pose` (what a SLAM run starting elsewhere writes)."""
    inv = inverse(pose)
    return Trajectory2D(traj.stamps, np.column_stack([transform(inv, traj.poses[:, :2]), traj.poses[:, 2] + inv[2]]))


def save_map(prefix, segments):
    """A map_saver pair whose occupied cells are those the segments pass through; returns the YAML path."""
    r = ms.segments_raster(segments, RES)
    data = np.where(r.mask, 100, 0).astype(np.int8).reshape(-1)
    mapio.save_map(str(prefix), data, r.mask.shape[1], r.mask.shape[0], RES, r.origin_x, r.origin_y)
    return str(prefix) + ".yaml"


@pytest.fixture(scope="module")
def room():
    return ms.ReferenceMap(ms.segments_raster(ROOM, RES))


def score(tmp_path, room, segments, frame=(0.0, 0.0, 0.0)):
    """Our map drawn from `segments` (reference frame) and our trajectory, both in the frame `frame`."""
    yaml_path = save_map(tmp_path / ("map%d" % len(list(tmp_path.iterdir()))), segments_in(frame, segments))
    ref = reference_path()
    return ms.score_map(yaml_path, trajectory_in(frame, ref), ref, room)


def test_perfect_map_scores_zero(tmp_path, room):
    s = score(tmp_path, room, ROOM)
    assert s.occupied == s.wall_cells == room.walls.mask.sum()
    assert s.mean == 0.0 and s.p95 == 0.0 and s.ghost_fraction == 0.0 and s.coverage == 1.0
    assert s.alignment.matched == 200 and s.alignment.rmse < 1e-9


def test_shifted_rotated_map_is_recovered_by_the_trajectory_alignment(tmp_path, room):
    frame = (3.0, -2.0, math.radians(30.0))
    s = score(tmp_path, room, ROOM, frame)
    assert s.alignment.theta == pytest.approx(frame[2], abs=1e-9)
    assert (s.alignment.x, s.alignment.y) == pytest.approx(frame[:2], abs=1e-9)
    # Rotated cells land up to a cell off the reference cells, never further.
    assert s.mean < 0.5 * RES and s.p95 <= RES + 1e-9 and s.ghost_fraction == 0.0 and s.coverage > 0.99
    # The same cells taken at face value (no alignment) are far off: the test can fail.
    points, _ = ms.map_occupied_points(str(tmp_path / "map0.yaml"))
    raw = ms.score_points(points, room.walls)
    assert raw.mean > 0.5 and raw.ghost_fraction > 0.5 and raw.coverage < 0.3


def test_doubled_wall_shows_up(tmp_path, room):
    clean = score(tmp_path, room, ROOM)
    # The long bottom wall seen again 0.5 m off, as a map does when a loop closes and old scans stay put.
    doubled = score(tmp_path, room, np.vstack([ROOM, [[0.0, 0.5, 12.0, 0.5]]]))
    extra = 12.0 / RES  # cells of the second wall; those within 0.25 m of the walls it crosses are no ghosts
    assert (extra - 3 * 11) / doubled.occupied < doubled.ghost_fraction <= (extra + 1) / doubled.occupied
    assert doubled.ghost_fraction > 0.1 and clean.ghost_fraction == 0.0
    assert doubled.mean > 0.05 and doubled.p95 >= 0.5 - RES
    assert doubled.coverage == 1.0  # the true wall is there too: only the distance and ghost columns see it


def test_coverage_drops_when_half_the_walls_are_missing(tmp_path, room):
    s = score(tmp_path, room, ROOM[[0, 1, 4]])  # bottom (12 m), right (8 m), inner (5 m) of 49 m of walls
    assert s.mean == 0.0 and s.ghost_fraction == 0.0
    assert s.coverage == pytest.approx(25.0 / 49.0, abs=0.03)
    empty = ms.score_points(np.zeros((0, 2)), room.walls)
    assert empty.occupied == 0 and empty.coverage == 0.0 and math.isnan(empty.mean)


def test_world_reference_is_in_the_ground_truth_frame_of_the_start_pose():
    start = (2.01, 1.02, math.radians(90.0))
    world = World(WorldConfig(walls=tuple(tuple(map(tuple, s.reshape(2, 2))) for s in ROOM), start=start))
    ref = ms.world_reference(world, RES)
    # The room corner (12, 8) seen from the start pose is at R(-90 deg) (9.99, 6.98) = (6.98, -9.99).
    assert ms.score_points(np.array([[6.98, -9.99]]), ref.walls).mean == 0.0
    assert ms.score_points(np.array([[9.99, 6.98]]), ref.walls).mean > 5.0  # the world-frame corner is far off
    assert ref.walls.mask.sum() == pytest.approx(ms.segments_raster(ROOM, RES).mask.sum(), rel=0.05)


def laser_record(stamp_ns, ranges, pose=(0.0, 0.0, 0.0), mount_x=0.2):
    robot = carmen.Pose2D(*pose)
    laser = carmen.Pose2D(pose[0] + mount_x * math.cos(pose[2]), pose[1] + mount_x * math.sin(pose[2]), pose[2])
    return carmen.LaserRecord(
        "ROBOTLASER1",
        1,
        -0.5 * math.pi,
        math.pi,
        math.pi / 180.0,
        50.0,
        tuple(ranges),
        (),
        laser,
        robot,
        0.0,
        0.0,
        stamp_ns,
        0.0,
    )


def test_carmen_reference_keeps_cells_hit_by_two_scans_at_the_reference_poses():
    from slam_core.grid import GridConfig

    # A wall 3 m ahead of the laser: scans facing +x from the reference pose (1, 2, 0); beams beyond 60 deg miss.
    bearings = -0.5 * math.pi + math.pi / 180.0 * np.arange(181)
    ranges = np.where(np.abs(bearings) < math.radians(60.0), 3.0 / np.cos(bearings), 81.9)
    recs = [laser_record(1000000000 * k, ranges, pose=(5.0, 5.0, 1.0)) for k in (1, 2, 3)]  # odometry: ignored
    log = carmen.CarmenLog("<synthetic>", tuple(recs), {})
    ref = Trajectory2D([1.0, 2.0], [[1.0, 2.0, 0.0], [1.0, 2.0, 0.0]])  # record 3 has no reference pose
    r = ms.carmen_reference(log, ref, GridConfig(max_urange=50.0), progress=False)
    assert r.scans == 2
    x, y = r.walls.centers().T
    assert np.all(np.abs(x - (1.0 + 0.2 + 3.0)) < RES) and y.min() < 2.0 - 4.5 and y.max() > 2.0 + 4.5
    assert ms.score_reference_grid(r).ghost_fraction == 0.0
    once = ms.carmen_reference(log, Trajectory2D([1.0], [[1.0, 2.0, 0.0]]), GridConfig(max_urange=50.0), progress=False)
    assert once.walls.mask.sum() == 0  # one scan is not a wall (min_hits 2)


def test_cli_world_json_and_errors(tmp_path, capsys):
    world_yaml = tmp_path / "room.yaml"
    world_yaml.write_text(
        "name: room\nstart: [0.0, 0.0, 0.0]\nwalls:\n%s"
        % "".join("  - [[%g, %g], [%g, %g]]\n" % tuple(s) for s in ROOM)
    )
    yaml_path = save_map(tmp_path / "ours", np.vstack([ROOM, [[0.0, 0.5, 12.0, 0.5]]]))
    write_tum(str(tmp_path / "ours.tum"), reference_path())
    write_tum(str(tmp_path / "gt.tum"), reference_path())
    argv = [
        yaml_path,
        str(tmp_path / "ours.tum"),
        "--world",
        str(world_yaml),
        "--reference",
        str(tmp_path / "gt.tum"),
        "--json",
        str(tmp_path / "s.json"),
        "--png",
        str(tmp_path / "s.png"),
    ]
    assert ms.main(argv) == 0
    doc = json.loads((tmp_path / "s.json").read_text())
    assert [r["name"] for r in doc["rows"]] == [yaml_path] and doc["rows"][0]["ghost_fraction"] > 0.1
    assert (tmp_path / "s.png").stat().st_size > 1000 and "ghosts" in capsys.readouterr().out
    # Our stamps shifted by half a step: nothing matches, a clear error naming the cause.
    shifted = reference_path()
    write_tum(str(tmp_path / "late.tum"), Trajectory2D(shifted.stamps + 0.05, shifted.poses))
    assert ms.main([yaml_path, str(tmp_path / "late.tum")] + argv[2:6]) == 2
    assert "within 0.01 s of a reference pose" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ms.main([yaml_path] + argv[2:6])  # a map without its trajectory


@pytest.fixture(scope="module")
def intel():
    log_path = SHARED_DATA / "carmen" / "intel-lab.openloop.log"
    ref_path = SHARED_DATA / "reference" / "intel-lab.tum"
    if not (log_path.is_file() and ref_path.is_file()):
        pytest.skip("Intel log or reference not found under %s (set EKF_RGBD_SLAM_DATA)" % SHARED_DATA)
    from ekf_rgbd_slam.config import load_config

    log = carmen.read_log(str(log_path))
    return log, read_tum(str(ref_path)), load_config()[0].grid_config(50.0)


def test_intel_reference_grid_scores_near_the_quoted_numbers_and_the_odometry_map_does_not(intel, tmp_path):
    log, ref, grid_config = intel
    reference = ms.carmen_reference(log, ref, grid_config, progress=False)
    assert reference.scans == 2672
    s = ms.score_reference_grid(reference)
    # Issue 13 quotes 0.012 m, 89 %, 0.4 %; measured 0.0113 m, 89.5 %, 0.41 %.
    assert 0.009 < s.mean < 0.015 and 0.87 < s.coverage < 0.92 and s.ghost_fraction < 0.006
    # The grid built at the log's drifting odometry, through the whole pipeline (map file, alignment).
    odometry = carmen.odometry_trajectory(log)
    drifted = ms.carmen_reference(log, odometry, grid_config, progress=False).grid_occupied
    data = np.where(drifted.mask, 100, 0).astype(np.int8).reshape(-1)
    mapio.save_map(
        str(tmp_path / "odom"),
        data,
        drifted.mask.shape[1],
        drifted.mask.shape[0],
        RES,
        drifted.origin_x,
        drifted.origin_y,
    )
    o = ms.score_map(str(tmp_path / "odom.yaml"), odometry, ref, reference)
    assert o.alignment.matched == 2672 and o.alignment.rmse > 0.5
    assert o.mean > 3.0 * s.mean and o.ghost_fraction > 10.0 * s.ghost_fraction and o.coverage < s.coverage - 0.1
