"""The simulator's depth camera (no ROS): pinhole geometry against walls, floor and prisms, what DepthToScan makes
of a rendered frame versus the planar scan at the camera's height, determinism, and the 3D world file keys."""

import dataclasses
import math

import numpy as np
import pytest

from slam_core.depth import DepthToScan, DepthToScanConfig

from ekf_rgbd_slam.config import config_dir, load_config
from ekf_rgbd_slam.sim import (
    DepthCamera,
    DepthCameraConfig,
    PrismConfig,
    RangeSensor,
    SensorConfig,
    SimConfig,
    Simulator,
    TableConfig,
    World,
    WorldConfig,
    depth_points,
    depth_to_mm,
    load_sim_config,
    load_world,
)
from ekf_rgbd_slam.sim.sensors import Q_BODY_OPTICAL, R_BODY_OPTICAL
from ekf_rgbd_slam.typed_config import ConfigError
from conftest import array_equal_nan

BASE_LINK_Z = 0.0102  # [m]
NOISELESS = dict(range_sigma=(0.0, 0.0, 0.0), dropout_probability=0.0)
CAM = DepthCameraConfig(enabled=True, **NOISELESS)  # 640x480, fx = 525, at (0.1, 0, 0.3) in base_link
CAM_Z = BASE_LINK_Z + CAM.mount[2]  # [m] optical centre above the floor
DESK = TableConfig(box=(1.5, -0.5, 2.3, 0.5), top=(0.70, 0.75), leg=0.05)


def camera(config=CAM, seed=0):
    return DepthCamera(config, BASE_LINK_Z, np.random.default_rng(seed))


def wall_world(**extra):
    """A straight wall along x = 3 and whatever else is given."""
    return World(WorldConfig(walls=(((3.0, -20.0), (3.0, 20.0)),), **extra))


def pixel_rays():
    fx, fy, cx, cy = CAM.intrinsics
    u, v = np.meshgrid(np.arange(CAM.width), np.arange(CAM.height))
    return (u - cx) / fx, (v - cy) / fy  # optical x / z and y / z


def test_intrinsics_and_optical_frame():
    assert CAM.intrinsics == (525.0, 525.0, 319.5, 239.5)
    assert dataclasses.replace(CAM, width=320, height=240).intrinsics == (262.5, 262.5, 159.5, 119.5)
    x, y, z, w = Q_BODY_OPTICAL  # REP 103: optical z = body x, optical x = -body y, optical y = -body z
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(R, R_BODY_OPTICAL, atol=1e-12)
    T = CAM.optical_pose(BASE_LINK_Z)
    np.testing.assert_allclose(T[:3, 3], (0.1, 0.0, CAM_Z))
    np.testing.assert_allclose(T[:3, :3] @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-12)  # looks forward


@pytest.mark.parametrize("yaw", [0.0, 0.3, -0.45])
def test_flat_wall_matches_the_pinhole_model(yaw):
    # robot at the origin turned by yaw; the wall x = 3 seen through every pixel above the floor's horizon
    depth = camera().measure((0.0, 0.0, yaw), wall_world()).depth
    a, b = pixel_rays()
    bearing = yaw - np.arctan(a)  # world heading of each column's ray
    planar = (3.0 - 0.1 * math.cos(yaw)) / np.cos(bearing)  # planar range from the optical centre to the wall
    expected = planar / np.sqrt(1.0 + a * a)
    z_at_wall = CAM_Z - b * expected
    sees_wall = (z_at_wall > 0.01) & (z_at_wall < 2.5)
    assert sees_wall.mean() > 0.4
    np.testing.assert_allclose(depth[sees_wall], expected[sees_wall], rtol=1e-5)


def test_floor_pixels_lie_on_the_floor():
    depth = camera().measure((0.0, 0.0, 0.0), wall_world()).depth.astype(float)
    _, b = pixel_rays()
    floor = (b > 0) & (CAM_Z / np.maximum(b, 1e-9) < 2.8)  # rows whose floor point is before the wall
    np.testing.assert_allclose(depth[floor], (CAM_Z / b)[floor], rtol=1e-5)
    # every valid pixel back-projects onto the floor (z = 0), the wall (x = 3) or nowhere else
    T = CAM.optical_pose(BASE_LINK_Z)
    a, b = pixel_rays()
    ok = np.isfinite(depth)
    pts = (T[:3, :3] @ np.stack([a[ok] * depth[ok], b[ok] * depth[ok], depth[ok]])).T + T[:3, 3]
    on_floor = np.abs(pts[:, 2]) < 1e-4
    on_wall = np.abs(pts[:, 0] - 3.0) < 1e-4
    assert np.all(on_floor | on_wall)
    assert pts[on_wall, 2].max() <= 2.5 + 1e-6  # no ceiling: nothing above the wall top
    far = camera().measure((0.0, 0.0, 0.0), World(WorldConfig(walls=(((6.0, -20.0), (6.0, 20.0)),)))).depth
    assert np.isnan(far[0, 320])  # row 0 rises to z = 3.0 m at x = 6 m: over the 2.5 m wall, no ceiling
    assert far[60, 320] == pytest.approx(5.9, rel=1e-5)  # z = 2.35 m: the wall


def test_range_limits_noise_and_dropouts():
    # noise-free: pixels nearer than 0.45 m (floor right under the camera is not in view) or beyond range_max are NaN
    short = camera(dataclasses.replace(CAM, range_max=2.0)).measure((0.0, 0.0, 0.0), wall_world()).depth
    assert np.nanmax(short) <= 2.0 and np.isnan(short[240, 320])  # the wall (2.9 m) is out of range
    clean = camera().measure((0.0, 0.0, 0.0), wall_world()).depth
    noisy_cfg = dataclasses.replace(CAM, range_sigma=(0.005, 0.0, 0.0015), dropout_probability=0.01)
    noisy = camera(noisy_cfg).measure((0.0, 0.0, 0.0), wall_world()).depth
    both = np.isfinite(clean) & np.isfinite(noisy)
    residual = (noisy[both] - clean[both]) / (0.005 + 0.0015 * clean[both] ** 2)
    assert abs(np.mean(residual)) < 0.01 and np.std(residual) == pytest.approx(1.0, abs=0.01)
    dropped = np.mean(np.isnan(noisy[np.isfinite(clean)]))
    assert dropped == pytest.approx(0.01, abs=0.002)


def test_table_top_appears_at_its_height():
    world = wall_world(tables=(DESK,))
    depth = camera().measure((0.0, 0.0, 0.0), world).depth.astype(float)
    a, b = pixel_rays()
    T = CAM.optical_pose(BASE_LINK_Z)
    ok = np.isfinite(depth)
    pts = (T[:3, :3] @ np.stack([a[ok] * depth[ok], b[ok] * depth[ok], depth[ok]])).T + T[:3, 3]
    on_top = (np.abs(pts[:, 0] - 1.5) < 1e-4) & (np.abs(pts[:, 1]) < 0.45)  # the top's near face, between legs
    assert on_top.sum() > 500
    assert pts[on_top, 2].min() >= 0.70 - 1e-5 and pts[on_top, 2].max() <= 0.75 + 1e-5
    under = (pts[:, 0] > 1.5) & (pts[:, 0] < 2.3) & (np.abs(pts[:, 1]) < 0.44) & (pts[:, 2] > 0.5)
    assert np.all(np.abs(pts[under, 2] - 0.70) < 1e-4)  # seen from below: the underside, never through the slab
    # the camera's centre column: wall above the table, the top's face, its underside, the floor in front
    col = depth[:, 320]
    rise = (239.5 - np.arange(CAM.height)) / 525.0  # z gained per metre of depth, per row
    assert col[50] == pytest.approx(2.9, rel=1e-5)  # rises over the top (z = 0.82 m at its face): the wall
    np.testing.assert_allclose(col[[80, 90]], [1.4, 1.4], rtol=1e-5)  # the slab's face x = 1.5, z in [0.70, 0.75]
    assert col[100] == pytest.approx((0.70 - CAM_Z) / rise[100], rel=1e-5)  # the underside
    assert col[150] == pytest.approx(2.9, rel=1e-5)  # passes under the table: the wall
    assert col[300] == pytest.approx(CAM_Z / ((300 - 239.5) / 525.0), rel=1e-5)  # floor


def test_depth_scan_sees_the_table_top_that_the_planar_scan_misses():
    world = wall_world(tables=(DESK,))
    image = camera().measure((0.0, 0.0, 0.0), world)
    config = DepthToScanConfig(min_height=0.05, max_height=1.0, range_min=0.45, range_max=10.0)
    vs = DepthToScan(config).from_depth_image(
        image.depth, image.fx, image.fy, image.cx, image.cy, CAM.optical_pose(BASE_LINK_Z)
    )
    angles = vs.mount[2] + vs.angle_min + vs.angle_increment * np.arange(len(vs.ranges))
    x = vs.mount[0] + vs.ranges * np.cos(angles)
    y = vs.mount[1] + vs.ranges * np.sin(angles)
    between_legs = np.abs(np.tan(angles) * 1.4) < 0.40  # bearings that cross the top's face between the legs
    np.testing.assert_allclose(x[between_legs], 1.5, atol=0.01)
    assert np.all(np.isfinite(y[between_legs]))
    # the planar scan at the camera's height (0.31 m) passes under the top: the wall, or a leg
    scan_cfg = dataclasses.replace(SensorConfig(), **NOISELESS)
    scan = RangeSensor(scan_cfg, np.random.default_rng(0)).measure(
        (0.0, 0.0, 0.0), world.segments_at_height(BASE_LINK_Z + scan_cfg.mount[2])
    )
    sx = 0.1 + scan.ranges * np.cos(scan_cfg.beam_angles())
    sy = scan.ranges * np.sin(scan_cfg.beam_angles())
    legs = (np.abs(sx - 1.5) < 0.06) | (np.abs(sx - 2.25) < 0.06)
    assert legs.sum() >= 2 and np.all(np.abs(np.abs(sy[legs]) - 0.475) < 0.03)  # leg centres at y = +-0.475
    assert np.all(np.abs(sx[~legs] - 3.0) < 1e-9)  # everything else: the wall behind
    # a low box (0-0.15 m): in the depth band (>= 0.05 m), below the scan
    box = PrismConfig(footprint=((1.0, -0.2), (1.3, -0.2), (1.3, 0.2), (1.0, 0.2)), z=(0.0, 0.15))
    low = wall_world(obstacles=(box,))
    image = camera().measure((0.0, 0.0, 0.0), low)
    vs = DepthToScan(config).from_depth_image(
        image.depth, image.fx, image.fy, image.cx, image.cy, CAM.optical_pose(BASE_LINK_Z)
    )
    mid = np.argmin(np.abs(vs.angle_min + vs.angle_increment * np.arange(len(vs.ranges))))
    assert vs.mount[0] + vs.ranges[mid] == pytest.approx(1.0, abs=0.01)
    scan = RangeSensor(scan_cfg, np.random.default_rng(0)).measure((0.0, 0.0, 0.0), low.segments_at_height(0.31))
    assert np.all(np.abs(0.1 + scan.ranges * np.cos(scan_cfg.beam_angles()) - 3.0) < 1e-9)


def test_camera_inside_and_under_prisms():
    # standing under a table top: the top is above the view's upper rows only where the ray rises to 0.70 m
    world = wall_world(tables=(TableConfig(box=(-1.0, -1.0, 1.0, 1.0), top=(0.70, 0.75), leg=0.05),))
    depth = camera().measure((0.0, 0.0, 0.0), world).depth
    top = (0.70 - CAM_Z) / ((239.5 - 0) / 525.0)  # depth where row 0 meets the underside
    assert depth[0, 320] == pytest.approx(top, rel=1e-5)
    inside = World(
        WorldConfig(obstacles=(PrismConfig(((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)), (0.0, 1.0)),))
    )
    assert np.all(np.isnan(camera().measure((0.0, 0.0, 0.0), inside).depth))  # depth 0 < range_min


def test_deterministic_by_seed_and_scan_streams_unchanged():
    base = dataclasses.replace(load_sim_config("kinect_depth"), duration=1.0)
    a = [f for f in Simulator(base).run() if f.depth is not None]
    b = [f for f in Simulator(base).run() if f.depth is not None]
    c = [f for f in Simulator(dataclasses.replace(base, seed=1)).run() if f.depth is not None]
    assert len(a) == len(b) == 11  # 10 Hz over 1 s, plus the first frame
    assert all(array_equal_nan(x.depth.depth, y.depth.depth) for x, y in zip(a, b))
    assert not array_equal_nan(a[5].depth.depth, c[5].depth.depth)
    # enabling the camera leaves the odometry and scan streams of a seed as they were
    off = [f for f in Simulator(dataclasses.replace(base, depth_camera=DepthCameraConfig())).run()]
    on = list(Simulator(base).run())
    assert all(x.odom_pose == y.odom_pose for x, y in zip(off, on))
    assert all(
        (x.scan is None and y.scan is None) or array_equal_nan(x.scan.ranges, y.scan.ranges) for x, y in zip(off, on)
    )
    assert all(f.depth is None for f in off)


def test_depth_points_back_project_the_millimetre_image():
    image = camera().measure((0.0, 0.3, 0.2), wall_world(tables=(DESK,)))
    cloud = depth_points(image)
    assert cloud.shape == (480, 640, 4) and cloud.dtype == np.float32 and np.all(cloud[..., 3] == 0.0)
    mm = depth_to_mm(image.depth)
    valid = mm > 0
    z = cloud[..., 2]
    assert np.array_equal(np.isfinite(z), valid) and np.all(np.isnan(cloud[~valid][:, :3]))
    np.testing.assert_allclose(z[valid], 0.001 * mm[valid], rtol=1e-6)
    a, b = pixel_rays()
    np.testing.assert_allclose(cloud[..., 0][valid], (a * z)[valid], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cloud[..., 1][valid], (b * z)[valid], rtol=1e-5, atol=1e-6)
    # binned as the image's own bins, the cloud gives the image's scan
    pose = CAM.optical_pose(BASE_LINK_Z)
    convert = DepthToScan(DepthToScanConfig())
    from_image = convert.from_depth_image(mm, image.fx, image.fy, image.cx, image.cy, pose)
    n = len(from_image.ranges)
    from_points = convert.from_points(
        cloud[..., :3], pose, from_image.angle_min, from_image.angle_min + (n - 1) * from_image.angle_increment, n
    )
    assert np.array_equal(np.isnan(from_points.ranges), np.isnan(from_image.ranges))
    np.testing.assert_allclose(from_points.ranges, from_image.ranges, atol=1e-5)
    assert np.isfinite(from_image.ranges).mean() > 0.9


def test_depth_to_mm():
    mm = depth_to_mm(np.array([[np.nan, 0.4504, 1.2346, 70.0]], dtype=np.float32))
    assert mm.dtype == np.uint16 and mm.tolist() == [[0, 450, 1235, 65535]]


def test_office_obstacles_and_their_heights():
    world = load_world("office")
    assert world.wall_height == 2.5
    assert len(world.config.tables) == 4 and len(world.config.obstacles) == 1
    assert len(world.prisms) == 4 * 5 + 1
    # the Kinect scan (0.31 m) sees the 16 legs, not the tops (0.40-0.75 m) nor the low box (0-0.15 m)
    at_scan = world.segments_at_height(0.3102)
    assert len(at_scan) == len(world.segments) + 16 * 4
    assert len(world.segments_at_height(0.72)) == len(world.segments) + 3 * 4  # the three table tops
    assert len(world.segments_at_height(0.1)) == len(world.segments) + 16 * 4 + 4  # legs and the low box
    # the route keeps the robot's footprint clear of every obstacle
    sim = Simulator(dataclasses.replace(SimConfig(), sensor=dataclasses.replace(SensorConfig(), rate=1.0)))
    xy = np.array([f.true_pose[:2] for f in sim.run()])
    assert np.min(world.distance_to_walls(xy, world.prisms.segments())) > sim.config.robot.radius + 0.1


def test_bad_obstacles_are_errors(tmp_path):
    path = tmp_path / "w.yaml"
    for text, match in [
        ("obstacles:\n  - {footprint: [[0, 0], [1, 0], [1, 1], [0.5, 0.2]], z: [0, 1]}\n", "convex"),
        ("obstacles:\n  - {footprint: [[0, 0], [1, 0], [1, 1]], z: [1, 0.5]}\n", "z_min < z_max"),
        ("tables:\n  - {box: [0, 0, 0.08, 1]}\n", "wider than two legs"),
        ("tables:\n  - {box: [0, 0, 1, 1], heigth: 1}\n", "heigth"),
        ("wall_height: 0\n", "wall_height"),
    ]:
        path.write_text("name: w\nwalls:\n  - [[0, 0], [1, 0]]\n" + text)
        with pytest.raises(ConfigError, match=match):
            load_world(str(path))


def test_shipped_depth_configs():
    sim = load_sim_config("kinect_depth")
    assert sim.depth_camera.enabled and sim.depth_camera.frame_id == sim.sensor.frame_id
    assert sim.depth_camera.mount == sim.sensor.mount
    assert dataclasses.replace(sim, depth_camera=DepthCameraConfig()) == load_sim_config("kinect")
    slam, ignored = load_config(yaml_path=str(config_dir() + "/kinect_depth.yaml"))
    assert ignored == [] and slam.input.source == "depth" and slam.base_frame == "base_footprint"
    assert (slam.depth.min_height, slam.depth.max_height) == (0.05, 1.0)
    points = load_sim_config("kinect_points")
    assert (points.depth_camera.images, points.depth_camera.points) == (False, True)
    assert points == dataclasses.replace(
        sim, depth_camera=dataclasses.replace(sim.depth_camera, images=False, points=True)
    )
    slam_points, _ = load_config(yaml_path=str(config_dir() + "/kinect_points.yaml"))
    assert slam_points.input.source == "points" and slam_points.depth == slam.depth
    assert dataclasses.replace(slam_points, input=slam.input, points=slam.points) == slam
    with pytest.raises(ValueError, match="images or points"):
        dataclasses.replace(sim.depth_camera, images=False)
    with pytest.raises(ValueError, match="share frame"):
        dataclasses.replace(sim, depth_camera=dataclasses.replace(sim.depth_camera, mount=(0.0, 0.0, 0.3, 0.0)))
