"""The SLAM pipeline, ROS-free: one planar scan at a time -> EKF (predict, observe) -> keyframe back end -> grid.

The online node and the offline bag runner both drive this class, so they produce the same trajectory from the
same input. Frames: the EKF estimates the robot (base_frame) pose in map_frame; odometry poses are odom_frame ->
base_frame at each scan's stamp; the odometry increment between two scans is u = (-)o_{k-1} (+) o_k (robot frame).
map -> odom = (map -> base) (+) (odom -> base)^-1 (REP 105).

With the keyframe back end (config backend/enabled), each keyframe is bundle-adjusted (slam_core.backend) and the
filter continues from the result; the grid then holds the keyframes' scans and is re-rendered at their optimized
poses whenever an optimization moves them. With background=False the solve and the render run in the calling
thread at each keyframe (deterministic). The node passes background=True: they run on a worker thread with the GIL
released, and their results are taken at the next step (a solve still running then is left to finish; the next
keyframe's solve waits for it). The offline runner uses background=False.

Modes (config `mode`, the map from `map/load_path`, see mapfile.py): `mapping` starts from scratch; `continue`
loads a saved map and keeps mapping into it, after first localizing on it (below) until the pose's standard
deviations are below `map/localized_sigma_xy` / `_theta` for `map/localized_scans` scans in a row, so that no
landmark is added before the robot is found on the map (a pose given with a small covariance, e.g. where the
last session ended, is found at once); the back end then starts a new session (its first keyframe only loosely linked to the
saved ones). `localization` tracks the pose on the loaded map and never changes it: the filter's features are
put back to the loaded ones after every scan, with the pose-map cross-covariance zero (EkfSlam.restore_map), so
each update is the pose-only EKF update in which the map's own covariance enters the innovation covariance
S = H_x P_xx H_x^T + H_m P_mm H_m^T + R (the map as a known, uncertain, fixed input, as a map for AMCL is;
correlations the pose builds up with the map over scans are not kept). No line is added (ekf max_features = the
map's, merging and pruning off), no keyframe, no grid update: the published grid is the saved one. The pose on
the map comes from `map/initial_pose`, or from set_pose() (the node's ~set_pose and /initialpose),
or with `map/global_localization` from a global search (global_search.py) over the last scans,
repeated while driving until it answers unambiguously. While localizing, map/lost_scans scans in a
row that match no line of the map or whose beams miss the grid's walls (map/lost_grid_score) mean
the robot is lost (a kidnap): a warning, then the global search again while the filter goes on
tracking, with the tracked pose as one of its hypotheses (an answer there ends the search; any
other answer is handed to the filter).
"""

import collections
import dataclasses
import math
import threading
import time

import numpy as np

from slam_core import backend as kf_backend
from slam_core.ekf import EkfSlam, ViewCone
from slam_core.geometry import between, compose, inverse
from slam_core.grid import OccupancyGrid
from slam_core.lines import LineExtractor, LineSet

from ekf_rgbd_slam import global_search, mapfile
from ekf_rgbd_slam.odometry_calibration import corrected_increment
from ekf_rgbd_slam.ratelimit import cause_of


class ScanInput(collections.namedtuple("ScanInput", "stamp ranges angle_min angle_increment range_min range_max")):
    """One planar scan: stamp [s], ranges [m] (NaN/inf = no return), beam i at angle_min + i * angle_increment."""


class SensorMount(collections.namedtuple("SensorMount", "x y theta upside_down")):
    """The scan frame's pose in base_frame ([m], [m], [rad]); upside_down when its z axis points down."""


IDENTITY_MOUNT = SensorMount(0.0, 0.0, 0.0, False)
NO_LINES = LineSet(
    np.zeros(0),
    np.zeros(0),
    np.zeros((0, 2, 2)),
    np.zeros((0, 2, 2)),
    np.zeros(0, dtype=int),
    np.zeros(0),
    np.zeros((0, 2), dtype=int),
)


class StepResult(collections.namedtuple("StepResult", "status pose lines observation grid_updated seconds")):
    """What one process_scan call did. status: 'processed', 'throttled', 'out_of_order', 'time_jump'."""


_PendingStep = collections.namedtuple("_PendingStep", "scan mount pose lines increment grid_due seconds")


class BackendWorker:
    """One background task at a time (a bundle solve or a grid render): the C++ releases the GIL."""

    def __init__(self):
        self.thread = None
        self.kind = None
        self.output = None
        self.error = None

    @property
    def busy(self):
        return self.thread is not None and self.thread.is_alive()

    @property
    def done(self):
        return self.thread is not None and not self.thread.is_alive()

    def start(self, kind, fn, *args):
        def run():
            try:
                self.output = fn(*args)
            except Exception as err:  # handed to the pipeline's thread, which reports it
                self.error = err

        self.kind, self.output, self.error = kind, None, None
        self.thread = threading.Thread(target=run, name="ekf_rgbd_slam_backend", daemon=True)
        self.thread.start()

    def take(self):
        """(kind, output, error) of a finished task, once."""
        self.thread.join()
        out = (self.kind, self.output, self.error)
        self.thread, self.kind, self.output, self.error = None, None, None, None
        return out

    def wait(self):
        if self.thread is not None:
            self.thread.join()


def _timed(fn, *args):
    """(fn(*args), its wall time [s])."""
    t0 = time.perf_counter()
    return fn(*args), time.perf_counter() - t0


class SlamPipeline:
    """EKF line SLAM + occupancy grid over a stream of (scan, odometry pose, sensor mount)."""

    # A scan older than the previous one by more than this is a restart (bag loop), not jitter.
    TIME_JUMP_BACK = 1.0  # [s]
    BEAM_STEP = 4  # every n-th beam's endpoint: the global search's window and the lost check

    def __init__(self, config, notice=None, background=False):
        """notice(key, message): told when a scan is only partly used (grid growth refused, map full, lines
        refused). background: the back end's solves and renders on a worker thread, their results taken when they
        are done (True: the node; False: in this thread, deterministic)."""
        if background not in (False, True):
            raise ValueError("background: False or True, not %r" % (background,))
        self.config = config
        self.notice = notice or (lambda key, message: None)
        self.extractor = LineExtractor(config.extractor)
        self.background = background
        self.worker = BackendWorker() if background is True else None
        # input/odometry_turn_gain, _heading_drift: the odometry's heading corrected before the predict (and so in
        # the back end's odometry factors too)
        self.odometry_corrected = (config.input.odometry_turn_gain, config.input.odometry_heading_drift) != (1.0, 0.0)
        # The loaded map (modes continue / localization): read and checked once; reset() starts from it again.
        self.saved_map = mapfile.load(config.map.load_path) if config.mode != "mapping" else None
        self.reset()

    # -- state ---------------------------------------------------------------------------------------------------
    def reset(self):
        """Forget everything: a fresh filter at the map origin and an empty grid."""
        if self.worker is not None:
            self.worker.wait()
            self.worker = BackendWorker()
        self.slam = EkfSlam(self.config.ekf)
        self.grid = None  # made at the first scan, when maxUrange is known
        self.max_urange = None  # [m]
        self.last_stamp = None
        self.last_odom = None
        self.last_grid_odom = None
        self.last_grid_stamp = None
        self.scan_count = 0
        self.processed_count = 0
        self.map_to_odom = np.zeros(3)
        self.trajectory = collections.deque(maxlen=self.config.output.path_max_poses)  # (stamp, x, y, theta)
        self.odometry = collections.deque(maxlen=self.config.output.path_max_poses)
        self.step_seconds = collections.deque(maxlen=1000)
        self.pending_step = None  # _PendingStep of a deferred process_scan
        self.grid_growth_refused = 0  # scans that left the grid when it could not grow (grid/max_cells)
        self.lines_refused_max_features = 0  # lines not added because the map was full (ekf/max_features)
        self.lines_refused_max_tentative = 0  # new lines not tracked because the tentative list was full
        self.poses_dropped_path_max = 0  # oldest poses dropped from trajectory/odometry (output/path_max_poses)
        self.features_deactivated = 0  # features that left the filter for its dormant store (active window)
        self.features_reactivated = 0  # dormant features that re-entered it
        self.backend = (
            kf_backend.KeyframeBackend(self.config.backend, self.config.ekf) if self.config.backend.enabled else None
        )
        self.backend_events = collections.deque(maxlen=100)  # (stamp, what) of loop closures, for logs
        self.closure_stamps = []  # [s] scan stamps at which a kept loop closure corrected the filter
        self.backend_seconds = 0.0
        self.render_seconds = 0.0
        self.renders = 0
        self.backend_errors = collections.deque(maxlen=100)  # messages of failed solves/renders, for logs
        self.render_due = False
        self.closure = None  # a loop closure being checked in the background: [accepted result, solve without]
        self.mode_events = collections.deque(maxlen=100)  # (stamp, what): localized, pose set, for logs
        self.map_reference = None  # localizing: the filter's features are put back to these after every scan
        self.fixed_occupancy = None  # localization: the saved grid, published as it is
        self.localized_count = 0  # continue: scans in a row on the map
        self.unmatched_count = 0  # localizing: scans in a row whose lines matched nothing on the map
        self.lost_count = 0  # times the robot was reported lost
        c = self.config.map
        self.pose_request = None  # (pose, covariance) the filter takes at the next scan
        self.map_search = None  # localizing: the GlobalSearch on the loaded map
        self.suspect_grid = None  # continue while mapping: the grid before the scans that contradict the map
        self.short_term = {}  # localization: short-term landmark id -> [entered at (x, y), last matched stamp]
        self.short_term_dropped = 0  # ... how many expired
        self.short_term_entered = 0  # ... how many entered
        self.short_term_matches = 0  # ... scan lines matched to them
        # localizing: the last scans, for the global search
        self.window = global_search.ScanWindow(c.global_window_scans)
        self.searching = False  # localizing: no pose on the map; the global search runs
        self.tracking_while_searching = False  # ... after a loss: the filter goes on matching
        self.scans_since_search = 0
        self.search_candidate = None  # (pose, odometry pose, answers in a row agreeing with it)
        self.searches = 0
        self.search_seconds = 0.0
        self.last_search = None  # the latest SearchResult
        # background: the search on its own thread (the scan step only starts it and takes its result); a result
        # of an older search generation (set_pose, a new loss, reset since it started) is dropped
        self.search_worker = BackendWorker() if self.background else None
        self.search_generation = 0
        if self.saved_map is not None:
            self._start_from(self.saved_map)
            if c.global_localization:
                self.searching = True
            else:
                self.pose_request = (np.asarray(c.initial_pose, dtype=float), self._pose_covariance(None))

    def _pose_covariance(self, covariance):
        """A given pose's covariance, or map/initial_sigma_* when none is given."""
        if covariance is not None:
            return np.asarray(covariance, dtype=float).reshape(3, 3)
        c = self.config.map
        return np.diag([c.initial_sigma_xy**2, c.initial_sigma_xy**2, c.initial_sigma_theta**2])

    def _start_from(self, saved):
        """The filter, keyframe store and grid of a loaded map (everything built before anything is replaced, so a
        map that does not fit leaves the pipeline as it was); then the localizing filter."""
        try:
            slam = EkfSlam(self.config.ekf)
            slam.set_snapshot(saved.ekf)
            backend = None
            if self.backend is not None and saved.backend is not None:
                backend = kf_backend.KeyframeBackend(self.config.backend, self.config.ekf)
                backend.import_state(saved.backend)
            elif self.config.mode == "continue":
                raise ValueError("it has no keyframe store (saved without the back end): continue needs one")
            localizer = EkfSlam(self.localization_ekf_config(slam.num_features))
            localizer.set_snapshot(saved.ekf)
            grid = None
            if self.config.mode == "continue":
                grid = kf_backend.render(saved.grid_config, backend.render_job())[0]
        except (ValueError, RuntimeError) as err:
            raise mapfile.MapFileError("%s: does not load: %s" % (saved.path, err)) from None
        self.backend = backend if self.backend is not None else None
        self.grid = grid
        self.max_urange = saved.grid_config.max_urange
        self.slam = localizer
        self.map_reference = localizer.map_reference()
        self.map_search = global_search.GlobalSearch.from_saved(self.config.map, localizer.features(), saved.occupancy)
        if self.config.mode == "localization":
            self.fixed_occupancy = saved.occupancy

    def localization_ekf_config(self, num_features):
        """The filter's config while localizing: no line can be added (max_features = the map's), no merging,
        no pruning, no active window (restore_map puts back every feature); the rest as
        configured."""
        if self.short_term_enabled:
            num_features += self.config.map.short_term_features
        return dataclasses.replace(
            self.config.ekf, max_features=num_features, merge_enabled=False, prune_miss_limit=0, window_radius=0.0
        )

    @property
    def short_term_enabled(self):
        """Localization mode with a short-term window of landmarks (map/short_term_features)."""
        return self.config.mode == "localization" and self.config.map.short_term_features > 0

    @property
    def localizing(self):
        """The map is held fixed (localization mode, or continue before the robot is found on the map)."""
        return self.map_reference is not None

    def set_pose(self, pose, covariance=None):
        """The robot is at pose (map frame) with this 3x3 covariance (None: map/initial_sigma_*), taken at the
        next scan; in continue mode the map is held fixed again until the robot is found on it."""
        pose = np.asarray(pose, dtype=float).reshape(3)
        covariance = self._pose_covariance(covariance)
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(covariance))):
            raise ValueError("set_pose: pose and covariance must be finite")
        eig = np.linalg.eigvalsh(0.5 * (covariance + covariance.T))
        if eig[0] <= 0.0 or not np.allclose(covariance, covariance.T, atol=1e-12):
            raise ValueError("set_pose: covariance must be symmetric positive definite (eigenvalues %s)" % eig)
        self.pose_request = (pose, covariance)
        self.searching = False
        self.search_generation += 1  # a search still running answers for a pose that is no longer asked

    @property
    def pose(self):
        return np.asarray(self.slam.pose)

    @property
    def has_map(self):
        return self.grid is not None

    # -- the step ------------------------------------------------------------------------------------------------
    def process_scan(self, scan, odom_pose, mount=IDENTITY_MOUNT, defer=False):
        """Process one scan given the odometry pose (odom -> base at scan.stamp) and the sensor mount.

        defer: return as soon as the pose estimate is known (predict, line extraction, association and the EKF's
        mean update), with observation None; finish_step() then does the rest (the EKF's covariance update, merging,
        pruning, new features, the grid) and returns the complete result. The node publishes the estimate in
        between. Any other call that needs the map finishes a deferred step first."""
        self.finish_step()
        odom_pose = np.asarray(odom_pose, dtype=float)
        if not np.all(np.isfinite(odom_pose)):
            raise ValueError("odometry pose is not finite: %s" % (odom_pose,))
        if self.last_stamp is not None:
            if scan.stamp < self.last_stamp - self.TIME_JUMP_BACK:
                # The caller saves what it wants, then calls reset() and feeds the scan again.
                return StepResult("time_jump", self.pose, None, None, False, 0.0)
            if scan.stamp <= self.last_stamp:
                return StepResult("out_of_order", self.pose, None, None, False, 0.0)
        self.scan_count += 1
        if (self.scan_count - 1) % self.config.throttle_scans:
            return StepResult("throttled", self.pose, None, None, False, 0.0)
        t0 = time.perf_counter()
        range_max = self.config.effective_range_max(scan.range_max)
        if range_max != scan.range_max:
            scan = scan._replace(range_max=range_max)
        # Before any state change: a scan the extractor refuses (bad geometry) changes nothing.
        lines = self.extractor.extract(
            scan.ranges,
            scan.angle_min,
            scan.angle_increment,
            scan.range_min,
            scan.range_max,
            sensor_pose=(mount.x, mount.y, mount.theta),
            upside_down=mount.upside_down,
        )
        grid_config = self.config.grid_config(scan.range_max) if self.grid is None else None
        # ... and so does a view cone the filter refuses (e.g. a one-beam scan: no field of view): refused before
        # the predict, so the odometry since the last used scan goes into the next scan's increment.
        # (localization: no grid of our own, the loaded occupancy is published; the view still needs max_urange)
        view = self._view_cone(scan, mount, self.max_urange if grid_config is None else grid_config.max_urange)
        EkfSlam.check_view(view)
        if grid_config is not None and self.fixed_occupancy is not None:
            self.max_urange = grid_config.max_urange
        elif grid_config is not None:
            self.grid = OccupancyGrid(grid_config)
            self.max_urange = grid_config.max_urange
        increment = None
        if self.last_odom is None:
            if self.saved_map is None and self.pose_request is None:
                # Start the map at the first odometry pose (as GMapping does): map -> odom is identity until
                # corrected.
                self.slam.reset(pose=odom_pose)
        else:
            increment = between(self.last_odom, odom_pose)
            if self.odometry_corrected:
                increment = corrected_increment(
                    increment, self.config.input.odometry_turn_gain, self.config.input.odometry_heading_drift
                )
            try:
                self.slam.predict(increment)
            except ValueError as err:
                # An absurd jump (odometry reset or glitch): drop this scan and re-anchor, so that the next scan's
                # increment starts from here instead of every later scan being refused too.
                self.last_odom, self.last_stamp = odom_pose, scan.stamp
                raise ValueError(
                    "odometry jumped by (%.3g m, %.3g m, %.3g rad) since the previous scan: %s; scan "
                    "dropped, odometry re-anchored" % (increment[0], increment[1], increment[2], err)
                )
        self.last_odom = odom_pose
        self.last_stamp = scan.stamp
        if self.map_search is not None:  # (continue mode keeps it after the robot was found: the kidnap check)
            self.window.add(
                odom_pose,
                lines.rho,
                lines.alpha,
                lines.endpoints,
                global_search.beam_points(
                    scan.ranges,
                    scan.angle_min,
                    scan.angle_increment,
                    scan.range_min,
                    scan.range_max,
                    mount,
                    self.BEAM_STEP,
                ),
            )
            if self.searching:
                self._search(scan.stamp)
        if self.searching and not self.tracking_while_searching:
            lines, view = NO_LINES, None  # no pose on the map to match them from
        if self.pose_request is not None:
            pose, covariance = self.pose_request
            self.pose_request = None
            if self.config.mode == "continue" and not self.localizing:
                self._hold_map()
            if self.saved_map is None and self.processed_count == 0:
                self.slam.reset(pose=pose)
            if self.short_term_enabled and self.short_term:
                # seen from the pose that was wrong: gone with it
                self.slam.restore_map_keep_short_term(self.map_reference, list(self.short_term))
                self.short_term_dropped += len(self.short_term)
                self.short_term.clear()
            self.slam.set_pose(pose, covariance)
            self.localized_count = 0
            self.mode_events.append((scan.stamp, "pose set to (%.3f, %.3f, %.3f)" % tuple(pose)))

        floored, prior = self.slam.num_noise_floor_updates, self.slam.pose_covariance  # (for the notice below)
        try:
            self.slam.observe_begin(lines, view=view)
        except ValueError as err:
            if not str(err).startswith("observe: line "):
                raise
            # The motion is good, the lines are not (e.g. a covariance the filter cannot hold): keep the one, drop
            # the others; no view either, or every visible feature would count as missed.
            self.notice(
                "lines_refused: " + cause_of(err),
                "scan at %.3f: its %d lines are not used: %s" % (scan.stamp, len(lines), err),
            )
            lines = NO_LINES
            self.slam.observe_begin(lines)
        if self.slam.num_noise_floor_updates > floored:
            self.notice(
                "ekf_noise_floor",
                "scan at %.3f: the pose's variance (%.3g m^2, %.3g rad^2) is too wide for double precision to update "
                "with its lines; the update was weakened (a noise floor), %d times so far: odometry far off?"
                % (scan.stamp, max(prior[0, 0], prior[1, 1]), prior[2, 2], self.slam.num_noise_floor_updates),
            )
        # The trajectory holds what the node publishes: the pose after this scan's matches. A merge in finish_step
        # moves the pose a little more; the next scan's pose carries that.
        pose = self.pose
        if not self.searching:  # searching: map -> odom held (identity before the robot was ever found)
            self.map_to_odom = compose(pose, inverse(odom_pose))
        # With the back end the grid holds the keyframes' scans (decided in finish_step), so that it can be
        # re-rendered at their optimized poses.
        grid_due = self.backend is None and not self.localizing and self._grid_due(scan.stamp, odom_pose)
        if grid_due:
            self.last_grid_odom, self.last_grid_stamp = odom_pose, scan.stamp
        if len(self.trajectory) == self.trajectory.maxlen:
            self.poses_dropped_path_max += 1
            self.notice(
                "path_max_poses",
                "output/path_max_poses = %d reached: ~path and the estimate's trajectory "
                "keep the newest poses (%d dropped so far%s)"
                % (
                    self.trajectory.maxlen,
                    self.poses_dropped_path_max,
                    "; the back end's trajectory_optimized.tum has every scan" if self.backend else "",
                ),
            )
        self.trajectory.append((scan.stamp, pose[0], pose[1], pose[2]))
        self.odometry.append((scan.stamp, odom_pose[0], odom_pose[1], odom_pose[2]))
        self.processed_count += 1
        seconds = time.perf_counter() - t0
        self.pending_step = _PendingStep(scan, mount, pose, lines, increment, grid_due, seconds)
        if defer:
            return StepResult("processed", pose, lines, None, grid_due, seconds)
        return self.finish_step()

    def finish_step(self):
        """Complete a deferred process_scan: the StepResult with its observation, seconds covering both halves;
        None when nothing is pending."""
        step = self.pending_step
        if step is None:
            return None
        self.pending_step = None
        t0 = time.perf_counter()
        observation = self.slam.observe_end()
        if self.worker is not None:
            self.collect_background()
        grid_due, grid_pose = step.grid_due, step.pose
        if not self.localizing and self.config.mode == "continue" and self.map_search is not None:
            self._check_lost_while_mapping(step)  # lost: the map is held from this scan on (localizing)
        if self.localizing:
            if self.short_term_enabled:
                self._restore_keeping_short_term(step, observation)
            else:
                self.slam.restore_map(self.map_reference)
            grid_due = False
            if self.tracking_while_searching or not self.searching:
                self._check_lost(step, observation)
            if self.config.mode == "continue":
                c = self.config.map
                pose_covariance = self.slam.pose_covariance
                on_map = not self.searching and (
                    np.linalg.eigvalsh(pose_covariance[:2, :2])[-1] <= c.localized_sigma_xy**2
                    and pose_covariance[2, 2] <= c.localized_sigma_theta**2
                )
                self.localized_count = self.localized_count + 1 if on_map else 0
                if self.localized_count >= self.config.map.localized_scans:
                    self._resume_mapping(step.scan.stamp)
        elif self.backend is not None:
            scan, mount = step.scan, step.mount
            grid_due = self.backend.add_scan(
                scan.stamp,
                step.increment,
                self.slam,
                step.lines,
                observation,
                scan.ranges,
                scan.angle_min,
                scan.angle_increment,
                scan.range_min,
                scan.range_max,
                (mount.x, mount.y, mount.theta),
                mount.upside_down,
            )
            if not grid_due and self.backend.num_keyframes >= self.config.backend.max_keyframes:
                self.notice(
                    "backend_max_keyframes",
                    "the keyframe store holds backend/max_keyframes = %d keyframes: "
                    "no keyframe is added (scans keep their poses through the last one, the grid no longer "
                    "grows)" % self.config.backend.max_keyframes,
                )
            if grid_due and self.optimize():
                grid_due = False  # the re-render included this keyframe
            if grid_due:
                grid_pose = self.backend.keyframe_poses()[-1, 1:]
        if grid_due:
            self._integrate(step, grid_pose)
        if not self.localizing:
            self._check_caps(observation)
        self.features_deactivated += observation.num_deactivated
        self.features_reactivated += observation.num_reactivated
        seconds = step.seconds + time.perf_counter() - t0
        self.step_seconds.append(seconds)
        return StepResult("processed", step.pose, step.lines, observation, step.grid_due or grid_due, seconds)

    # -- modes ---------------------------------------------------------------------------------------------------
    def _restore_keeping_short_term(self, step, observation):
        """Localization with map/short_term_features: the map's lines back to the loaded ones (as restore_map), the
        short-term landmarks (lines that entered since) kept, except those unmatched for map/short_term_seconds or
        entered more than map/short_term_distance from the robot, which are dropped."""
        c = self.config.map
        stamp, xy = step.scan.stamp, step.pose[:2]
        for feature_id in observation.promoted_ids.tolist():
            self.short_term[feature_id] = [xy.copy(), stamp]
            self.short_term_entered += 1
        for feature_id in observation.matched_feature_ids.tolist():
            if feature_id in self.short_term:
                self.short_term[feature_id][1] = stamp
                self.short_term_matches += 1
        drop = [
            feature_id
            for feature_id, (entered, last) in self.short_term.items()
            if stamp - last > c.short_term_seconds or math.hypot(*(xy - entered)) > c.short_term_distance
        ]
        self.slam.restore_map_keep_short_term(self.map_reference, drop)
        for feature_id in drop:
            del self.short_term[feature_id]
        self.short_term_dropped += len(drop)

    def map_snapshot(self):
        """The filter's snapshot as the map to save: in localization with short-term landmarks, without them and
        without tentative lines (the loaded map's features, the current pose)."""
        snapshot = self.slam.get_snapshot()
        if not (self.short_term_enabled and self.localizing):
            return snapshot
        clean = EkfSlam(self.localization_ekf_config(len(self.map_reference.feature_ids)))
        clean.set_snapshot(snapshot)
        clean.restore_map_keep_short_term(self.map_reference, list(self.short_term))
        clean.restore_map(self.map_reference)
        return clean.get_snapshot()

    def _hold_map(self, occupancy=None):
        """Continue mode after set_pose (or a loss): the map fixed until the robot is found on it again; the
        loss check and the global search on occupancy (data, info), by default the grid as it is now."""
        self.finish_background()
        num_features = self.slam.num_features + self.slam.num_dormant
        localizer = EkfSlam(self.localization_ekf_config(num_features))
        localizer.set_snapshot(self.slam.get_snapshot())
        self.slam = localizer
        self.map_reference = localizer.map_reference()
        # the map as it is now (the session's lines and grid), for the loss check and the search
        self.map_search = global_search.GlobalSearch.from_saved(
            self.config.map,
            localizer.features(),
            occupancy if occupancy is not None else (self.grid.to_ros_data(), self.grid.info),
        )

    def _check_lost(self, step, observation):
        """Localizing: map/lost_scans scans in a row that had lines and matched none to the map, or
        whose beam endpoints at the estimate score below map/lost_grid_score on the grid -> one
        warning (and a mode event) per loss, then the global search while the filter goes on
        tracking: the tracked pose is one of the search's hypotheses, so an answer at it ends the
        search (back on the map after a stretch the map does not cover) and any other must beat
        it."""
        c = self.config.map
        if c.lost_scans == 0:
            return
        no_match = len(step.lines) > 0 and len(observation.matched_lines) == 0
        points = self.window.scans[-1][4] if len(self.window) else np.zeros((0, 2))
        off_walls = (
            c.lost_grid_score > 0.0
            and len(points) > 0
            and self.map_search.score_poses(step.pose, points)[0] < c.lost_grid_score
        )
        if not (no_match or off_walls):
            if not (len(step.lines) or len(points)):
                return  # nothing seen: no evidence either way
            self.unmatched_count = 0
            return
        if self.searching:
            return
        self.unmatched_count += 1
        if self.unmatched_count == c.lost_scans:
            sigma = np.sqrt(np.diag(self.slam.pose_covariance))
            what = (
                "lost: %d scans in a row did not match the map (no line matched, or beams off "
                "its walls: map/lost_grid_score) at pose (%.2f, %.2f, %.2f), sigma %.2f m, "
                "%.2f rad; searching the map globally (or give the pose with ~set_pose or "
                "/initialpose)"
                % (c.lost_scans, step.pose[0], step.pose[1], step.pose[2], max(sigma[0], sigma[1]), sigma[2])
            )
            self._lost(step, what)

    def _lost(self, step, what, hold=False):
        """One loss: a warning and a mode event, (hold: the map held, on the grid from before the suspect scans),
        the window cut to the scans since the kidnap (they agree with each other), and the global search."""
        self.lost_count += 1
        self.mode_events.append((step.scan.stamp, what))
        self.notice("lost", "scan at %.3f: %s" % (step.scan.stamp, what))
        if hold:
            self._hold_map(self.suspect_grid)
        self.window.keep_last(self.config.map.lost_scans)
        self.searching = self.tracking_while_searching = True
        self.scans_since_search = 0
        self.search_candidate = None
        self.search_generation += 1
        self.unmatched_count = 0

    def _check_lost_while_mapping(self, step):
        """Continue mode while mapping: map/lost_scans scans in a row whose beam endpoints at the estimate
        fall on cells the map had free and far from its walls (map/lost_free_fraction of them, on the grid of
        the last time the map was held: the loaded one, or the one of the last loss or set_pose) mean the robot was carried off (a kidnap): mapping there would draw the walls it
        sees where the map knows free space. Then one warning, the map held (no landmark, keyframe or grid
        update) and the global search, as after a loss in localization mode; mapping resumes once the robot
        is on the map again. New ground (unknown cells) is no evidence either way."""
        c = self.config.map
        if c.lost_scans == 0 or c.lost_free_fraction <= 0.0 or not len(self.window):
            return
        points = self.window.scans[-1][4]
        if len(points) < global_search.MIN_EVIDENCE_POINTS:
            return  # nothing seen: no evidence either way
        fraction = self.map_search.contradicted_fraction(step.pose, points)
        if fraction < c.lost_free_fraction:
            self.unmatched_count = 0
            return
        self.unmatched_count += 1
        if self.unmatched_count == 1:
            # The grid before this stretch: after a kidnap the scans since are mapped at the wrong pose, and a
            # search on a grid with them would confirm that pose.
            self.suspect_grid = (self.grid.to_ros_data(), self.grid.info)
        if self.unmatched_count < c.lost_scans:
            return
        what = (
            "lost while mapping: %d scans in a row saw walls where the map is free (%.0f %% of the beams at the "
            "last) at pose (%.2f, %.2f, %.2f); the map is held (no new landmarks) and searched globally (or give "
            "the pose with ~set_pose or /initialpose); mapping resumes once the robot is on the map"
            % (c.lost_scans, 100.0 * fraction, step.pose[0], step.pose[1], step.pose[2])
        )
        self._lost(step, what, hold=True)
        self.localized_count = 0

    def _search(self, stamp):
        """Searching: every map/global_search_every scans once the window holds map/global_min_window,
        the global search. Offline (background=False) it runs in this step and its answer is the pose
        the filter takes at this scan (deterministic). The node (background=True) starts it on the
        search worker with a copy of the window and takes its result at the first scan that finds it
        finished, carried to that scan by the odometry since the scan it searched for; no new search
        starts while one runs."""
        c = self.config.map
        worker = self.search_worker
        self.scans_since_search += 1
        if worker is not None and worker.thread is not None:
            if worker.busy:
                return
            (generation, odom_at), output, error = worker.take()
            if error is not None:
                self.notice("search_failed", "scan at %.3f: the global search failed: %s" % (stamp, error))
            elif generation == self.search_generation:
                result, seconds = output
                self.search_seconds += seconds
                self._take_search(result, odom_at, stamp)
            if not self.searching:
                return
        if len(self.window) < c.global_min_window or self.scans_since_search < c.global_search_every:
            return
        self.scans_since_search = 0
        tracked = self.pose if self.tracking_while_searching else None
        if worker is not None:
            worker.start(
                (self.search_generation, self.last_odom), _timed, self.map_search.search, self.window.copy(), tracked
            )
            return
        result, seconds = _timed(self.map_search.search, self.window, tracked)
        self.search_seconds += seconds
        self._take_search(result, self.last_odom, stamp)

    def _take_search(self, result, odom_at, stamp):
        """A search's SearchResult for the scan at odometry pose odom_at, taken at the current scan."""
        c = self.config.map
        self.searches += 1
        self.last_search = result
        if result.pose is None:
            self.search_candidate = None
            return
        pose = compose(result.pose, between(odom_at, self.last_odom))  # carried to this scan (offline: itself)
        pose[2] = math.atan2(math.sin(pose[2]), math.cos(pose[2]))
        # Confirmed by map/global_confirmations answers in a row that agree through the odometry.
        confirmed = global_search.agrees(self.search_candidate, pose, self.last_odom, c)
        self.search_candidate = (pose, self.last_odom, confirmed[1])
        if confirmed[1] < c.global_confirmations:
            return
        self.searching = False
        if self.tracking_while_searching and global_search.near(self.pose, pose, c):
            self.mode_events.append(
                (
                    stamp,
                    "back on the map: the global search agrees with the " "tracked pose (score %.2f)" % result.score,
                )
            )
            return
        self.pose_request = (pose, np.diag([c.global_sigma_xy**2, c.global_sigma_xy**2, c.global_sigma_theta**2]))
        what = (
            "found on the map by the global search: (%.3f, %.3f, %.3f), score %.2f (log "
            "likelihood %.1f above the next) over %d scans, %d hypotheses, search %d"
            % (
                pose[0],
                pose[1],
                pose[2],
                result.score,
                result.evidence,
                result.window_scans,
                result.hypotheses,
                self.searches,
            )
        )
        self.mode_events.append((stamp, what))

    def _resume_mapping(self, stamp):
        """Continue mode: the robot is on the map; the mapping filter from here, a new back end session."""
        slam = EkfSlam(self.config.ekf)
        slam.set_snapshot(self.slam.get_snapshot())
        self.slam = slam
        self.map_reference = None
        self.searching = False
        self.backend.start_session()
        sigma = np.sqrt(np.diag(self.slam.pose_covariance))
        self.mode_events.append(
            (
                stamp,
                "on the map (pose sigma %.3f m, %.3f m, %.4f rad for %d scans): mapping "
                "continues" % (sigma[0], sigma[1], sigma[2], self.localized_count),
            )
        )

    def finish_background(self):
        """Wait for the worker's tasks (a loop closure check included) and take their results."""
        while self.worker is not None and self.worker.thread is not None:
            self.worker.wait()
            self.collect_background()

    def map_arrays(self):
        """The arrays of the saved map (mapfile.py) of everything now; None before the first scan."""
        self.finish_step()
        self.finish_background()
        occupancy = self.occupancy()
        if occupancy is None:
            return None
        if self.backend is not None and self.backend.closure_pending:
            raise ValueError("a loop closure is being checked; save again in a moment")
        grid_config = self.grid.config if self.grid is not None else self.saved_map.grid_config
        return mapfile.map_arrays(
            self.map_snapshot(),
            self.config.ekf,
            self.backend.export_state() if self.backend is not None else None,
            grid_config,
            occupancy,
        )

    # -- the back end ----------------------------------------------------------------------------------------------
    def optimize(self, global_=False):
        """Bundle-adjust (loop detection; a global solve when asked or due), let the filter continue from the
        result, and re-render the grid when keyframes moved. In the background: hands the solve to the worker and
        returns False. Returns True when the grid was re-rendered here."""
        if self.backend is None or self.backend.num_keyframes == 0:
            return False
        if self.worker is not None:
            if not self.worker.busy:
                self.collect_background()
            # (a result just taken may have started a closure check, a global solve or a render: this keyframe
            # then has no solve of its own)
            if not self.worker.busy:
                self.worker.start("solve", kf_backend.solve, self.backend.make_job(global_ or self.backend.global_due))
            return False
        t0 = time.perf_counter()
        job = self.backend.make_job(global_ or self.backend.global_due)
        return self._continue_solve(kf_backend.solve(job), t0)

    def _continue_solve(self, result, t0):
        """optimize() after its solve: a closure check (two global solves) or the write-back; the re-render."""
        if result.loop.accepted:
            # A closure is kept only if the global solve with it is consistent with the one without it.
            before = kf_backend.solve(self._closure_job(without=result.loop))
            self.backend.apply(result)
            after = kf_backend.solve(self._closure_job())
            if self.backend.split_for_closure(after):  # closure_split: checked on the store with the run split off
                after = kf_backend.solve(self._closure_job())
            rerender = self._finish_closure(result, before, after)
        else:
            rerender = self._apply_solve(result)
        self.backend_seconds += time.perf_counter() - t0
        if rerender:
            self.rerender()
        return rerender

    def _closure_job(self, without=None):
        """A closure check's global solve: without the closure (`without`: its loop; with the marginals of its
        keyframe and anchor, for closure_mahalanobis), with it, after a split. backend/closure_max_iterations; with the
        closure and backend/marginal_feedback, with the marginals correct_filter gives the filter."""
        marginals = self.slam.features().ids if without is None and self.config.backend.marginal_feedback else None
        keyframes = () if without is None else (without.keyframe, without.anchor_keyframe)
        return self.backend.make_job(
            True,
            detect=False,
            max_iterations=self.config.backend.closure_max_iterations,
            marginals_for=marginals,
            keyframes=keyframes,
        )

    def _finish_closure(self, accepted, before, after):
        undone_before = self.backend.counters.closure_merges_undone
        correction = self.backend.finish_closure(before, after)
        undone = self.backend.counters.closure_merges_undone - undone_before
        new_outliers, cost_without, cost_with = self.backend.last_closure_check
        loop = accepted.loop
        what = (
            "loop closure at keyframe %d (%d lines, score %.2f, correction %.2f m): %s (global solve: %+d "
            "outlying lines, cost per line %.2f -> %.2f)"
            % (
                loop.keyframe,
                loop.num_lines,
                loop.score,
                math.hypot(*loop.correction[:2]),
                "kept" if correction.applied else "rolled back",
                new_outliers,
                cost_without,
                cost_with,
            )
        )
        if after.outlier_lines:
            # Where the solve with the closure left its outlying lines: keyframes by quartile.
            k = np.sort([kl[0] for kl in after.outlier_lines])
            what += "; outlying lines at keyframes %d/%d/%d/%d/%d" % tuple(
                int(k[int(q * (len(k) - 1))]) for q in (0, 0.25, 0.5, 0.75, 1)
            )
            ids, counts = np.unique(after.outlier_landmarks, return_counts=True)
            top = np.argsort(-counts)[:3]
            what += ", most on landmarks %s" % ", ".join("%d (%d)" % (ids[i], counts[i]) for i in top)
        # The claimed relative pose anchor -> keyframe against the back end's own uncertainty of it (a diagnostic: on
        # the three logs' sweeps true closures reach d2 ~ 3900 (Intel) and ~ 25500 (Örebro) where wrong ones start at
        # ~ 120 and ~ 36: the model's confidence is not honest enough to gate on, and differently so per log)
        d2 = kf_backend.closure_mahalanobis(before, loop)
        if d2 is not None:
            what += "; Mahalanobis d2 %.1f" % d2
        # The closure's own lines the solve left outlying (a diagnostic: on the sensitivity sweeps of the three logs it
        # does not tell true closures from wrong ones, both range from none to all)
        closure_lines = {(loop.keyframe, line) for line, _ in loop.associations}
        outlying = sum(1 for kl in after.outlier_lines if tuple(kl) in closure_lines)
        what += "; closure lines outlying %d of %d" % (outlying, len(closure_lines))
        splits = self.backend.last_closure_splits
        if splits:
            what += "; split %s" % ", ".join("%d obs of landmark %d -> %d" % (n, a, b) for a, b, n in splits)
        if undone:
            what += "; %d merge%s undone (their lines mostly outlying)" % (undone, "" if undone == 1 else "s")
        self.backend_events.append((self.last_stamp, what))
        if not correction.applied:
            return False
        self.closure_stamps.append(self.last_stamp)
        self.backend.correct_filter(self.slam, correction)
        self._update_map_to_odom()
        return True

    def _apply_solve(self, result):
        """Write a solve back and correct the filter after a global one; True when the grid should be re-rendered."""
        correction = self.backend.apply(result)
        if result.global_:
            # A local solve only re-linearizes recent keyframes; the filter, which saw every scan, keeps its own
            # estimate then.
            self.backend.correct_filter(self.slam, correction)
            self._update_map_to_odom()
        return correction.rerender

    def _update_map_to_odom(self):
        if self.last_odom is not None:
            self.map_to_odom = compose(self.pose, inverse(self.last_odom))

    def collect_background(self):
        """Take a finished background task: apply a solve (then start the global solve or the render it asks
        for), or swap in a rendered grid with the keyframes added since integrated."""
        if self.worker is None or not self.worker.done:
            return
        kind, output, error = self.worker.take()
        if error is not None:
            self.backend_errors.append("back end %s failed: %s" % (kind, error))
            return
        if kind == "solve" and output.loop.accepted:
            self.closure = [output]  # the global solve without it first, then apply, then the one with it
            self.worker.start("closure_before", kf_backend.solve, self._closure_job(without=output.loop))
        elif kind == "closure_before":
            self.closure.append(output)
            self.backend.apply(self.closure[0])
            self.worker.start("closure_after", kf_backend.solve, self._closure_job())
        elif kind == "closure_after" and self.backend.split_for_closure(output):
            # closure_split split a landmark the closure exposed: the check is on a solve of the split store.
            self.worker.start("closure_resplit", kf_backend.solve, self._closure_job())
        elif kind in ("closure_after", "closure_resplit"):
            accepted, before = self.closure
            self.closure = None
            self.render_due = self._finish_closure(accepted, before, output) or self.render_due
        elif kind == "solve":
            self.render_due = self._apply_solve(output) or self.render_due
        if kind in ("solve", "closure_after", "closure_resplit") and not self.worker.busy:
            if self.backend.global_due:
                self.worker.start("solve", kf_backend.solve, self.backend.make_job(True))
            elif self.render_due:
                self.render_due = False
                job = self.backend.render_job()
                self.worker.start("render", kf_backend.render, self.grid.config, job)
        elif kind == "render":
            grid, rendered = output
            newer = self.backend.render_job(rendered)
            kf_backend.integrate(grid, newer)
            self.grid = grid
            self.renders += 1

    def rerender(self):
        """The grid from the keyframes' scans at their current poses."""
        t0 = time.perf_counter()
        self.grid = kf_backend.render(self.grid.config, self.backend.render_job())[0]
        self.render_seconds += time.perf_counter() - t0
        self.renders += 1

    def finalize(self):
        """End of a run (offline): a global bundle adjustment and the grid at its poses."""
        self.finish_step()
        self.finish_background()
        if (
            self.backend is not None
            and self.backend.num_keyframes > 1
            and not (self.localizing and self.config.mode == "localization")
        ):
            worker, self.worker = self.worker, None
            self.optimize(global_=True)
            self.rerender()
            self.worker = worker

    def optimized_trajectory(self):
        """[(stamp, x, y, theta)] of every processed scan through its keyframe's optimized pose; None without
        the back end."""
        self.finish_step()
        if self.backend is None or self.config.mode == "localization":
            return None  # localization: the keyframes are the saved map's
        return [tuple(row) for row in self.backend.trajectory()]

    def _integrate(self, step, pose):
        try:
            result = self.grid.integrate_scan(
                pose,
                step.scan.ranges,
                step.scan.angle_min,
                step.scan.angle_increment,
                step.scan.range_min,
                step.scan.range_max,
                sensor_pose=(step.mount.x, step.mount.y, step.mount.theta),
                upside_down=step.mount.upside_down,
            )
        except ValueError as err:  # the filter has taken the scan already; only the grid misses it
            self.notice("grid_rejected", "scan at %.3f not added to the grid: %s" % (step.scan.stamp, err))
            return
        if result.growth_refused:
            self.grid_growth_refused += 1
            info = self.grid.info
            self.notice(
                "grid_growth_refused",
                "scan at %.3f leaves the grid (%d x %d cells at %.3f, %.1f) and "
                "growing it would exceed grid/max_cells = %d: the parts outside are dropped (%d scans so "
                "far)"
                % (
                    step.scan.stamp,
                    info.width,
                    info.height,
                    info.origin_x,
                    info.origin_y,
                    self.grid.config.max_cells,
                    self.grid_growth_refused,
                ),
            )

    def _check_caps(self, observation):
        if not observation.rejected_lines.size:
            return
        ekf = self.config.ekf
        if self.slam.num_features >= ekf.max_features:
            self.lines_refused_max_features += int(observation.rejected_lines.size)
            self.notice(
                "ekf_max_features",
                "the map holds ekf/max_features = %d features: new lines are refused "
                "(%d so far)" % (ekf.max_features, self.lines_refused_max_features),
            )
        elif ekf.min_observations > 1 and self.slam.num_tentative >= ekf.max_tentative:
            self.lines_refused_max_tentative += int(observation.rejected_lines.size)
            self.notice(
                "ekf_max_tentative",
                "ekf/max_tentative = %d candidate lines are tracked: new lines are not "
                "(%d so far)" % (ekf.max_tentative, self.lines_refused_max_tentative),
            )

    def _grid_due(self, stamp, odom_pose):
        """GMapping's rule: integrate after linearUpdate [m] or angularUpdate [rad] of motion, or temporalUpdate [s]."""
        if self.last_grid_odom is None:
            return True
        c = self.config
        moved = between(self.last_grid_odom, odom_pose)
        if math.hypot(moved[0], moved[1]) >= c.linearUpdate or abs(moved[2]) >= c.angularUpdate:
            return True
        return c.temporalUpdate >= 0.0 and stamp - self.last_grid_stamp >= c.temporalUpdate

    def _view_cone(self, scan, mount, max_urange):
        """The sensor's field of view in the robot frame, with the scan's ranges so that pruning counts a feature
        as missed only where beams went through it (walls behind other walls are occluded, not missing)."""
        angle_max = scan.angle_min + scan.angle_increment * max(len(scan.ranges) - 1, 0)
        centre = 0.5 * (scan.angle_min + angle_max)
        half_fov = 0.5 * abs(angle_max - scan.angle_min)
        sign = -1.0 if mount.upside_down else 1.0
        ranges = np.array(scan.ranges, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            ranges[~((ranges >= scan.range_min) & (ranges <= scan.range_max))] = np.nan  # no returns
        return ViewCone(
            mount.x,
            mount.y,
            mount.theta + sign * centre,
            half_fov,
            min(scan.range_max, max_urange),
            ranges,
            mount.theta + sign * scan.angle_min,
            sign * scan.angle_increment,
        )

    # -- outputs ---------------------------------------------------------------------------------------------------
    def occupancy(self):
        """(data int8 row-major, GridInfo) or None before the first scan."""
        self.finish_step()
        if self.fixed_occupancy is not None:
            return self.fixed_occupancy
        if self.grid is None or (self.processed_count == 0 and self.saved_map is None):
            return None  # every scan so far rejected: no map, not an empty one
        return self.grid.to_ros_data(), self.grid.info

    def cap_metrics(self):
        """What each bound dropped, for metrics.json (each also a named, rate-limited notice when it happens)."""
        counts = {
            "grid/max_cells": self.grid_growth_refused,
            "ekf/max_features": self.lines_refused_max_features,
            "ekf/max_tentative": self.lines_refused_max_tentative,
            "output/path_max_poses": self.poses_dropped_path_max,
        }
        if self.backend is not None:
            counts["backend/max_keyframes"] = self.backend.counters.keyframes_dropped
        out = {
            "dropped_by_cap": counts,
            "ekf_features_active": self.slam.num_features,
            "ekf_features_dormant": self.slam.num_dormant,
            "ekf_features_deactivated": self.features_deactivated,
            "ekf_features_reactivated": self.features_reactivated,
            "ekf_motion_checks": self.slam.num_motion_checks,  # scan matches of ekf/motion_check ...
            "ekf_motion_outliers": self.slam.num_motion_outliers,  # ... and the increments it took as outliers
            "ekf_noise_floor_updates": self.slam.num_noise_floor_updates,  # updates weakened: prior beyond precision
            "ekf_reentries_held": self.slam.num_reentries_held,  # dormant features held back (ekf/window_reentry_check)
            "ekf_motion_k_theta": self.slam.motion_k_theta_estimate,  # [rad^2/rad] in use (ekf/motion_adapt)
        }
        if self.grid is not None:  # memory of the sparse grid: 8 bytes per cell of the tiles scans touched
            out["grid_cells_allocated"] = self.grid.allocated_cells()
            out["grid_cells_published"] = self.grid.info.width * self.grid.info.height
        return out

    def backend_metrics(self):
        """The back end's counts and times for metrics.json ({} without it)."""
        modes = (
            {
                "mode_events": ["%.3f %s" % e for e in self.mode_events],
                "times_lost": self.lost_count,
                "short_term_landmarks": len(self.short_term),
                "short_term_entered": self.short_term_entered,
                "short_term_matches": self.short_term_matches,
                "short_term_dropped": self.short_term_dropped,
                "global_searches": self.searches,
                "global_search_s": self.search_seconds,
            }
            if self.config.mode != "mapping"
            else {}
        )
        if self.backend is None:
            return modes
        c = self.backend.counters
        return {
            "backend_events": ["%.3f %s" % e for e in self.backend_events],
            "loop_closure_stamps": list(self.closure_stamps),
            "keyframes": self.backend.num_keyframes,
            "landmarks": self.backend.num_landmarks,
            "loops_closed": c.loops_accepted - c.loops_rolled_back,
            "keyframe_scan_bytes": self.backend.scan_bytes,
            "loops_accepted": c.loops_accepted,
            "loops_proposed": c.loops_proposed,
            "loops_unconfirmed": c.loops_rejected,
            "loops_rolled_back": c.loops_rolled_back,
            "keyframes_dropped": c.keyframes_dropped,
            "keyframes_culled": c.keyframes_culled,
            "bundle_solves": c.solves,
            "marginal_feedbacks": c.marginal_feedbacks,
            "marginals_failed": c.marginals_failed,
            "closure_merges_undone": c.closure_merges_undone,
            "backend_s": self.backend_seconds,
            "grid_renders": self.renders,
            "grid_render_s": self.render_seconds,
            **modes,
        }

    def mean_step_seconds(self):
        return float(np.mean(self.step_seconds)) if self.step_seconds else float("nan")
