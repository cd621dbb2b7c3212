"""Global localization on a saved map: the robot's pose from its recent scans, with no guess
(ROS-free).

Inputs: the map's lines (map frame; Hessian form rho >= 0, alpha [rad], and the visible extent of
each, as the filter keeps them), its occupancy grid (int8 -1 / 0 / 100), and a window of the last
scans linked by odometry, each as its lines and a subsample of its beam endpoints (robot frame
[m]), all moved into the newest scan's robot frame by the odometry between them.

1. Hypotheses: an observed line i matched to map line j with orientation s = +-1 (the observed
   normal rotated onto s n_j) fixes the heading theta = alpha_j - alpha_i (+ pi when s = -1) and
   one linear equation n_j . t = rho_j - s rho_i on the position t; two non-parallel lines whose
   headings agree fix the pose. Every pair of the window's longest non-parallel lines is tried
   against every pair of map lines; a hypothesis is kept when the robot stands on a free cell and
   both observed segments overlap their map lines' extents.
2. Score: the grid's likelihood field f = exp(-d^2 / (2 sigma^2)) (d: distance to the nearest
   occupied cell) at the window's beam endpoints placed by the hypothesis (each scan's at its
   pose by odometry from it): the log likelihood sum log(FLOOR + (1 - FLOOR) f), the window's
   poses off the free cells penalized, ranks the hypotheses; the best few are refined by a
   shrinking local search.
3. Answer: the best hypothesis when its mean f is >= global_min_score (the scans fit the map) and
   its log likelihood beats every hypothesis farther than global_distinct_xy / _theta from it by
   global_margin (a likelihood ratio); otherwise None (ambiguous, e.g. a symmetric building or a
   corridor: drive on, the window grows along the odometry and the next search decides).
"""

import collections
import math

import numpy as np
from scipy.ndimage import distance_transform_edt

from slam_core.geometry import between, compose, wrap_angle

OCCUPIED = 100
FREE = 0
LIKELIHOOD_SIGMA = 0.1  # [m] of the likelihood field (2 cells of a 0.05 m grid)
# A beam endpoint far from every wall: unexplained (clutter, moved furniture), not impossible.
CONTRADICTION_DISTANCE = 0.3  # [m] a beam endpoint on a free cell this far from any wall contradicts the map
MIN_EVIDENCE_POINTS = 10  # beam endpoints a scan needs to count as evidence of a kidnap
FLOOR = 0.05
MIN_CROSSING = math.radians(30.0)  # two lines closer to parallel than this do not fix a pose
HEADING_TOLERANCE = math.radians(4.0)  # two matched lines' headings agree within this
OVERLAP_MARGIN = 0.3  # [m] an observed segment may reach this far past its map line's extent
HYPOTHESIS_LINES = 8  # the window's longest lines used to make hypotheses
# Hypotheses scored on the whole window after a first score on PRESCORE_POINTS of its beams.
PRESCORED = 300
PRESCORE_POINTS = 150
REFINED = 20  # best hypotheses refined locally ...
REFINE_POINTS = 600  # ... on this many of the window's beams
BIN_XY, BIN_THETA = 0.1, math.radians(2.0)  # [m], [rad] hypotheses in one bin are one
THETA_BINS = 180  # 2 pi / BIN_THETA


class SearchResult(collections.namedtuple("SearchResult", "pose score evidence hypotheses window_scans")):
    """pose (x, y, theta) on the map, or None when the search does not answer; score: the best
    hypothesis's mean likelihood of the window's beams; evidence: its log likelihood minus the
    best distinct one's (inf when none); how many hypotheses were scored, the window's length."""


def transform_points(pose, points):
    """(N, 2) points in the frame of pose (x, y, theta) -> the pose's parent frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.column_stack(
        [pose[0] + c * points[:, 0] - s * points[:, 1], pose[1] + s * points[:, 0] + c * points[:, 1]]
    )


def transform_lines(pose, rho, alpha, endpoints):
    """Lines (rho, alpha, endpoints (n, 2, 2)) in the frame of pose -> its parent frame, rho kept >=
    0.
    """
    alpha_out = alpha + pose[2]
    rho_out = rho + np.cos(alpha_out) * pose[0] + np.sin(alpha_out) * pose[1]
    flip = rho_out < 0.0
    rho_out = np.where(flip, -rho_out, rho_out)
    alpha_out = wrap_angle(np.where(flip, alpha_out + math.pi, alpha_out))
    ends = transform_points(pose, endpoints.reshape(-1, 2)).reshape(-1, 2, 2)
    return rho_out, alpha_out, ends


class ScanWindow:
    """The last scans (lines and beam endpoints, robot frame) with their odometry poses."""

    def __init__(self, max_scans):
        self.scans = collections.deque(maxlen=max_scans)

    def __len__(self):
        return len(self.scans)

    def copy(self):
        """A window of the same scans that later add() / keep_last() on this one leave as it is (the
        scans' arrays are shared: they are never changed)."""
        other = ScanWindow(self.scans.maxlen)
        other.scans.extend(self.scans)
        return other

    def keep_last(self, n):
        while len(self.scans) > n:
            self.scans.popleft()

    def add(self, odom_pose, rho, alpha, endpoints, points):
        self.scans.append(
            (
                np.asarray(odom_pose, dtype=float),
                np.asarray(rho, dtype=float),
                np.asarray(alpha, dtype=float),
                np.asarray(endpoints, dtype=float).reshape(-1, 2, 2),
                np.asarray(points, dtype=float).reshape(-1, 2),
            )
        )

    def in_newest_frame(self):
        """(poses (W, 3), points (N, 2), point_scan (N,), rho, alpha, endpoints, line_scan) in the
        newest scan's robot frame; poses are each scan's robot pose in that frame."""
        newest = self.scans[-1][0]
        poses, points, point_scan, rho, alpha, ends, line_scan = [], [], [], [], [], [], []
        for k, (odom, r, a, e, p) in enumerate(self.scans):
            rel = between(newest, odom)
            poses.append(rel)
            points.append(transform_points(rel, p))
            point_scan.append(np.full(len(p), k))
            lr, la, le = transform_lines(rel, r, a, e)
            rho.append(lr)
            alpha.append(la)
            ends.append(le)
            line_scan.append(np.full(len(r), k))
        return (
            np.array(poses),
            np.vstack(points),
            np.concatenate(point_scan),
            np.concatenate(rho),
            np.concatenate(alpha),
            np.vstack(ends),
            np.concatenate(line_scan),
        )


class GlobalSearch:
    """Pose hypotheses from line pairs against the map's lines, decided by the grid. config:
    MapConfig (global_*)."""

    def __init__(self, config, rho, alpha, extents, occupancy):
        """rho, alpha (n,) the map's lines, extents (n, 2, 2) their visible endpoints; occupancy
        (data, GridInfo)."""
        self.config = config
        self.rho = np.asarray(rho, dtype=float)
        self.alpha = np.asarray(alpha, dtype=float)
        self.extents = np.asarray(extents, dtype=float).reshape(-1, 2, 2)
        self.normal = np.column_stack([np.cos(self.alpha), np.sin(self.alpha)])
        direction = np.column_stack([-self.normal[:, 1], self.normal[:, 0]])
        u = np.einsum("nkd,nd->nk", self.extents, direction)
        self.direction, self.extent_lo, self.extent_hi = direction, u.min(axis=1), u.max(axis=1)
        self.length = self.extent_hi - self.extent_lo
        data, info = occupancy
        cells = np.asarray(data, dtype=np.int8).reshape(info.height, info.width)
        self.info = info
        # Padded by one cell of "unknown" all round: a point off the grid reads the border (field 0,
        # not free).
        self.free = np.pad(cells == FREE, 1, mode="constant", constant_values=False).ravel()
        distance = distance_transform_edt(cells != OCCUPIED) * info.resolution
        field = np.pad(np.exp(-0.5 * (distance / LIKELIHOOD_SIGMA) ** 2), 1, mode="constant")
        self.field = field.astype(np.float32).ravel()
        self.log_field = np.log(FLOOR + (1.0 - FLOOR) * field).astype(np.float32).ravel()

    @classmethod
    def from_saved(cls, config, features, occupancy):
        """From the filter's FeatureSet of a loaded map and its occupancy."""
        return cls(config, features.rho, features.alpha, features.extents, occupancy)

    # -- the grid ----------------------------------------------------------------------------------
    def _cells(self, x, y):
        """Flat indices into the padded grids of map points x, y (same shapes) [m]."""
        info = self.info
        col = np.clip(np.floor((x - info.origin_x) / info.resolution) + 1.0, 0, info.width + 1).astype(np.int64)
        row = np.clip(np.floor((y - info.origin_y) / info.resolution) + 1.0, 0, info.height + 1).astype(np.int64)
        return row * (info.width + 2) + col

    def field_at(self, xy, log=False):
        """The likelihood field (log: log(FLOOR + (1 - FLOOR) f)) at map points (..., 2)."""
        return np.take(self.log_field if log else self.field, self._cells(xy[..., 0], xy[..., 1]))

    def free_at(self, xy):
        return np.take(self.free, self._cells(xy[..., 0], xy[..., 1]))

    def contradicted_fraction(self, pose, points):
        """The fraction of points (N, 2, robot frame) that pose (3,) puts on free cells farther than
        CONTRADICTION_DISTANCE from every occupied one: returns where the map knows free space."""
        if not len(points):
            return 0.0
        c, s = math.cos(pose[2]), math.sin(pose[2])
        xy = np.column_stack(
            [pose[0] + c * points[:, 0] - s * points[:, 1], pose[1] + s * points[:, 0] + c * points[:, 1]]
        )
        far = self.field_at(xy) < math.exp(-0.5 * (CONTRADICTION_DISTANCE / LIKELIHOOD_SIGMA) ** 2)
        return float(np.mean(self.free_at(xy) & far))

    def score_poses(self, poses, points, window_poses=None, log=False):
        """Mean likelihood of points (N, 2, newest robot frame) at each pose (H, 3), times the
        fraction of window_poses (W, 3, same frame) that land on free cells; log: the log
        likelihood instead, each point's log(FLOOR + (1 - FLOOR) field) summed, each pose off the
        free cells counting as N / W points at FLOOR."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        out = np.zeros(len(poses))
        if not len(points):
            return out
        chunk = max(1, 2000000 // len(points))
        for lo in range(0, len(poses), chunk):
            p = poses[lo : lo + chunk]
            c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
            xy = np.stack(
                [p[:, 0:1] + c * points[:, 0] - s * points[:, 1], p[:, 1:2] + s * points[:, 0] + c * points[:, 1]],
                axis=-1,
            )
            field = self.field_at(xy, log)
            score = field.sum(axis=1, dtype=np.float64) if log else field.mean(axis=1, dtype=np.float64)
            if window_poses is not None and len(window_poses):
                w = window_poses
                wxy = np.stack([p[:, 0:1] + c * w[:, 0] - s * w[:, 1], p[:, 1:2] + s * w[:, 0] + c * w[:, 1]], axis=-1)
                free = self.free_at(wxy).mean(axis=1)
                score = score + (1.0 - free) * len(points) * math.log(FLOOR) if log else score * free
            out[lo : lo + chunk] = score
        return out

    # -- hypotheses --------------------------------------------------------------------------------
    def hypotheses(self, rho, alpha, endpoints):
        """(H, 3) poses (newest robot frame -> map) from pairs of the observed lines (robot frame)."""
        lengths = np.linalg.norm(endpoints[:, 1] - endpoints[:, 0], axis=1)
        order = np.argsort(-lengths)[:HYPOTHESIS_LINES]
        m = len(self.rho)
        if m < 2:
            return np.zeros((0, 3))
        sign = np.repeat([1.0, -1.0], m)  # candidate k = (s, j): s = sign[k], j = k % m
        j_of = np.tile(np.arange(m), 2)
        alpha_sj = self.alpha[j_of] + np.where(sign < 0, math.pi, 0.0)
        out = []
        for a_pos, i1 in enumerate(order):
            for i2 in order[a_pos + 1 :]:
                if abs(math.sin(alpha[i1] - alpha[i2])) < math.sin(MIN_CROSSING):
                    continue
                # headings reduced to [0, 2 pi) for comparing them (wrapped only once averaged)
                th1 = np.mod(alpha_sj - alpha[i1], 2.0 * math.pi)
                th2 = np.mod(alpha_sj - alpha[i2], 2.0 * math.pi)
                fits1 = self.length[j_of] + 2.0 * OVERLAP_MARGIN >= lengths[i1]
                fits2 = self.length[j_of] + 2.0 * OVERLAP_MARGIN >= lengths[i2]
                th1, th2 = np.where(fits1, th1, np.nan), np.where(fits2, th2, np.nan)
                with np.errstate(invalid="ignore"):
                    # both in [0, 2 pi): agreeing headings differ by about 0 or 2 pi
                    d = np.abs(th1[:, None] - th2[None, :])
                    k1, k2 = np.nonzero((d < HEADING_TOLERANCE) | (d > 2.0 * math.pi - HEADING_TOLERANCE))
                keep = j_of[k1] != j_of[k2]
                k1, k2 = k1[keep], k2[keep]
                if not len(k1):
                    continue
                theta = np.arctan2(
                    np.sin(th1[k1]) + np.sin(th2[k2]), np.cos(th1[k1]) + np.cos(th2[k2])
                )  # their mean direction
                j1, j2 = j_of[k1], j_of[k2]
                n1, n2 = self.normal[j1], self.normal[j2]
                c1 = self.rho[j1] - sign[k1] * rho[i1]
                c2 = self.rho[j2] - sign[k2] * rho[i2]
                det = n1[:, 0] * n2[:, 1] - n1[:, 1] * n2[:, 0]
                x = (c1 * n2[:, 1] - c2 * n1[:, 1]) / det
                y = (n1[:, 0] * c2 - n2[:, 0] * c1) / det
                poses = np.column_stack([x, y, theta])
                keep = self.free_at(poses[:, :2])
                for i, j in ((i1, j1), (i2, j2)):
                    keep &= self._overlaps(poses, endpoints[i], lengths[i], j)
                out.append(poses[keep])
        if not out:
            out = [self._single_line_hypotheses(rho[order], alpha[order], endpoints[order], lengths[order])]
        poses = np.vstack(out)
        bins = np.column_stack(
            [
                np.round(poses[:, 0] / BIN_XY),
                np.round(poses[:, 1] / BIN_XY),
                np.mod(np.round(poses[:, 2] / BIN_THETA), THETA_BINS),
            ]
        ).astype(np.int64)
        _, first = np.unique(bins, axis=0, return_index=True)
        return poses[np.sort(first)]

    def _single_line_hypotheses(self, rho, alpha, endpoints, lengths):
        """Only parallel lines in view (a corridor): each line against each map line fixes the
        heading and the offset across it; the position along it is sampled every BIN_XY over the
        map line's extent."""
        out = []
        for i in range(len(rho)):
            for s in (1.0, -1.0):
                theta = wrap_angle(self.alpha + (0.0 if s > 0 else math.pi) - alpha[i])
                offset = self.rho - s * rho[i]  # n_j . t
                fits = np.nonzero(self.length + 2.0 * OVERLAP_MARGIN >= lengths[i])[0]
                for j in fits:
                    u = np.arange(self.extent_lo[j] - OVERLAP_MARGIN, self.extent_hi[j] + OVERLAP_MARGIN, BIN_XY)
                    t = offset[j] * self.normal[j] + u[:, None] * self.direction[j]
                    # u is where the observed segment's foot lands: t moves by the segment's own
                    # along-offset
                    c, sn = math.cos(theta[j]), math.sin(theta[j])
                    mid = 0.5 * (endpoints[i, 0] + endpoints[i, 1])
                    mid_along = (c * mid[0] - sn * mid[1]) * self.direction[j, 0] + (
                        sn * mid[0] + c * mid[1]
                    ) * self.direction[j, 1]
                    t = t - mid_along * self.direction[j]
                    poses = np.column_stack([t, np.full(len(u), theta[j])])
                    out.append(poses[self.free_at(poses[:, :2])])
        return np.vstack(out) if out else np.zeros((0, 3))

    def _overlaps(self, poses, ends, length, j):
        """Whether the observed segment ends (2, 2) placed by each pose overlaps map line j's
        extent.
        """
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        u = []
        for e in ends:
            px = poses[:, 0] + c * e[0] - s * e[1]
            py = poses[:, 1] + s * e[0] + c * e[1]
            u.append(px * self.direction[j, 0] + py * self.direction[j, 1])
        lo, hi = np.minimum(u[0], u[1]), np.maximum(u[0], u[1])
        overlap = np.minimum(hi, self.extent_hi[j] + OVERLAP_MARGIN) - np.maximum(
            lo, self.extent_lo[j] - OVERLAP_MARGIN
        )
        return overlap >= 0.5 * length

    # -- the search --------------------------------------------------------------------------------
    def search(self, window, tracked=None):
        """SearchResult for the newest scan of window (ScanWindow). tracked: the filter's pose (map
        frame), a hypothesis of its own: the answer must beat it too, or is it (after a stretch
        off the map)."""
        c = self.config
        if not len(window):
            return SearchResult(None, 0.0, 0.0, 0, 0)
        poses, points, _, rho, alpha, ends, line_scan = window.in_newest_frame()
        # Lines of three scans of the window (newest, middle, oldest): the same walls seen by every
        # scan would only repeat the same hypotheses.
        use = np.isin(line_scan, np.unique([len(window) - 1, len(window) // 2, 0]))
        hyps = self.hypotheses(rho[use], alpha[use], ends[use])
        if tracked is not None:
            hyps = np.vstack([np.asarray(tracked, dtype=float).reshape(1, 3), hyps])
        if not len(hyps):
            return SearchResult(None, 0.0, 0.0, 0, len(window))
        if len(hyps) > PRESCORED:  # a first score on a subsample of the window's beams
            sample = points[:: max(1, len(points) // PRESCORE_POINTS)]
            order = np.argsort(-self.score_poses(hyps, sample, poses, log=True))[:PRESCORED]
            if tracked is not None and 0 not in order:
                order = np.concatenate([[0], order[:-1]])
            hyps = hyps[order]
        log_l = self.score_poses(hyps, points, poses, log=True)
        best = np.argsort(-log_l)[:REFINED]
        hyps[best] = self._refine(hyps[best], points[:: max(1, len(points) // REFINE_POINTS)], poses)
        log_l[best] = self.score_poses(hyps[best], points, poses, log=True)
        b = int(np.argmax(log_l))
        d_xy = np.hypot(hyps[:, 0] - hyps[b, 0], hyps[:, 1] - hyps[b, 1])
        distinct = (d_xy > c.global_distinct_xy) | (np.cos(hyps[:, 2] - hyps[b, 2]) < math.cos(c.global_distinct_theta))
        evidence = float(log_l[b] - log_l[distinct].max()) if np.any(distinct) else math.inf
        score = float(self.score_poses(hyps[b], points, poses)[0])
        answer = score >= c.global_min_score and evidence >= c.global_margin
        pose = hyps[b].copy()
        pose[2] = wrap_angle(pose[2])
        return SearchResult(pose if answer else None, score, evidence, len(hyps), len(window))

    def _refine(self, poses, points, window_poses):
        """The poses (K, 3) after a shrinking 3 x 3 x 3 local search around each (log likelihood of
        points)."""
        step_xy, step_theta = 0.5 * BIN_XY, 0.5 * BIN_THETA
        offsets = np.array(
            [(dx, dy, dt) for dx in (0, -1, 1) for dy in (0, -1, 1) for dt in (0, -1, 1)], dtype=float
        )  # offset 0 first: a tie keeps the pose
        poses = np.array(poses, dtype=float)
        for _ in range(3):
            trial = poses[:, None, :] + offsets[None] * (step_xy, step_xy, step_theta)
            s = self.score_poses(trial.reshape(-1, 3), points, window_poses, log=True).reshape(len(poses), -1)
            poses = trial[np.arange(len(poses)), np.argmax(s, axis=1)]
            step_xy, step_theta = 0.5 * step_xy, 0.5 * step_theta
        return poses


def near(a, b, config):
    """Poses a and b within global_distinct_xy / _theta of each other."""
    return (
        math.hypot(a[0] - b[0], a[1] - b[1]) <= config.global_distinct_xy
        and abs(wrap_angle(a[2] - b[2])) <= config.global_distinct_theta
    )


def agrees(candidate, pose, odom_pose, config):
    """(pose, answers in a row): candidate (pose, odometry pose, count) of an earlier answer or
    None, carried to now by the odometry since; the count goes on when the new answer is near it.
    """
    if candidate is not None and near(compose(candidate[0], between(candidate[1], odom_pose)), pose, config):
        return pose, candidate[2] + 1
    return pose, 1


def beam_points(ranges, angle_min, angle_increment, range_min, range_max, mount, step):
    """Every step-th valid beam endpoint (N, 2) in the robot frame; mount (x, y, theta,
    upside_down).
    """
    r = np.asarray(ranges, dtype=float)[::step]
    sign = -1.0 if mount[3] else 1.0
    angles = mount[2] + sign * (angle_min + angle_increment * step * np.arange(len(r)))
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= range_min) & (r < range_max)
    r, angles = r[ok], angles[ok]
    return np.column_stack([mount[0] + r * np.cos(angles), mount[1] + r * np.sin(angles)])
