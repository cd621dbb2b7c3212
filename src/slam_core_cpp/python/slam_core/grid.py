"""Log-odds occupancy grid in the map frame, exported like slam_gmapping's nav_msgs/OccupancyGrid.

Cell (ix, iy) covers x in [origin_x + ix * resolution, origin_x + (ix + 1) * resolution) (same in y); data is
row-major, index iy * width + ix, origin = lower-left corner of cell (0, 0), identity orientation. Export: -1 never
observed, 100 where P(occ) > occ_thresh, else 0.

Each scan updates a cell at most once: hit cells by log_odds_hit, cells a beam crosses (exact traversal, end cell
excluded) and no beam of this scan hit by log_odds_miss, clamped to [log_odds_min, log_odds_max]. With hit_ratio,
P(occ) is instead the cell's hits / (hits + misses) over those scans (GMapping's estimate, unclamped: a wall that
later grazing beams cross stays occupied while most of its looks hit it). Beams longer than
max_urange are free up to it without a hit; no-returns (NaN, +inf, > range_max) free up to no_return_clear_range
(0 = ignored); -inf ("too close", REP 117) and r < range_min are ignored.

Storage is sparse (tiles of 64 x 64 cells on the map frame's fixed cell lattice, created on first touch), so memory
follows the observed area. The exported grid covers the data's bounding box (every scan's sensor position and beam
ends) plus grow_margin, as the published map should (not the map frame's origin); before the first scan it is the
configured extent xmin..xmax, all unknown. When a scan leaves the box, the box grows (cells keep their world
coordinates, the origin moves) unless it would exceed max_cells: then the parts outside are dropped and reported.
"""

import dataclasses
import threading
from typing import NamedTuple, Tuple

import numpy as np

from slam_core import _core
from slam_core._cpp import serialized, to_cpp


@dataclasses.dataclass(frozen=True)
class GridConfig:
    resolution: float = 0.05  # [m] cell side (GMapping's delta)
    xmin: float = -10.0  # [m] extent of the map before the first scan (afterwards: the data's bounding box)
    ymin: float = -10.0  # [m]
    xmax: float = 10.0  # [m]
    ymax: float = 10.0  # [m]
    max_urange: float = 8.0  # [m] longer beams are free up to here, without a hit
    no_return_clear_range: float = 0.0  # [m] no-return beams clear free space this far (0 = off)
    log_odds_hit: float = 2.0  # added to a hit cell (P = 0.88)
    log_odds_miss: float = -1.2  # below logit(0.25) = -1.10: one free look exports 0, like GMapping's counts
    log_odds_min: float = -4.0  # lower clamp: 2 hits turn the freest cell occupied
    log_odds_max: float = 4.0  # upper clamp: 5 free looks clear the most certain wall
    occ_thresh: float = 0.25  # P(occ) above this exports as 100 (GMapping's occ_thresh)
    hit_ratio: bool = False  # P(occ) = hits / (hits + misses) of the cell over the scans (GMapping); +16 KiB per tile
    grow_margin: float = 0.5  # [m] the map reaches this far beyond the data
    max_cells: int = 67108864  # cells the map's bounding box may reach (8192^2); memory: 32 KiB per touched tile
    max_beams: int = 100000  # scans with more beams are refused with ValueError

    def to_cpp(self):
        return to_cpp(self, _core.GridConfig)


class GridInfo(NamedTuple):
    width: int  # cells along x
    height: int  # cells along y
    resolution: float  # [m]
    origin_x: float  # [m] lower-left corner of cell (0, 0) in the map frame
    origin_y: float  # [m]


class IntegrateResult(NamedTuple):
    grown: bool  # the extent grew: read info again (origin and size changed)
    growth_refused: bool  # the scan left the grid and growing would exceed max_cells: those parts were dropped


class OccupancyGrid:
    """Raises ValueError for a bad config or absurd scans (non-finite pose, zero increment, too many beams,
    range_min >= range_max); NaN/inf ranges are no-returns. Calls release the GIL and take the grid's own lock:
    one grid may be shared between threads (e.g. a scan callback integrating and a service exporting), and other
    threads run while a long scan is integrated."""

    def __init__(self, config: GridConfig = GridConfig()):
        self.config = config
        self._impl = _core.OccupancyGrid(config.to_cpp())
        self._lock = threading.Lock()

    @serialized
    def integrate_scan(
        self,
        pose: Tuple[float, float, float],
        ranges,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
        sensor_pose: Tuple[float, float, float] = (0.0, 0.0, 0.0),
        upside_down: bool = False,
    ) -> IntegrateResult:
        """pose (x [m], y [m], theta [rad]) of the robot in the map frame; ranges [m], beam i at
        angle_min + i * angle_increment [rad] in the sensor frame; sensor_pose (x, y, theta) in the robot frame."""
        x, y, theta = pose
        mx, my, mtheta = sensor_pose
        with np.errstate(over="ignore"):  # beyond float32 is +-inf: a no-return
            ranges = np.asarray(ranges, dtype=np.float32)
        grown, refused = self._impl.integrate_scan(
            float(x),
            float(y),
            float(theta),
            ranges,
            float(angle_min),
            float(angle_increment),
            float(range_min),
            float(range_max),
            float(mx),
            float(my),
            float(mtheta),
            bool(upside_down),
        )
        return IntegrateResult(grown, refused)

    @property
    @serialized
    def info(self) -> GridInfo:
        return GridInfo(*self._impl.info())

    @serialized
    def to_ros_data(self) -> np.ndarray:
        """nav_msgs/OccupancyGrid.data: int8 (height * width,), row-major, values -1 / 0 / 100."""
        return self._impl.to_ros_data()

    @serialized
    def log_odds(self) -> np.ndarray:
        """(height, width) float32 copy; 0 where never observed."""
        return self._impl.log_odds()

    @serialized
    def allocated_cells(self) -> int:
        """Cells held in memory: 64 x 64 per tile a scan touched (8 bytes each)."""
        return self._impl.allocated_cells()

    @serialized
    def reset(self) -> None:
        """Back to the configured extent, every cell unknown."""
        self._impl.reset()
