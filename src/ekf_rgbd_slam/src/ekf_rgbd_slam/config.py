"""The one typed configuration tree of the SLAM node and the offline runner.

Top level: slam_gmapping's parameter names where the meaning carries over (so a GMapping launch file's <param>s
work), then namespaces for our own parts: `input`, `output`, `extractor` (slam_core.lines), `ekf` (slam_core.ekf),
`grid` (slam_core.grid beyond GMapping's names), `depth` (slam_core.depth: depth images and point clouds), `points`
(the scan a point cloud is binned into), `backend` (slam_core.backend) and `map` (saved maps: continue /
localization). The node's private parameters, the
shipped YAML files and this tree match key for key; an unknown key is an error naming it. GMapping parameters that
have no meaning for an EKF (particles, scan-matcher settings, ...) are accepted and reported as ignored.
"""
import dataclasses
import math
import typing

import numpy as np
from slam_core.backend import BackendConfig
from slam_core.depth import DepthToScanConfig
from slam_core.ekf import EkfConfig
from slam_core.grid import GridConfig
from slam_core.lines import LineExtractorConfig

from ekf_rgbd_slam import package_path, typed_config

# slam_gmapping parameters that do not apply to an EKF over line features: accepted, reported, ignored.
# inverted_laser: an upside-down sensor is read from tf (as slam_gmapping does since it dropped the parameter);
# minUrange: later slam_gmapping versions only.
GMAPPING_IGNORED = (
    "particles", "sigma", "kernelSize", "lstep", "astep", "iterations", "lsigma", "ogain", "lskip", "minimumScore",
    "srr", "srt", "str", "stt", "resampleThreshold", "llsamplerange", "llsamplestep", "lasamplerange",
    "lasamplestep", "minimum_score", "occ_thresh_free", "inverted_laser", "minUrange",
)

# GridConfig fields set from GMapping's top-level names; the rest of GridConfig forms the `grid` namespace.
_GRID_FROM_GMAPPING = ("resolution", "xmin", "ymin", "xmax", "ymax", "max_urange", "occ_thresh")

GridParams = dataclasses.make_dataclass(
    "GridParams",
    [(f.name, f.type, dataclasses.field(default=f.default)) for f in dataclasses.fields(GridConfig)
     if f.name not in _GRID_FROM_GMAPPING],
    frozen=True)
GridParams.__doc__ = "The occupancy grid's parameters beyond GMapping's (see slam_core.grid.GridConfig)."


INPUT_SOURCES = ("scan", "depth", "points")


@dataclasses.dataclass(frozen=True)
class InputConfig:
    source: str = "scan"  # "scan": sensor_msgs/LaserScan on `scan`; "depth": `depth/image` + `depth/camera_info`; "points": sensor_msgs/PointCloud2 on `depth/points`
    odometry: str = "tf"  # "tf": odom_frame -> base_frame at each scan's stamp (GMapping); "topic": nav_msgs/Odometry on `odom`
    tf_timeout: float = 0.2  # [s] (ROS time) wait for tf at a scan's stamp before warning and skipping the scan
    max_tilt: float = math.radians(10.0)  # [rad] warn when the sensor's z axis is further than this from vertical
    step_budget: float = 1.0  # [s] (wall) a scan step taking longer is logged with where its time went (0 = off)
    max_odometry_gap: float = 0.5  # [s] a scan between odometry samples further apart is skipped (not interpolated)
    odometry_turn_gain: float = 1.0  # every odometry increment's heading change times this ... (scripts/calibrate_odometry measures it)
    odometry_heading_drift: float = 0.0  # [rad/m] ... plus this per metre driven: wheel odometry's systematic heading error

    def __post_init__(self):
        if self.source not in INPUT_SOURCES:
            raise ValueError("input.source must be %s, not %r" % (" or ".join(INPUT_SOURCES), self.source))
        if self.odometry not in ("tf", "topic"):
            raise ValueError("input.odometry must be tf or topic, not %r" % self.odometry)
        if not self.max_odometry_gap > 0.0:
            raise ValueError("input.max_odometry_gap must be > 0, not %r" % self.max_odometry_gap)
        if not 0.5 <= self.odometry_turn_gain <= 2.0:
            raise ValueError("input.odometry_turn_gain must be in [0.5, 2], not %r" % self.odometry_turn_gain)
        if not abs(self.odometry_heading_drift) <= 0.1:
            raise ValueError("input.odometry_heading_drift must be in [-0.1, 0.1] rad/m, not %r" % self.odometry_heading_drift)


@dataclasses.dataclass(frozen=True)
class PointsConfig:
    angle_min: float = -0.5466981954942817  # [rad] first beam of a cloud's scan, from the camera's heading (left +); default: a depth image's from a 640 px Kinect (fx 525)
    angle_max: float = 0.5466981954942817  # [rad] last beam; points outside [angle_min, angle_max] are not used
    num_bins: int = 575  # beams from angle_min to angle_max (575: as depth/num_bins 0 gives that Kinect's images)


@dataclasses.dataclass(frozen=True)
class OutputConfig:
    path_max_poses: int = 20000  # poses kept for ~path and the trajectory files (bounded memory)
    path_publish_period: float = 1.0  # [s] ~path publishing period (0 disables)
    marker_publish_period: float = 0.5  # [s] ~markers publishing period (0 disables)
    map_file_prefix: str = "ekf_rgbd_slam_map"  # ~save_map default name, under map_dir
    map_dir: str = ""  # folder of ~save_map files and time-jump backups ("" = ROS_HOME, default ~/.ros)
    allow_absolute_paths: bool = False  # ~save_map may then write an absolute path anywhere the node can
    max_backups: int = 5  # time-jump backups kept in map_dir (the oldest are deleted; 0 = none written)

    def __post_init__(self):
        if self.max_backups < 0:
            raise ValueError("output.max_backups must be >= 0")
        if self.path_max_poses < 1:
            raise ValueError("output.path_max_poses must be >= 1")


MODES = ("mapping", "continue", "localization")


@dataclasses.dataclass(frozen=True)
class MapConfig:
    load_path: str = ""  # saved map to start from (mode continue / localization): the ~save_map prefix (PREFIX.slam.npz)
    initial_pose: typing.Tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m, m, rad] the robot on the loaded map at the first scan (until ~set_pose or /initialpose)
    initial_sigma_xy: float = 0.5  # [m] standard deviation of a given pose's x and y (initial_pose, ~set_pose, or /initialpose without covariance)
    initial_sigma_theta: float = 0.35  # [rad] ... and of its heading
    localized_sigma_xy: float = 0.05  # [m] continue: the robot is on the map when its position standard deviation (largest axis) is below this ...
    localized_sigma_theta: float = 0.02  # [rad] ... and its heading's below this ...
    localized_scans: int = 5  # ... for this many scans in a row; mapping resumes then (no new landmark before)
    lost_scans: int = 30  # localizing: the robot is lost (warning, then a global search) after this many scans in a row that had lines and matched none of the map's, or whose beams scored below lost_grid_score (0: off)
    lost_grid_score: float = 0.15  # [0-1] ... mean likelihood field of a scan's beam endpoints on the loaded grid at the estimate (0: off)
    lost_free_fraction: float = 0.3  # [0-1] continue while mapping: lost (the map held, then a global search) after lost_scans scans in a row with at least this fraction of beam endpoints on cells the map has free, 0.3 m or more from its walls (0: off)
    short_term_features: int = 0  # localization: up to this many short-term landmarks (lines not on the map, e.g. moved furniture) enter the filter and are tracked with the map's, but never enter the map or the saved file (0: off, the filter tracks on the map's lines only)
    short_term_seconds: float = 20.0  # [s] ... a short-term landmark is dropped this long after it was last matched ...
    short_term_distance: float = 3.0  # [m] ... or once the robot is this far from where it entered
    global_localization: bool = False  # start without a pose: find the robot on the map by a global search (initial_pose unused until ~set_pose)
    global_window_scans: int = 40  # global search: the last scans (linked by odometry) that a pose hypothesis must explain
    global_min_window: int = 10  # ... searched once the window holds this many scans ...
    global_search_every: int = 5  # ... and then every this many scans until it answers
    global_min_score: float = 0.8  # [0-1] ... answers when the best hypothesis's mean likelihood of the window's beams is at least this ...
    global_margin: float = 50.0  # [nats] ... and its log likelihood over the window's beams beats every distinct hypothesis's by this (else: ambiguous, keep driving)
    global_confirmations: int = 2  # ... in this many searches in a row whose answers agree through the odometry between them
    global_distinct_xy: float = 0.5  # [m] hypotheses farther apart than this (or global_distinct_theta) are distinct
    global_distinct_theta: float = 0.35  # [rad] ... or whose headings differ by more than this
    global_sigma_xy: float = 0.1  # [m] standard deviation of the pose the search hands to the filter ...
    global_sigma_theta: float = 0.05  # [rad] ... and of its heading

    def __post_init__(self):
        if min(self.initial_sigma_xy, self.initial_sigma_theta, self.localized_sigma_xy,
               self.localized_sigma_theta) <= 0.0:
            raise ValueError("map.initial_sigma_* and map.localized_sigma_* must be > 0")
        if self.short_term_features < 0 or min(self.short_term_seconds, self.short_term_distance) <= 0.0:
            raise ValueError("map.short_term_features must be >= 0, map.short_term_seconds and _distance > 0")
        if self.localized_scans < 1 or self.lost_scans < 0:
            raise ValueError("map.localized_scans must be >= 1 and map.lost_scans >= 0")
        if min(self.global_window_scans, self.global_min_window, self.global_search_every,
               self.global_confirmations) < 1 or (
                self.global_min_window > self.global_window_scans):
            raise ValueError("map.global_window_scans, _min_window (<= _window_scans), _search_every and "
                             "_confirmations must be >= 1")
        if min(self.global_distinct_xy, self.global_distinct_theta, self.global_sigma_xy,
               self.global_sigma_theta) <= 0.0 or min(self.global_min_score, self.global_margin,
                                                      self.lost_grid_score, self.lost_free_fraction) < 0.0:
            raise ValueError("map.global_distinct_*, _sigma_* must be > 0; global_min_score, global_margin, "
                             "lost_grid_score and lost_free_fraction >= 0")


@dataclasses.dataclass(frozen=True)
class SlamConfig:
    # --- slam_gmapping's names ---
    base_frame: str = "base_link"  # robot frame
    map_frame: str = "map"  # the map frame: `map` messages, map -> odom tf, ~pose, ~path
    odom_frame: str = "odom"  # odometry frame: odom_frame -> base_frame is read from tf
    map_update_interval: float = 5.0  # [s] publish `map` at most this often
    transform_publish_period: float = 0.05  # [s] map -> odom broadcast period; 0 disables
    tf_delay: float = -1.0  # [s] map -> odom is stamped now + tf_delay; < 0 means = transform_publish_period (GMapping)
    delta: float = 0.05  # [m] grid resolution
    xmin: float = -10.0  # [m] map extent before the first scan (GMapping: -100); then the data's bounding box
    ymin: float = -10.0  # [m]
    xmax: float = 10.0  # [m]
    ymax: float = 10.0  # [m]
    maxUrange: float = 0.0  # [m] usable range for the grid: longer beams clear free space up to it; 0 = maxRange
    maxRange: float = 0.0  # [m] readings beyond are no-returns; 0 = the scan's range_max
    occ_thresh: float = 0.25  # P(occupied) above which a cell is published 100
    linearUpdate: float = 0.1  # [m] integrate a scan into the grid after this much travel (GMapping: 1.0)
    angularUpdate: float = 0.1  # [rad] ... or this much rotation (GMapping: 0.5)
    temporalUpdate: float = -1.0  # [s] ... or this much time; < 0 off
    throttle_scans: int = 1  # process every n-th scan
    mode: str = "mapping"  # mapping: from scratch; continue: extend the map at map/load_path; localization: track the pose on it, map unchanged
    # --- our namespaces ---
    input: InputConfig = InputConfig()
    output: OutputConfig = OutputConfig()
    extractor: LineExtractorConfig = LineExtractorConfig()
    ekf: EkfConfig = EkfConfig()
    grid: GridParams = GridParams()
    depth: DepthToScanConfig = DepthToScanConfig()
    points: PointsConfig = PointsConfig()
    backend: BackendConfig = BackendConfig()
    map: MapConfig = MapConfig()

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError("mode must be one of %s, not %r" % (", ".join(MODES), self.mode))
        if self.mode != "mapping" and not self.map.load_path:
            raise ValueError("mode %s needs map/load_path (a map saved by ~save_map)" % self.mode)
        if self.mode == "continue" and not self.backend.enabled:
            raise ValueError("mode continue needs backend/enabled (the grid is re-rendered from the keyframes)")
        if self.throttle_scans < 1:
            raise ValueError("throttle_scans must be >= 1")
        if self.delta <= 0.0:
            raise ValueError("delta must be > 0")
        if not (self.xmin < self.xmax and self.ymin < self.ymax):
            raise ValueError("need xmin < xmax and ymin < ymax")

    @property
    def effective_tf_delay(self):
        return self.transform_publish_period if self.tf_delay < 0.0 else self.tf_delay

    def effective_range_max(self, scan_range_max):
        """maxRange, or the scan's own range_max when maxRange is 0 (GMapping's default)."""
        return min(scan_range_max, self.maxRange) if self.maxRange > 0.0 else scan_range_max

    def grid_config(self, scan_range_max):
        """The slam_core GridConfig; maxUrange defaults from the first scan, as in GMapping."""
        range_max = self.effective_range_max(scan_range_max)
        max_urange = min(self.maxUrange, range_max) if self.maxUrange > 0.0 else range_max
        return GridConfig(resolution=self.delta, xmin=self.xmin, ymin=self.ymin, xmax=self.xmax, ymax=self.ymax,
                          max_urange=max_urange, occ_thresh=self.occ_thresh, **typed_config.to_dict(self.grid))


def load_config(params=None, yaml_path=None):
    """SlamConfig from an optional YAML file overlaid by a params dict (e.g. rospy.get_param('~')).

    Returns (config, ignored) where ignored lists the GMapping parameter names given that do not apply.
    """
    data = {}
    if yaml_path:
        data = typed_config.to_dict(typed_config.load_yaml(SlamConfig, yaml_path))
    params = dict(params or {})
    ignored = sorted(k for k in params if k in GMAPPING_IGNORED)
    for key in ignored:
        params.pop(key)
    config = typed_config.from_dict(SlamConfig, typed_config.merge(data, params))
    check_cores(config)
    return config, ignored


# A level camera's optical frame (z forward, x right, y down) in the robot frame: checks `points` against the core.
LEVEL_OPTICAL_POSE = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def check_cores(config):
    """Build each core once, so that a value only the C++ side checks is a ConfigError naming its namespace."""
    from slam_core.depth import DepthToScan
    from slam_core.ekf import EkfSlam
    from slam_core.grid import OccupancyGrid
    from slam_core.lines import LineExtractor
    grid = config.grid_config(config.maxRange or 1.0)
    cells = math.ceil((grid.xmax - grid.xmin) / grid.resolution - 1e-6) * \
        math.ceil((grid.ymax - grid.ymin) / grid.resolution - 1e-6)
    if cells > grid.max_cells:
        raise typed_config.ConfigError("xmin/xmax/ymin/ymax at delta %g make %d cells, more than grid/max_cells = %d"
                                       % (grid.resolution, cells, grid.max_cells))
    # The grid probe gets a one-cell extent: the real one may be large (GMapping's default is 4000^2 cells).
    probe = dataclasses.replace(grid, xmin=0.0, ymin=0.0, xmax=grid.resolution, ymax=grid.resolution)
    p = config.points
    for namespace, build in (("ekf", lambda: EkfSlam(config.ekf)), ("extractor", lambda: LineExtractor(config.extractor)),
                             ("depth", lambda: DepthToScan(config.depth)), ("grid", lambda: OccupancyGrid(probe)),
                             ("points", lambda: DepthToScan(config.depth).from_points(
                                 np.zeros((0, 3)), LEVEL_OPTICAL_POSE, p.angle_min, p.angle_max, p.num_bins))):
        try:
            build()
        except ValueError as err:
            raise typed_config.ConfigError("%s: %s" % (namespace, err)) from None


def set_dotted(params, key, value):
    """params["a"]["b"] = value for key "a.b" (the nested form load_config takes); returns params."""
    node = params
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return params


def config_dir():
    """The shipped config folder (src/ekf_rgbd_slam/config, or share/ekf_rgbd_slam/config when installed)."""
    return package_path("config")
