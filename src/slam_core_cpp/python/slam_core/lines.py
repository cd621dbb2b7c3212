"""Line extraction from one planar scan (split-and-merge or RANSAC), in the robot frame.

A line is (rho, alpha) in Hessian normal form, p . [cos alpha, sin alpha] = rho, with rho >= 0 [m] and alpha in
(-pi, pi] [rad], plus the 2x2 covariance of (rho, alpha) from its total-least-squares fit, its endpoints (the first
and last supporting points projected on it), the number of supporting points, the RMS point-to-line residual and
the indices of its first and last supporting beams.

Input rules: beam i is at angle_min + i * angle_increment (a negative increment is a legal clockwise scan); NaN,
+-inf, r < range_min and r > range_max are no-returns; an empty or all-invalid scan gives an empty LineSet.
ValueError for a zero or non-finite increment, a fan of beams wider than 2*pi (e.g. an increment in degrees),
range_min >= range_max, more than config.max_beams beams, or a non-1-D ranges array.
"""

import dataclasses
import math
from typing import NamedTuple, Tuple

import numpy as np

from slam_core import _core
from slam_core._cpp import to_cpp

_METHODS = {"split_and_merge": _core.LineMethod.split_and_merge, "ransac": _core.LineMethod.ransac}


@dataclasses.dataclass(frozen=True)
class LineExtractorConfig:
    method: str = "split_and_merge"  # "split_and_merge" | "ransac"
    split_thres: float = 0.1  # [m] split at the farthest point from the chord when farther than this
    inter_thres: float = 0.3  # [m] split where consecutive points are farther apart than this
    min_points: int = 6  # drop segments with fewer supporting points
    dist_thres: float = 0.12  # [m] merge consecutive segments closer than this ...
    ang_thres: float = math.radians(10.0)  # [rad] ... whose directions differ by less than this
    range_sigma: float = 0.01  # [m] standard deviation of the sensor's range noise
    min_length: float = 0.0  # [m] drop segments shorter than this
    max_beams: int = 100000  # scans with more beams are refused with ValueError
    ransac_dist_thres: float = 0.03  # [m] RANSAC inlier distance
    ransac_max_iterations: int = 200  # RANSAC iterations per line
    max_lines: int = 64  # RANSAC: at most this many lines per scan

    def to_cpp(self):
        if self.method not in _METHODS:
            raise ValueError("LineExtractorConfig.method must be one of %s, got %r" % (sorted(_METHODS), self.method))
        return to_cpp(self, _core.LineExtractorConfig, enums={"method": _METHODS})


class LineSet(NamedTuple):
    """n lines as arrays (robot frame)."""

    rho: np.ndarray  # (n,) [m]
    alpha: np.ndarray  # (n,) [rad]
    covariance: np.ndarray  # (n, 2, 2) of (rho, alpha)
    endpoints: np.ndarray  # (n, 2, 2): [i, 0] start point, [i, 1] end point [m]
    num_points: np.ndarray  # (n,) int
    residual_rms: np.ndarray  # (n,) [m]
    # (n, 2) int: first and last supporting beam (extract) or point (extract_from_points) index; split-and-merge
    # is supported by every valid one between them, RANSAC by its inliers among them; in a full-circle scan a line
    # across the seam has first > last (it runs on from the last beam to the first). None when built by hand.
    index_span: np.ndarray = None

    def __len__(self):
        return int(self.rho.shape[0])

    @property
    def lengths(self):
        return np.linalg.norm(self.endpoints[:, 1] - self.endpoints[:, 0], axis=1)


def _unpack(packed):
    return LineSet(*packed)


class LineExtractor:
    """Extract lines from LaserScan-like ranges (input rules and ValueErrors: see the module docstring)."""

    def __init__(self, config: LineExtractorConfig = LineExtractorConfig()):
        self.config = config
        self._impl = _core.LineExtractor(config.to_cpp())

    def extract(
        self,
        ranges,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
        sensor_pose: Tuple[float, float, float] = (0.0, 0.0, 0.0),
        upside_down: bool = False,
    ) -> LineSet:
        """ranges [m], beam i at angle_min + i * angle_increment [rad]; sensor_pose (x, y, theta) in the robot
        frame; upside_down for a sensor whose z axis points down."""
        x, y, theta = sensor_pose
        if not (isinstance(ranges, np.ndarray) and ranges.dtype == np.float32):
            with np.errstate(over="ignore"):  # beyond float32 is +-inf: a no-return
                ranges = np.asarray(ranges, dtype=np.float32)
        if ranges.ndim != 1:
            raise ValueError("ranges must be 1-D, got shape %s" % (ranges.shape,))
        return _unpack(
            self._impl.extract(
                ranges,
                float(angle_min),
                float(angle_increment),
                float(range_min),
                float(range_max),
                float(x),
                float(y),
                float(theta),
                bool(upside_down),
            )
        )

    def extract_from_points(self, points, origin=(0.0, 0.0)) -> LineSet:
        """Lines from (n, 2) points [m] in scan order, seen from the sensor at `origin` (robot frame).
        Non-finite points are no-returns; ValueError beyond 1e12 m or more than config.max_beams points."""
        pts = _points_array(points)
        return _unpack(self._impl.extract_from_points(pts, float(origin[0]), float(origin[1])))


def _points_array(points):
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.size == 0:
        pts = pts.reshape(0, 2)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError("points must have shape (n, 2), got %s" % (pts.shape,))
    return pts


def fit_line_tls(points, origin=(0.0, 0.0), range_sigma: float = 0.01) -> LineSet:
    """One total-least-squares line through (n >= 2, 2) finite points [m], with its (rho, alpha) covariance for
    range noise range_sigma [m] along the beams from `origin` (scaled up when the residuals are wider)."""
    pts = _points_array(points)
    return _unpack(_core.fit_line_tls(pts, float(origin[0]), float(origin[1]), float(range_sigma)))
