"""Planar range sensors by vectorized ray casting against wall segments, and a pinhole depth camera.

Beam i points at angle_min + i*angle_increment in the sensor frame (x forward, y left), with
angle_increment = (angle_max - angle_min) / (num_beams - 1). The sensor sits at `mount` in base_link;
its pose in the world is true base_footprint pose (+) mount (the z offsets do not change a planar scan).
A beam's range is the nearest intersection; noise sigma(r) = sigma_0 + sigma_1*r + sigma_2*r^2 [m];
a dropout or a range outside [range_min, range_max] gives NaN (no return). The scan lies in the plane at the
sensor's height, so it sees the walls and the obstacle prisms crossing that height (World.segments_at_height).

DepthCamera: a level pinhole camera (Kinect-like) at `mount` in base_link; optical frame z forward, x right,
y down (REP 103), pixel (u, v) looks along ((u - cx) / fx, (v - cy) / fy, 1). Its depth (optical z) is the nearest
of the floor (z = 0), the walls (each column's planar ray hit, kept where the hit lies between 0 and wall_height)
and the obstacle prisms (ray-convex prism clipping per pixel); then noise sigma(d) on the depth as for the scan,
dropouts, and NaN outside [range_min, range_max] or where nothing is hit (no ceiling: rays over the walls).
depth_points turns an image into the organized point cloud a driver publishes next to it (depth_image_proc's
point_cloud_xyz, openni's depth/points): the 16UC1 depth back-projected, x y z float32 padded to 16 bytes per point.
"""

import dataclasses
import math
from typing import Tuple

import numpy as np

from slam_core.geometry import wrap_angle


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
        d = wrap_angle(np.arctan2(py + sy, px + sx) - b0)
        keep &= np.abs(wrap_angle(b0 + 0.5 * d - fov_mid)) <= 0.5 * np.abs(d) + fov_half + 1e-9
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
        r = np.where(finite, r_hit + (s0 + s1 * r_hit + s2 * r_hit**2) * noise, np.nan)
        valid = finite & ~dropped & (r >= c.range_min) & (r <= c.range_max)
        return Scan(
            ranges=np.where(valid, r, np.nan),
            angle_min=c.angle_min,
            angle_max=c.angle_max,
            angle_increment=c.angle_increment,
            range_min=c.range_min,
            range_max=c.range_max,
            scan_time=1.0 / c.rate,
            frame_id=c.frame_id,
        )


# optical frame axes (z forward, x right, y down) in the camera body frame (x forward, y left, z up)
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
Q_BODY_OPTICAL = (-0.5, 0.5, -0.5, 0.5)  # the same rotation as a quaternion (x, y, z, w)


@dataclasses.dataclass(frozen=True)
class DepthCameraConfig:
    enabled: bool = False  # publish / record the camera (images and/or points below)
    images: bool = True  # camera/depth/image_raw (16UC1 [mm]) + camera/depth/camera_info
    points: bool = False  # camera/depth/points: the same frames as sensor_msgs/PointCloud2 (organized, optical frame)
    frame_id: str = "camera_depth_frame"  # camera body frame (x forward, y left, z up) at `mount`
    optical_frame_id: str = "camera_depth_optical_frame"  # the images' frame: z forward, x right, y down
    width: int = 640  # [px]
    height: int = 480  # [px]
    focal_length: float = 0.0  # fx = fy [px]; 0 = 525 * width / 640 (openni's Kinect default: 62.7 deg wide)
    range_min: float = 0.45  # [m] depth (optical z) limits
    range_max: float = 10.0  # [m]
    rate: float = 10.0  # images per second [Hz]
    mount: Tuple[float, float, float, float] = (0.1, 0.0, 0.3, 0.0)  # x, y, z [m], yaw [rad] in base_link (level)
    range_sigma: Tuple[float, float, float] = (0.005, 0.0, 0.0015)  # sigma(d) = s0 + s1 d + s2 d^2 [m]
    dropout_probability: float = 0.01  # chance that a pixel returns nothing [-]

    def __post_init__(self):
        if self.width < 2 or self.height < 2 or self.focal_length < 0.0:
            raise ValueError("need width, height >= 2 and focal_length >= 0")
        if not (0.0 <= self.range_min < self.range_max and self.rate > 0.0):
            raise ValueError("need 0 <= range_min < range_max, rate > 0")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ValueError("dropout_probability must be in [0, 1)")
        if self.enabled and not (self.images or self.points):
            raise ValueError("an enabled depth_camera needs images or points")

    @property
    def intrinsics(self):
        """(fx, fy, cx, cy) [px]."""
        f = self.focal_length if self.focal_length > 0.0 else 525.0 * self.width / 640.0
        return f, f, 0.5 * (self.width - 1), 0.5 * (self.height - 1)

    def optical_pose(self, base_link_z):
        """T_base_footprint_optical (4, 4) for a base_link at base_link_z [m] above base_footprint."""
        x, y, z, yaw = self.mount
        c, s = math.cos(yaw), math.sin(yaw)
        T = np.eye(4)
        T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_BODY_OPTICAL
        T[:3, 3] = (x, y, base_link_z + z)
        return T


@dataclasses.dataclass(frozen=True)
class DepthImage:
    depth: np.ndarray  # (height, width) float32 optical z [m], NaN = no return
    fx: float  # [px]
    fy: float
    cx: float
    cy: float
    frame_id: str  # the optical frame


def depth_to_mm(depth):
    """float depth [m] with NaN -> uint16 [mm] with 0 = no return (16UC1, as a Kinect's openni driver)."""
    mm = np.round(np.nan_to_num(depth, nan=0.0) * 1000.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


# PointCloud2 layout of depth_points (PCL's PointXYZ): (name, byte offset) of float32 fields, bytes per point.
POINT_FIELDS = (("x", 0), ("y", 4), ("z", 8))
POINT_STEP = 16


def depth_points(image):
    """The organized cloud (height, width, 4) float32 of a DepthImage in its optical frame [m]: x y z and a zero pad
    (POINT_STEP bytes per point), back-projected from the depth rounded to millimetres as the 16UC1 image carries it;
    NaN x y z where the image has no return (depth_image_proc's point_cloud_xyz does the same)."""
    depth = depth_to_mm(image.depth).astype(np.float32) * np.float32(0.001)
    depth[depth == 0.0] = np.nan
    height, width = depth.shape
    x_per_depth = ((np.arange(width, dtype=np.float32) - np.float32(image.cx)) / np.float32(image.fx))[None, :]
    y_per_depth = ((np.arange(height, dtype=np.float32) - np.float32(image.cy)) / np.float32(image.fy))[:, None]
    cloud = np.zeros((height, width, POINT_STEP // 4), dtype=np.float32)
    cloud[..., 0] = x_per_depth * depth
    cloud[..., 1] = y_per_depth * depth
    cloud[..., 2] = depth
    return cloud


def clip_rays_to_prisms(origin, directions, prisms):
    """Planar range interval [t_in, t_out] (each (P, W)) in which the 2D rays origin + t * (cos, sin)(directions)
    are inside each convex prism footprint (Cyrus-Beck); t_in > t_out when a ray misses. t_in may be < 0."""
    d = np.stack([np.cos(directions), np.sin(directions)], axis=-1)  # (W, 2)
    e = prisms.b - prisms.a  # (P, E, 2)
    n = np.stack([e[..., 1], -e[..., 0]], axis=-1)  # outward normals of counter-clockwise edges
    num = np.sum(n * (prisms.a - np.asarray(origin, dtype=float)), axis=-1)  # (P, E): n . (a - o)
    den = n @ d.T  # (P, E, W): n . d
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num[..., None] / den
    # inside edge j:  t * den <= num;  den < 0 bounds t from below, den > 0 from above, den = 0 needs num >= 0
    parallel_out = (den == 0.0) & (num[..., None] < 0.0)
    t_in = np.max(np.where(den < 0.0, t, -np.inf), axis=1)
    t_out = np.min(np.where(den > 0.0, t, np.where(parallel_out, -np.inf, np.inf)), axis=1)
    return t_in, t_out


class DepthCamera:
    """Depth images of a World from the base_footprint world pose, with their own seeded noise stream."""

    def __init__(self, config, base_link_z, rng):
        self.config = config
        self._rng = rng
        self.fx, self.fy, self.cx, self.cy = config.intrinsics
        self.height_above_floor = base_link_z + config.mount[2]  # [m]
        a = (np.arange(config.width) - self.cx) / self.fx  # optical x / z per column
        b = (np.arange(config.height) - self.cy) / self.fy  # optical y / z per row (down)
        self._column_angles = -np.arctan(a)  # planar bearing of each column in the camera body frame [rad]
        self._planar_per_depth = np.sqrt(1.0 + a * a)  # planar distance per unit depth, per column
        with np.errstate(divide="ignore"):
            self._floor_depth = np.where(b > 0.0, self.height_above_floor / b, np.inf)  # per row [m]
        self._rise_per_depth = -b  # z gained per unit depth, per row
        self._rise_per_planar = self._rise_per_depth[:, None] / self._planar_per_depth[None, :]  # (H, W)

    def true_depth(self, base_pose, world):
        """Noise-free depth (H, W) float64 [m], inf where nothing is hit."""
        c = self.config
        x, y, yaw = mount_pose_2d(base_pose, c.mount)
        z_cam = self.height_above_floor
        headings = self._column_angles + yaw
        h = self._planar_per_depth
        max_planar = c.range_max * h[0] * 1.01
        depth = np.broadcast_to(self._floor_depth[:, None], (c.height, c.width)).copy()
        # walls: one planar ray per column; a pixel sees the wall if its ray meets it between floor and top
        wall_depth = cast_rays((x, y), headings, world.segments, max_planar) / h  # (W,)
        with np.errstate(invalid="ignore"):  # 0 * inf in rows level with the camera, where no wall is hit
            z_hit = z_cam + self._rise_per_depth[:, None] * wall_depth[None, :]
        sees_wall = (z_hit >= 0.0) & (z_hit <= world.wall_height) & (wall_depth[None, :] < depth)
        depth = np.where(sees_wall, wall_depth[None, :], depth)
        if len(world.prisms):
            self._add_prisms(depth, (x, y), headings, world.prisms, z_cam, max_planar)
        return depth

    def _add_prisms(self, depth, origin, headings, prisms, z_cam, max_planar):
        t_in, t_out = clip_rays_to_prisms(origin, headings, prisms)
        t_in = np.maximum(t_in, 0.0)
        hit_2d = (t_in <= t_out) & (t_in < max_planar)
        k = self._rise_per_planar
        for i in np.nonzero(hit_2d.any(axis=1))[0]:
            cols = np.nonzero(hit_2d[i])[0]
            z0, z1 = prisms.z[i] - z_cam
            kc = k[:, cols]
            with np.errstate(divide="ignore", invalid="ignore"):
                # planar t range where z_cam + t * k lies in [z_min, z_max]
                lo = np.where(kc > 0.0, z0 / kc, np.where(kc < 0.0, z1 / kc, -np.inf if z0 <= 0.0 <= z1 else np.inf))
                hi = np.where(kc > 0.0, z1 / kc, np.where(kc < 0.0, z0 / kc, np.inf if z0 <= 0.0 <= z1 else -np.inf))
            t_enter = np.maximum(lo, t_in[i, cols][None, :])
            t_exit = np.minimum(hi, t_out[i, cols][None, :])
            d = t_enter / self._planar_per_depth[cols][None, :]
            sub = depth[:, cols]
            depth[:, cols] = np.where((t_enter <= t_exit) & (d < sub), d, sub)

    def measure(self, base_pose, world):
        """A DepthImage (float32 [m], NaN = no return) from the base_footprint world pose (x, y, theta)."""
        c = self.config
        true_d = self.true_depth(base_pose, world)
        finite = np.isfinite(true_d)
        d_hit = np.where(finite, true_d, 0.0)
        s0, s1, s2 = c.range_sigma
        noise = self._rng.standard_normal(true_d.shape, dtype=np.float32)
        dropped = self._rng.random(true_d.shape, dtype=np.float32) < c.dropout_probability
        d = d_hit + (s0 + s1 * d_hit + s2 * d_hit * d_hit) * noise
        valid = finite & ~dropped & (d >= c.range_min) & (d <= c.range_max)
        return DepthImage(
            depth=np.where(valid, d, np.nan).astype(np.float32),
            fx=self.fx,
            fy=self.fy,
            cx=self.cx,
            cy=self.cy,
            frame_id=c.optical_frame_id,
        )
