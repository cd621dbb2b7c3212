"""Planar range sensors by vectorized ray casting against all wall segments.

Beam i points at angle_min + i*angle_increment in the sensor frame (x forward, y left), with
angle_increment = (angle_max - angle_min) / (num_beams - 1). The sensor sits at `mount` in base_link;
its pose in the world is true base_footprint pose (+) mount (the z offsets do not change a planar scan).
A beam's range is the nearest intersection; noise sigma(r) = sigma_0 + sigma_1*r + sigma_2*r^2 [m];
a dropout or a range outside [range_min, range_max] gives NaN (no return).
"""
import dataclasses
import math
from typing import Tuple

import numpy as np


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    frame_id: str = "camera_depth_frame"
    num_beams: int = 640
    angle_min: float = -0.5061454830783556  # first beam [rad] (-29 deg: Kinect 58 deg FOV)
    angle_max: float = 0.5061454830783556  # last beam [rad]
    range_min: float = 0.45  # [m]
    range_max: float = 10.0  # [m]
    rate: float = 10.0  # scans per second [Hz]
    mount: Tuple[float, float, float, float] = (0.1, 0.0, 0.3, 0.0)  # x, y, z [m], yaw [rad] in base_link
    range_sigma: Tuple[float, float, float] = (0.005, 0.0, 0.0015)  # sigma_0 [m], sigma_1 [-], sigma_2 [1/m]
    dropout_probability: float = 0.01  # chance that a beam returns nothing [-]

    def __post_init__(self):
        if self.num_beams < 2:
            raise ValueError("num_beams must be >= 2")
        if not (self.angle_max > self.angle_min and 0.0 <= self.range_min < self.range_max and self.rate > 0.0):
            raise ValueError("need angle_max > angle_min, 0 <= range_min < range_max, rate > 0")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ValueError("dropout_probability must be in [0, 1)")

    @property
    def angle_increment(self):
        return (self.angle_max - self.angle_min) / (self.num_beams - 1)

    def beam_angles(self):
        """Beam directions in the sensor frame [rad]."""
        return self.angle_min + self.angle_increment * np.arange(self.num_beams)


@dataclasses.dataclass(frozen=True)
class Scan:
    ranges: np.ndarray  # [m], NaN = no return
    angle_min: float  # [rad]
    angle_max: float  # [rad]
    angle_increment: float  # [rad]
    range_min: float  # [m]
    range_max: float  # [m]
    scan_time: float  # [s]
    frame_id: str


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def cast_rays(origin, angles, segments, max_range=math.inf):
    """Range [m] along each world-frame angle from origin (x, y) to the nearest segment; inf when none is hit
    within max_range. segments: (N, 4) [x0, y0, x1, y1]."""
    ox, oy = float(origin[0]), float(origin[1])
    angles = np.asarray(angles, dtype=float)
    out = np.full(angles.shape, np.inf)
    if len(segments) == 0:
        return out
    seg = np.asarray(segments, dtype=float)
    px, py = seg[:, 0] - ox, seg[:, 1] - oy
    sx, sy = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    keep = np.ones(px.shape, dtype=bool)
    if math.isfinite(max_range):
        # cull segments whose closest point is out of reach
        t = np.clip(-(px * sx + py * sy) / np.maximum(sx * sx + sy * sy, 1e-300), 0.0, 1.0)
        keep &= np.hypot(px + t * sx, py + t * sy) <= max_range
    fov_mid = 0.5 * (angles.max() + angles.min())
    fov_half = 0.5 * (angles.max() - angles.min())
    if fov_half < 0.5 * math.pi:
        # narrow fan (a depth camera): cull segments whose bearing interval misses it
        b0 = np.arctan2(py, px)
        d = _wrap(np.arctan2(py + sy, px + sx) - b0)
        keep &= np.abs(_wrap(b0 + 0.5 * d - fov_mid)) <= 0.5 * np.abs(d) + fov_half + 1e-9
    px, py, sx, sy = px[keep], py[keep], sx[keep], sy[keep]
    if px.size == 0:
        return out
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    # o + r d = p + u s  =>  r = (p x s) / (d x s),  u = (p x d) / (d x s)
    denom = dx * sy - dy * sx
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (px * sy - py * sx) / denom
        u = (px * dy - py * dx) / denom
    hit = (np.abs(denom) > 1e-12) & (r > 0.0) & (u >= 0.0) & (u <= 1.0)
    r = np.where(hit, r, np.inf).min(axis=1)
    out[:] = np.where(r <= max_range, r, np.inf)
    return out


def mount_pose_2d(base_pose, mount):
    """World pose (x, y, yaw) of a sensor mounted at (x, y, z, yaw) in base_link on base_footprint at base_pose."""
    x, y, th = base_pose
    mx, my, _, myaw = mount
    c, s = math.cos(th), math.sin(th)
    return (x + c * mx - s * my, y + s * mx + c * my, th + myaw)


class RangeSensor:
    """One sensor with its own seeded noise stream."""

    def __init__(self, config, rng):
        self.config = config
        self._rng = rng
        self._angles = config.beam_angles()

    def measure(self, base_pose, segments):
        """A Scan from the base_footprint world pose (x, y, theta)."""
        c = self.config
        sx, sy, syaw = mount_pose_2d(base_pose, c.mount)
        true_r = cast_rays((sx, sy), self._angles + syaw, segments, c.range_max * 1.5)
        s0, s1, s2 = c.range_sigma
        finite = np.isfinite(true_r)
        noise = self._rng.standard_normal(true_r.shape)
        dropped = self._rng.random(true_r.shape) < c.dropout_probability
        r_hit = np.where(finite, true_r, 0.0)
        r = np.where(finite, r_hit + (s0 + s1 * r_hit + s2 * r_hit ** 2) * noise, np.nan)
        valid = finite & ~dropped & (r >= c.range_min) & (r <= c.range_max)
        return Scan(ranges=np.where(valid, r, np.nan), angle_min=c.angle_min, angle_max=c.angle_max,
                    angle_increment=c.angle_increment, range_min=c.range_min, range_max=c.range_max,
                    scan_time=1.0 / c.rate, frame_id=c.frame_id)
