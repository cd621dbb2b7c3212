"""Map accuracy: our occupied cells against reference walls, after aligning our map through the trajectories.

Reference walls, a boolean raster (row 0 = bottom, cell (i, j) covers origin + [i, i + 1) x [j, j + 1) cells):
- from a CARMEN log: the log's front-laser scans (FLASER / ROBOTLASER1) at the reference poses, matched to the
  records by their original ipc_timestamp; a wall cell is one holding the beam endpoints (r < range_max,
  r <= max_urange) of at least `min_hits` scans. The same scans are integrated into slam_core's OccupancyGrid
  (our grid, our config) to give the "reference grid", scored as a row of its own: what a perfect trajectory gives.
- from a simulator world: the wall segments rasterised (every cell a segment passes through), expressed in the
  frame of the world's start pose, which is the simulator's ground-truth `map` frame.
Our map: the cells of a map_saver pair that read as occupied (100), at their centres, moved into the reference
frame by the SE(2) alignment (Umeyama, no scale) of our trajectory to the reference trajectory on poses matched by
stamp: a map is as good as the frame its trajectory defines, so a consistent map in a rotated frame scores well.
Metrics, with cells compared on the reference raster (cell-to-cell distances, so a perfect map scores 0):
  distance of each occupied cell to the nearest wall cell [m]: mean and 95th percentile;
  ghost fraction: occupied cells more than `ghost_distance` (0.25 m) from any wall (doubled walls, smears);
  coverage: fraction of wall cells with an occupied cell within `coverage_tolerance` cells (2: a wall one
  cell thick drawn one cell off still counts, a missing wall does not).
"""

import argparse
import dataclasses
import json
import math
import sys

import numpy as np
from scipy.ndimage import distance_transform_edt

from . import mapio, scoring
from . import trajectory as tj

GHOST_DISTANCE = 0.25  # [m]
COVERAGE_TOLERANCE = 2  # [cells]
MIN_HITS = 2  # scans whose endpoints fall in a cell for it to be a reference wall
STAMP_MATCH_DT = 1e-4  # [s] record <-> reference pose (same ipc stamps; the closest two Intel records are 0.6 ms apart)


@dataclasses.dataclass(frozen=True, eq=False)
class Raster:
    """A boolean cell mask: mask[j, i] covers x in origin_x + [i, i + 1) * resolution, y likewise with j."""

    mask: np.ndarray  # (height, width) bool, row 0 = bottom
    resolution: float  # [m]
    origin_x: float  # [m] lower-left corner of cell (0, 0)
    origin_y: float  # [m]

    def centers(self):
        """(N, 2) centres [m] of the True cells."""
        j, i = np.nonzero(self.mask)
        return np.column_stack(
            [self.origin_x + (i + 0.5) * self.resolution, self.origin_y + (j + 0.5) * self.resolution]
        )


@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceMap:
    walls: Raster
    grid_occupied: Raster = None  # the reference grid's occupied cells (CARMEN references only)
    scans: int = 0  # scans rendered


@dataclasses.dataclass(frozen=True)
class Alignment:
    """p_reference = R(theta) p_ours + (x, y)."""

    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad]
    matched: int  # poses matched by stamp
    rmse: float  # [m] trajectory residual after alignment

    def apply(self, points):
        c, s = math.cos(self.theta), math.sin(self.theta)
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([c * p[:, 0] - s * p[:, 1] + self.x, s * p[:, 0] + c * p[:, 1] + self.y])


IDENTITY = Alignment(0.0, 0.0, 0.0, 0, 0.0)


@dataclasses.dataclass(frozen=True)
class MapScore:
    occupied: int  # our occupied cells scored
    wall_cells: int  # reference wall cells
    mean: float  # [m] distance of occupied cells to the nearest wall cell
    p95: float  # [m]
    ghost_fraction: float  # occupied cells > ghost_distance from any wall
    coverage: float  # wall cells with an occupied cell within coverage_tolerance cells
    alignment: Alignment = IDENTITY


def _cell_indices(points, raster):
    """(i, j) integer cells of the raster (possibly outside it) holding each point."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return (
        np.floor((p[:, 0] - raster.origin_x) / raster.resolution).astype(np.int64),
        np.floor((p[:, 1] - raster.origin_y) / raster.resolution).astype(np.int64),
    )


def score_points(
    points, walls, ghost_distance=GHOST_DISTANCE, coverage_tolerance=COVERAGE_TOLERANCE, alignment=IDENTITY
):
    """MapScore of occupied-cell centres `points` (N, 2) [m], already in the walls' frame, against Raster `walls`."""
    n_walls = int(walls.mask.sum())
    if n_walls == 0:
        raise ValueError("the reference has no wall cells")
    i, j = _cell_indices(points, walls)
    h, w = walls.mask.shape
    # Pad the raster to hold every point: cells outside the reference are still measured, not dropped.
    i0, j0 = min(0, int(i.min(initial=0))) - 1, min(0, int(j.min(initial=0))) - 1
    i1, j1 = max(w, int(i.max(initial=0)) + 1) + 1, max(h, int(j.max(initial=0)) + 1) + 1
    wall = np.zeros((j1 - j0, i1 - i0), dtype=bool)
    wall[-j0 : h - j0, -i0 : w - i0] = walls.mask
    i, j = i - i0, j - j0
    ours = np.zeros_like(wall)
    ours[j, i] = True
    if not len(i):
        return MapScore(0, n_walls, float("nan"), float("nan"), float("nan"), 0.0, alignment)
    d = distance_transform_edt(~wall)[j, i] * walls.resolution
    covered = distance_transform_edt(~ours)[wall] <= coverage_tolerance
    return MapScore(
        len(d),
        n_walls,
        float(np.mean(d)),
        float(np.percentile(d, 95)),
        float(np.mean(d > ghost_distance)),
        float(np.mean(covered)),
        alignment,
    )


# --- references ----------------------------------------------------------------------------------------------------


def carmen_reference(log, reference, grid_config, min_hits=MIN_HITS, max_dt=STAMP_MATCH_DT, progress=True):
    """ReferenceMap of a CarmenLog (ekf_rgbd_slam.carmen.read_log) rendered at the Trajectory2D `reference`
    (stamped with the records' original ipc_timestamp [s]). grid_config: the slam_core GridConfig of the grid the
    scans are integrated into (its resolution is the rasters'); its max_urange also limits the wall endpoints."""
    from slam_core.grid import OccupancyGrid

    lasers = [r for r in log.lasers if r.kind != "RLASER"]
    idx = scoring.nearest_indices(reference.stamps, np.array([r.ipc_stamp_ns * 1e-9 for r in lasers]), max_dt)
    matched = [(r, reference.poses[k]) for r, k in zip(lasers, idx) if k >= 0]
    if not matched:
        raise ValueError("no scan of %s has a reference pose within %g s" % (log.path, max_dt))
    res = grid_config.resolution
    grid = OccupancyGrid(grid_config)
    hit_cells = []  # per scan: unique integer world cells floor(p / res) of its endpoints
    if progress:
        from tqdm import tqdm

        matched = tqdm(matched, desc="rendering reference", unit="scan")
    for rec, pose in matched:
        mount = rec.robot_pose.inverse_compose(rec.laser_pose)
        ranges = np.asarray(rec.ranges, dtype=np.float32)
        grid.integrate_scan(
            tuple(pose), ranges, rec.start_angle, rec.angular_res, 0.0, rec.max_range, (mount.x, mount.y, mount.theta)
        )
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        sx, sy, sth = x + c * mount.x - s * mount.y, y + s * mount.x + c * mount.y, th + mount.theta
        beam = np.arange(len(ranges))
        hit = (ranges > 0.0) & (ranges < rec.max_range) & (ranges <= grid_config.max_urange)
        bearing = sth + rec.start_angle + rec.angular_res * beam[hit]
        r = ranges[hit].astype(np.float64)
        cells = np.floor(np.column_stack([sx + r * np.cos(bearing), sy + r * np.sin(bearing)]) / res)
        hit_cells.append(np.unique(cells.astype(np.int64), axis=0))
    info = grid.info
    occupied = (grid.to_ros_data() == 100).reshape(info.height, info.width)
    cells = np.vstack(hit_cells)
    i = cells[:, 0] - int(round(info.origin_x / res))
    j = cells[:, 1] - int(round(info.origin_y / res))
    inside = (i >= 0) & (i < info.width) & (j >= 0) & (j < info.height)
    counts = np.bincount(j[inside] * info.width + i[inside], minlength=info.width * info.height)
    walls = counts.reshape(info.height, info.width) >= min_hits
    return ReferenceMap(
        Raster(walls, res, info.origin_x, info.origin_y),
        Raster(occupied, res, info.origin_x, info.origin_y),
        len(hit_cells),
    )


def segments_raster(segments, resolution, margin=1.0):
    """Raster of the cells that line segments (N, 4) [x0, y0, x1, y1] [m] pass through; origin on a multiple of
    the resolution (as our grids'), `margin` [m] of empty cells around."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    if not len(seg):
        raise ValueError("no wall segments")
    a, b = seg[:, :2], seg[:, 2:]
    n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / (0.25 * resolution)).astype(np.int64), 1) + 1
    k = np.repeat(np.arange(len(seg)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n - 1, n)
    p = a[k] + t[:, None] * (b - a)[k]
    cells = np.floor(p / resolution).astype(np.int64)
    pad = int(math.ceil(margin / resolution))
    lo = cells.min(axis=0) - pad
    size = cells.max(axis=0) - lo + pad + 1
    mask = np.zeros((size[1], size[0]), dtype=bool)
    mask[cells[:, 1] - lo[1], cells[:, 0] - lo[0]] = True
    return Raster(mask, resolution, lo[0] * resolution, lo[1] * resolution)


def world_reference(world, resolution, scan_height=None):
    """ReferenceMap of a sim World's walls (walls, polygons, boxes; with scan_height [m] what a planar scan at that
    height hits, obstacles included), in the frame of the world's start pose (the ground-truth `map` frame)."""
    seg = world.segments if scan_height is None else world.segments_at_height(scan_height)
    x, y, th = (float(v) for v in world.start)
    c, s = math.cos(th), math.sin(th)

    def to_start(px, py):
        dx, dy = px - x, py - y
        return c * dx + s * dy, -s * dx + c * dy

    seg = np.asarray(seg, dtype=np.float64).reshape(-1, 4)
    a, b = to_start(seg[:, 0], seg[:, 1]), to_start(seg[:, 2], seg[:, 3])
    return ReferenceMap(segments_raster(np.column_stack([a[0], a[1], b[0], b[1]]), resolution))


# --- our map -------------------------------------------------------------------------------------------------------


def map_occupied_points(map_yaml):
    """(centres (N, 2) [m] of the occupied cells in the map frame, resolution [m]) of a map_saver pair, read as
    map_server reads it."""
    data, width, height, res, (ox, oy, oyaw) = mapio.load_map_as_map_server(map_yaml)
    cells = Raster(np.asarray(data).reshape(height, width) == 100, res, 0.0, 0.0).centers()
    c, s = math.cos(oyaw), math.sin(oyaw)
    return np.column_stack([ox + c * cells[:, 0] - s * cells[:, 1], oy + s * cells[:, 0] + c * cells[:, 1]]), res


def align_trajectories(ours, reference, max_dt=0.01):
    """Alignment taking Trajectory2D `ours` onto `reference` (SE(2), no scale) on poses matched by stamp."""
    ref_m, ours_m = scoring.associate(reference, ours, max_dt)
    if len(ref_m) < 3:
        raise ValueError(
            "only %d poses of our trajectory are within %g s of a reference pose (stamps from a bag "
            "converted by carmen_to_bag need --bag)" % (len(ref_m), max_dt)
        )
    r, t = scoring.align_se2(ref_m.poses[:, :2], ours_m.poses[:, :2])
    al = Alignment(float(t[0]), float(t[1]), math.atan2(r[1, 0], r[0, 0]), len(ref_m), 0.0)
    residual = al.apply(ours_m.poses[:, :2]) - ref_m.poses[:, :2]
    return dataclasses.replace(al, rmse=float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))))


def score_map(
    map_yaml,
    ours,
    reference_trajectory,
    reference,
    max_dt=0.01,
    ghost_distance=GHOST_DISTANCE,
    coverage_tolerance=COVERAGE_TOLERANCE,
):
    """MapScore of the map_saver pair `map_yaml`, whose frame is that of Trajectory2D `ours`, against ReferenceMap
    `reference` in the frame of `reference_trajectory` (same stamps as `ours`)."""
    points, res = map_occupied_points(map_yaml)
    if not math.isclose(res, reference.walls.resolution, rel_tol=1e-6):
        raise ValueError("%s has resolution %g m, the reference %g m" % (map_yaml, res, reference.walls.resolution))
    al = align_trajectories(ours, reference_trajectory, max_dt)
    return score_points(al.apply(points), reference.walls, ghost_distance, coverage_tolerance, al)


def score_reference_grid(reference, ghost_distance=GHOST_DISTANCE, coverage_tolerance=COVERAGE_TOLERANCE):
    """MapScore of the reference grid's own occupied cells (the row of a perfect trajectory)."""
    return score_points(reference.grid_occupied.centers(), reference.walls, ghost_distance, coverage_tolerance)


# --- output --------------------------------------------------------------------------------------------------------


def format_table(rows, ghost_distance=GHOST_DISTANCE, coverage_tolerance=COVERAGE_TOLERANCE):
    """rows: [(name, MapScore)] -> text table."""
    lines = [
        "%-34s %9s %9s %8s %8s %9s   %s"
        % (
            "map",
            "occupied",
            "mean [m]",
            "p95 [m]",
            "ghosts",
            "coverage",
            "alignment (x, y [m], theta [deg], poses, rmse [m])",
        ),
        "%-34s %9s %9s %8s %8s %9s" % ("", "", "", "", "> %.2f m" % ghost_distance, "<= %d cells" % coverage_tolerance),
    ]
    for name, s in rows:
        a = s.alignment
        al = (
            "-"
            if a.matched == 0
            else "%.3f, %.3f, %.2f, %d, %.3f" % (a.x, a.y, math.degrees(a.theta), a.matched, a.rmse)
        )
        lines.append(
            "%-34s %9d %9.4f %8.3f %7.2f%% %8.1f%%   %s"
            % (name[-34:], s.occupied, s.mean, s.p95, 100.0 * s.ghost_fraction, 100.0 * s.coverage, al)
        )
    return "\n".join(lines)


def _finite_or_none(d):
    return {
        k: (_finite_or_none(v) if isinstance(v, dict) else None if isinstance(v, float) and not math.isfinite(v) else v)
        for k, v in d.items()
    }


def write_json(path, rows, meta):
    doc = dict(meta, rows=[dict(name=name, **_finite_or_none(dataclasses.asdict(s))) for name, s in rows])
    mapio.atomic_write(path, (json.dumps(doc, indent=2) + "\n").encode("utf-8"))


def write_overlay_png(path, walls, points, title=""):
    """PNG of the reference walls (grey) and our occupied cells `points` [m] in the walls' frame (red; dark red on
    a wall cell), on the walls' raster."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i, j = _cell_indices(points, walls)
    h, w = walls.mask.shape
    inside = (i >= 0) & (i < w) & (j >= 0) & (j < h)
    rgb = np.ones((h, w, 3))
    rgb[walls.mask] = (0.6, 0.6, 0.6)
    ours = np.zeros((h, w), dtype=bool)
    ours[j[inside], i[inside]] = True
    rgb[ours & ~walls.mask] = (0.9, 0.0, 0.0)
    rgb[ours & walls.mask] = (0.35, 0.0, 0.0)
    extent = (
        walls.origin_x,
        walls.origin_x + w * walls.resolution,
        walls.origin_y,
        walls.origin_y + h * walls.resolution,
    )
    fig, ax = plt.subplots(figsize=(10, 10 * h / max(w, 1)))
    ax.imshow(rgb, origin="lower", extent=extent, interpolation="nearest")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "reference walls (grey), our occupied cells (red; dark red on a wall)")
    fig.tight_layout()
    with mapio.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150, format="png")
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(
        description="Score occupancy maps against reference walls (see "
        "ekf_rgbd_slam.map_scoring). Run under `source scripts/env.sh`."
    )
    ap.add_argument(
        "maps",
        nargs="*",
        metavar="MAP.yaml TRAJECTORY.tum",
        help="pairs: a map_saver YAML and the TUM trajectory in the same map frame",
    )
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--carmen", metavar="LOG", help="CARMEN log: walls from its scans at --reference")
    src.add_argument("--world", metavar="WORLD", help="simulator world (name or YAML): walls from its segments")
    ap.add_argument(
        "--reference",
        required=True,
        metavar="TUM",
        help="reference trajectory: CARMEN ipc stamps (--carmen) or the simulator's ground truth",
    )
    ap.add_argument("--bag", help="our trajectories carry this carmen_to_bag bag's stamps: map them back to ipc")
    ap.add_argument(
        "--config",
        help="SLAM config YAML for the reference grid (default: the defaults); the " "resolution is always our map's",
    )
    ap.add_argument(
        "--resolution", type=float, help="[m] reference raster resolution when no map is given " "(default 0.05)"
    )
    ap.add_argument("--flaser-max-range", type=float, default=80.0, help="max range [m] of FLASER records")
    ap.add_argument("--min-hits", type=int, default=MIN_HITS, help="scans hitting a cell to make it a wall (2)")
    ap.add_argument("--scan-height", type=float, help="world walls as a planar scan at this height [m] sees them")
    ap.add_argument("--max-dt", type=float, default=0.01, help="trajectory stamp matching [s] (default 0.01)")
    ap.add_argument("--ghost-distance", type=float, default=GHOST_DISTANCE, help="[m] (default 0.25)")
    ap.add_argument("--coverage-tolerance", type=int, default=COVERAGE_TOLERANCE, help="[cells] (default 2)")
    ap.add_argument("--no-reference-row", action="store_true", help="do not score the reference grid itself")
    ap.add_argument("--json", help="write the rows to this JSON file")
    ap.add_argument("--png", help="overlay of the walls and the (last) map's occupied cells")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if len(a.maps) % 2:
        ap.error("maps come in pairs MAP.yaml TRAJECTORY.tum")
    pairs = list(zip(a.maps[0::2], a.maps[1::2]))
    if a.world and not pairs:
        ap.error("--world needs at least one MAP.yaml TRAJECTORY.tum pair")
    tol = dict(ghost_distance=a.ghost_distance, coverage_tolerance=a.coverage_tolerance)
    try:
        res = map_occupied_points(pairs[0][0])[1] if pairs else (a.resolution or 0.05)
        ref_traj = tj.read_tum(a.reference)
        if a.carmen:
            from .carmen import read_log
            from .config import load_config

            log = read_log(a.carmen, a.flaser_max_range)
            range_max = next((r.max_range for r in log.lasers if r.kind != "RLASER"), None)
            if range_max is None:
                raise ValueError("%s has no FLASER or ROBOTLASER1 records" % a.carmen)
            grid_config = dataclasses.replace(load_config(yaml_path=a.config)[0].grid_config(range_max), resolution=res)
            reference = carmen_reference(log, ref_traj, grid_config, a.min_hits, progress=not a.no_progress)
            print(
                "reference: %d scans of %s at %s, %d wall cells (endpoints of >= %d scans)"
                % (reference.scans, a.carmen, a.reference, reference.walls.mask.sum(), a.min_hits)
            )
        else:
            from .sim.world import load_world

            reference = world_reference(load_world(a.world), res, a.scan_height)
            print("reference: walls of world %s, %d cells" % (a.world, reference.walls.mask.sum()))
        rows = []
        if a.carmen and not a.no_reference_row:
            rows.append(("reference grid", score_reference_grid(reference, **tol)))
        last_points = None
        for map_yaml, traj_path in pairs:
            ours = tj.read_tum(traj_path)
            if a.bag:
                from .carmen import restamped_to_original

                ours = restamped_to_original(ours, a.bag)
            rows.append((map_yaml, score_map(map_yaml, ours, ref_traj, reference, a.max_dt, **tol)))
            last_points = rows[-1][1].alignment.apply(map_occupied_points(map_yaml)[0])
    except (OSError, ValueError) as e:
        print("score_map: error: %s" % e, file=sys.stderr)
        return 2
    print(format_table(rows, **tol))
    if a.json:
        write_json(
            a.json,
            rows,
            dict(
                reference=a.reference,
                carmen=a.carmen,
                world=a.world,
                bag=a.bag,
                min_hits=a.min_hits,
                resolution=res,
                **tol,
            ),
        )
    if a.png:
        points = last_points if last_points is not None else reference.grid_occupied.centers()
        write_overlay_png(a.png, reference.walls, points)
    return 0
