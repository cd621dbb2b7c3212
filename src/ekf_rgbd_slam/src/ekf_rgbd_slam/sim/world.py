"""Worlds: walls as line segments plus 3D obstacles, loaded strictly from YAML, with a start pose and a route.

A world file (worlds/NAME.yaml) has
  name, start [x, y, yaw] [m, m, rad], walls (open polylines, lists of [x, y] [m]),
  polygons (closed outlines: pillars, cabinets), boxes ([x_min, y_min, x_max, y_max] [m]),
  wall_height [m] (walls, polygons and boxes all stand from the floor z = 0 up to it),
  wall_thickness [m] (0: walls are their centre lines, one line seen from both sides; > 0: every wall segment is
  a rectangle that thick about its centre line, two faces and the end caps, lengthened by half the thickness
  where it joins the next segment of its polyline so that corners close; polygons and boxes are outlines already),
  obstacles (vertical prisms {footprint: convex polygon [[x, y], ...], z: [z_min, z_max]} [m], e.g. a shelf),
  tables ({box: [x_min, y_min, x_max, y_max], top: [z_min, z_max], leg: side [m]}: a top slab on four square legs
  in the corners, i.e. five prisms),
  route (waypoints [x, y] [m]; the robot returns to the first one at the end of every lap),
  floors ({box: [x_min, y_min, x_max, y_max], scale_error: s}: floor patches, e.g. carpet, on which the wheel
  odometry over-reads both wheels' distances by the fraction s on top of the robot's own errors; the first box
  containing the robot counts).
Walls end up in one (N, 4) array of segments [x0, y0, x1, y1] used by the ray caster (and by the map scorer as
the true walls: with a thickness, the faces). A planar scan at height z
sees the walls and the prisms whose z range contains z (like a Kinect's depthimage_to_laserscan row: it misses a
table top above it and a low box below it); the depth camera sees everything (sensors.DepthCamera).
A map_server map (YAML with `image`, `resolution`, `origin`, ...) also loads: the outlines of its occupied cells
become the walls; it has no route (drive it with cmd_vel) and starts at the map origin's (0, 0, 0).
"""

import dataclasses
import os
from typing import Tuple

import numpy as np
import yaml

from ekf_rgbd_slam import mapio, package_path
from ekf_rgbd_slam.typed_config import ConfigError, from_dict, load_yaml

Point = Tuple[float, float]


def _is_convex_ccw(points):
    p = np.asarray(points, dtype=float)
    e = np.roll(p, -1, axis=0) - p
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    return bool(np.all(cross > 0.0))


@dataclasses.dataclass(frozen=True)
class PrismConfig:
    footprint: Tuple[Point, ...] = ()  # convex polygon, either orientation [m]
    z: Tuple[float, float] = (0.0, 0.0)  # [z_min, z_max] [m] above the floor

    def __post_init__(self):
        if len(self.footprint) < 3 or not (_is_convex_ccw(self.footprint) or _is_convex_ccw(self.footprint[::-1])):
            raise ValueError(
                "an obstacle footprint must be a convex polygon of >= 3 points, got %r" % (self.footprint,)
            )
        if not 0.0 <= self.z[0] < self.z[1]:
            raise ValueError("an obstacle needs 0 <= z_min < z_max, got %r" % (self.z,))


@dataclasses.dataclass(frozen=True)
class TableConfig:
    box: Tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # outline of the top [x_min, y_min, x_max, y_max] [m]
    top: Tuple[float, float] = (0.70, 0.75)  # [z_min, z_max] of the top slab [m]; legs stand from 0 to z_min
    leg: float = 0.05  # side of the square legs [m]

    def __post_init__(self):
        x0, y0, x1, y1 = self.box
        if not (x1 - x0 > 2.0 * self.leg and y1 - y0 > 2.0 * self.leg and self.leg > 0.0):
            raise ValueError("a table needs a box wider than two legs and leg > 0, got %r" % (self,))
        if not 0.0 < self.top[0] < self.top[1]:
            raise ValueError("a table needs 0 < top z_min < z_max, got %r" % (self.top,))


def box_footprint(x0, y0, x1, y1):
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def table_prisms(table):
    """The top slab and the four legs of a table."""
    x0, y0, x1, y1 = table.box
    a = table.leg
    legs = [
        PrismConfig(box_footprint(x, y, x + a, y + a), (0.0, table.top[0])) for x in (x0, x1 - a) for y in (y0, y1 - a)
    ]
    return [PrismConfig(box_footprint(x0, y0, x1, y1), table.top)] + legs


@dataclasses.dataclass(frozen=True)
class FloorConfig:
    box: Tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # [x_min, y_min, x_max, y_max] [m]
    scale_error: float = 0.0  # odometry reads (1 + this) * each wheel's distance here [-] (carpet: wheels sink)

    def __post_init__(self):
        if not (self.box[2] > self.box[0] and self.box[3] > self.box[1]):
            raise ValueError("a floor box needs x_max > x_min and y_max > y_min, got %r" % (self.box,))
        if not -1.0 < self.scale_error < 1.0:
            raise ValueError("a floor's scale_error must be in (-1, 1), got %r" % (self.scale_error,))


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    name: str = ""
    start: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # robot start pose in the world [m, m, rad]
    walls: Tuple[Tuple[Point, ...], ...] = ()  # open polylines [m]
    polygons: Tuple[Tuple[Point, ...], ...] = ()  # closed outlines [m]
    boxes: Tuple[Tuple[float, float, float, float], ...] = ()  # axis-aligned [x_min, y_min, x_max, y_max] [m]
    wall_height: float = 2.5  # [m] height of walls, polygons and boxes
    wall_thickness: float = 0.0  # [m] walls as rectangles this thick about their polylines (0: centre lines)
    obstacles: Tuple[PrismConfig, ...] = ()
    tables: Tuple[TableConfig, ...] = ()
    route: Tuple[Point, ...] = ()  # waypoints [m]
    floors: Tuple[FloorConfig, ...] = ()  # patches with their own odometry scale error

    def __post_init__(self):
        if self.wall_height <= 0.0:
            raise ValueError("wall_height must be > 0")
        if not 0.0 <= self.wall_thickness < 1.0:
            raise ValueError("wall_thickness must be in [0, 1) m, got %r" % (self.wall_thickness,))
        for line in self.walls:
            if len(line) < 2:
                raise ValueError("a wall polyline needs at least 2 points, got %r" % (line,))
        for poly in self.polygons:
            if len(poly) < 3:
                raise ValueError("a polygon needs at least 3 points, got %r" % (poly,))
        for box in self.boxes:
            if not (box[2] > box[0] and box[3] > box[1]):
                raise ValueError("a box needs x_max > x_min and y_max > y_min, got %r" % (box,))


def _polyline_segments(points, closed):
    p = np.asarray(points, dtype=float)
    if closed:
        p = np.vstack([p, p[:1]])
    return np.hstack([p[:-1], p[1:]])


def _thick_polyline_segments(points, thickness):
    """The outline (4 segments per wall segment) of a polyline wall `thickness` thick: each segment a rectangle
    about it, lengthened by thickness / 2 at the ends where it joins the polyline's next or previous segment (a
    closed polyline's first point is a joint too), so that the rectangles of a corner overlap and close it; free
    ends (door jambs) stop at the polyline's end points. Faces inside a neighbouring rectangle stay (a ray from
    outside never reaches them)."""
    p = np.asarray(points, dtype=float)
    closed = len(p) > 2 and np.allclose(p[0], p[-1])
    half = 0.5 * thickness
    out = []
    for i in range(len(p) - 1):
        a, b = p[i], p[i + 1]
        length = np.linalg.norm(b - a)
        if length == 0.0:
            continue
        d = (b - a) / length
        n = np.array([-d[1], d[0]])
        a = a - d * half if (i > 0 or closed) else a
        b = b + d * half if (i < len(p) - 2 or closed) else b
        corners = [a + n * half, b + n * half, b - n * half, a - n * half]
        out.append(_polyline_segments(corners, True))
    return np.vstack(out) if out else np.zeros((0, 4))


class Prisms:
    """Convex vertical prisms as padded edge arrays: for prism i, edge j runs from a[i, j] to b[i, j]
    (counter-clockwise; padding edges repeat the last real edge), between heights z[i, 0] and z[i, 1] [m]."""

    def __init__(self, prisms):
        n_edges = max([len(p.footprint) for p in prisms] or [3])
        self.a = np.zeros((len(prisms), n_edges, 2))
        self.b = np.zeros((len(prisms), n_edges, 2))
        self.z = np.zeros((len(prisms), 2))
        for i, prism in enumerate(prisms):
            pts = np.asarray(prism.footprint, dtype=float)
            if not _is_convex_ccw(pts):
                pts = pts[::-1]
            nxt = np.roll(pts, -1, axis=0)
            self.a[i, : len(pts)], self.b[i, : len(pts)] = pts, nxt
            self.a[i, len(pts) :], self.b[i, len(pts) :] = pts[-1], nxt[-1]
            self.z[i] = prism.z
        self.footprints = [np.asarray(p.footprint, dtype=float) for p in prisms]

    def __len__(self):
        return len(self.z)

    def segments(self, mask=None):
        """Footprint outlines (M, 4) [x0, y0, x1, y1] of the prisms selected by mask (all by default)."""
        keep = np.ones(len(self), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        parts = [_polyline_segments(self.footprints[i], True) for i in np.nonzero(keep)[0]]
        return np.vstack(parts) if parts else np.zeros((0, 4))


class World:
    """The geometry (wall segments (N, 4) [m], obstacle prisms) and the scripted route of one world."""

    def __init__(self, config):
        self.config = config
        if config.wall_thickness > 0.0:
            parts = [_thick_polyline_segments(line, config.wall_thickness) for line in config.walls]
        else:
            parts = [_polyline_segments(line, False) for line in config.walls]
        parts += [_polyline_segments(poly, True) for poly in config.polygons]
        for x0, y0, x1, y1 in config.boxes:
            parts.append(_polyline_segments([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], True))
        self.segments = np.vstack(parts) if parts else np.zeros((0, 4))
        self.start = np.asarray(config.start, dtype=float)
        self.route = np.asarray(config.route, dtype=float).reshape(-1, 2)
        self.wall_height = config.wall_height
        prisms = list(config.obstacles)
        for table in config.tables:
            prisms += table_prisms(table)
        self.prisms = Prisms(prisms)
        self._segments_at = {}

    def floor_scale_error(self, x, y):
        """The odometry scale error [-] of the floor at (x, y) [m]: the first floor box containing it, else 0."""
        for floor in self.config.floors:
            x0, y0, x1, y1 = floor.box
            if x0 <= x <= x1 and y0 <= y <= y1:
                return floor.scale_error
        return 0.0

    def segments_at_height(self, z):
        """What a planar scan at height z [m] hits: walls (if z is below wall_height) and the outlines of the
        obstacle prisms whose [z_min, z_max] contains z."""
        z = float(z)
        if z not in self._segments_at:
            walls = self.segments if 0.0 <= z <= self.wall_height else np.zeros((0, 4))
            crossing = (self.prisms.z[:, 0] <= z) & (z <= self.prisms.z[:, 1])
            self._segments_at[z] = np.vstack([walls, self.prisms.segments(crossing)])
        return self._segments_at[z]

    @property
    def name(self):
        return self.config.name

    def distance_to_walls(self, points, segments=None):
        """Distance [m] from each point (M, 2) to the nearest wall segment (or of the given (N, 4) segments)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        segments = self.segments if segments is None else segments
        a = segments[:, :2]
        ab = segments[:, 2:] - a
        ap = pts[:, None, :] - a[None, :, :]
        t = np.clip(np.sum(ap * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0.0, 1.0)
        closest = a[None] + t[..., None] * ab[None]
        return np.min(np.linalg.norm(pts[:, None, :] - closest, axis=2), axis=1)


def world_path(name_or_path):
    """`office` -> the package's worlds/office.yaml; anything with a slash or .yaml is a path."""
    if name_or_path.endswith(".yaml") or os.sep in name_or_path:
        return name_or_path
    return package_path("worlds", name_or_path + ".yaml")


@dataclasses.dataclass(frozen=True)
class MapServerConfig:
    image: str = ""  # PGM path, relative to the YAML's directory
    resolution: float = 0.05  # [m/cell]
    origin: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # lower-left corner [m, m, rad]; yaw must be 0
    negate: int = 0
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    mode: str = "trinary"


def _runs(mask):
    """(line index, start, end) of the runs of True along axis 1 of a 2D mask."""
    padded = np.pad(mask, ((0, 0), (1, 1))).astype(np.int8)
    rows, starts = np.nonzero(np.diff(padded, axis=1) == 1)
    _, ends = np.nonzero(np.diff(padded, axis=1) == -1)
    return rows, starts, ends


def occupancy_outline_segments(occupied, resolution, origin_xy):
    """Segments [m] along the borders between occupied and other cells of a grid (row 0 = bottom)."""
    occ = np.pad(occupied, 1)
    ox, oy = origin_xy[0] - resolution, origin_xy[1] - resolution  # the pad shifts the grid by one cell
    horizontal = occ[1:, :] != occ[:-1, :]  # border at y = (j + 1) cells, between rows j and j + 1
    j, i0, i1 = _runs(horizontal)
    h = np.c_[ox + i0 * resolution, oy + (j + 1) * resolution, ox + i1 * resolution, oy + (j + 1) * resolution]
    vertical = (occ[:, 1:] != occ[:, :-1]).T  # border at x = (i + 1) cells
    i, j0, j1 = _runs(vertical)
    v = np.c_[ox + (i + 1) * resolution, oy + j0 * resolution, ox + (i + 1) * resolution, oy + j1 * resolution]
    return np.vstack([h, v])


def load_map_server_world(path):
    """A World from a map_server YAML + PGM: occupied = p > occupied_thresh, p = (255 - v) / 255 (negate: v / 255)."""
    with open(path) as f:
        data = yaml.safe_load(f)
    try:
        cfg = from_dict(MapServerConfig, data)
    except ConfigError as err:
        raise ConfigError("%s: %s" % (path, err))
    if cfg.origin[2] != 0.0:
        raise ConfigError("%s: origin yaw %g is not supported (must be 0)" % (path, cfg.origin[2]))
    try:
        image = mapio.read_pgm(os.path.join(os.path.dirname(os.path.abspath(path)), cfg.image))
    except (OSError, ValueError) as err:
        raise ConfigError("%s: cannot read the map image: %s" % (path, err))
    value = image.astype(float) / 255.0
    p_occupied = value if cfg.negate else 1.0 - value
    occupied = (p_occupied > cfg.occupied_thresh)[::-1]  # row 0 = bottom of the map
    segments = occupancy_outline_segments(occupied, cfg.resolution, cfg.origin[:2])
    name = os.path.splitext(os.path.basename(path))[0]
    return World(WorldConfig(name=name, walls=tuple(((s[0], s[1]), (s[2], s[3])) for s in segments.tolist())))


def load_world(name_or_path, wall_thickness=None):
    """Load a World by shipped name or YAML path (world file or map_server map); unknown keys raise ConfigError.
    wall_thickness [m]: its walls this thick instead of the file's (ValueError outside [0, 1))."""
    path = world_path(name_or_path)
    if not os.path.isfile(path):
        raise ConfigError("world %r not found (looked for %s)" % (name_or_path, path))
    with open(path) as f:
        head = yaml.safe_load(f)
    world = (
        load_map_server_world(path)
        if isinstance(head, dict) and "image" in head
        else World(load_yaml(WorldConfig, path))
    )
    if wall_thickness is None:
        return world
    return World(dataclasses.replace(world.config, wall_thickness=wall_thickness))
