"""Depth image / point cloud -> planar virtual scan in the robot frame, for LineExtractor and OccupancyGrid.

Frames: camera optical frame (z forward, x right, y down); robot frame (x forward, y left, z up, z = 0 on the
floor); camera_pose (4, 4) maps optical-frame points into the robot frame. The scan's mount is the camera's
position projected to the floor, rotated by the camera's yaw (heading of its optical axis): mount = (x, y, theta).
A pixel (u, v) with depth d [m] is the optical-frame point d * ((u - cx) / fx, (v - cy) / fy, 1).
Kept: points with robot-frame z in [min_height, max_height] and planar distance from the mount in
[range_min, range_max], optionally thinned by pcl::VoxelGrid (voxel centroids). Bin i is centred at
angle_min + i * angle_increment, spans half an increment either side and holds the nearest kept point's planar
range, NaN when empty. Depth 0, NaN and inf are no-returns.
"""

import dataclasses
import threading
from typing import NamedTuple, Tuple

import numpy as np

from slam_core import _core
from slam_core._cpp import serialized, to_cpp


@dataclasses.dataclass(frozen=True)
class DepthToScanConfig:
    min_height: float = 0.05  # [m] robot-frame z band kept: above the floor ...
    max_height: float = 1.0  # [m] ... and below what the robot can pass under
    range_min: float = 0.45  # [m] planar distance from the mount (camera's minimum depth)
    range_max: float = 10.0  # [m]
    voxel_size: float = 0.0  # [m] pcl::VoxelGrid leaf for the in-band points (0 = off)
    num_bins: int = 0  # bins of a depth image's scan, <= 32767 (0 = the most that leaves no bin between two
    #                    columns: field of view / (1 / fx) [rad], e.g. 575 for a 640 px wide image with fx = 525)
    max_points: int = 10000000  # larger images / clouds are refused with ValueError

    def to_cpp(self):
        return to_cpp(self, _core.DepthToScanConfig)


class VirtualScan(NamedTuple):
    """LaserScan-like: pass to LineExtractor.extract(..., sensor_pose=mount) or OccupancyGrid.integrate_scan."""

    ranges: np.ndarray  # (num_bins,) float32 [m], NaN for empty bins
    angle_min: float  # [rad] in the mount frame
    angle_increment: float  # [rad]
    range_min: float  # [m]
    range_max: float  # [m]
    mount: Tuple[float, float, float]  # (x [m], y [m], theta [rad]) of the scan frame in the robot frame


def _unpack(packed):
    ranges, angle_min, angle_increment, range_min, range_max, mx, my, mtheta = packed
    return VirtualScan(ranges, angle_min, angle_increment, range_min, range_max, (mx, my, mtheta))


def _pose(camera_pose):
    pose = np.asarray(camera_pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError("camera_pose must be a (4, 4) matrix, got shape %s" % (pose.shape,))
    return pose


class DepthToScan:
    """Raises ValueError for a bad config or input (wrong shapes, non-rigid camera_pose, a camera looking
    straight up or down, more than max_points pixels/points). from_depth_image caches per-pixel rays for the last
    (image size, intrinsics, camera_pose): a moving camera pays a ~1.5 ms rebuild per pose; calls release the GIL and
    take the converter's own lock, so one converter may be shared between threads."""

    def __init__(self, config: DepthToScanConfig = DepthToScanConfig()):
        self.config = config
        self._impl = _core.DepthToScan(config.to_cpp())
        self._lock = threading.Lock()

    @serialized
    def from_depth_image(self, depth, fx: float, fy: float, cx: float, cy: float, camera_pose) -> VirtualScan:
        """depth (H, W): uint16 [mm] (16UC1) or float32 [m] (32FC1; float64 is cast); intrinsics [px].
        Beams from the last column's centre ray to the first's (level camera), config.num_bins of them."""
        depth = np.asarray(depth)
        if depth.dtype == np.uint16:
            convert = self._impl.from_depth_image_mm
        elif depth.dtype in (np.float32, np.float64):
            depth = depth.astype(np.float32, copy=False)
            convert = self._impl.from_depth_image_m
        else:
            raise ValueError("depth must be uint16 [mm] or float32 [m], got %s" % depth.dtype)
        return _unpack(
            convert(np.ascontiguousarray(depth), float(fx), float(fy), float(cx), float(cy), _pose(camera_pose))
        )

    @serialized
    def from_points(self, points, camera_pose, angle_min: float, angle_max: float, num_bins: int) -> VirtualScan:
        """points (N, 3) or organized (H, W, 3) in the optical frame [m], NaN = no return; num_bins >= 2 beams
        from angle_min to angle_max inclusive [rad] in the mount frame."""
        pts = np.asarray(points, dtype=np.float32)
        if pts.ndim == 3:
            pts = pts.reshape(-1, 3)
        return _unpack(
            self._impl.from_points(
                np.ascontiguousarray(pts), _pose(camera_pose), float(angle_min), float(angle_max), int(num_bins)
            )
        )
