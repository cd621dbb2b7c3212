"""The simulator core: ray casting geometry, odometry error model, routes, worlds and determinism (no ROS)."""

import dataclasses
import glob
import math
import os

import numpy as np
import pytest

from ekf_rgbd_slam.sim import (
    DiffDriveRobot,
    OdometryNoiseConfig,
    RangeSensor,
    RobotConfig,
    SensorConfig,
    SimConfig,
    Simulator,
    World,
    WorldConfig,
    cast_rays,
    load_sim_config,
    load_world,
    route_length,
)
from ekf_rgbd_slam.sim.robot import noisy_wheel_distances
from ekf_rgbd_slam.sim.sensors import mount_pose_2d
from ekf_rgbd_slam.sim.world import package_path
from ekf_rgbd_slam.typed_config import ConfigError, load_yaml
from conftest import array_equal_nan

WALL_X3 = np.array([[3.0, -50.0, 3.0, 50.0]])
NOISELESS = dict(range_sigma=(0.0, 0.0, 0.0), dropout_probability=0.0)


def test_ray_to_wall_at_known_distance_and_angle():
    angles = np.array([0.0, 0.3, -0.5, 1.2])
    np.testing.assert_allclose(cast_rays((0.0, 0.0), angles, WALL_X3), 3.0 / np.cos(angles), rtol=0, atol=1e-12)


def test_ray_misses_behind_and_parallel():
    r = cast_rays((0.0, 0.0), np.array([math.pi, math.pi / 2]), WALL_X3)
    assert np.all(np.isinf(r))


def test_nearest_of_two_walls_in_either_order():
    walls = np.array([[5.0, -3.0, 5.0, 3.0], [3.0, -1.0, 3.0, 1.0]])  # a long far wall behind a short near one
    for order in (walls, walls[::-1]):
        assert cast_rays((0.0, 0.0), [0.0], order)[0] == pytest.approx(3.0, abs=1e-12)
        assert cast_rays((0.0, 0.0), [0.25], order)[0] == pytest.approx(3.0 / math.cos(0.25), abs=1e-12)
        # 3 tan(0.4) = 1.27 passes the near wall's end, 5 tan(0.4) = 2.11 hits the far one
        assert cast_rays((0.0, 0.0), [0.4], order)[0] == pytest.approx(5.0 / math.cos(0.4), abs=1e-12)
        assert np.isinf(cast_rays((0.0, 0.0), [0.4], order, max_range=5.0)[0])


def test_narrow_fan_culling_changes_no_range():
    # a 58 deg fan culls segments by bearing; each beam must equal the same beam cast without culling
    segments = load_world("office").segments
    rng = np.random.default_rng(5)
    fan = np.linspace(-0.5, 0.5, 64)
    for x, y, th in zip(rng.uniform(0.5, 19.5, 40), rng.uniform(0.5, 14.5, 40), rng.uniform(-np.pi, np.pi, 40)):
        narrow = cast_rays((x, y), fan + th, segments, 10.0)
        wide = cast_rays((x, y), np.r_[fan + th, th + np.pi], segments, 10.0)[:-1]  # 180+ deg: no culling
        np.testing.assert_array_equal(narrow, wide)


def test_beam_angle_convention_and_mount():
    # three beams: right (-90 deg), forward, left (+90 deg); walls at y = 2 (left) and x = 4 (front)
    cfg = SensorConfig(
        frame_id="laser",
        num_beams=3,
        angle_min=-math.pi / 2,
        angle_max=math.pi / 2,
        range_min=0.1,
        range_max=10.0,
        mount=(0.5, 0.0, 0.2, 0.0),
        **NOISELESS,
    )
    sensor = RangeSensor(cfg, np.random.default_rng(0))
    walls = np.array([[-10.0, 2.0, 10.0, 2.0], [4.0, -10.0, 4.0, 1.9]])
    scan = sensor.measure((0.0, 0.0, 0.0), walls)
    assert scan.angle_increment == pytest.approx(math.pi / 2)
    assert np.isnan(scan.ranges[0])
    assert scan.ranges[1] == pytest.approx(3.5, abs=1e-12)  # 4 - mount x
    assert scan.ranges[2] == pytest.approx(2.0, abs=1e-12)
    # the robot turned left by 90 deg: the front beam now sees the y = 2 wall from the mount at (0, 0.5)
    scan = sensor.measure((0.0, 0.0, math.pi / 2), walls)
    assert scan.ranges[1] == pytest.approx(1.5, abs=1e-12)


def test_nan_outside_the_range_limits():
    cfg = SensorConfig(mount=(0.0, 0.0, 0.3, 0.0), **NOISELESS)  # Kinect: 0.45 .. 10 m
    sensor = RangeSensor(cfg, np.random.default_rng(0))
    assert np.all(np.isnan(sensor.measure((-8.0, 0.0, 0.0), WALL_X3).ranges))  # 11 m away
    assert np.all(np.isnan(sensor.measure((2.7, 0.0, 0.0), WALL_X3).ranges))  # 0.3 m .. 0.35 m away
    r = sensor.measure((-6.0, 0.0, 0.0), WALL_X3).ranges  # 9 m ahead: centre beams in, edges (9/cos 29) out
    angles = cfg.beam_angles()
    np.testing.assert_array_equal(np.isnan(r), 9.0 / np.cos(angles) > 10.0)
    np.testing.assert_allclose(r[~np.isnan(r)], (9.0 / np.cos(angles))[~np.isnan(r)], atol=1e-12)


def test_range_noise_and_dropout_statistics():
    cfg = SensorConfig(mount=(0.0, 0.0, 0.0, 0.0), range_sigma=(0.01, 0.002, 0.001), dropout_probability=0.05)
    sensor = RangeSensor(cfg, np.random.default_rng(3))
    true_r = 4.0 / np.cos(cfg.beam_angles())
    scans = np.array([sensor.measure((-1.0, 0.0, 0.0), WALL_X3).ranges for _ in range(400)])
    assert np.mean(np.isnan(scans)) == pytest.approx(0.05, abs=0.004)
    err = scans - true_r
    centre = err[:, 315:325][~np.isnan(err[:, 315:325])]  # r ~ 4 m: sigma = 0.01 + 0.008 + 0.016
    assert np.mean(centre) == pytest.approx(0.0, abs=0.003)
    assert np.std(centre) == pytest.approx(0.034, rel=0.05)


def test_wheel_error_mean_and_variance_match_the_model():
    noise = OdometryNoiseConfig(left_scale_error=0.02, right_scale_error=-0.01, track_width_error=0.0, slip_sigma=0.05)
    d = np.full(200000, 0.008)  # [m] per step
    left, right = noisy_wheel_distances(d, 2 * d, noise, np.random.default_rng(1))
    e_left = left - 1.02 * d
    e_right = right - 0.99 * 2 * d
    se = 0.05 * math.sqrt(0.008) / math.sqrt(d.size)
    assert abs(np.mean(e_left)) < 4 * se
    assert np.var(e_left) == pytest.approx(0.05**2 * 0.008, rel=0.02)
    assert np.var(e_right) == pytest.approx(0.05**2 * 0.016, rel=0.02)


def _drive(noise, v, w, seconds, dt=0.02):
    robot = DiffDriveRobot(
        RobotConfig(max_linear_accel=1e9, max_angular_accel=1e9), noise, (0.0, 0.0, 0.0), np.random.default_rng(0)
    )
    for _ in range(int(round(seconds / dt))):
        robot.step(v, w, dt)
    return robot


def test_systematic_odometry_errors_integrate_as_modelled():
    # equal wheel scale errors: distance over-read by 1 %, heading unaffected
    r = _drive(OdometryNoiseConfig(0.01, 0.01, 0.0, 0.0), 0.5, 0.0, 20.0)
    assert r.true_pose[0] == pytest.approx(10.0, abs=1e-9)
    assert r.odom_pose == pytest.approx((10.1, 0.0, 0.0), abs=1e-9)
    # track width error: a turn in place of 2 pi reads 2 pi / (1 + e)
    r = _drive(OdometryNoiseConfig(0.0, 0.0, 0.05, 0.0), 0.0, 2 * math.pi / 10.0, 10.0)
    assert r.true_pose[2] == pytest.approx(0.0, abs=1e-9)
    assert r.odom_pose[2] == pytest.approx(2 * math.pi / 1.05 - 2 * math.pi, abs=1e-9)
    # standing still adds nothing
    r = _drive(OdometryNoiseConfig(), 0.0, 0.0, 10.0)
    assert r.odom_pose == (0.0, 0.0, 0.0)


def _frames(config):
    return list(Simulator(config).run())


def _same(a, b):
    if a.true_pose != b.true_pose or a.odom_pose != b.odom_pose or (a.scan is None) != (b.scan is None):
        return False
    return a.scan is None or array_equal_nan(a.scan.ranges, b.scan.ranges)


def test_deterministic_by_seed():
    cfg = SimConfig(duration=6.0)
    a, b = _frames(cfg), _frames(cfg)
    c = _frames(dataclasses.replace(cfg, seed=1))
    assert len(a) == len(b) == len(c) == 301
    assert all(_same(x, y) for x, y in zip(a, b))
    assert a[-1].true_pose == c[-1].true_pose  # the route follows the true pose: only the noise differs
    assert a[-1].odom_pose != c[-1].odom_pose
    assert not all(_same(x, y) for x, y in zip(a, c))
    assert sum(f.scan is not None for f in a) == 61  # 10 Hz over 6 s, plus the first frame
    assert a[-1].stamp == pytest.approx(106.0, abs=1e-9)


@pytest.mark.parametrize("world, min_length", [("office", 120.0), ("corridor", 100.0)])
def test_route_covers_the_world_and_returns_to_start(world, min_length):
    w = load_world(world)
    assert route_length(w.route) >= min_length
    sensor = dataclasses.replace(SensorConfig(), rate=1.0)  # scans are not under test here
    sim = Simulator(SimConfig(world=world, sensor=sensor))
    frames = list(sim.run())
    xy = np.array([f.true_pose[:2] for f in frames])
    travelled = np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))
    assert travelled >= 100.0
    assert travelled == pytest.approx(route_length(w.route), rel=0.05)
    assert np.linalg.norm(xy[-1] - w.start[:2]) < 0.3
    assert np.min(w.distance_to_walls(xy)) > RobotConfig().radius + 0.1  # never touches a wall
    v = np.array([f.true_twist for f in frames])
    assert np.max(v[:, 0]) <= 0.5 and np.max(np.abs(v[:, 1])) <= 1.0
    if world == "office":
        # default odometry noise: realistic drift, a few tenths of a metre to about a metre
        gt = np.array([f.ground_truth[:2] for f in frames])
        odom = np.array([f.odom_pose[:2] for f in frames])
        ate = math.sqrt(np.mean(np.sum((gt - odom) ** 2, axis=1)))
        assert 0.1 < ate < 1.5


def test_scans_are_generated_from_the_mount_pose():
    cfg = dataclasses.replace(SimConfig(duration=4.0), sensor=dataclasses.replace(SensorConfig(), **NOISELESS))
    sim = Simulator(cfg)
    for frame in sim.run():
        if frame.scan is None:
            continue
        sx, sy, syaw = mount_pose_2d(frame.true_pose, cfg.sensor.mount)
        ok = ~np.isnan(frame.scan.ranges)
        a = cfg.sensor.beam_angles()[ok] + syaw
        pts = np.c_[sx + frame.scan.ranges[ok] * np.cos(a), sy + frame.scan.ranges[ok] * np.sin(a)]
        assert ok.mean() > 0.5
        assert np.max(sim.world.distance_to_walls(pts, sim.scan_segments)) < 1e-9  # walls + what crosses its height


def test_the_depth_camera_sees_walls_along_the_office_route():
    sim = Simulator(SimConfig(sensor=dataclasses.replace(SensorConfig(), rate=2.0)))
    valid = np.array([np.mean(~np.isnan(f.scan.ranges)) for f in sim.run() if f.scan is not None])
    assert np.mean(valid > 0.3) > 0.95


def test_world_unknown_key_is_named(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: bad\nwals:\n  - [[0, 0], [1, 0]]\n")
    with pytest.raises(ConfigError, match="wals"):
        load_world(str(path))
    path.write_text("name: bad\nboxes:\n  - [1, 1, 0, 2]\n")
    with pytest.raises(ConfigError, match="x_max > x_min"):
        load_world(str(path))


def test_world_geometry_from_polylines_polygons_and_boxes():
    w = World(
        WorldConfig(
            walls=(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)),),
            polygons=(((2.0, 0.0), (3.0, 0.0), (2.5, 1.0)),),
            boxes=((5.0, 5.0, 6.0, 7.0),),
        )
    )
    assert w.segments.shape == (2 + 3 + 4, 4)
    np.testing.assert_allclose(w.segments[4], [2.5, 1.0, 2.0, 0.0])  # the polygon closes itself


def test_thick_walls_have_two_faces_and_closed_corners():
    """wall_thickness: an L-shaped wall 0.2 m thick about (0, 0)-(4, 0)-(4, 3) and a free-standing one: each face
    0.1 m from the centre line, seen from either side; the corner closed (both segments lengthened there by half the
    thickness); the free ends not lengthened."""
    w = World(
        WorldConfig(walls=(((0.0, 0.0), (4.0, 0.0), (4.0, 3.0)), ((10.0, -1.0), (10.0, 1.0))), wall_thickness=0.2)
    )
    assert w.segments.shape == (3 * 4, 4)
    r = cast_rays((2.0, 1.0), [-math.pi / 2], w.segments)[0]
    assert r == pytest.approx(0.9, abs=1e-9)  # the inner face, 0.1 m above the centre line
    assert cast_rays((2.0, -1.0), [math.pi / 2], w.segments)[0] == pytest.approx(0.9, abs=1e-9)  # the outer face
    assert cast_rays((3.0, 1.5), [0.0], w.segments)[0] == pytest.approx(0.9, abs=1e-9)  # the second segment's face
    # Just outside the corner, 0.05 m below the centre line: the first segment lengthened by 0.1 m closes it.
    assert cast_rays((5.0, -0.05), [math.pi], w.segments)[0] == pytest.approx(0.9, abs=1e-9)
    # The free end at x = 0 stays: a ray down at x = -0.05 passes it.
    assert math.isinf(cast_rays((-0.05, 1.0), [-math.pi / 2], w.segments, 5.0)[0])
    # The free-standing wall: its faces at x = 9.9 and 10.1, its ends at y = -1 and 1.
    assert cast_rays((8.0, 0.0), [0.0], w.segments)[0] == pytest.approx(1.9, abs=1e-9)
    assert cast_rays((12.0, 0.0), [math.pi], w.segments)[0] == pytest.approx(1.9, abs=1e-9)
    assert cast_rays((10.0, 3.0), [-math.pi / 2], w.segments)[0] == pytest.approx(2.0, abs=1e-9)
    with pytest.raises(ValueError, match="wall_thickness"):
        WorldConfig(wall_thickness=-0.1)


def test_load_world_with_another_wall_thickness():
    """load_world(name, wall_thickness=t): the file's world with its walls t thick (each wall segment a rectangle:
    4 segments instead of 1), everything else as in the file; outside [0, 1) ValueError."""
    thin = load_world("office")
    thick = load_world("office", wall_thickness=0.1)
    assert thin.config.wall_thickness == 0.0 and thick.config.wall_thickness == 0.1
    num_wall_segments = sum(len(line) - 1 for line in thin.config.walls)
    assert len(thick.segments) - len(thin.segments) == 3 * num_wall_segments
    assert thick.config.route == thin.config.route and thick.config.boxes == thin.config.boxes
    with pytest.raises(ValueError, match="wall_thickness"):
        load_world("office", wall_thickness=1.5)


def test_every_shipped_world_and_sim_config_loads():
    worlds = sorted(glob.glob(package_path("worlds", "*.yaml")))
    configs = sorted(glob.glob(package_path("config", "sim_*.yaml")))
    assert {os.path.basename(p) for p in worlds} >= {"office.yaml", "corridor.yaml"}
    assert {os.path.basename(p) for p in configs} >= {"sim_kinect.yaml", "sim_lds.yaml", "sim_lidar270.yaml"}
    for path in worlds:
        assert len(load_world(path).segments) > 0
    # The back end's worlds have walls with two faces (lds.yaml's ekf/line_sides sees a wall from one side).
    assert {n: load_world(n).config.wall_thickness for n in ("loop", "loop_short", "campus")} == {
        "loop": 0.1,
        "loop_short": 0.1,
        "campus": 0.1,
    }
    for path in configs:
        Simulator(load_yaml(SimConfig, path))
    assert load_sim_config("kinect") == SimConfig()
    lds, wide = load_sim_config("lds").sensor, load_sim_config("lidar270").sensor
    assert (lds.frame_id, lds.num_beams, lds.range_min, lds.range_max) == ("base_scan", 360, 0.12, 3.5)
    assert lds.angle_increment == pytest.approx(math.radians(1.0))
    assert (wide.frame_id, wide.num_beams, wide.range_min, wide.range_max) == ("laser", 1081, 0.05, 30.0)
    assert wide.angle_increment == pytest.approx(math.radians(0.25))
    sick = load_sim_config("sick_lms").sensor
    assert (sick.frame_id, sick.num_beams, sick.range_min, sick.range_max, sick.rate) == ("laser", 181, 0.05, 50.0, 5.0)
    assert sick.angle_increment == pytest.approx(math.radians(1.0))


def _write_map(tmp_path, occupied, negate=0):
    rows, cols = occupied.shape
    pixels = np.where(occupied, 0, 254).astype(np.uint8)[::-1]  # map_saver: first image row = top of the map
    if negate:
        pixels = 255 - pixels
    (tmp_path / "m.pgm").write_bytes(b"P5\n# map_saver\n%d %d\n255\n" % (cols, rows) + pixels.tobytes())
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 0.05\norigin: [-1.0, -0.5, 0.0]\nnegate: %d\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n" % negate
    )
    return str(tmp_path / "m.yaml")


@pytest.mark.parametrize("negate", [0, 1])
def test_map_server_world(tmp_path, negate):
    occupied = np.zeros((40, 60), dtype=bool)  # 3 m x 2 m, row 0 = bottom
    occupied[0, :] = occupied[-1, :] = occupied[:, 0] = occupied[:, -1] = True
    occupied[10:14, 40:44] = True  # a 0.2 m block: x in [1.0, 1.2], y in [0.0, 0.2] (origin -1, -0.5)
    world = load_world(_write_map(tmp_path, occupied, negate))
    assert world.route.shape == (0, 2)
    east_inner = -1.0 + 59 * 0.05
    north_inner = -0.5 + 39 * 0.05
    r = cast_rays((0.0, 0.5), [0.0, math.pi / 2, math.pi], world.segments)
    np.testing.assert_allclose(r, [east_inner, north_inner - 0.5, 1.0 - 0.05], atol=1e-9)
    assert cast_rays((0.0, 0.1), [0.0], world.segments)[0] == pytest.approx(1.0, abs=1e-9)  # the block
    # the borders are merged into long runs: 4 outer-inner pairs + 4 block sides
    assert len(world.segments) == 12


def test_map_server_world_unknown_key(tmp_path):
    path = _write_map(tmp_path, np.ones((2, 2), dtype=bool))
    with open(path, "a") as f:
        f.write("resolutoin: 0.1\n")
    with pytest.raises(ConfigError, match="resolutoin"):
        load_world(path)
