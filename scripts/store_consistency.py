#!/usr/bin/env python3
"""Consistency of an offline run's keyframe store against ground truth (a simulator run: OUT/map.slam.npz and
OUT/trajectory_ground_truth.tum).

  python3 scripts/store_consistency.py OUT [--config lds.yaml] [--top 15] [--resolve]

Ground truth is interpolated at each keyframe's stamp and aligned at the first keyframe (the back end's gauge).
Reports: the odometry factors' chi^2 at the true poses (3 dof: a mean far below 3 means the factor's covariance is
too loose, far above too tight); each landmark fitted to its observations at the true poses (Gauss-Newton, Huber
weights) and the bundle cost (Huber, as solve_bundle's) of every run of its observations (runs split where the
keyframes are more than 20 apart: a run after a long gap is a re-identification), the costliest first; with
--resolve, the global solve of the store as saved and with every observation off its landmark's true line
(chi^2 > 13.8) unassociated: what the wrong associations cost the solve.
"""

import argparse
import collections
import os
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHI2_OFF = 13.8  # chi^2 (2 dof) at 0.999: an observation this far off its landmark's true line is a wrong one


def main(argv=None):
    from slam_core import backend as kb
    from slam_core.geometry import compose, inverse
    from slam_core.ekf import augmentation_model

    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.trajectory import read_tum

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--config", default=os.path.join(REPO, "src", "ekf_rgbd_slam", "config", "lds.yaml"))
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--resolve", action="store_true")
    args = parser.parse_args(argv)

    arrays = np.load(os.path.join(args.out, "map.slam.npz"))
    state = {k[3:]: arrays[k] for k in arrays.files if k.startswith("kf/")}
    stamps, poses, path = state["kf_stamp"], state["kf_pose"], state["kf_path_length"]
    K = len(stamps)
    starts = np.concatenate([[0], np.cumsum(state["kf_num_lines"])])
    gt = read_tum(os.path.join(args.out, "trajectory_ground_truth.tum"))
    yaw = np.unwrap(gt.poses[:, 2])
    G = np.column_stack([np.interp(stamps, gt.stamps, gt.poses[:, 0]), np.interp(stamps, gt.stamps, gt.poses[:, 1])])
    G = np.column_stack([G, np.interp(stamps, gt.stamps, yaw)])
    T = compose(poses[0], inverse(G[0]))
    G = np.array([compose(T, g) for g in G])
    err = np.hypot(*(poses[:, :2] - G[:, :2]).T)
    print("%d keyframes; store poses vs ground truth: mean %.3f m, max %.3f m" % (K, err.mean(), err.max()))

    chi = []
    for k in range(1, K):
        r = kb.odometry_residual(G[k - 1], G[k], state["kf_odometry"][k])[0]
        chi.append(r @ np.linalg.solve(state["kf_odometry_covariance"][k], r))
    chi = np.array(chi)
    print(
        "odometry factors' chi^2 at the true poses (3 dof): mean %.3f, median %.3f, p95 %.3f"
        % (chi.mean(), np.median(chi), np.percentile(chi, 95))
    )

    z, R, lm = state["line_z"], state["line_R"], state["line_landmark"]
    obs = collections.defaultdict(list)
    for k in range(K):
        for i in range(starts[k], starts[k + 1]):
            if lm[i] >= 0:
                obs[int(lm[i])].append((k, i))

    def chi2(x, m, i):
        r = kb.line_residual(x, m, z[i])[0]
        return r @ np.linalg.solve(R[i], r)

    def fit(ol):
        k0, i0 = ol[len(ol) // 2]
        m = np.asarray(augmentation_model(G[k0], z[i0])[0], dtype=float)
        for _ in range(15):
            H, g = np.zeros((2, 2)), np.zeros(2)
            for k, i in ol:
                r, _, J = kb.line_residual(G[k], m, z[i])
                W = np.linalg.inv(R[i])
                c = r @ W @ r
                w = 1.0 if c <= 5.99 else np.sqrt(5.99 / c)
                H += w * J.T @ W @ J
                g += w * J.T @ W @ r
            dm = -np.linalg.solve(H, g)
            m = m + dm
            if np.abs(dm).max() < 1e-9:
                break
        return m

    backend_config = load_config({}, args.config)[0]
    delta2 = backend_config.backend.huber_delta**2

    def huber(s):
        return s if s <= delta2 else 2.0 * np.sqrt(delta2 * s) - delta2

    runs, off, total, wrong = [], 0, 0, []
    for lid, ol in obs.items():
        m = fit(ol)
        chis = np.array([chi2(G[k], m, i) for k, i in ol])
        off += int((chis > CHI2_OFF).sum())
        total += len(ol)
        wrong += [i for (k, i), c in zip(ol, chis) if c > CHI2_OFF]
        ks = np.array([k for k, _ in ol])
        s = 0
        for j in range(1, len(ks) + 1):
            if j == len(ks) or ks[j] - ks[j - 1] > 20:
                cost = 0.5 * sum(huber(c) for c in chis[s:j])
                runs.append((cost, lid, ks[s], ks[j - 1], path[ks[s]], j - s, int((chis[s:j] > CHI2_OFF).sum()), m))
                s = j
    runs.sort(key=lambda r: -r[0])
    cost_all = sum(r[0] for r in runs)
    print(
        "%d landmarks, %d observations; off their landmark's true line (chi^2 > %.1f): %d (%.1f %%); line cost at "
        "the truth %.0f (%.2f per line)"
        % (len(obs), total, CHI2_OFF, off, 100.0 * off / total, cost_all, cost_all / total)
    )
    acc = 0.0
    for cost, lid, k0, k1, p0, n, nb, m in runs[: args.top]:
        acc += cost
        print(
            "  cost %9.0f (%5.1f %% cumulated) landmark %5d (rho %.2f, alpha %.1f deg) keyframes %5d-%5d (from %.0f m "
            "of path): %d observations, %d off"
            % (cost, 100 * acc / max(cost_all, 1e-12), lid, m[0], np.degrees(m[1]), k0, k1, p0, n, nb)
        )
    if not args.resolve:
        return 0

    def resolve(st):
        b = kb.KeyframeBackend(backend_config.backend, backend_config.ekf)
        b.import_state(st)
        for _ in range(3):
            r = kb.solve(b.make_job(True, detect=False))
            b.apply(r)
        e = np.hypot(*(b.keyframe_poses()[:, 1:3] - G[:, :2]).T)
        return np.sqrt((e**2).mean()), r

    for what, st in (
        ("as saved", state),
        (
            "wrong observations unassociated",
            dict(state, line_landmark=np.where(np.isin(np.arange(len(lm)), wrong), -1, lm)),
        ),
    ):
        e, r = resolve(st)
        print(
            "global solve (3 rounds), %s: keyframe RMSE %.3f m, cost per line %.2f, outlying lines %d"
            % (what, e, r.final_cost / max(1, r.num_observations), r.num_outliers)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
