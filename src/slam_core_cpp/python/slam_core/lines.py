"""Line extraction from one planar scan (split-and-merge or RANSAC), in the robot frame.

A line is (rho, alpha) in Hessian normal form, p . [cos alpha, sin alpha] = rho, with rho >= 0 [m] and alpha in
(-pi, pi] [rad], plus the 2x2 covariance of (rho, alpha) from its total-least-squares fit, its endpoints (the first
and last supporting points projected on it), the number of supporting points and the RMS point-to-line residual.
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
        return to_cpp(self, _core.LineExtractorConfig, enums={"method": _METHODS})


class LineSet(NamedTuple):
    """n lines as arrays (robot frame)."""

    rho: np.ndarray  # (n,) [m]
    alpha: np.ndarray  # (n,) [rad]
    covariance: np.ndarray  # (n, 2, 2) of (rho, alpha)
    endpoints: np.ndarray  # (n, 2, 2): [i, 0] start point, [i, 1] end point [m]
    num_points: np.ndarray  # (n,) int
    residual_rms: np.ndarray  # (n,) [m]

    def __len__(self):
        return int(self.rho.shape[0])

    @property
    def lengths(self):
        return np.linalg.norm(self.endpoints[:, 1] - self.endpoints[:, 0], axis=1)


def _unpack(packed):
    rho, alpha, cov3, ends, support, rms = packed
    n = rho.shape[0]
    covariance = np.empty((n, 2, 2))
    covariance[:, 0, 0] = cov3[:, 0]
    covariance[:, 0, 1] = covariance[:, 1, 0] = cov3[:, 1]
    covariance[:, 1, 1] = cov3[:, 2]
    return LineSet(rho, alpha, covariance, ends.reshape(n, 2, 2), support, rms)


class LineExtractor:
    """Extract lines from LaserScan-like ranges. Raises ValueError for absurd input (zero increment, too many
    beams, range_min >= range_max); NaN, +-inf and out-of-range values are no-returns."""

    def __init__(self, config: LineExtractorConfig = LineExtractorConfig()):
        self.config = config
        self._impl = _core.LineExtractor(config.to_cpp())

    def extract(self, ranges, angle_min: float, angle_increment: float, range_min: float, range_max: float,
                sensor_pose: Tuple[float, float, float] = (0.0, 0.0, 0.0), upside_down: bool = False) -> LineSet:
        """ranges [m], beam i at angle_min + i * angle_increment [rad]; sensor_pose (x, y, theta) in the robot
        frame; upside_down for a sensor whose z axis points down."""
        x, y, theta = sensor_pose
        return _unpack(self._impl.extract(np.asarray(ranges, dtype=np.float32).ravel(), float(angle_min),
                                          float(angle_increment), float(range_min), float(range_max),
                                          float(x), float(y), float(theta), bool(upside_down)))

    def extract_from_points(self, points, origin=(0.0, 0.0)) -> LineSet:
        """Lines from (n, 2) points in scan order, seen from `origin` (robot frame)."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        return _unpack(self._impl.extract_from_points(pts, float(origin[0]), float(origin[1])))


def fit_line_tls(points, origin=(0.0, 0.0), range_sigma: float = 0.01) -> LineSet:
    """One total-least-squares line through (n >= 2, 2) points, with its (rho, alpha) covariance."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    return _unpack(_core.fit_line_tls(pts, float(origin[0]), float(origin[1]), float(range_sigma)))
