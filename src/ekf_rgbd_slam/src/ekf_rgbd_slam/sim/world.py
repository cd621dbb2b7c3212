"""Worlds: walls as line segments, loaded strictly from YAML, each with its start pose and scripted route.

A world file (worlds/NAME.yaml) has
  name, start [x, y, yaw] [m, m, rad], walls (open polylines, lists of [x, y] [m]),
  polygons (closed outlines: pillars, cabinets), boxes ([x_min, y_min, x_max, y_max] [m]),
  route (waypoints [x, y] [m]; the robot returns to the first one at the end of every lap).
All geometry ends up in one (N, 4) array of segments [x0, y0, x1, y1] used by the ray caster.
"""
import dataclasses
import os
from typing import Tuple

import numpy as np

from ekf_rgbd_slam.typed_config import ConfigError, load_yaml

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


def load_world(name_or_path):
    """Load a World by shipped name or YAML path; unknown keys raise ConfigError."""
    path = world_path(name_or_path)
    if not os.path.isfile(path):
        raise ConfigError("world %r not found (looked for %s)" % (name_or_path, path))
    return World(load_yaml(WorldConfig, path))
