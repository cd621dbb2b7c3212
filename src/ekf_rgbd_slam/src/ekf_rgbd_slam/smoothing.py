"""Fixed-map smoothing: the trajectory re-estimated against the final line map (ROS-free).

The EKF reports each pose as filtered at its own time. When a loop closes, the update moves the map and the current
pose, but not the poses written before, so an early pose and a late one at the same place disagree by the correction.
Given the final map, the maximum a posteriori trajectory under the filter's own models

    odometry   between(x[k-1], x[k]) = u[k] + N(0, Q(u[k]))            (EkfConfig motion noise)
    lines      z = h(x[k], m_j) + N(0, R + J_m P_j J_m^T)               (every match the filter made; m_j and its
                                                                        marginal covariance P_j from the final map)

is a sparse least-squares problem whose normal equations are block tridiagonal (3x3 blocks). It is solved by
Gauss-Newton from the filtered trajectory, with Huber weights on the lines, via LAPACK's banded Cholesky
(scipy.linalg.solveh_banded): O(T) per iteration for T poses. The map itself is not re-estimated (that would be full
smoothing and mapping); features pruned later lose their matches, merged ones follow the feature they went into.
"""
import math
from typing import NamedTuple

import numpy as np
from scipy.linalg import solveh_banded

from slam_core.ekf import motion_noise

from ekf_rgbd_slam.scoring import relative_pose, wrap_angle

HUBER_K = math.sqrt(5.991)  # [Mahalanobis] lines beyond the 95 % chi^2 (2 dof) radius are down-weighted
ODOMETRY_VAR_FLOOR = np.array([1e-6, 1e-6, 1e-6])  # [m^2, m^2, rad^2] standing still is not infinitely certain
FIRST_POSE_VAR = np.array([1e-6, 1e-6, 1e-6])  # [m^2, m^2, rad^2] prior on the first pose at its filtered value


class MatchLog:
    """What smoothing needs from each processed scan: the odometry increment and the filter's matches."""

    def __init__(self):
        self.increments = []  # (3,) per scan; the first scan's is zeros (no predecessor)
        self.pose_index, self.feature_ids, self.z, self.R = [], [], [], []
        self.merged_into = {}  # removed feature id -> the id it was merged into

    def __len__(self):
        return len(self.increments)

    def add(self, increment, observation):
        k = len(self.increments)
        self.increments.append(np.zeros(3) if increment is None else np.asarray(increment, dtype=float))
        n = len(observation.matched_feature_ids)
        if n:
            self.pose_index.append(np.full(n, k, dtype=np.int64))
            self.feature_ids.append(observation.matched_feature_ids)
            self.z.append(observation.matched_z)
            self.R.append(observation.matched_covariance)
        for removed, kept in observation.merged_ids:
            self.merged_into[int(removed)] = int(kept)

    def resolve(self, feature_id):
        """The id a feature's matches belong to now (following merges)."""
        seen = set()
        while feature_id in self.merged_into and feature_id not in seen:
            seen.add(feature_id)
            feature_id = self.merged_into[feature_id]
        return feature_id


class _Linearization(NamedTuple):
    e: np.ndarray  # (T-1, 3) odometry residuals, with A, B (T-1, 3, 3) their Jacobians by x[k-1] and x[k]
    A: np.ndarray
    B: np.ndarray
    r: np.ndarray  # (n, 2) line residuals, J (n, 2, 3) by their pose, Wh (n, 2, 2) Huber-weighted information
    J: np.ndarray
    Wh: np.ndarray
    d: np.ndarray  # (n,) Mahalanobis distance of each line residual
    p0: np.ndarray  # (3,) first pose minus its prior
    cost: float


class SmoothingResult(NamedTuple):
    poses: np.ndarray  # (T, 3) x, y, theta
    iterations: int
    matches_used: int  # line matches whose feature is in the final map
    matches_downweighted: float  # share of those beyond the Huber radius at the solution
    cost_initial: float  # 0.5 * weighted squared residuals at the filtered trajectory
    cost_final: float


def _between_and_jacobians(a, b):
    """e = between(a, b) for pose arrays (n, 3), with de/da and de/db (n, 3, 3)."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    e = relative_pose(a, b)
    n = len(a)
    A = np.zeros((n, 3, 3))
    A[:, 0, 0], A[:, 0, 1], A[:, 0, 2] = -c, -s, -s * dx + c * dy
    A[:, 1, 0], A[:, 1, 1], A[:, 1, 2] = s, -c, -c * dx - s * dy
    A[:, 2, 2] = -1.0
    B = np.zeros((n, 3, 3))
    B[:, 0, 0], B[:, 0, 1], B[:, 1, 0], B[:, 1, 1], B[:, 2, 2] = c, s, -s, c, 1.0
    return e, A, B


def _line_residuals(x, m, z):
    """r = z - h(x, m) for robot poses x (n, 3), map lines m (n, 2) and observed lines z (n, 2), with dr/dx (n, 2, 3)
    and dh/dm (n, 2, 2); the same opposite-normal conventions as the filter (h with rho >= 0; a residual angle beyond
    90 deg compares with the opposite normal)."""
    c, s = np.cos(m[:, 1]), np.sin(m[:, 1])
    h = np.stack([m[:, 0] - x[:, 0] * c - x[:, 1] * s, wrap_angle(m[:, 1] - x[:, 2])], axis=1)
    n = len(x)
    J_x = np.zeros((n, 2, 3))  # dh/dx
    J_x[:, 0, 0], J_x[:, 0, 1], J_x[:, 1, 2] = -c, -s, -1.0
    J_m = np.zeros((n, 2, 2))
    J_m[:, 0, 0], J_m[:, 0, 1], J_m[:, 1, 1] = 1.0, x[:, 0] * s - x[:, 1] * c, 1.0
    behind = h[:, 0] < 0.0
    h[behind] = np.stack([-h[behind, 0], wrap_angle(h[behind, 1] + np.pi)], axis=1)
    J_x[behind, 0] *= -1.0
    J_m[behind, 0] *= -1.0
    r = np.stack([z[:, 0] - h[:, 0], wrap_angle(z[:, 1] - h[:, 1])], axis=1)
    through = np.abs(r[:, 1]) > 0.5 * np.pi
    r[through] = np.stack([z[through, 0] + h[through, 0], wrap_angle(z[through, 1] - h[through, 1] - np.pi)], axis=1)
    J_x[through, 0] *= -1.0
    J_m[through, 0] *= -1.0
    return r, -J_x, J_m


def _to_band(diag, upper):
    """Block tridiagonal symmetric matrix (diag (T, 3, 3), upper (T-1, 3, 3) = block (k, k+1)) -> solveh_banded's
    upper form with 5 super-diagonals."""
    T = len(diag)
    ab = np.zeros((6, 3 * T))
    for a in range(3):
        for b in range(a, 3):
            ab[5 + a - b, 3 * np.arange(T) + b] = diag[:, a, b]
        for b in range(3):
            ab[2 + a - b, 3 * np.arange(1, T) + b] = upper[:, a, b]
    return ab


def smooth_trajectory(poses, log, features, ekf_config, max_iterations=10, tolerance=1e-6):
    """Re-estimate `poses` (T, 3: the filtered trajectory, one per MatchLog entry) against `features` (the final
    slam_core.ekf.FeatureSet). Returns a SmoothingResult."""
    x = np.array(poses, dtype=float).reshape(-1, 3)
    T = len(x)
    if T != len(log):
        raise ValueError("smooth_trajectory: %d poses but %d logged scans" % (T, len(log)))
    index = {int(i): j for j, i in enumerate(features.ids)}
    if log.pose_index:
        k_all = np.concatenate(log.pose_index)
        ids = np.array([index.get(log.resolve(int(i)), -1) for i in np.concatenate(log.feature_ids)], dtype=np.int64)
        keep = ids >= 0
        k_obs, f_obs = k_all[keep], ids[keep]
        z = np.concatenate(log.z)[keep]
        R = np.concatenate(log.R)[keep]
    else:
        k_obs = f_obs = np.zeros(0, dtype=np.int64)
        z, R = np.zeros((0, 2)), np.zeros((0, 2, 2))
    m = np.stack([features.rho, features.alpha], axis=1)[f_obs]
    P_m = features.covariance[f_obs]
    u = np.array(log.increments[1:]).reshape(-1, 3)
    Q = np.array([np.diag(np.diag(motion_noise(ekf_config, ui)) + ODOMETRY_VAR_FLOOR) for ui in u]).reshape(-1, 3, 3)
    omega_odo = np.linalg.inv(Q)
    x0 = x[0].copy()

    def linearize(x):
        e, A, B = _between_and_jacobians(x[:-1], x[1:])
        e = e - u
        e[:, 2] = wrap_angle(e[:, 2])
        r, J, J_m = _line_residuals(x[k_obs], m, z)
        S = R + J_m @ P_m @ np.transpose(J_m, (0, 2, 1))
        W = np.linalg.inv(S)
        d2 = np.einsum("ni,nij,nj->n", r, W, r)
        d = np.sqrt(np.maximum(d2, 0.0))
        huber = np.where(d > HUBER_K, HUBER_K / np.maximum(d, 1e-12), 1.0)
        cost = 0.5 * np.einsum("ni,nij,nj->", e, omega_odo, e) + np.sum(
            np.where(d > HUBER_K, HUBER_K * d - 0.5 * HUBER_K ** 2, 0.5 * d2))
        p0 = np.array([x[0, 0] - x0[0], x[0, 1] - x0[1], wrap_angle(x[0, 2] - x0[2])])
        cost += 0.5 * float(np.sum(p0 ** 2 / FIRST_POSE_VAR))
        return _Linearization(e, A, B, r, J, W * huber[:, None, None], d, p0, cost)

    def normal_equations(lin):
        e, A, B, r, J, Wh, _, p0, _ = lin
        diag = np.zeros((T, 3, 3))
        grad = np.zeros((T, 3))
        At_O = np.transpose(A, (0, 2, 1)) @ omega_odo
        Bt_O = np.transpose(B, (0, 2, 1)) @ omega_odo
        diag[:-1] += At_O @ A
        diag[1:] += Bt_O @ B
        upper = At_O @ B
        grad[:-1] += np.einsum("nij,nj->ni", At_O, e)
        grad[1:] += np.einsum("nij,nj->ni", Bt_O, e)
        Jt_W = np.transpose(J, (0, 2, 1)) @ Wh
        np.add.at(diag, k_obs, Jt_W @ J)
        np.add.at(grad, k_obs, np.einsum("nij,nj->ni", Jt_W, r))
        diag[0] += np.diag(1.0 / FIRST_POSE_VAR)
        grad[0] += p0 / FIRST_POSE_VAR
        return diag, upper, grad

    lin = linearize(x)
    cost_initial = lin.cost
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        diag, upper, grad = normal_equations(lin)
        delta = -solveh_banded(_to_band(diag, upper), grad.ravel()).reshape(T, 3)
        step = 1.0
        while True:  # halve the step until the cost does not grow (Gauss-Newton with a simple line search)
            trial = x + step * delta
            trial[:, 2] = wrap_angle(trial[:, 2])
            trial_lin = linearize(trial)
            if trial_lin.cost <= lin.cost or step < 1e-3:
                break
            step *= 0.5
        if trial_lin.cost > lin.cost:
            break
        x, lin = trial, trial_lin
        if np.max(np.abs(step * delta)) < tolerance:
            break
    return SmoothingResult(x, iterations, int(len(k_obs)), float(np.mean(lin.d > HUBER_K)) if len(lin.d) else 0.0,
                           float(cost_initial), float(lin.cost))
