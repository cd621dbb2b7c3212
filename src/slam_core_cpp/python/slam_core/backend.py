"""Keyframe bundle adjustment behind the EKF (C++ with Ceres: slam_core._core.KeyframeBackend).

Keyframe poses x_k = (x, y, theta) and line landmarks m_j = (rho, alpha) in the map frame; odometry factors between
consecutive keyframes (the filter's motion noise composed), line factors r = z - h(x_k, m_j) with the EKF's own
measurement model and R (Huber; Cauchy for observations added by a loop closure); the first keyframe fixes the gauge.
A loop closure the filter's gate cannot see is found by RANSAC over line pairs against landmarks last seen long ago,
verified against the old keyframes' raw scans and confirmed by the next keyframe.

Use: add_scan() after each EkfSlam.observe_end(); when it returns True (a keyframe), make_job() -> solve() (any
thread: the GIL is released) -> apply() -> correct_filter(); render_job() -> render() for a grid at the optimized
poses.
"""

import dataclasses
import math
import threading
from typing import NamedTuple

import numpy as np

from slam_core import _core
from slam_core._cpp import serialized
from slam_core.ekf import EkfConfig, EkfSlam, ObserveResult, _line_arrays
from slam_core.grid import GridConfig, OccupancyGrid
from slam_core.lines import LineSet


@dataclasses.dataclass(frozen=True)
class BackendConfig:
    enabled: bool = True  # the keyframe back end (false: the filter alone)
    keyframe_distance: float = 0.25  # [m] a keyframe after this much travel ...
    keyframe_angle: float = math.radians(10.0)  # [rad] ... or this much rotation ...
    keyframe_landmark_change: float = 0.5  # ... or when this fraction of the last keyframe's landmarks goes unseen
    odometry_var_floor_xy: float = 1e-6  # [m^2] odometry factor variance floor (zero motion has zero noise)
    odometry_var_floor_theta: float = 1e-6  # [rad^2]
    huber_delta: float = math.sqrt(5.991464547107979)  # whitened line residual where Huber turns linear (95 % chi^2)
    local_window: int = 0  # keyframes re-optimized at each keyframe (0: none; the filter is locally consistent)
    max_iterations: int = 10  # Ceres iterations per solve ...
    closure_max_iterations: int = 10  # ... and per global solve of a closure check (without, with the closure)
    marginal_feedback: bool = False  # a kept closure gives the filter the back end's covariance of pose and features
    # (their marginals from Ceres at the closure's global solve; false: the filter's own P, moved with the correction)
    global_every: int = 0  # a global BA every this many keyframes (0: only after loops and at the end)
    global_on_reobservation: bool = False  # a global BA when the filter itself sees an old landmark again ...
    global_min_gap: int = 25  # [keyframes] ... at most once per this many keyframes
    loop_closure: bool = True  # the back end's own loop detection (independent of the filter's gate) ...
    loop_detect_spacing: float = 1.0  # [m] ... tried every this much travel (and at each keyframe while confirming)
    loop_min_travel: float = 10.0  # [m] candidates: landmarks last seen at least this far back along the path
    loop_search_radius: float = 1.0  # [m] hypotheses within this of the keyframe's estimate ...
    loop_search_growth: float = 0.1  # [m/m] ... plus this per metre travelled since the landmark was seen ...
    loop_search_radius_max: float = 8.0  # [m] ... at most this
    loop_search_angle: float = 0.35  # [rad] heading window (grows by loop_search_growth rad per m)
    # (the odometry's heading variance since the candidates were last seen: the keyframes' odometry covariances summed)
    loop_search_angle_sigmas: float = 0.0  # > 0: heading window loop_search_angle + this many odometry heading sigmas
    loop_search_angle_max: float = math.pi  # [rad] the heading window at most this (a place seen from its other side)
    loop_verify_hypotheses: int = 1  # verify this many best distinct hypotheses, take the best verified (1: most lines)
    loop_verify_margin: float = 0.1  # ... and only when its score beats every other verified one's by this (ambiguous)
    loop_min_lines: int = 3  # compatible lines a hypothesis needs
    loop_gate_confidence: float = 0.99  # chi^2 (2 dof) gate of a line against a landmark under a hypothesis
    loop_pose_sigma_xy: float = 0.05  # [m] pose uncertainty added to R when scoring a hypothesis
    loop_pose_sigma_theta: float = 0.02  # [rad]
    loop_line_sides: bool = False  # a keyframe's line never pairs with a landmark seen from its other side
    # (anchors fix what old candidates leave open, e.g. the position along a corridor whose crossing lines were seen on
    # the way in; the anchors' pairs help rank and refine a hypothesis, the closure merges only the old pairs)
    loop_seen_anchors: bool = False  # a line the filter matched pairs with its landmark in the loop search (anchor)
    loop_extent_margin: float = 0.5  # [m] the observed segment must overlap the landmark's extent +- this
    loop_verify_tolerance: float = 0.1  # [m] a beam endpoint is explained within this of an old keyframe's endpoint
    loop_min_score: float = 0.8  # fraction of endpoints (where old keyframes saw anything) that must be explained
    loop_min_gain: float = 0.2  # ... and this much more than at the current estimate (else nothing to close)
    loop_verify_free_space: bool = False  # verification also counts, unexplained, endpoints an old scan saw through
    loop_confirm_xy: float = 0.6  # [m] the next keyframe's hypothesis must agree to within this ...
    loop_confirm_theta: float = 0.15  # [rad] ... and this
    loop_confirmations: int = 1  # further keyframes that must agree before a closure is accepted
    closure_max_new_outlier_fraction: float = 0.01  # an accepted closure is rolled back when its global solve has
    # more new outlying lines (beyond the Huber radius) than this fraction of all lines (at least 10) ...
    closure_max_cost_ratio: float = 4.0  # ... or a cost per observation this many times the solve without it
    closure_keep_cost_ratio: float = 1.0  # ... unless its cost per observation is at most this fraction of the one
    # without it (0: off): a closure that makes the whole map more consistent is kept even when it exposes outliers
    closure_landmark_medoid: bool = True  # a closure's new landmarks: medoid of their observations (false: newest)
    closure_undo_outlying_merges: bool = True  # a kept closure's merge is undone when its solve leaves most of the
    # merged landmark's lines outlying (two walls joined; the closure's other merges and its correction stay)
    # A closure check's solve with the closure: a landmark whose outlying observations are one contiguous run of
    # keyframes lying on a parallel line this far from the rest (a wrong re-identification: the wall beside it) has
    # the run split off (relabelled to a landmark on that line, or a new one), the problem solved again and the
    # closure checked on that solve; split landmarks are never merged back by a later closure
    closure_split: bool = True  # split wrongly re-identified runs off before rolling a closure back
    closure_split_min_run: int = 10  # outlying observations a split run needs (and the rest of the landmark)
    closure_split_min_offset: float = 0.5  # [m] the run's line at least this far from the rest's ...
    closure_split_max_angle: float = 0.1  # [rad] ... and parallel to it within this
    closure_split_max_landmarks: int = 2  # at most this many per check (more: the closure is wrong, none split)
    rerender_xy: float = 0.05  # [m] re-render the grid when a keyframe moved more than this ...
    rerender_theta: float = 0.0087  # [rad] ... or turned more than this
    max_keyframes: int = 100000  # keyframe store bound: beyond it no keyframe is added (warned, counted)
    # Scan links: each keyframe's raw scan matched against the previous keyframe's (correlative scan matching,
    # Olson 2009), a relative-pose factor beside odometry with the covariance of the match's response; directions
    # the scans leave unbounded (along a corridor showing only its two walls) get no information.
    scan_link: bool = False  # relative-pose factors from matching each keyframe's scan against the previous one's
    scan_link_sigma: float = 0.05  # [m] endpoint likelihood: a Gaussian of this sigma about the reference's endpoints
    scan_link_resolution: float = 0.02  # [m] cells of the likelihood field and translation step of the search
    scan_link_window_xy: float = 0.15  # [m] search window about the filter's relative pose ...
    scan_link_window_theta: float = 0.05  # [rad] ... and heading
    scan_link_max_range: float = 10.0  # [m] endpoints farther from the sensor are not matched
    scan_link_min_overlap: float = 0.5  # a link needs this fraction of the scan's endpoints explained
    # Point-to-line ICP on the directions the correlative response bounds; its covariance (residual variance, their
    # correlation along the scan) never below the response's. Off: the loop_lds row got worse with it (optimized
    # 0.142 -> 0.154 m, map mean 0.073 -> 0.084 m; loop_short_lds 0.118 -> 0.114 m)
    scan_link_refine: bool = False  # the correlative match refined to sub-cell accuracy
    # Odometry biases, states of the solve: each keyframe's increment read as ((1 + b_d) u_x, (1 + b_d) u_y,
    # (1 + b_theta) u_theta + b_drift u_x) (a differential drive's wheel scale, track width and wheels' scale
    # difference); consecutive biases differ by a random walk under a Cauchy loss (a bias holds, then jumps where the
    # floor changes, e.g. a carpet, instead of ramping); the odometry factors keep only the white part of the error
    # (their covariance times odometry_bias_noise_scale) and stay beside scan links. Off: with the scan links off the
    # simulator's loop measures 0.142 -> 0.025 m optimized ATE, loop_short 0.118 -> 0.017 m, but campus 0.835 ->
    # 3.17 m, and the CARMEN logs' sweep gets worse (README, back end)
    odometry_bias: bool = False  # the odometry's scale and drift biases estimated in the bundle adjustment
    odometry_bias_walk: float = 0.001  # [1/sqrt(m + rad)] sigma of a bias step per sqrt of the increment's length
    odometry_bias_prior: float = 0.2  # sigma of the first bias of a chain of keyframes (about 0)
    odometry_bias_noise_scale: float = 0.01  # the odometry factors' covariance times this while biases are on
    keyframe_cover_distance: float = 0.1  # [m] a due keyframe covered by a stored one this near is not stored (0: off)
    # (covered: within this and keyframe_angle, it saw all but < keyframe_landmark_change of the scan's landmarks and
    # the scan adds none; the store follows the explored area, not time; the scan's pose is kept through that keyframe)

    def to_cpp(self):
        out = _core.BackendConfig()
        if self.closure_max_iterations < 1:
            raise ValueError("backend.closure_max_iterations must be >= 1, not %r" % self.closure_max_iterations)
        for f in dataclasses.fields(self):
            if f.name not in _PYTHON_ONLY:
                setattr(out, f.name, getattr(self, f.name))
        return out


_PYTHON_ONLY = ("enabled", "closure_max_iterations", "marginal_feedback")  # used by the pipeline, not the core


class BackendCounters(NamedTuple):
    keyframes_dropped: int  # max_keyframes reached
    loops_proposed: int  # verified hypotheses
    loops_accepted: int  # verified and confirmed: merged and optimized
    loops_rejected: int  # verified but not (yet) confirmed
    loops_rolled_back: int  # accepted, then undone: the global solve with them was inconsistent
    solves: int
    keyframes_culled: int = 0  # due but not stored: the store covered the place and view (this session)
    marginal_feedbacks: int = 0  # corrections that gave the filter the back end's covariance (marginal_feedback)
    marginals_failed: int = 0  # ... asked for but not computable (rank deficient or not positive definite)
    closure_merges_undone: int = 0  # kept closures' merges undone (closure_undo_outlying_merges)


def relative_pose_covariance(result, k_from: int, k_to: int):
    """(between(x_from, x_to), its 3x3 covariance) from a solve's joint marginals of the two keyframes
    (make_job(keyframes=...)); None when the solve has not got both."""
    keyframes = list(result.marginal_keyframes)
    if k_from not in keyframes or k_to not in keyframes:
        return None
    i, j = keyframes.index(k_from), keyframes.index(k_to)
    poses = np.asarray(result.marginal_poses, dtype=float)
    a, b = poses[i], poses[j]
    rows = [3 * i, 3 * i + 1, 3 * i + 2, 3 * j, 3 * j + 1, 3 * j + 2]
    joint = np.asarray(result.marginal_covariance)[np.ix_(rows, rows)]
    c, s = math.cos(a[2]), math.sin(a[2])
    d = b[:2] - a[:2]
    R_T = np.array([[c, s], [-s, c]])
    J = np.zeros((3, 6))  # d between(a, b) / d (a, b)
    J[:2, :2], J[:2, 2] = -R_T, np.array([[-s, c], [-c, -s]]) @ d
    J[:2, 3:5], J[2, 2], J[2, 5] = R_T, -1.0, 1.0
    relative = np.array([*(R_T @ d), math.remainder(b[2] - a[2], 2 * math.pi)])
    return relative, J @ joint @ J.T


def closure_mahalanobis(result, loop):
    """d^2 = e^T Sigma^-1 e of a loop closure against a solve without it: e the relative pose anchor -> keyframe the
    closure claims minus the solve's, Sigma that relative pose's covariance from the solve's marginals (chi^2 with 3
    degrees of freedom if the back end's uncertainty is honest). None without the marginals."""
    got = relative_pose_covariance(result, loop.anchor_keyframe, loop.keyframe)
    if got is None:
        return None
    relative, covariance = got
    anchor = np.asarray(result.marginal_poses, dtype=float)[list(result.marginal_keyframes).index(loop.anchor_keyframe)]
    e = _core.between(anchor, np.asarray(loop.pose, dtype=float)) - relative
    e[2] = math.remainder(e[2], 2 * math.pi)
    try:
        return float(e @ np.linalg.solve(covariance, e))
    except np.linalg.LinAlgError:
        return None


def solve(job):
    """The bundle adjustment of a job from make_job() (loop detection first): a BundleResult. Releases the GIL."""
    return _core.solve_bundle(job)


def render(config: GridConfig, job):
    """(grid, n): a fresh grid with the n keyframe scans of render_job() at their poses. Releases the GIL."""
    grid = OccupancyGrid.__new__(OccupancyGrid)
    grid.config = config
    grid._impl = _core.render_keyframes(config.to_cpp(), job)
    grid._lock = threading.Lock()
    return grid, job.first + job.num_keyframes


def integrate(grid: OccupancyGrid, job) -> None:
    """The keyframe scans of render_job(first) added to an existing grid at their poses."""
    with grid._lock:
        _core.integrate_keyframes(grid._impl, job)


class KeyframeBackend:
    def __init__(self, config: BackendConfig, ekf_config: EkfConfig):
        self.config = config
        self._impl = _core.KeyframeBackend(config.to_cpp(), ekf_config.to_cpp())
        self._lock = threading.Lock()  # then the filter's, where a call takes both

    @serialized
    def add_scan(
        self,
        stamp: float,
        increment,
        ekf: EkfSlam,
        lines: LineSet,
        observed: ObserveResult,
        ranges,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
        sensor_pose=(0.0, 0.0, 0.0),
        upside_down: bool = False,
    ) -> bool:
        """One processed scan (after observe_end): increment = odometry since the previous scan (robot frame; any
        value for the first scan). True when the scan became a keyframe."""
        u = np.zeros(3) if increment is None else np.asarray(increment, dtype=np.float64)
        mx, my, mtheta = sensor_pose
        with ekf._lock:
            return self._impl.add_scan(
                float(stamp),
                u,
                ekf._impl,
                *_line_arrays(lines),
                [int(i) for i in observed.matched_lines],
                [int(i) for i in observed.matched_feature_ids],
                [int(i) for i in np.ravel(observed.merged_ids)],
                [int(i) for i in observed.promoted_ids],
                np.asarray(ranges, dtype=np.float32),
                float(angle_min),
                float(angle_increment),
                float(range_min),
                float(range_max),
                float(mx),
                float(my),
                float(mtheta),
                bool(upside_down),
            )

    @serialized
    def make_job(
        self, global_: bool = False, detect: bool = True, max_iterations: int = 0, marginals_for=None, keyframes=()
    ):
        """A solve of the newest keyframe's problem (global: every keyframe); detect: with loop detection;
        max_iterations > 0: instead of the config's. marginals_for (landmark ids, may be empty) or keyframes (their
        indices): the solve also computes the joint marginal covariance of the newest keyframe, these keyframes and
        these landmarks (result.marginal_*), which correct_filter then gives the filter."""
        ids = [] if marginals_for is None else [int(i) for i in marginals_for]
        kfs = [int(k) for k in keyframes]
        marginals = marginals_for is not None or bool(kfs)
        return self._impl.make_job(bool(global_), bool(detect), int(max_iterations), marginals, ids, kfs)

    @serialized
    def apply(self, result):
        """Write a solve back; returns the BackendCorrection (max_shift_xy, rerender, merges)."""
        return self._impl.apply(result)

    @serialized
    def finish_closure(self, before, after):
        """Keep or roll back a tentatively applied loop closure from the global solves without (before) and with
        it (after); the correction for the filter (applied False when rolled back)."""
        return self._impl.finish_closure(before, after)

    @serialized
    def split_for_closure(self, after) -> bool:
        """closure_split, between the global solve with a tentative closure (after) and finish_closure: True when
        that solve exposed a wrong re-identification and its run was split off (undone with the closure if that
        is rolled back); then solve the global problem again and hand that solve to finish_closure."""
        return self._impl.split_for_closure(after)

    @serialized
    def propose_closure(self, keyframe: int, pose, associations):
        """A loop closure from outside the detector (a manual one, or a test's): keyframe `keyframe` is at `pose`
        (x, y, theta) [map] and its lines belong to the landmarks in `associations` ((line index, landmark id)
        pairs). Applied tentatively as a detected closure is; run the same check: a global solve made before this
        call, then one after it, then finish_closure(before, after), which rolls a wrong closure back. ValueError
        naming a bad keyframe, line or landmark (the store unchanged)."""
        pairs = [(int(i), int(j)) for i, j in associations]
        return self._impl.propose_closure(int(keyframe), np.asarray(pose, dtype=float), pairs)

    @property
    @serialized
    def closure_pending(self) -> bool:
        return self._impl.closure_pending

    @property
    @serialized
    def last_closure_check(self):
        """(new outliers, cost per observation without, with) of the last closure check."""
        return tuple(self._impl.last_closure_check)

    @property
    @serialized
    def last_closure_splits(self):
        """[(landmark, id its run went to, observations moved)] of the last closure check (closure_split)."""
        return [tuple(int(v) for v in s) for s in self._impl.last_closure_splits]

    @serialized
    def split_landmarks(self, solved, split: bool = False):
        """closure_split's search on a global solve of the store (a BundleResult): [(landmark, new id,
        observations)]; with split, the runs relabelled (the store at the solve's poses; solve again)."""
        return [tuple(int(v) for v in s) for s in self._impl.split_landmarks(solved, bool(split))]

    @serialized
    def correct_filter(self, ekf: EkfSlam, correction) -> None:
        """The filter continues from the back end's pose and landmarks (after apply)."""
        with ekf._lock:
            self._impl.correct_filter(ekf._impl, correction)

    @serialized
    def render_job(self, first: int = 0):
        """The poses and scans of keyframes first.. now (the scans are shared, not copied)."""
        return self._impl.render_job(int(first))

    @property
    @serialized
    def global_due(self) -> bool:
        return self._impl.global_due

    @property
    @serialized
    def counters(self) -> BackendCounters:
        c = self._impl.counters
        return BackendCounters(
            c.keyframes_dropped,
            c.loops_proposed,
            c.loops_accepted,
            c.loops_rejected,
            c.loops_rolled_back,
            c.solves,
            c.keyframes_culled,
            c.marginal_feedbacks,
            c.marginals_failed,
            c.closure_merges_undone,
        )

    @property
    @serialized
    def num_keyframes(self) -> int:
        return self._impl.num_keyframes

    @property
    @serialized
    def num_landmarks(self) -> int:
        return self._impl.num_landmarks

    @property
    @serialized
    def scan_bytes(self) -> int:
        return self._impl.scan_bytes

    @serialized
    def trajectory(self) -> np.ndarray:
        """(n, 4): stamp, x, y, theta of every scan, through its keyframe's optimized pose."""
        return np.asarray(self._impl.trajectory())

    @serialized
    def keyframe_poses(self) -> np.ndarray:
        """(K, 4): stamp, x, y, theta."""
        return np.asarray(self._impl.keyframe_poses())

    @serialized
    def landmarks(self):
        """(ids (n,), (rho, alpha) (n, 2), extents (n, 2, 2)) in the map frame."""
        ids, m, ext = self._impl.landmarks()
        return np.asarray(ids, dtype=np.int64), np.asarray(m), ext

    @serialized
    def resolve(self, feature_id: int) -> int:
        """The landmark a (possibly merged) id belongs to now."""
        return self._impl.resolve(int(feature_id))

    @serialized
    def reset(self) -> None:
        self._impl.reset()

    @serialized
    def export_state(self) -> dict:
        """The whole keyframe store as a dict of arrays (STATE_FIELDS); import_state() gives it back bit for bit.
        RuntimeError while a loop closure is being checked."""
        s = self._impl.export_state()
        return {name: np.array(getattr(s, name), dtype=dtype) for name, (dtype, _shape) in STATE_FIELDS.items()}

    @serialized
    def import_state(self, arrays: dict) -> None:
        """Replace the whole store; ValueError naming the bad field (the store unchanged)."""
        s = _core.BackendState()
        for name, (dtype, shape) in STATE_FIELDS.items():
            if name not in arrays:
                raise ValueError("import_state: missing field %s" % name)
            value = np.asarray(arrays[name])
            if value.dtype.kind not in "biuf":
                raise ValueError("import_state: %s must be numeric, got dtype %s" % (name, value.dtype))
            if np.dtype(dtype).kind in "iu" and value.dtype.kind == "f":
                raise ValueError("import_state: %s must hold integers, got dtype %s" % (name, value.dtype))
            try:
                value = value.astype(
                    dtype, casting="same_kind" if np.dtype(dtype).kind == value.dtype.kind else "unsafe"
                )
                # Older files' (n, 4) rows reshape to their (n, 2, 2) blocks.
                value = value.reshape((-1,) + shape)
                setattr(s, name, value)
            except (ValueError, TypeError) as err:
                raise ValueError("import_state: %s: %s" % (name, err)) from None
        self._impl.import_state(s)

    @serialized
    def start_session(self) -> None:
        """A new session on the same map: the next scan is a keyframe loosely linked to the previous one."""
        self._impl.start_session()


# BackendState's arrays: name -> (dtype, shape of one row; () for a vector). Covariances and
# segments are (n, 2, 2) / (n, 3, 3) blocks.
STATE_FIELDS = {
    "kf_stamp": (np.float64, ()),
    "kf_pose": (np.float64, (3,)),
    "kf_filter_pose": (np.float64, (3,)),
    "kf_odometry": (np.float64, (3,)),
    "kf_odometry_covariance": (np.float64, (3, 3)),
    "kf_path_length": (np.float64, ()),
    "kf_num_lines": (np.int64, ()),
    "kf_num_ranges": (np.int64, ()),
    "kf_scan_geometry": (np.float64, (4,)),
    "kf_scan_mount": (np.float64, (4,)),
    "line_landmark": (np.int64, ()),
    "line_z": (np.float64, (2,)),
    "line_R": (np.float64, (2, 2)),
    "line_ends": (np.float64, (2, 2)),
    "line_loop": (np.int64, ()),
    "scan_ranges_mm": (np.uint16, ()),
    "landmark_id": (np.int64, ()),
    "landmark_m": (np.float64, (2,)),
    "landmark_ends": (np.float64, (2, 2)),
    "landmark_keyframes": (np.int64, (2,)),
    "alias": (np.int64, (2,)),
    "record_stamp": (np.float64, ()),
    "record_keyframe": (np.int64, ()),
    "record_relative": (np.float64, (3,)),
    "since": (np.float64, ()),
    "since_covariance": (np.float64, ()),
    "scalars": (np.float64, ()),
    "flags": (np.int64, ()),
}


def odometry_residual(a, b, u):
    """(r, J_r_a, J_r_b): r = between(a, b) (-) u, angle wrapped (unwhitened)."""
    return _core.backend_odometry_residual(np.asarray(a, float), np.asarray(b, float), np.asarray(u, float))


def line_residual(x, m_j, z):
    """(r, J_r_x, J_r_m): r = z - h(x, m_j), angle wrapped (unwhitened)."""
    return _core.backend_line_residual(np.asarray(x, float), np.asarray(m_j, float), np.asarray(z, float))


__all__ = [
    "STATE_FIELDS",
    "BackendConfig",
    "BackendCounters",
    "KeyframeBackend",
    "solve",
    "render",
    "odometry_residual",
    "line_residual",
]
