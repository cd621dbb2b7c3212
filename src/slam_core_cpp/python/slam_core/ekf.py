"""EKF SLAM with a map of infinite lines (docs/ekf_line_slam.md); the estimator runs in C++ (slam_core._core).

State x = [x, y, theta, rho_1, alpha_1, ..., rho_n, alpha_n] in the map frame ([m], [m], [rad], then [m], [rad] per
feature, rho >= 0, angles in (-pi, pi]) with covariance P (3+2n)^2. predict(u) takes the odometry increment
u = [u_x, u_y, u_theta] expressed in the previous robot frame; observe(lines) takes lines in the robot frame with
their own (rho, alpha) covariance. New lines stay tentative (outside the state) until seen min_observations times.
The state holds the features near the robot (the active window, window_radius); the others are dormant (their
marginal kept, dormant_features()) and re-enter with the same id; map_features() is all of them.
Bad input raises ValueError and leaves the filter unchanged.
"""

import dataclasses
import json
import os
import tempfile
import threading
import zipfile
from typing import NamedTuple, Optional, Sequence

import numpy as np

from slam_core import _core
from slam_core._cpp import serialized, to_cpp
from slam_core.lines import LineSet

_ASSOCIATION = {"nearest_neighbour": _core.Association.nearest_neighbour, "jcbb": _core.Association.jcbb}
_NOISE = {"line": _core.MeasurementNoise.line, "constant": _core.MeasurementNoise.constant}


@dataclasses.dataclass(frozen=True)
class EkfConfig:
    # Process noise proportional to the motion, d = hypot(u_x, u_y): var(u_x) = var(u_y) = motion_k_d * d,
    # var(u_theta) = motion_k_theta * |u_theta| + motion_k_d_theta * d. Zero motion adds zero noise.
    motion_k_d: float = 0.01  # [m^2/m] translation variance per metre travelled
    motion_k_theta: float = 0.01  # [rad^2/rad] heading variance per radian turned
    motion_k_d_theta: float = 0.001  # [rad^2/m] heading variance per metre travelled
    initial_sigma_xy: float = 0.001  # [m] std of the initial x, y (small, not 0: the entropy stays finite)
    initial_sigma_theta: float = 0.001  # [rad] std of the initial heading
    gate_confidence: float = 0.95  # chi^2 gate probability, 2 dof per line (0.95 -> 5.991)
    new_feature_confidence: float = 0.999  # unmatched lines this close (chi^2 13.8) to a feature are rejected, not
    # added: the 5 % of true matches that fall outside the gate would otherwise duplicate walls
    association: str = "nearest_neighbour"  # "nearest_neighbour" (with mutual exclusion) | "jcbb"
    jcbb_max_nodes: int = 5000  # JCBB search-tree nodes per scan (bounds the work)
    min_observations: int = 3  # sightings before a tentative line enters the state (1: at once)
    tentative_timeout: int = 5  # [scans] tentative lines unseen for this long are dropped
    max_tentative: int = 200  # bound on the tentative list
    prune_miss_limit: int = 10  # prune a feature predicted visible but unmatched this many scans in a row (0: off)
    prune_range_margin: float = 0.2  # [m] with the scan in the view, a miss needs beams passing this far beyond the
    # feature (a beam ending before it is occlusion, not absence)
    extent_margin: float = 0.5  # [m] the observed segment must overlap the feature's extent grown by this
    line_sides: bool = False  # a line seen from one side never matches or merges with one seen from the other
    # (walls are opaque: their two faces are two lines; a robot off by a corridor's width otherwise takes the
    # corridor's far wall for the back of the near one). On in sick_lms.yaml; off by default: the simulator's walls
    # have no thickness, a partition seen through doors from both sides is one line there (loop_short 0.118 -> 0.306,
    # campus 0.835 -> 1.431 m optimized ATE with it on)
    merge_enabled: bool = True  # merge two features that became compatible (the same wall added twice)
    merge_confidence: float = 0.99  # chi^2 probability (2 dof) of the merge test on the feature difference
    merge_max_gap: float = 0.3  # [m] ... and their extents must overlap or be at most this far apart
    measurement_noise: str = "line"  # "line": R from each line's fit | "constant": the variances below
    constant_var_rho: float = 4e-4  # [m^2] constant R variance of rho ((2 cm)^2)
    constant_var_alpha: float = 3e-4  # [rad^2] constant R variance of alpha (~(1 deg)^2)
    noise_inflation: float = 1.0  # R is multiplied by this (model error on real data) ...
    var_floor_rho: float = 1e-4  # [m^2] ... then its rho variance raised to at least this ((1 cm)^2) ...
    var_floor_alpha: float = 3e-5  # [rad^2] ... and its alpha variance to at least this (~(0.3 deg)^2)
    max_features: int = 1000  # state size cap (features in the window): none is added beyond it
    window_radius: float = 20.0  # [m] active window radius, at least the sensor's range (0: off)
    # a feature farther than 1.25 x this from the robot leaves the state (its marginal kept); it
    # re-enters, same id, within it
    window_keep_scans: int = 50  # [scans] ... unless matched within this many scans
    window_reentry_inflation: float = 2.0  # a re-entering feature's stored marginal times this
    window_reentry_check: bool = True  # no re-entry while a distinct parallel wall is in its gate's width
    # i.e. a dormant feature re-enters only while its gate along its normal (sqrt(chi^2 gate) x the std of the
    # predicted rho, pose and feature) is narrower than half the distance to the nearest distinct parallel landmark
    # (normals within 0.1 rad, extents overlapping); else it stays dormant and the back end's closure brings it back
    window_reentry_min_separation: float = 1.0  # [m] parallel landmarks closer than this are one wall, not distinct
    window_reentry_growth: float = 0.0  # [m/m] the check's gate also widens by this per metre travelled since
    # the feature was last matched (a standard deviation along its normal; the check only, not the update): the
    # window drops the pose-landmark cross-covariance and P_rr understates the drift relative to a landmark left
    # long ago. 0: the filter's covariance alone
    # Motion check: odometry as a mixture, nominal (Q) or an outlier (Q's standard deviations times
    # motion_outlier_scale: wheel slip, a fast spin). When the outlier component would pair motion_check_min_gain
    # more lines than the nominal one, the scan is matched against the previous scan around the increment
    # (correlative scan matching, the back end's match_scans); if match and odometry disagree beyond the chi^2
    # (3 dof) test at motion_check_confidence, the predict is redone with the product of the match and the
    # outlier component and the lines are associated again. Needs the view's ranges (mapping).
    motion_check: bool = False  # test each suspicious odometry increment against a scan match
    motion_outlier_scale: float = 5.0  # outlier component: Q's standard deviations times this
    motion_check_min_gain: int = 2  # [lines] more pairings under the outlier component that trigger a match
    motion_check_confidence: float = 0.999  # chi^2 (3 dof) probability of the odometry-vs-match test
    motion_match_resolution: float = 0.05  # [m] the match's likelihood-field cells ...
    motion_match_sigma: float = 0.05  # [m] ... and its endpoint Gaussian
    motion_match_window_xy: float = 0.3  # [m] search window: 3 outlier standard deviations, at most this ...
    motion_match_window_theta: float = 0.15  # [rad] ... and this
    motion_match_max_range: float = 10.0  # [m] beams beyond this are not matched
    motion_match_min_overlap: float = 0.5  # fraction of the scan's endpoints the match must explain
    motion_match_refine: bool = False  # the match refined to sub-cell accuracy (as backend/scan_link_refine)
    # Heading noise estimated online (the odometry's quality is the robot's, not the sensor's): each turning scan
    # (|u_theta| >= motion_adapt_min_turn, where the odometry's rotation noise dominates the match's error) is
    # matched against the previous one; motion_k_theta becomes median((d^2 - var_match) / |u_theta|) / 0.4549 (the
    # median of chi^2(1)) over the last motion_adapt_samples, d = match minus odometry heading, once
    # motion_adapt_min_samples are in; never below the configured motion_k_theta.
    motion_adapt: bool = False  # estimate motion_k_theta online from scan matches of turning scans
    motion_adapt_min_turn: float = 0.2  # [rad] odometry turn of a scan that gives a sample
    motion_adapt_samples: int = 1000  # samples in the median (the newest; a robot's odometry does not change)
    motion_adapt_min_samples: int = 10  # ... at least this many before the estimate is used

    def to_cpp(self):
        return to_cpp(self, _core.EkfConfig, enums={"association": _ASSOCIATION, "measurement_noise": _NOISE})


class ViewCone(NamedTuple):
    """Where the sensor looks, in the robot frame. Without ranges, features inside it that go unmatched count as
    misses; with the scan's ranges, only where its beams went through them (a nearer return is occlusion)."""

    origin_x: float  # [m]
    origin_y: float  # [m]
    heading: float  # [rad]
    half_fov: float  # [rad]
    max_range: float  # [m]
    ranges: Optional[np.ndarray] = None  # [m] beam i from the origin at beam_angle_min + i * beam_angle_increment
    beam_angle_min: float = 0.0  # [rad] robot frame
    beam_angle_increment: float = 0.0  # [rad] robot frame, negative for an upside-down mount


class ObserveResult(NamedTuple):
    matched_lines: np.ndarray  # (k,) indices of the observed lines that updated the filter
    matched_feature_ids: np.ndarray  # (k,) the feature each one matched
    mahalanobis_sq: np.ndarray  # (k,) D^2 of each match
    num_new_tentative: int  # lines that started a tentative candidate
    promoted_ids: np.ndarray  # ids of features that entered the state this scan
    rejected_lines: np.ndarray  # near a feature (new_feature_confidence) but not matched, or no room (caps)
    num_merged: int
    num_pruned: int
    matched_z: np.ndarray  # (k, 2) the line (rho >= 0, alpha) each match's update used (robot frame)
    matched_covariance: np.ndarray  # (k, 2, 2) its R (after noise_inflation and the variance floors)
    merged_ids: np.ndarray  # (m, 2) int64: [removed feature, the feature it was merged into], in merge order
    num_deactivated: int = 0  # features that left the state for the dormant store this scan (active window)
    num_reactivated: int = 0  # dormant features that re-entered the state this scan


class FeatureSet(NamedTuple):
    """n map lines (map frame)."""

    ids: np.ndarray  # (n,) int64
    rho: np.ndarray  # (n,) [m]
    alpha: np.ndarray  # (n,) [rad]
    covariance: np.ndarray  # (n, 2, 2) of (rho, alpha)
    extents: np.ndarray  # (n, 2, 2): [i, 0] and [i, 1] the visible endpoints [m]

    def __len__(self):
        return int(self.ids.shape[0])


def _feature_set(packed):
    ids, rho, alpha, cov, ext = packed
    return FeatureSet(ids.astype(np.int64), rho, alpha, cov, ext)


def _line_arrays(lines: LineSet):
    """The LineSet as the core takes it: rho (n), alpha (n), covariance and endpoints (n, 2, 2);
    the core refuses a covariance that is not symmetric (ValueError)."""
    rho = np.ascontiguousarray(lines.rho, dtype=np.float64).ravel()
    n = rho.shape[0]
    alpha = np.ascontiguousarray(lines.alpha, dtype=np.float64).ravel()
    cov = np.asarray(lines.covariance, dtype=np.float64).reshape(n, 2, 2)
    ends = np.asarray(lines.endpoints, dtype=np.float64).reshape(n, 2, 2)
    return rho, alpha, cov, ends


def _view_cone(view: Optional[ViewCone]):
    if view is None:
        return None
    ranges = [] if view.ranges is None else np.asarray(view.ranges, dtype=np.float64).ravel()
    return _core.ViewCone(
        *(float(v) for v in view[:5]), ranges, float(view.beam_angle_min), float(view.beam_angle_increment)
    )


def _observe_result(r) -> ObserveResult:
    return ObserveResult(
        np.asarray(r.matched_lines, dtype=np.int64),
        np.asarray(r.matched_feature_ids, dtype=np.int64),
        np.asarray(r.mahalanobis_sq, dtype=np.float64),
        int(r.num_new_tentative),
        np.asarray(r.promoted_ids, dtype=np.int64),
        np.asarray(r.rejected_lines, dtype=np.int64),
        int(r.num_merged),
        int(r.num_pruned),
        r.matched_z,
        r.matched_covariance,
        np.asarray(r.merged_ids, dtype=np.int64),
        int(r.num_deactivated),
        int(r.num_reactivated),
    )


# The arrays of get_snapshot() / set_snapshot() (and of a saved filter).
SNAPSHOT_FIELDS = (
    "state",
    "covariance",
    "feature_ids",
    "feature_extents",
    "feature_hits",
    "feature_misses",
    "tentative_ids",
    "tentative_lines",
    "tentative_covariance",
    "tentative_extents",
    "tentative_counts",
    "tentative_last_seen",
    "dormant_ids",
    "dormant_lines",
    "dormant_covariance",
    "dormant_extents",
    "dormant_hits",
    "feature_facings",
    "dormant_facings",
    "next_id",
    "scan_count",
    "num_matched_last",
)


# Fields a snapshot saved before them lacks (their value then: nothing dormant; such a file holds
# the dormant features in state/covariance as ordinary, uncorrelated features).
OPTIONAL_FIELDS = {
    "dormant_ids": np.zeros(0, dtype=np.int64),
    "dormant_lines": np.zeros((0, 2)),
    "dormant_covariance": np.zeros((0, 2, 2)),
    "dormant_extents": np.zeros((0, 2, 2)),
    "dormant_hits": np.zeros(0, dtype=np.int64),
    # ekf/line_sides: without them every feature's side is not known (it takes that of its next match)
    "feature_facings": np.zeros((0, 2)),
    "dormant_facings": np.zeros((0, 2)),
}


def _upgraded(snapshot):
    """A snapshot saved before tentative_covariance had tentative_lines (t, 5) = rho, alpha,
    var_rho, cov_rho_alpha, var_alpha (and extents (n, 4), which reshape as they are): split it.
    One saved before the dormant_* fields gets them empty."""
    missing = {k: v for k, v in OPTIONAL_FIELDS.items() if k not in snapshot}
    if missing:
        snapshot = dict(snapshot, **missing)
    if "tentative_covariance" in snapshot or "tentative_lines" not in snapshot:
        return snapshot
    lines = _real_array("tentative_lines", snapshot["tentative_lines"]).reshape(-1, 5)
    c00, c01, c11 = lines[:, 2], lines[:, 3], lines[:, 4]
    covariance = np.stack([np.stack([c00, c01], axis=1), np.stack([c01, c11], axis=1)], axis=1)
    return dict(snapshot, tentative_lines=lines[:, :2], tentative_covariance=covariance)


class EkfSlam:
    """The line-map EKF. All arrays returned are copies. The long calls release the GIL; every call takes the
    filter's own lock, so one filter may be shared between threads."""

    def __init__(self, config: EkfConfig = EkfConfig(), initial_pose: Sequence[float] = (0.0, 0.0, 0.0)):
        self.config = config
        x, y, theta = (float(v) for v in initial_pose)
        self._impl = _core.EkfSlam(config.to_cpp(), x, y, theta)
        self._lock = threading.Lock()

    @serialized
    def reset(self, pose: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        x, y, theta = (float(v) for v in pose)
        self._impl.reset(x, y, theta)

    @serialized
    def predict(self, u) -> None:
        """u = [u_x [m], u_y [m], u_theta [rad]]: odometry increment in the previous robot frame."""
        u = np.asarray(u, dtype=np.float64).ravel()
        if u.shape != (3,):
            raise ValueError("predict: u must have 3 entries [u_x, u_y, u_theta], got shape %s" % (u.shape,))
        self._impl.predict(u)

    @serialized
    def observe(self, lines: LineSet, view: Optional[ViewCone] = None) -> ObserveResult:
        """Associate, update and augment with robot-frame lines; `view` (robot frame) enables pruning."""
        return _observe_result(self._impl.observe(*_line_arrays(lines), _view_cone(view)))

    @serialized
    def observe_begin(self, lines: LineSet, view: Optional[ViewCone] = None) -> None:
        """observe in two halves, for a caller that publishes the pose in between: this one checks the input (bad
        lines or view: ValueError, filter unchanged) and does the gating, the association and the mean update
        x += K v (O(N m)); pose and pose_covariance are then the posterior, and covariance, features(),
        get_snapshot(), predict and observe raise RuntimeError until observe_end."""
        self._impl.observe_begin(*_line_arrays(lines), _view_cone(view))

    @staticmethod
    def check_view(view: ViewCone) -> None:
        """ValueError (the message observe_begin would give) unless observe_begin would take `view`: a caller can
        refuse a scan before its predict, so that a refused scan changes nothing."""
        _core.EkfSlam.validate_view(_view_cone(view))

    @serialized
    def observe_end(self) -> ObserveResult:
        """The rest of observe: P -= K S K^T (O(N^2 m)), extents, merging, pruning (observe_begin's view), new
        features."""
        return _observe_result(self._impl.observe_end())

    @property
    @serialized
    def observe_pending(self) -> bool:
        """Between observe_begin and observe_end."""
        return self._impl.observe_pending

    @property
    @serialized
    def pose(self) -> np.ndarray:
        return self._impl.pose

    @property
    @serialized
    def pose_covariance(self) -> np.ndarray:
        return self._impl.pose_covariance

    @property
    @serialized
    def state(self) -> np.ndarray:
        return self._impl.state

    @property
    @serialized
    def covariance(self) -> np.ndarray:
        return self._impl.covariance

    @serialized
    def features(self) -> FeatureSet:
        return _feature_set(self._impl.features())

    @serialized
    def tentative_features(self) -> FeatureSet:
        return _feature_set(self._impl.tentative_features())

    @property
    @serialized
    def num_features(self) -> int:
        return self._impl.num_features

    @property
    @serialized
    def num_tentative(self) -> int:
        return self._impl.num_tentative

    @property
    @serialized
    def num_dormant(self) -> int:
        """Features outside the active window (not in the state; they re-enter when the robot comes
        back)."""
        return self._impl.num_dormant

    @serialized
    def dormant_features(self) -> FeatureSet:
        """The features outside the active window (ids ascending), with the marginal each one left
        with."""
        return _feature_set(self._impl.dormant_features())

    def dormant_ids(self) -> np.ndarray:
        return self.dormant_features().ids

    @serialized
    def map_features(self) -> FeatureSet:
        """Every feature of the map: those in the state (features()), then the dormant ones."""
        active = _feature_set(self._impl.features())
        dormant = _feature_set(self._impl.dormant_features())
        return FeatureSet(*(np.concatenate([a, d]) for a, d in zip(active, dormant)))

    @property
    @serialized
    def num_matched_last(self) -> int:
        return self._impl.num_matched_last

    @property
    @serialized
    def num_motion_checks(self) -> int:
        """Scan matches the motion check ran since construction or reset()."""
        return self._impl.num_motion_checks

    @property
    @serialized
    def motion_k_theta_estimate(self) -> float:
        """[rad^2/rad] the heading noise the predict uses: motion_k_theta or its online estimate (motion_adapt)."""
        return self._impl.motion_k_theta_estimate

    @property
    @serialized
    def num_motion_outliers(self) -> int:
        """Scans whose odometry increment the motion check took as an outlier (predict redone)."""
        return self._impl.num_motion_outliers

    @property
    @serialized
    def num_noise_floor_updates(self) -> int:
        """Updates redone with a noise floor: a prior too wide (e.g. after absurd odometry) for double precision to
        update with the lines; each update was weakened, not dropped."""
        return self._impl.num_noise_floor_updates

    @property
    @serialized
    def num_reentries_held(self) -> int:
        """Times a dormant feature in range was held back by ekf/window_reentry_check (once per scan held)."""
        return self._impl.num_reentries_held

    @property
    @serialized
    def entropy(self) -> float:
        """1/2 ln((2 pi e)^3 det P_rr) [nats]; -inf while P_rr is singular."""
        return self._impl.entropy

    @serialized
    def get_snapshot(self) -> dict:
        """The whole filter as a dict of arrays (what save() writes): feature_extents (n, 2, 2),
        tentative_lines (t, 2) with tentative_covariance (t, 2, 2), tentative_extents (t, 2, 2); state and
        covariance of the active features, the dormant ones as dormant_lines (d, 2) with their 2x2 marginals
        dormant_covariance (d, 2, 2) and dormant_extents (d, 2, 2)."""
        s = self._impl.snapshot()
        return {name: np.asarray(getattr(s, name)) for name in SNAPSHOT_FIELDS}

    @serialized
    def set_snapshot(self, snapshot: dict) -> None:
        """Replace the whole filter; ValueError (filter unchanged) if the arrays are inconsistent."""
        s = _core.EkfSnapshot()
        try:
            snapshot = _upgraded(snapshot)
            n_tent = np.asarray(snapshot["tentative_ids"]).size
            n_dormant = np.asarray(snapshot["dormant_ids"]).size
            shapes = {
                "feature_extents": (-1, 2, 2),
                "tentative_lines": (n_tent, 2),
                "tentative_covariance": (n_tent, 2, 2),
                "tentative_extents": (n_tent, 2, 2),
                "dormant_lines": (n_dormant, 2),
                "dormant_covariance": (n_dormant, 2, 2),
                "dormant_extents": (n_dormant, 2, 2),
                "feature_facings": (-1, 2),
                "dormant_facings": (-1, 2),
            }
            for name in SNAPSHOT_FIELDS:
                value = _real_array(name, snapshot[name])
                if name in shapes:
                    value = value.reshape(shapes[name]).astype(np.float64)
                elif name in ("state", "covariance"):
                    value = value.astype(np.float64)
                else:
                    value = _integers(name, value)
                    if name in ("next_id", "scan_count", "num_matched_last"):
                        if len(value) != 1:
                            raise ValueError("set_snapshot: %s must be one integer" % name)
                        value = value[0]
                setattr(s, name, value)
        except KeyError as err:
            raise ValueError("set_snapshot: missing field %s" % err) from None
        except (TypeError, OverflowError) as err:  # e.g. a count beyond int32
            raise ValueError("set_snapshot: %s" % err) from None
        self._impl.restore(s)

    @serialized
    def set_pose(self, pose, pose_covariance) -> None:
        """The robot at pose (x, y, theta) with this 3x3 covariance, uncorrelated with the map (which is kept)."""
        self._impl.set_pose(np.asarray(pose, dtype=np.float64), np.asarray(pose_covariance, dtype=np.float64))

    @serialized
    def replace_covariance(self, features, C) -> None:
        """The covariance of the pose and of the features at state indices `features` replaced by C ((3 + 2k)
        square, symmetric positive definite), uncorrelated with the other features (a back end's marginals)."""
        self._impl.replace_covariance([int(j) for j in features], np.asarray(C, dtype=np.float64))

    @serialized
    def map_reference(self):
        """The filter now, as the reference restore_map() returns the features to (an opaque core snapshot)."""
        return self._impl.snapshot()

    @serialized
    def restore_map(self, reference) -> None:
        """Every feature's mean, covariance, extent and counts back to map_reference()'s, the pose-map
        cross-covariance zero, tentative lines dropped (localization on a fixed map). ValueError when the features
        are no longer the reference's."""
        self._impl.restore_map(reference)

    @serialized
    def restore_map_keep_short_term(self, reference, drop_ids=()) -> None:
        """Localization with a short-term window: the filter's first features are map_reference()'s and go back
        to it as in restore_map() (uncorrelated with the pose and with the features after them); the features after
        them (entered since: short-term landmarks, e.g. moved furniture) keep their estimate and their correlation
        with the pose, except those whose ids are in drop_ids, removed; tentative lines are kept. ValueError when
        the first features are no longer the reference's."""
        self._impl.restore_map_keep_short_term(reference, [int(i) for i in drop_ids])

    def save(self, path) -> None:
        """Write the filter and its config to a .npz atomically (temp file in the same directory + os.replace)."""
        path = os.fspath(path)
        arrays = self.get_snapshot()
        arrays["config_json"] = np.array(json.dumps(dataclasses.asdict(self.config)))
        # Named .NAME.PID.XXXX.tmp: ekf_rgbd_slam's save recovery removes those of killed processes.
        fd, tmp = tempfile.mkstemp(
            prefix=".%s.%d." % (os.path.basename(path), os.getpid()),
            suffix=".tmp",
            dir=os.path.dirname(os.path.abspath(path)),
        )
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # as open() would create it, not mkstemp's 0600
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path) -> "EkfSlam":
        """ValueError naming the file for anything that is not a filter saved by save()."""
        path = os.fspath(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                config = EkfConfig(**json.loads(str(data["config_json"])))
                # Files saved before tentative_covariance have tentative_lines (t, 5), before the dormant_*
                # fields none (_upgraded).
                optional = ("tentative_covariance",) + tuple(OPTIONAL_FIELDS)
                arrays = {name: data[name] for name in SNAPSHOT_FIELDS if name not in optional or name in data.files}
        except (KeyError, TypeError, ValueError, EOFError, zipfile.BadZipFile) as err:
            raise ValueError("%s: not a saved EkfSlam filter (%s)" % (path, err)) from None
        slam = cls(config)
        slam.set_snapshot(arrays)
        return slam


def _real_array(name, value):
    """value as a numeric array; complex, object and string arrays are refused (astype would drop or fail)."""
    array = np.asarray(value)
    if array.dtype.kind not in "biuf":
        raise ValueError("set_snapshot: %s must be a real numeric array, got dtype %s" % (name, array.dtype))
    return array


def _integers(name, array):
    """The entries of an integer field; floats only when they hold whole numbers."""
    flat = array.ravel()
    if flat.dtype.kind == "f" and not np.all(np.isfinite(flat) & (flat == np.round(flat))):
        raise ValueError("set_snapshot: %s must hold integers" % name)
    if flat.dtype.kind == "f" and flat.size and np.max(np.abs(flat)) >= 2.0**63:
        raise ValueError("set_snapshot: %s beyond int64" % name)
    return [int(v) for v in flat]


def motion_model(x_r, u):
    """(x_r (+) u, J_f_x, J_f_u)."""
    return _core.ekf_motion_model(np.asarray(x_r, float), np.asarray(u, float))


def measurement_model(x_r, m_j):
    """(h(x_r, m_j) robot-frame line with rho >= 0, J_h_xr (2, 3), J_h_mj (2, 2))."""
    return _core.ekf_measurement_model(np.asarray(x_r, float), np.asarray(m_j, float))


def augmentation_model(x_r, z):
    """(g(x_r, z) map-frame line with rho >= 0, J_g_xr (2, 3), J_g_z (2, 2))."""
    return _core.ekf_augmentation_model(np.asarray(x_r, float), np.asarray(z, float))


def motion_noise(config: EkfConfig, u) -> np.ndarray:
    """Process noise Q (3, 3) of increment u."""
    return _core.ekf_motion_noise(config.to_cpp(), np.asarray(u, float))


def chi2_quantile_even(dof: int, p: float) -> float:
    return _core.chi2_quantile_even(int(dof), float(p))


__all__ = [
    "EkfConfig",
    "EkfSlam",
    "ViewCone",
    "ObserveResult",
    "FeatureSet",
    "motion_model",
    "measurement_model",
    "augmentation_model",
    "motion_noise",
    "chi2_quantile_even",
]
