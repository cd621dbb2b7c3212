"""Depth image / point cloud -> virtual scan, against depth images rendered here from the pinhole model."""

import dataclasses
import math

import numpy as np
import pytest

from slam_core import _core
from slam_core._cpp import cpp_field_names
from slam_core.depth import DepthToScan, DepthToScanConfig
from slam_core.grid import GridConfig, OccupancyGrid
from slam_core.lines import LineExtractor

W, H = 640, 480
FX = FY = 525.0  # [px]
CX, CY = 319.5, 239.5  # [px]
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical axes in a body frame


def camera_pose(x, y, z, yaw=0.0, pitch=0.0, roll=0.0):
    """T_robot_camera of a camera at (x, y, z) [m] turned by yaw, then pitch (> 0 looks down), then roll [rad]."""
    cz, sz = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    T = np.eye(4)
    T[:3, :3] = rz @ ry @ rx @ R_BODY_OPTICAL
    T[:3, 3] = (x, y, z)
    return T


def render(T, planes=(), boxes=()):
    """Depth [m] (H, W) float64 of planes (normal, offset: n . p = offset) and boxes (lo, hi) in the robot frame;
    0 where nothing is hit. A pixel's depth is the optical-frame z of its point."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_optical = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u, dtype=float)], axis=-1)
    rays = rays_optical @ T[:3, :3].T  # robot frame, optical z = 1
    origin = T[:3, 3]
    depth = np.full((H, W), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for normal, offset in planes:
            n = np.asarray(normal, dtype=float)
            d = (offset - n @ origin) / (rays @ n)
            depth = np.where((d > 0) & (d < depth), d, depth)
        for lo, hi in boxes:
            t1 = (np.asarray(lo) - origin) / rays
            t2 = (np.asarray(hi) - origin) / rays
            t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (t_far >= t_near) & (t_near > 0)
            depth = np.where(hit & (t_near < depth), t_near, depth)
    return np.where(np.isfinite(depth), depth, 0.0)


FLOOR = ((0.0, 0.0, 1.0), 0.0)
CEILING = ((0.0, 0.0, 1.0), 2.5)


def wall(psi, distance):
    """Vertical plane whose normal points at heading psi [rad], `distance` [m] from the robot origin."""
    return (math.cos(psi), math.sin(psi), 0.0), distance


def beam_angles(vs):
    return vs.angle_min + vs.angle_increment * np.arange(len(vs.ranges))


def expected_wall_ranges(vs, psi, distance):
    """Planar range from the scan's mount to the wall along each beam."""
    mx, my, mtheta = vs.mount
    heading = mtheta + beam_angles(vs)
    return (distance - (math.cos(psi) * mx + math.sin(psi) * my)) / np.cos(heading - psi)


def convert(depth, T, **config):
    return DepthToScan(DepthToScanConfig(**config)).from_depth_image(depth.astype(np.float32), FX, FY, CX, CY, T)


def test_flat_wall_at_known_distance_and_angle():
    T = camera_pose(0.1, 0.05, 0.4)
    psi, distance = math.radians(20.0), 3.0
    vs = convert(render(T, planes=[wall(psi, distance), FLOOR, CEILING]), T)
    # Default bins: the widest angle between neighbouring columns (1 / fx at the principal point).
    num_bins = 1 + int((math.atan2(CX, FX) + math.atan2(W - 1 - CX, FX)) / (2 * math.atan2(0.5, FX)))
    assert num_bins == 575
    assert vs.ranges.dtype == np.float32 and vs.ranges.shape == (num_bins,)
    assert vs.mount == pytest.approx((0.1, 0.05, 0.0), abs=1e-12)
    assert vs.angle_min == pytest.approx(-math.atan2(W - 1 - CX, FX))
    assert vs.angle_min + (num_bins - 1) * vs.angle_increment == pytest.approx(math.atan2(CX, FX))
    assert (vs.range_min, vs.range_max) == (0.45, 10.0)
    finite = np.isfinite(vs.ranges)
    assert finite.all()
    # Floor and ceiling points are nearer along some beams: they would show up as short ranges.
    err = np.abs(vs.ranges - expected_wall_ranges(vs, psi, distance))[finite]
    assert err.max() < 0.01


def test_height_band_excludes_floor_and_ceiling():
    T = camera_pose(0.0, 0.0, 1.0)
    depth = render(T, planes=[FLOOR, CEILING])
    assert np.isnan(convert(depth, T, min_height=0.05, max_height=1.0).ranges).all()
    centre = 287  # the beam at angle 0
    # Nearest floor point in the centre column: the bottom row's ray, 1.0 m above the floor.
    floor = convert(depth, T, min_height=-0.05, max_height=1.0)
    nearest_floor = 1.0 / ((H - 1 - CY) / FY)
    assert floor.ranges[centre] == pytest.approx(nearest_floor, abs=0.01)
    assert np.isfinite(floor.ranges).all()
    ceiling = convert(depth, T, min_height=2.4, max_height=2.6)
    assert ceiling.ranges[centre] == pytest.approx(1.5 / (CY / FY), abs=0.01)


TABLE_TOP = ((2.0, -0.4, 0.68), (2.8, 0.4, 0.72))
LEGS = [((x, y, 0.0), (x + 0.04, y + 0.04, 0.68)) for x in (2.2, 2.56) for y in (-0.3, 0.26)]


@pytest.mark.parametrize("band", [(0.6, 1.0), (0.05, 0.5), (0.75, 1.0)])
def test_table_top_and_legs_follow_the_height_band(band):
    T = camera_pose(0.0, 0.0, 0.5)
    depth = render(T, planes=[wall(0.0, 4.0), FLOOR, CEILING], boxes=[TABLE_TOP] + LEGS)
    vs = convert(depth, T, min_height=band[0], max_height=band[1])
    phi = beam_angles(vs)
    wall_range = 4.0 / np.cos(phi)
    under_top = np.abs(phi) < math.atan2(0.38, 2.0)
    beside_table = np.abs(phi) > math.atan2(0.45, 2.0)
    np.testing.assert_allclose(vs.ranges[beside_table], wall_range[beside_table], atol=0.01)
    if band[0] > 0.73:  # above the table: only the wall
        np.testing.assert_allclose(vs.ranges, wall_range, atol=0.01)
    elif band[0] > 0.55:  # the top's front edge at x = 2.0 m is nearer than the (recessed) legs and the wall
        np.testing.assert_allclose(vs.ranges[under_top], 2.0 / np.cos(phi[under_top]), atol=0.01)
    else:  # below the top: legs' front faces at x = 2.2 m, the wall between them
        leg = np.abs(np.abs(2.2 * np.tan(phi)) - 0.28) < 0.015
        between_legs = np.abs(2.2 * np.tan(phi)) < 0.2  # also clear of the back legs
        assert leg.sum() >= 8
        np.testing.assert_allclose(vs.ranges[leg], 2.2 / np.cos(phi[leg]), atol=0.01)
        np.testing.assert_allclose(vs.ranges[between_legs], wall_range[between_legs], atol=0.01)


def column_of(phi):
    """Image column whose centre ray (level camera, yaw 0) has planar angle phi."""
    return CX - FX * np.tan(phi)


@pytest.mark.parametrize("invalid", ["nan", "zero", "inf"])
def test_nan_zero_and_inf_pixels_are_no_returns(invalid):
    T = camera_pose(0.0, 0.0, 0.4)
    depth = render(T, planes=[wall(0.0, 3.0), FLOOR]).astype(np.float32)
    depth[:, 100:150] = {"nan": np.nan, "zero": 0.0, "inf": np.inf}[invalid]
    conv = DepthToScan(DepthToScanConfig())
    vs = conv.from_depth_image(depth, FX, FY, CX, CY, T)
    u = column_of(beam_angles(vs))
    blanked = (u > 100.6) & (u < 148.4)
    kept = (u < 99) | (u > 151)
    assert blanked.sum() >= 40
    assert np.isnan(vs.ranges[blanked]).all()
    np.testing.assert_allclose(vs.ranges[kept], expected_wall_ranges(vs, 0.0, 3.0)[kept], atol=0.01)
    depth[:] = {"nan": np.nan, "zero": 0.0, "inf": np.inf}[invalid]
    assert np.isnan(conv.from_depth_image(depth, FX, FY, CX, CY, T).ranges).all()
    if invalid == "zero":
        assert np.isnan(conv.from_depth_image(np.zeros((H, W), np.uint16), FX, FY, CX, CY, T).ranges).all()


def test_16uc1_millimetres_and_32fc1_metres_agree():
    T = camera_pose(0.0, 0.0, 0.4, yaw=0.2)
    depth_mm = np.round(render(T, planes=[wall(0.3, 3.0), FLOOR]) * 1000.0).astype(np.uint16)
    conv = DepthToScan(DepthToScanConfig())
    from_mm = conv.from_depth_image(depth_mm, FX, FY, CX, CY, T)
    from_m = conv.from_depth_image(depth_mm.astype(np.float32) / 1000.0, FX, FY, CX, CY, T)
    np.testing.assert_array_equal(np.isnan(from_mm.ranges), np.isnan(from_m.ranges))
    np.testing.assert_allclose(from_mm.ranges, from_m.ranges, atol=1e-5, equal_nan=True)
    finite = np.isfinite(from_mm.ranges)
    assert finite.all()
    assert np.abs(from_mm.ranges - expected_wall_ranges(from_mm, 0.3, 3.0))[finite].max() < 0.01


def test_tilted_offset_camera_pose():
    yaw = math.radians(30.0)
    T = camera_pose(0.2, -0.1, 0.6, yaw=yaw, pitch=math.radians(15.0), roll=math.radians(3.0))
    psi, distance = math.radians(40.0), 3.5
    vs = convert(render(T, planes=[wall(psi, distance), FLOOR, CEILING]), T)
    assert vs.mount == pytest.approx((0.2, -0.1, yaw), abs=1e-9)
    finite = np.isfinite(vs.ranges)
    assert finite.sum() >= 0.95 * len(vs.ranges)
    assert np.abs(vs.ranges - expected_wall_ranges(vs, psi, distance))[finite].max() < 0.01


def optical_points(depth):
    """(H, W, 3) organized cloud of a depth image; NaN where the depth is 0."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.where(depth > 0, depth, np.nan)
    return np.stack([d * (u - CX) / FX, d * (v - CY) / FY, d], axis=-1).astype(np.float32)


def test_from_points_organized_and_unorganized_match_the_depth_image():
    T = camera_pose(0.1, 0.0, 0.5, yaw=-0.3, pitch=0.1)
    depth = render(T, planes=[wall(-0.2, 3.0), FLOOR, CEILING], boxes=[TABLE_TOP] + LEGS).astype(np.float32)
    conv = DepthToScan(DepthToScanConfig())
    image = conv.from_depth_image(depth, FX, FY, CX, CY, T)
    num_bins = len(image.ranges)
    angle_max = image.angle_min + (num_bins - 1) * image.angle_increment
    cloud = optical_points(depth)
    organized = conv.from_points(cloud, T, image.angle_min, angle_max, num_bins)
    assert organized.angle_increment == pytest.approx(image.angle_increment)
    assert organized.mount == pytest.approx(image.mount)
    finite = np.isfinite(image.ranges)
    assert finite.sum() > 0.9 * num_bins
    np.testing.assert_array_equal(np.isfinite(organized.ranges), finite)
    np.testing.assert_allclose(organized.ranges[finite], image.ranges[finite], atol=0.005)
    shuffled = np.random.default_rng(0).permutation(cloud.reshape(-1, 3))
    unorganized = conv.from_points(shuffled, T, image.angle_min, angle_max, num_bins)
    np.testing.assert_array_equal(unorganized.ranges, organized.ranges)


@pytest.mark.parametrize(
    "pose, num_bins",
    [
        (dict(yaw=0.4, pitch=0.2, roll=0.1), 0),
        (dict(yaw=-1.0, pitch=-0.1, roll=math.pi), 0),  # upside down: beam angles grow along a row
        (dict(yaw=2.5, pitch=0.3, roll=-0.3), 1500),  # finer bins than columns: rows skip bins
    ],
)
def test_moving_camera_cache_matches_a_fresh_converter_and_the_point_path(pose, num_bins):
    config = DepthToScanConfig(num_bins=num_bins)
    T0 = camera_pose(0.0, 0.0, 0.5)
    T = camera_pose(0.1, 0.2, 0.5, **pose)
    psi = pose["yaw"] + 0.2
    depth = render(T, planes=[wall(psi, 3.0), FLOOR, CEILING], boxes=[TABLE_TOP] + LEGS).astype(np.float32)
    reused = DepthToScan(config)
    reused.from_depth_image(render(T0, planes=[wall(0.0, 3.0)]).astype(np.float32), FX, FY, CX, CY, T0)
    vs = reused.from_depth_image(depth, FX, FY, CX, CY, T)
    fresh = DepthToScan(config).from_depth_image(depth, FX, FY, CX, CY, T)
    np.testing.assert_array_equal(vs.ranges, fresh.ranges)
    n = len(vs.ranges)
    assert n == (num_bins or 575)
    points = DepthToScan(config).from_points(
        optical_points(depth), T, vs.angle_min, vs.angle_min + (n - 1) * vs.angle_increment, n
    )
    finite = np.isfinite(vs.ranges)
    assert finite.sum() > 0.5 * n
    np.testing.assert_array_equal(np.isfinite(points.ranges), finite)
    np.testing.assert_allclose(points.ranges[finite], vs.ranges[finite], atol=0.005)


def test_from_points_full_circle_bins():
    # Points on a circle of radius 2 m around a level camera, all around (behind it too): every bin 2 m.
    T = camera_pose(0.0, 0.0, 0.3)
    angles = np.linspace(-math.pi, math.pi, 3600, endpoint=False)
    robot = np.stack([2.0 * np.cos(angles), 2.0 * np.sin(angles), np.full_like(angles, 0.5)], axis=-1)
    optical = (robot - T[:3, 3]) @ T[:3, :3]
    num_bins = 360
    vs = DepthToScan(DepthToScanConfig()).from_points(optical, T, -math.pi, math.pi - 2 * math.pi / num_bins, num_bins)
    np.testing.assert_allclose(vs.ranges, 2.0, atol=1e-5)


def test_voxel_downsampling_thins_points_and_keeps_them_on_the_wall():
    T = camera_pose(0.0, 0.0, 0.4)
    psi, distance = math.radians(10.0), 3.0
    depth = render(T, planes=[wall(psi, distance), FLOOR])
    full = convert(depth, T)
    thinned = convert(depth, T, voxel_size=0.05)
    finite = np.isfinite(thinned.ranges)
    # One centroid per 5 cm voxel column along a ~3.7 m wide wall strip: far fewer than 640 bins are hit.
    assert 40 <= finite.sum() <= 0.5 * np.isfinite(full.ranges).sum()
    assert np.abs(thinned.ranges - expected_wall_ranges(thinned, psi, distance))[finite].max() < 0.01


def test_virtual_scan_feeds_the_line_extractor_and_the_grid():
    T = camera_pose(0.15, 0.0, 0.4, yaw=0.1)
    psi, distance = math.radians(15.0), 2.5
    vs = convert(render(T, planes=[wall(psi, distance), FLOOR, CEILING]), T)
    lines = LineExtractor().extract(
        vs.ranges, vs.angle_min, vs.angle_increment, vs.range_min, vs.range_max, sensor_pose=vs.mount
    )
    best = int(np.argmax(lines.num_points))
    assert lines.rho[best] == pytest.approx(distance, abs=0.01)
    assert lines.alpha[best] == pytest.approx(psi, abs=0.01)
    grid = OccupancyGrid(GridConfig(xmin=-1, ymin=-3, xmax=4, ymax=3))
    grid.integrate_scan(
        (0.0, 0.0, 0.0), vs.ranges, vs.angle_min, vs.angle_increment, vs.range_min, vs.range_max, sensor_pose=vs.mount
    )
    info = grid.info
    img = grid.to_ros_data().reshape(info.height, info.width)
    iy, ix = np.nonzero(img == 100)
    x = info.origin_x + (ix + 0.5) * info.resolution
    y = info.origin_y + (iy + 0.5) * info.resolution
    assert len(ix) > 20
    assert np.abs(x * math.cos(psi) + y * math.sin(psi) - distance).max() <= 1.5 * info.resolution


def test_bad_input_raises_value_error():
    conv = DepthToScan(DepthToScanConfig())
    depth = np.full((H, W), 2.0, np.float32)
    T = camera_pose(0.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="straight up or down"):
        conv.from_depth_image(depth, FX, FY, CX, CY, camera_pose(0.0, 0.0, 0.5, pitch=math.pi / 2))
    skewed = T.copy()
    skewed[0, 0] += 0.1
    with pytest.raises(ValueError, match="orthonormal"):
        conv.from_depth_image(depth, FX, FY, CX, CY, skewed)
    with pytest.raises(ValueError, match="4, 4"):
        conv.from_depth_image(depth, FX, FY, CX, CY, np.eye(3))
    with pytest.raises(ValueError, match="2-D"):
        conv.from_depth_image(depth.ravel(), FX, FY, CX, CY, T)
    with pytest.raises(ValueError, match="uint16"):
        conv.from_depth_image(depth.astype(np.int32), FX, FY, CX, CY, T)
    with pytest.raises(ValueError, match="fx"):
        conv.from_depth_image(depth, 0.0, FY, CX, CY, T)
    with pytest.raises(ValueError, match="max_points"):
        DepthToScan(DepthToScanConfig(max_points=1000)).from_depth_image(depth, FX, FY, CX, CY, T)
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        conv.from_points(np.zeros((5, 2)), T, -1.0, 1.0, 10)
    with pytest.raises(ValueError, match="num_bins"):
        conv.from_points(np.zeros((5, 3)), T, -1.0, 1.0, 1)
    with pytest.raises(ValueError, match="2\\*pi"):
        conv.from_points(np.zeros((5, 3)), T, -math.pi, math.pi, 10)
    for bad in (dict(min_height=1.0, max_height=0.5), dict(range_min=-1.0), dict(voxel_size=-0.1), dict(num_bins=1)):
        with pytest.raises(ValueError):
            DepthToScan(DepthToScanConfig(**bad))


def test_python_and_cpp_config_fields_match():
    assert sorted(f.name for f in dataclasses.fields(DepthToScanConfig)) == cpp_field_names(_core.DepthToScanConfig)
    defaults, cpp = DepthToScanConfig(), _core.DepthToScanConfig()
    for f in dataclasses.fields(DepthToScanConfig):
        assert getattr(cpp, f.name) == pytest.approx(getattr(defaults, f.name)), f.name
