"""Line extraction on synthetic scans with known walls: accuracy, covariance consistency, scene cases, frames,
RANSAC vs split-and-merge, and the input rules (ValueError or a defined result)."""

import dataclasses
import math

import numpy as np
import pytest

from line_oracle import simulate_scan
from slam_core import _core
from slam_core._cpp import cpp_field_names
from slam_core.geometry import wrap_angle
from slam_core.lines import LineExtractor, LineExtractorConfig, fit_line_tls

DEG = math.pi / 180.0
LDS = dict(angle_min=0.0, angle_increment=1.0 * DEG, num=360)  # 360-beam LDS-like
LIDAR = dict(angle_min=-135 * DEG, angle_increment=0.25 * DEG, num=1081)
ROOM = np.array([[-2.0, -1.5, 4.0, -1.5], [4.0, -1.5, 4.0, 2.5], [4.0, 2.5, -2.0, 2.5], [-2.0, 2.5, -2.0, -1.5]])


def segment_line(segment, frame=(0.0, 0.0, 0.0)):
    """(rho, alpha) of the infinite line through a world segment, expressed in `frame` (a world pose)."""
    x0, y0, x1, y1 = segment
    alpha = math.atan2(x1 - x0, -(y1 - y0))  # normal of the direction (dx, dy)
    rho = x0 * math.cos(alpha) + y0 * math.sin(alpha)
    fx, fy, ftheta = frame
    rho -= fx * math.cos(alpha) + fy * math.sin(alpha)
    alpha -= ftheta
    if rho < 0:
        rho, alpha = -rho, alpha + math.pi
    return rho, math.atan2(math.sin(alpha), math.cos(alpha))


def beams(geometry):
    return geometry["angle_min"] + np.arange(geometry["num"]) * geometry["angle_increment"]


def extract(ranges, geometry, config=LineExtractorConfig(), **kwargs):
    return LineExtractor(config).extract(
        ranges, geometry["angle_min"], geometry["angle_increment"], 0.05, 30.0, **kwargs
    )


def match(lines, rho, alpha, tol_rho=0.01, tol_alpha=0.5 * DEG):
    """Indices of the lines within tolerance of (rho, alpha)."""
    return [
        i
        for i in range(len(lines))
        if abs(lines.rho[i] - rho) <= tol_rho and abs(wrap_angle(lines.alpha[i] - alpha)) <= tol_alpha
    ]


def assert_walls(lines, walls, frame=(0.0, 0.0, 0.0), tol_rho=0.01, tol_alpha=0.5 * DEG):
    for wall in walls:
        rho, alpha = segment_line(wall, frame)
        found = match(lines, rho, alpha, tol_rho, tol_alpha)
        assert len(found) == 1, "wall %s (rho %.3f, alpha %.2f deg): %d matches in\n%s" % (
            wall,
            rho,
            alpha / DEG,
            len(found),
            np.c_[lines.rho, lines.alpha / DEG],
        )


def along(lines, i):
    """Positions of line i's endpoints along its direction [m]."""
    direction = np.array([-math.sin(lines.alpha[i]), math.cos(lines.alpha[i])])
    return sorted(lines.endpoints[i] @ direction)


@pytest.mark.parametrize("geometry", [LDS, LIDAR], ids=["lds360", "lidar1081"])
def test_room_walls_recovered_with_noise(geometry):
    rng = np.random.default_rng(1)
    pose = (0.4, -0.3, 0.35)
    ranges = simulate_scan(ROOM, beams(geometry), pose) + rng.normal(0.0, 0.01, geometry["num"])
    lines = extract(ranges, geometry)
    assert len(lines) == 4
    assert_walls(lines, ROOM, pose)
    assert np.all(lines.residual_rms < 0.02)


def test_fit_line_tls_polar_form():
    x = np.linspace(-1.0, 3.0, 20)
    below = fit_line_tls(np.c_[x, np.full_like(x, -2.0)])  # y = -2: normal points down
    assert below.rho[0] == pytest.approx(2.0, abs=1e-12)
    assert below.alpha[0] == pytest.approx(-math.pi / 2, abs=1e-12)
    behind = fit_line_tls(np.c_[np.full_like(x, -1.0), x])  # x = -1: alpha = pi, never -pi
    assert behind.rho[0] == pytest.approx(1.0, abs=1e-12)
    assert behind.alpha[0] == pytest.approx(math.pi, abs=1e-12)
    assert np.allclose(behind.endpoints[0], [[-1.0, -1.0], [-1.0, 3.0]])
    with pytest.raises(ValueError):
        fit_line_tls([[0.0, 0.0], [np.nan, 1.0]])


@pytest.mark.parametrize(
    "wall, pose",
    [
        ((3.0, -2.0, 3.0, 2.0), (0.0, 0.0, 0.0)),  # facing the wall
        ((0.5, 1.0, 4.5, 3.0), (0.0, 0.0, 0.3)),  # oblique wall off to the side: rho-alpha correlation
    ],
    ids=["frontal", "oblique"],
)
def test_covariance_matches_spread_of_noisy_trials(wall, pose):
    sigma = 0.01  # [m]
    geometry = dict(angle_min=-90 * DEG, angle_increment=1.0 * DEG, num=181)
    clean = simulate_scan([wall], beams(geometry), pose)
    rho_true, alpha_true = segment_line(wall, pose)
    extractor = LineExtractor(LineExtractorConfig(range_sigma=sigma))
    rng = np.random.default_rng(7)
    errors, covariances = [], []
    for _ in range(300):
        lines = extractor.extract(
            clean + rng.normal(0.0, sigma, clean.size), geometry["angle_min"], geometry["angle_increment"], 0.05, 30.0
        )
        assert len(lines) == 1
        errors.append([lines.rho[0] - rho_true, wrap_angle(lines.alpha[0] - alpha_true)])
        covariances.append(lines.covariance[0])
    errors, covariances = np.array(errors), np.array(covariances)
    empirical = np.cov(errors.T)
    reported = covariances.mean(axis=0)
    assert np.abs(errors.mean(axis=0)).max() < 3 * math.sqrt(np.diag(reported).max() / 300) + 1e-4
    assert 0.8 < empirical[0, 0] / reported[0, 0] < 1.25
    assert 0.8 < empirical[1, 1] / reported[1, 1] < 1.25
    correlation_empirical = empirical[0, 1] / math.sqrt(empirical[0, 0] * empirical[1, 1])
    correlation_reported = reported[0, 1] / math.sqrt(reported[0, 0] * reported[1, 1])
    assert abs(correlation_empirical - correlation_reported) < 0.1
    nees = np.einsum("ni,nij,nj->n", errors, np.linalg.inv(covariances), errors)
    assert 1.7 < nees.mean() < 2.3  # chi-square with 2 dof; the mean of 300 has std 0.12


def test_covariance_shrinks_with_support():
    short = fit_line_tls(np.c_[np.full(8, 3.0), np.linspace(0.0, 0.2, 8)])
    long = fit_line_tls(np.c_[np.full(200, 3.0), np.linspace(-1.5, 1.5, 200)])
    assert long.covariance[0, 1, 1] < short.covariance[0, 1, 1] / 1000
    assert long.covariance[0, 0, 0] < short.covariance[0, 0, 0] / 10


def test_corner_gives_two_lines_meeting_at_the_corner():
    walls = [[3.0, -3.0, 3.0, 1.0], [3.0, 1.0, -1.0, 1.0]]
    lines = extract(simulate_scan(walls, beams(LIDAR)), LIDAR)
    assert len(lines) == 2
    assert_walls(lines, walls, tol_rho=1e-3, tol_alpha=0.05 * DEG)
    normals = np.c_[np.cos(lines.alpha), np.sin(lines.alpha)]
    corner = np.linalg.solve(normals, lines.rho)
    assert np.allclose(corner, [3.0, 1.0], atol=0.005)
    assert np.linalg.norm(lines.endpoints[0, 1] - corner) < 0.05  # first wall ends at the corner ...
    assert np.linalg.norm(lines.endpoints[1, 0] - corner) < 0.05  # ... where the second starts


def test_door_in_a_wall_with_a_room_behind():
    door = (0.5, 1.3)  # [m] opening in the wall x = 2 (y between these)
    walls = [[2.0, -3.0, 2.0, door[0]], [2.0, door[1], 2.0, 4.0], [5.0, -1.0, 5.0, 4.0]]
    lines = extract(simulate_scan(walls, beams(LIDAR)), LIDAR)
    front = match(lines, 2.0, 0.0)
    assert len(front) == 2
    spans = sorted(along(lines, i) for i in front)
    assert spans[0][1] <= door[0] + 0.01 and spans[1][0] >= door[1] - 0.01  # nothing across the door
    assert len(match(lines, 5.0, 0.0)) == 1  # the wall seen through the door


@pytest.mark.parametrize("method", ["split_and_merge", "ransac"])
@pytest.mark.parametrize("gap, expected", [(0.5, 2), (0.2, 1)])
def test_collinear_walls_split_only_at_gaps_wider_than_inter_thres(gap, expected, method):
    walls = [[2.5, -2.0, 2.5, 0.0], [2.5, gap, 2.5, 2.5]]
    lines = extract(simulate_scan(walls, beams(LIDAR)), LIDAR, LineExtractorConfig(method=method))
    assert len(lines) == expected
    assert len(match(lines, 2.5, 0.0)) == expected
    if expected == 2:
        spans = sorted(along(lines, i) for i in range(2))
        assert spans[0][1] <= 0.01 and spans[1][0] >= gap - 0.01


def test_nan_and_inf_are_no_returns():
    extractor = LineExtractor()
    n = 541
    for ranges in (
        np.full(n, np.nan),
        np.full(n, np.inf),
        np.full(n, -np.inf),
        np.tile([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e9], 91)[:n],
    ):
        lines = extractor.extract(ranges, -135 * DEG, 0.5 * DEG, 0.05, 30.0)
        assert len(lines) == 0 and lines.covariance.shape == (0, 2, 2) and lines.endpoints.shape == (0, 2, 2)
    # a wall with every third beam lost and a few absurd values still comes out whole
    angles = -135 * DEG + np.arange(n) * 0.5 * DEG
    ranges = simulate_scan([[3.0, -4.0, 3.0, 4.0]], angles)
    ranges[::3] = np.nan
    ranges[1::7] = np.inf
    ranges[2::11] = 1e6
    lines = extractor.extract(ranges, -135 * DEG, 0.5 * DEG, 0.05, 30.0)
    assert len(lines) == 1 and abs(lines.rho[0] - 3.0) < 1e-4 and abs(lines.alpha[0]) < 1e-4


def compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def test_sensor_mount_offset_and_rotation_give_robot_frame_lines():
    robot = (0.3, 0.2, -0.4)  # world pose of the robot
    mount = (0.25, -0.1, 0.7)  # sensor in the robot frame
    ranges = simulate_scan(ROOM, beams(LDS), compose(robot, mount))
    lines = extract(ranges, LDS, sensor_pose=mount)
    assert len(lines) == 4
    assert_walls(lines, ROOM, robot, tol_rho=1e-3, tol_alpha=0.05 * DEG)
    sensor_frame = extract(ranges, LDS)  # the same scan without the mount: the lines are in the sensor frame
    assert_walls(sensor_frame, ROOM, compose(robot, mount), tol_rho=1e-3, tol_alpha=0.05 * DEG)


def test_upside_down_sensor_mirrors_its_bearings():
    robot = (0.0, 0.0, 0.0)
    mount = (0.1, 0.05, 0.3)
    walls = [[3.0, -3.0, 3.0, 1.0], [3.0, 1.0, -1.0, 1.0]]  # asymmetric: mirroring would move the walls
    # rolled by pi: its beam at bearing phi points along -phi in an upright frame at the mount
    ranges = simulate_scan(walls, -beams(LIDAR), compose(robot, mount))
    lines = extract(ranges, LIDAR, sensor_pose=mount, upside_down=True)
    assert len(lines) == 2
    assert_walls(lines, walls, robot, tol_rho=1e-3, tol_alpha=0.05 * DEG)
    upright = extract(ranges, LIDAR, sensor_pose=mount)
    rho, alpha = segment_line(walls[1], robot)
    assert not match(upright, rho, alpha)


def test_clockwise_scan_with_negative_increment():
    forward = simulate_scan(ROOM, beams(LIDAR), (0.1, 0.2, 0.0))
    ccw = LineExtractor().extract(forward, LIDAR["angle_min"], LIDAR["angle_increment"], 0.05, 30.0)
    last = LIDAR["angle_min"] + (LIDAR["num"] - 1) * LIDAR["angle_increment"]
    cw = LineExtractor().extract(forward[::-1], last, -LIDAR["angle_increment"], 0.05, 30.0)
    assert len(cw) == len(ccw) == 4
    order = [int(np.argmin(np.abs(ccw.rho - r) + np.abs(wrap_angle(ccw.alpha - a)))) for r, a in zip(cw.rho, cw.alpha)]
    assert sorted(order) == [0, 1, 2, 3]
    assert np.allclose(cw.rho, ccw.rho[order], atol=1e-6)
    assert np.allclose(wrap_angle(cw.alpha - ccw.alpha[order]), 0.0, atol=1e-6)
    assert np.all(cw.index_span[:, 0] <= cw.index_span[:, 1])


@pytest.mark.parametrize("scene", ["room", "room_with_box", "door"])
def test_ransac_finds_the_same_walls_as_split_and_merge(scene):
    walls = {
        "room": ROOM,
        "room_with_box": np.vstack([ROOM, [[1.0, 0.5, 1.8, 0.5], [1.8, 0.5, 1.8, 1.2]]]),
        "door": np.array([[2.0, -3.0, 2.0, 0.5], [2.0, 1.3, 2.0, 4.0], [5.0, -1.0, 5.0, 4.0]]),
    }[scene]
    ranges = simulate_scan(walls, beams(LIDAR), (0.2, -0.1, 0.1)) + np.random.default_rng(3).normal(0, 0.005, 1081)
    sam = extract(ranges, LIDAR)
    ransac = extract(ranges, LIDAR, LineExtractorConfig(method="ransac"))
    for a, b in ((sam, ransac), (ransac, sam)):
        for i in np.flatnonzero(a.lengths > 0.5):
            assert len(match(b, a.rho[i], a.alpha[i], 0.01, 0.5 * DEG)) >= 1, (scene, a.rho[i], a.alpha[i])
    long_sam, long_ransac = np.sum(sam.lengths > 0.5), np.sum(ransac.lengths > 0.5)
    assert long_sam == long_ransac


def test_absurd_inputs_raise_value_error_or_give_a_defined_result():
    extractor = LineExtractor()
    wall = simulate_scan([[3.0, -4.0, 3.0, 4.0]], beams(LIDAR))
    with pytest.raises(ValueError, match="zero"):
        extractor.extract(wall, -2.0, 0.0, 0.05, 30.0)
    with pytest.raises(ValueError, match="2\\*pi"):
        extractor.extract(wall, -135.0, 0.25, 0.05, 30.0)  # degrees instead of radians
    with pytest.raises(ValueError, match="range_min"):
        extractor.extract(wall, -2.0, 0.004, 5.0, 5.0)
    with pytest.raises(ValueError, match="range_min"):
        extractor.extract(wall, -2.0, 0.004, 5.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        extractor.extract(wall, float("nan"), 0.004, 0.05, 30.0)
    with pytest.raises(ValueError, match="1-D"):
        extractor.extract(wall.reshape(-1, 1), -2.0, 0.004, 0.05, 30.0)
    with pytest.raises(ValueError, match="max_beams"):
        extractor.extract(np.full(10**6, 3.0), -math.pi, 2 * math.pi / 10**6, 0.05, 30.0)
    assert len(extractor.extract([], -2.0, 0.01, 0.05, 30.0)) == 0
    assert len(extractor.extract_from_points(np.zeros((0, 2)))) == 0
    # a million beams are fine when max_beams allows them: a 360 deg scan of the room
    big = LineExtractor(LineExtractorConfig(max_beams=10**6))
    angles = -math.pi + np.arange(10**6) * (2 * math.pi / 10**6)
    lines = big.extract(simulate_scan(ROOM, angles, (0.5, 0.5, 0.0)), -math.pi, 2 * math.pi / 10**6, 0.05, 30.0)
    assert len(lines) == 4
    assert_walls(lines, ROOM, (0.5, 0.5, 0.0), tol_rho=1e-3, tol_alpha=0.05 * DEG)


@pytest.mark.parametrize(
    "field, value",
    [
        ("split_thres", 0.0),
        ("inter_thres", -1.0),
        ("min_points", 1),
        ("dist_thres", -0.1),
        ("ang_thres", 2.0),
        ("range_sigma", 0.0),
        ("max_beams", 0),
        ("ransac_dist_thres", 0.0),
        ("max_lines", 0),
        ("method", "hough"),
    ],
)
def test_bad_config_raises_value_error_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        LineExtractor(dataclasses.replace(LineExtractorConfig(), **{field: value}))


def test_python_and_cpp_config_field_names_match():
    python_fields = sorted(f.name for f in dataclasses.fields(LineExtractorConfig))
    assert python_fields == cpp_field_names(_core.LineExtractorConfig)


def test_config_values_reach_cpp():
    config = LineExtractorConfig(method="ransac", split_thres=0.05, min_points=9, ang_thres=0.2, max_beams=7)
    cpp = config.to_cpp()
    assert cpp.method == _core.LineMethod.ransac and cpp.split_thres == 0.05 and cpp.min_points == 9
    assert cpp.ang_thres == 0.2 and cpp.max_beams == 7
