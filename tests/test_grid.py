"""Occupancy grid: GMapping-style export, ray casting, clipping, no-returns, growth, cell cap, thresholds."""

import dataclasses
import math

import numpy as np
import pytest

from slam_core import _core
from slam_core._cpp import cpp_field_names
from slam_core.grid import GridConfig, GridInfo, OccupancyGrid

RES = 0.05  # [m]


def cell_centres(info):
    """(height, width) world x and y of every cell centre."""
    xs = info.origin_x + (np.arange(info.width) + 0.5) * info.resolution
    ys = info.origin_y + (np.arange(info.height) + 0.5) * info.resolution
    return np.meshgrid(xs, ys)


def cell_of(info, x, y):
    return int(math.floor((x - info.origin_x) / info.resolution)), int(
        math.floor((y - info.origin_y) / info.resolution)
    )


def as_image(grid):
    info = grid.info
    return grid.to_ros_data().reshape(info.height, info.width)


def square_room_ranges(pose, half_size, num_beams):
    """Ranges of a 360-degree scan from `pose` inside the square |x|, |y| <= half_size (world frame)."""
    angle_min, inc = -math.pi, 2.0 * math.pi / num_beams
    psi = pose[2] + angle_min + inc * np.arange(num_beams)
    c, s = np.cos(psi), np.sin(psi)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (half_size - pose[0]) / c, (-half_size - pose[0]) / c)
        ty = np.where(s > 0, (half_size - pose[1]) / s, (-half_size - pose[1]) / s)
    return np.minimum(np.abs(tx), np.abs(ty)).astype(np.float32), angle_min, inc


def test_square_room_walls_occupied_inside_free_outside_unknown():
    grid = OccupancyGrid(GridConfig(resolution=RES, xmin=-5, ymin=-5, xmax=5, ymax=5, max_urange=8.0, grow_margin=1.0))
    pose = (0.02, -0.03, 0.3)
    ranges, angle_min, inc = square_room_ranges(pose, 3.0, 1440)
    assert grid.info == GridInfo(200, 200, RES, -5.0, -5.0)  # before any scan: the configured extent
    result = grid.integrate_scan(pose, ranges, angle_min, inc, 0.1, 10.0)
    assert result.grown and not result.growth_refused
    # Then the data's box (the room's walls at +-3 m, the -3 m ends a float32 rounding into cell -61) plus
    # grow_margin (1 m = 20 cells), on the map frame's cell lattice.
    assert grid.info == GridInfo(162, 162, RES, -81 * RES, -81 * RES)
    img = as_image(grid)
    assert set(np.unique(img)) <= {-1, 0, 100}
    x, y = cell_centres(grid.info)
    # Distance of each cell centre from the room's boundary (the walls).
    wall_distance = np.abs(np.maximum(np.abs(x), np.abs(y)) - 3.0)
    occupied = img == 100
    assert occupied.sum() > 4 * 6.0 / RES * 0.9
    assert wall_distance[occupied].max() <= RES + 1e-9  # within one cell of a wall
    # Every stretch of each wall shows up.
    for t in np.arange(-2.9, 2.9, RES):
        for wx, wy in ((3.0, t), (-3.0, t), (t, 3.0), (t, -3.0)):
            near = (np.abs(x - wx) <= 1.5 * RES) & (np.abs(y - wy) <= 1.5 * RES)
            assert occupied[near].any(), (wx, wy)
    inside = np.maximum(np.abs(x), np.abs(y)) < 3.0 - 2 * RES
    outside = np.maximum(np.abs(x), np.abs(y)) > 3.0 + 2 * RES
    assert (img[inside] == 0).all()
    assert (img[outside] == -1).all()


def test_row_major_and_origin_with_a_wall_only_at_plus_x():
    config = GridConfig(resolution=RES, xmin=-3.0, ymin=-2.0, xmax=5.0, ymax=2.0, grow_margin=0.5)
    grid = OccupancyGrid(config)
    assert grid.info == GridInfo(160, 80, RES, -3.0, -2.0)
    num_beams = 720
    angles = -math.pi + 2.0 * math.pi / num_beams * np.arange(num_beams)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 2.01 / np.cos(angles)
        hit_y = r * np.sin(angles)
    ranges = np.where((np.cos(angles) > 0) & (np.abs(hit_y) <= 1.0), r, np.nan).astype(np.float32)
    grid.integrate_scan((0.0, 0.0, 0.0), ranges, -math.pi, 2.0 * math.pi / num_beams, 0.1, 10.0)
    # The box of the data: the sensor's cell (0, 0) to the wall's cells x = 2.01 (cell 40), y in [-1, 1] (cells
    # -20 .. 19: the top end rounds just below 1.0), plus 0.5 m (10 cells) all round.
    assert grid.info == GridInfo(61, 60, RES, -0.5, -1.5)
    data = grid.to_ros_data()
    assert data.dtype == np.int8 and data.shape == (61 * 60,)
    img = data.reshape(60, 61)
    occ_rows, occ_cols = np.nonzero(img == 100)
    # x = 2.01 m is column floor((2.01 + 0.5) / 0.05) = 50; y in [-1, 1] are rows 10 .. 49 (row = y index).
    assert set(occ_cols) == {50}
    assert occ_rows.min() == 10 and occ_rows.max() == 49
    ix, iy = cell_of(grid.info, 2.01, 0.51)
    assert (ix, iy) == (50, 40)
    assert data[iy * 61 + ix] == 100
    # Free between robot and wall, nothing seen behind the robot (-x).
    assert data[30 * 61 + 30] == 0  # the cell at (1.0, 0.0)
    assert (img[:, :10] == -1).all()


def test_growth_keeps_old_content_at_the_same_world_coordinates():
    config = GridConfig(resolution=RES, xmin=-2.0, ymin=-2.0, xmax=2.0, ymax=2.0, grow_margin=1.0)
    grid = OccupancyGrid(config)
    pose = (0.01, 0.02, 0.0)
    ranges, angle_min, inc = square_room_ranges(pose, 1.5, 720)
    grid.integrate_scan(pose, ranges, angle_min, inc, 0.1, 10.0)
    old_info, old_lo, old_img = grid.info, grid.log_odds(), as_image(grid)

    # From the corner, one beam towards (-3.52, -3.52): outside to the left and bottom.
    corner = (-1.9, -1.9, 0.0)
    target = np.array([-3.52, -3.52])
    delta = target - corner[:2]
    result = grid.integrate_scan(corner, [float(np.hypot(*delta))], math.atan2(delta[1], delta[0]), 0.01, 0.1, 10.0)
    assert result.grown and not result.growth_refused
    info = grid.info
    # The hit's cell is floor(-3.52 / 0.05) = -71, plus 20 cells of margin: the box now starts at cell -91, on
    # the same lattice as before (whole cells), and reaches as far right and up as before.
    assert info.origin_x == pytest.approx(-91 * RES, abs=1e-12)
    assert info.origin_y == pytest.approx(-91 * RES, abs=1e-12)
    shift = int(round((old_info.origin_x - info.origin_x) / RES))
    assert shift > 0 and abs(old_info.origin_x - shift * RES - info.origin_x) < 1e-9
    assert (info.width, info.height) == (old_info.width + shift, old_info.height + shift)
    new_lo, new_img = grid.log_odds(), as_image(grid)
    # The new beam only crossed cells the room scan never saw: every observed old cell is unchanged.
    observed = old_img != -1
    assert observed.sum() > 3000
    np.testing.assert_array_equal(new_lo[shift:, shift:][observed], old_lo[observed])
    np.testing.assert_array_equal(new_img[shift:, shift:][observed], old_img[observed])
    ix, iy = cell_of(info, *target)
    assert new_img[iy, ix] == 100
    assert (new_img == 100).sum() == (old_img == 100).sum() + 1


@pytest.mark.parametrize("clear_range", [0.0, 2.0])
def test_no_return_beams_clear_only_when_configured(clear_range):
    config = GridConfig(resolution=RES, xmin=-5, ymin=-5, xmax=5, ymax=5, no_return_clear_range=clear_range)
    grid = OccupancyGrid(config)
    num_beams = 1440
    ranges = np.tile(np.array([np.nan, np.inf, 50.0], dtype=np.float32), num_beams // 3)
    result = grid.integrate_scan((0.0, 0.0, 0.0), ranges, -math.pi, 2.0 * math.pi / num_beams, 0.1, 10.0)
    assert not result.growth_refused
    img = as_image(grid)
    x, y = cell_centres(grid.info)
    dist = np.hypot(x, y)
    assert dist.max() > clear_range + 0.5  # the box covers what the beams cleared, and grow_margin more
    assert not (img == 100).any()
    if clear_range == 0.0:
        assert (img == -1).all()
    else:
        assert (img[dist < clear_range - 2 * RES] == 0).all()
        assert (img[dist > clear_range + 2 * RES] == -1).all()


def test_too_close_and_below_range_min_beams_are_ignored():
    grid = OccupancyGrid(GridConfig(no_return_clear_range=3.0))
    ranges = np.array([-np.inf, 0.05, -np.inf, 0.01], dtype=np.float32)
    grid.integrate_scan((0.0, 0.0, 0.0), ranges, 0.0, 0.1, 0.1, 10.0)
    assert (grid.to_ros_data() == -1).all()


@pytest.mark.parametrize("wall_range, expect_walls", [(6.0, False), (3.0, True)])
def test_max_urange_clips_long_beams_to_free_space(wall_range, expect_walls):
    grid = OccupancyGrid(GridConfig(resolution=RES, xmin=-8, ymin=-8, xmax=8, ymax=8, max_urange=4.0))
    num_beams = 1440
    ranges = np.full(num_beams, wall_range, dtype=np.float32)
    grid.integrate_scan((0.0, 0.0, 0.0), ranges, -math.pi, 2.0 * math.pi / num_beams, 0.1, 10.0)
    img = as_image(grid)
    x, y = cell_centres(grid.info)
    dist = np.hypot(x, y)
    seen = min(wall_range, 4.0)
    assert (img[dist < seen - 2 * RES] == 0).all()
    assert (img[dist > seen + 2 * RES] == -1).all()
    occupied = img == 100
    assert occupied.any() == expect_walls
    if expect_walls:
        assert np.abs(dist[occupied] - wall_range).max() < 1.5 * RES


def test_growth_beyond_max_cells_is_refused_and_reported():
    config = GridConfig(resolution=RES, xmin=-1, ymin=-1, xmax=1, ymax=1, grow_margin=0.5, max_cells=2000)
    grid = OccupancyGrid(config)
    # A first scan whose box (10 m beam: 221 x 21 cells) exceeds max_cells: the configured extent is the box.
    result = grid.integrate_scan((0.01, 0.01, 0.0), [10.0], 0.0, 0.01, 0.1, 20.0)
    assert result.growth_refused and not result.grown
    assert grid.info == GridInfo(40, 40, RES, -1.0, -1.0)
    img = as_image(grid)
    # The beam's part inside the grid is still free space; its hit (outside) is dropped.
    assert (img[20, 20:40] == 0).all()
    assert not (img == 100).any()
    with pytest.raises(ValueError, match="max_cells"):
        OccupancyGrid(dataclasses.replace(config, max_cells=1599))
    # Once the data has a box, a scan that would grow it past max_cells is refused the same way.
    grid = OccupancyGrid(config)
    assert grid.integrate_scan((0.01, 0.01, 0.0), [1.0], 0.0, 0.01, 0.1, 20.0).grown
    boxed = grid.info
    assert boxed.width * boxed.height <= 2000
    result = grid.integrate_scan((0.01, 0.01, math.pi / 2), [10.0], 0.0, 0.01, 0.1, 20.0)
    assert result.growth_refused and grid.info == boxed


def test_memory_follows_the_observed_area_not_the_box():
    """Two rooms 200 m apart: the published box spans both, the tiles only what the scans touched."""
    grid = OccupancyGrid(GridConfig(resolution=RES, grow_margin=1.0))
    for x0 in (0.0, 200.0):
        pose = (x0 + 0.02, 0.03, 0.0)
        ranges, angle_min, inc = square_room_ranges((0.02, 0.03, 0.0), 3.0, 720)
        assert not grid.integrate_scan(pose, ranges, angle_min, inc, 0.1, 10.0).growth_refused
    info = grid.info
    assert info.width * RES > 200.0 and info.origin_x == pytest.approx(-4.0, abs=RES + 1e-9)
    # Each room (8 m with the margin = 160 cells) touches at most 4 x 4 tiles of 64 x 64 cells.
    assert grid.allocated_cells() <= 2 * 16 * 64 * 64 < info.width * info.height / 5
    img = as_image(grid)
    x, _ = cell_centres(info)
    assert (img[(x > 10.0) & (x < 190.0)] == -1).all()  # nothing between the rooms
    assert (img[np.abs(x - 200.0) < 2.5] == 0).sum() > 1000


@pytest.mark.parametrize(
    "occ_thresh, log_odds_min, last_occupied_miss",
    [
        (0.25, -10.0, 4),  # 0.9 - 0.4 k > logit(0.25) = -1.0986  <=>  k <= 4
        (0.5, -10.0, 2),  # 0.9 - 0.4 k > 0  <=>  k <= 2
        (0.25, -1.0, 10),  # clamped at -1.0 > logit(0.25): never exported free
    ],
)
def test_occ_thresh_on_a_cell_hit_once_then_crossed(occ_thresh, log_odds_min, last_occupied_miss):
    config = GridConfig(
        log_odds_hit=0.9, log_odds_miss=-0.4, log_odds_min=log_odds_min, log_odds_max=10.0, occ_thresh=occ_thresh
    )
    grid = OccupancyGrid(config)
    pose = (0.01, 0.01, 0.0)
    grid.integrate_scan(pose, [1.02], 0.0, 0.01, 0.1, 10.0)
    ix, iy = cell_of(grid.info, 1.03, 0.01)
    w = grid.info.width
    assert grid.to_ros_data()[iy * w + ix] == 100
    assert grid.log_odds()[iy, ix] == pytest.approx(0.9)
    for k in range(1, 11):
        grid.integrate_scan(pose, [2.02], 0.0, 0.01, 0.1, 10.0)  # the first of them grows the box to the right
        ix, iy = cell_of(grid.info, 1.03, 0.01)
        w = grid.info.width
        assert grid.log_odds()[iy, ix] == pytest.approx(max(0.9 - 0.4 * k, log_odds_min), abs=1e-5)
        expected = 100 if k <= last_occupied_miss else 0
        assert grid.to_ros_data()[iy * w + ix] == expected, k


@pytest.mark.parametrize("hits", [1, 2, 3])
def test_hit_ratio_cell_hit_then_crossed(hits):
    """hit_ratio: a cell is occupied while hits / (hits + misses) > occ_thresh (GMapping's count model), with no
    clamp: 2 hits survive 5 crossings, where the default log odds (2 hits clamp at +4, -1.2 per miss) free the cell
    at the 5th (a wall at a grazing angle, crossed by the beams of later scans that end beyond it)."""
    ratio = OccupancyGrid(GridConfig(hit_ratio=True))
    log_odds = OccupancyGrid(GridConfig())
    pose = (0.01, 0.01, 0.0)
    for _ in range(hits):
        for g in (ratio, log_odds):
            g.integrate_scan(pose, [1.02], 0.0, 0.01, 0.1, 10.0)
    for k in range(0, 4 * hits + 2):
        if k:
            for g in (ratio, log_odds):
                g.integrate_scan(pose, [2.02], 0.0, 0.01, 0.1, 10.0)
        ix, iy = cell_of(ratio.info, 1.03, 0.01)
        w = ratio.info.width
        assert ratio.info == log_odds.info
        expected = 100 if hits / (hits + k) > 0.25 else 0
        assert ratio.to_ros_data()[iy * w + ix] == expected, k
        lo = math.log(hits / k) if k else 4.0
        assert ratio.log_odds()[iy, ix] == pytest.approx(min(4.0, max(-4.0, lo)), abs=1e-5)
        if hits == 2:  # the clamped log odds: 4 - 1.2 k > logit(0.25) = -1.10 <=> k <= 4
            assert log_odds.to_ros_data()[iy * w + ix] == (100 if k <= 4 else 0), k
    # The cell beyond, crossed by no beam and hit by the 2.02 m ones only: occupied; the sensor's cell: free.
    ix2, _ = cell_of(ratio.info, 2.03, 0.01)
    assert ratio.to_ros_data()[iy * w + ix2] == 100
    assert ratio.to_ros_data()[iy * w + cell_of(ratio.info, 0.5, 0.01)[0]] == 0


def test_hit_ratio_square_room_same_cells_observed_and_walls():
    """hit_ratio changes only which observed cells are occupied: the exported box, the unknown cells and, for a
    room seen from a few poses, the walls are the log-odds grid's."""
    grids = [OccupancyGrid(GridConfig(max_urange=8.0, hit_ratio=h)) for h in (False, True)]
    for pose in [(0.02, -0.03, 0.3), (0.5, 0.4, 1.0), (-0.7, 0.2, -2.0)]:
        ranges, angle_min, inc = square_room_ranges(pose, 3.0, 1440)
        for g in grids:
            g.integrate_scan(pose, ranges, angle_min, inc, 0.1, 10.0)
    a, b = (as_image(g) for g in grids)
    assert grids[0].info == grids[1].info
    np.testing.assert_array_equal(a == -1, b == -1)
    assert set(np.unique(b)) == {-1, 0, 100}
    x, y = cell_centres(grids[1].info)
    wall_distance = np.abs(np.maximum(np.abs(x), np.abs(y)) - 3.0)
    assert (wall_distance[b == 100] < 2 * RES).all()
    assert (b[wall_distance > 3 * RES][a[wall_distance > 3 * RES] != -1] == 0).all()
    assert abs(int((b == 100).sum()) - int((a == 100).sum())) <= 0.05 * (a == 100).sum()


def test_each_cell_is_updated_once_per_scan_and_hits_win():
    config = GridConfig(log_odds_hit=0.9, log_odds_miss=-0.4)
    grid = OccupancyGrid(config)
    # Two beams along +x (1e-6 rad apart): one ends in the cell at 1.02 m, the other crosses it.
    grid.integrate_scan((0.01, 0.01, 0.0), [1.02, 2.02], 0.0, 1e-6, 0.1, 10.0)
    lo = grid.log_odds()
    ix, iy = cell_of(grid.info, 1.02, 0.01)
    assert lo[iy, ix] == pytest.approx(0.9)
    assert lo[iy, ix - 5] == pytest.approx(-0.4)
    assert lo[iy, ix + 5] == pytest.approx(-0.4)


def test_sensor_mount_and_upside_down():
    grid = OccupancyGrid(GridConfig())
    # Sensor 0.5 m ahead of the robot, yawed by +90 deg, upside down: its beam at +0.5 rad looks at -0.5 rad.
    grid.integrate_scan(
        (1.0, 2.0, math.pi / 2), [1.0], 0.5, 0.01, 0.1, 10.0, sensor_pose=(0.5, 0.0, math.pi / 2), upside_down=True
    )
    sensor_xy = np.array([1.0, 2.5])
    heading = math.pi / 2 + math.pi / 2 - 0.5
    hit = sensor_xy + [math.cos(heading), math.sin(heading)]
    img = as_image(grid)
    ix, iy = cell_of(grid.info, *hit)
    assert img[iy, ix] == 100
    assert (img == 100).sum() == 1


def test_reset_returns_to_the_initial_unknown_grid():
    grid = OccupancyGrid(GridConfig(xmin=-1, ymin=-1, xmax=1, ymax=1, grow_margin=1.0))
    grid.integrate_scan((0.0, 0.0, 0.0), [3.0], 0.0, 0.01, 0.1, 10.0)
    assert grid.info.width > 40 and grid.allocated_cells() > 0
    grid.reset()
    assert grid.allocated_cells() == 0
    assert grid.info == GridInfo(40, 40, 0.05, -1.0, -1.0)
    assert (grid.to_ros_data() == -1).all()
    assert (grid.log_odds() == 0.0).all()


def test_bad_input_raises_value_error():
    grid = OccupancyGrid(GridConfig())
    with pytest.raises(ValueError):
        grid.integrate_scan((0.0, 0.0, 0.0), np.ones((2, 3)), 0.0, 0.01, 0.1, 10.0)
    with pytest.raises(ValueError, match="pose"):
        grid.integrate_scan((float("nan"), 0.0, 0.0), [1.0], 0.0, 0.01, 0.1, 10.0)
    with pytest.raises(ValueError, match="angle_increment"):
        grid.integrate_scan((0.0, 0.0, 0.0), [1.0], 0.0, 0.0, 0.1, 10.0)
    with pytest.raises(ValueError, match="range_min"):
        grid.integrate_scan((0.0, 0.0, 0.0), [1.0], 0.0, 0.01, 10.0, 1.0)
    with pytest.raises(ValueError, match="max_beams"):
        OccupancyGrid(GridConfig(max_beams=3)).integrate_scan((0.0, 0.0, 0.0), [1.0] * 4, 0.0, 0.01, 0.1, 10.0)
    for bad in (dict(resolution=0.0), dict(occ_thresh=1.0), dict(log_odds_miss=0.1), dict(xmax=-20.0)):
        with pytest.raises(ValueError):
            OccupancyGrid(GridConfig(**bad))


def test_python_and_cpp_config_fields_match():
    assert sorted(f.name for f in dataclasses.fields(GridConfig)) == cpp_field_names(_core.GridConfig)
    defaults = GridConfig()
    cpp = _core.GridConfig()
    for f in dataclasses.fields(GridConfig):
        assert getattr(cpp, f.name) == pytest.approx(getattr(defaults, f.name)), f.name
