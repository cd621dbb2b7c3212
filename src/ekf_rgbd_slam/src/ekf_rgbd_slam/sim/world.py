"""Worlds: walls as line segments, loaded strictly from YAML, each with its start pose and scripted route.

A world file (worlds/NAME.yaml) has
  name, start [x, y, yaw] [m, m, rad], walls (open polylines, lists of [x, y] [m]),
  polygons (closed outlines: pillars, cabinets), boxes ([x_min, y_min, x_max, y_max] [m]),
  route (waypoints [x, y] [m]; the robot returns to the first one at the end of every lap).
All geometry ends up in one (N, 4) array of segments [x0, y0, x1, y1] used by the ray caster.
A map_server map (YAML with `image`, `resolution`, `origin`, ...) also loads: the outlines of its occupied cells
become the walls; it has no route (drive it with cmd_vel) and starts at the map origin's (0, 0, 0).
"""
import dataclasses
import os
from typing import Tuple

import numpy as np
import yaml

from ekf_rgbd_slam.typed_config import ConfigError, from_dict, load_yaml

Point = Tuple[float, float]


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    name: str = ""
    start: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # robot start pose in the world [m, m, rad]
    walls: Tuple[Tuple[Point, ...], ...] = ()  # open polylines [m]
    polygons: Tuple[Tuple[Point, ...], ...] = ()  # closed outlines [m]
    boxes: Tuple[Tuple[float, float, float, float], ...] = ()  # axis-aligned [x_min, y_min, x_max, y_max] [m]
    route: Tuple[Point, ...] = ()  # waypoints [m]

    def __post_init__(self):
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


class World:
    """The geometry (segments, (N, 4) [m]) and the scripted route of one world."""

    def __init__(self, config):
        self.config = config
        parts = [_polyline_segments(line, False) for line in config.walls]
        parts += [_polyline_segments(poly, True) for poly in config.polygons]
        for x0, y0, x1, y1 in config.boxes:
            parts.append(_polyline_segments([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], True))
        self.segments = np.vstack(parts) if parts else np.zeros((0, 4))
        self.start = np.asarray(config.start, dtype=float)
        self.route = np.asarray(config.route, dtype=float).reshape(-1, 2)

    @property
    def name(self):
        return self.config.name

    def distance_to_walls(self, points):
        """Distance [m] from each point (M, 2) to the nearest segment."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        a = self.segments[:, :2]
        ab = self.segments[:, 2:] - a
        ap = pts[:, None, :] - a[None, :, :]
        t = np.clip(np.sum(ap * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0.0, 1.0)
        closest = a[None] + t[..., None] * ab[None]
        return np.min(np.linalg.norm(pts[:, None, :] - closest, axis=2), axis=1)


def _package_dir():
    here = os.path.dirname(os.path.abspath(__file__))
    candidate = os.path.normpath(os.path.join(here, "..", "..", ".."))
    if os.path.isdir(os.path.join(candidate, "worlds")):
        return candidate
    import rospkg  # installed layout: the share directory is elsewhere
    return rospkg.RosPack().get_path("ekf_rgbd_slam")


def package_path(*parts):
    """A path inside the ekf_rgbd_slam package (worlds/, config/)."""
    return os.path.join(_package_dir(), *parts)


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


def read_pgm(path):
    """A binary (P5, 8-bit) PGM as a (rows, cols) uint8 array, first row = top of the image."""
    with open(path, "rb") as f:
        data = f.read()
    tokens = []
    pos = 0
    while len(tokens) < 4:
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        tokens.append(data[pos:end])
        pos = end
    if tokens[0] != b"P5" or int(tokens[3]) > 255:
        raise ConfigError("%s: only 8-bit binary PGM (P5) maps are supported" % path)
    cols, rows = int(tokens[1]), int(tokens[2])
    return np.frombuffer(data, dtype=np.uint8, count=rows * cols, offset=pos + 1).reshape(rows, cols)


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
    image = read_pgm(os.path.join(os.path.dirname(os.path.abspath(path)), cfg.image))
    value = image.astype(float) / 255.0
    p_occupied = value if cfg.negate else 1.0 - value
    occupied = (p_occupied > cfg.occupied_thresh)[::-1]  # row 0 = bottom of the map
    segments = occupancy_outline_segments(occupied, cfg.resolution, cfg.origin[:2])
    name = os.path.splitext(os.path.basename(path))[0]
    return World(WorldConfig(name=name, walls=tuple(((s[0], s[1]), (s[2], s[3])) for s in segments.tolist())))


def load_world(name_or_path):
    """Load a World by shipped name or YAML path (world file or map_server map); unknown keys raise ConfigError."""
    path = world_path(name_or_path)
    if not os.path.isfile(path):
        raise ConfigError("world %r not found (looked for %s)" % (name_or_path, path))
    with open(path) as f:
        head = yaml.safe_load(f)
    if isinstance(head, dict) and "image" in head:
        return load_map_server_world(path)
    return World(load_yaml(WorldConfig, path))
