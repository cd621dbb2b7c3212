#!/usr/bin/env python3
"""Scan-matcher yardstick: match_scans on pairs of a CARMEN log's scans against the reference relative pose.

usage: scripts/match_accuracy.py LOG.log REFERENCE.tum [--mode motion|link] [--gap N] [--max-pairs N]

Pairs: records i, i+gap (both with a reference pose); --mode motion uses the front end's motion-check settings
(5 cm cells, window 0.3 m / 0.15 rad, the reference upsampled 4x as ekf_slam_motion.cpp does), --mode link the
back end's scan-link settings (BackendConfig defaults). Guess: the log's odometry increment. Everything in the laser
frame. Prints median / p90 of |heading error| and translation error for the match and for the odometry, the mean
NEES of the bounded matches (3 dof: ideal 3) and its median (ideal 2.37), and the fraction of valid matches.
"""

import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src/ekf_rgbd_slam/src"))
from ekf_rgbd_slam.carmen import read_log, scan_ranges  # noqa: E402
from ekf_rgbd_slam.trajectory import read_tum  # noqa: E402
from slam_core import _core  # noqa: E402
from slam_core.backend import BackendConfig  # noqa: E402
from slam_core.geometry import between, compose  # noqa: E402


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def upsample(r, k=4):
    out = []
    for i in range(len(r)):
        a = r[i]
        out.append(a)
        if i + 1 == len(r):
            break
        b = r[i + 1]
        same = np.isfinite(a) and np.isfinite(b) and a > 0 and b > 0 and abs(a - b) <= max(0.1, 0.05 * min(a, b))
        for j in range(1, k):
            t = j / k
            out.append((1 - t) * a + t * b if same else np.inf)
    return np.asarray(out, dtype=np.float32)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("reference")
    ap.add_argument("--mode", default="motion", choices=["motion", "link"])
    ap.add_argument("--gap", type=int, default=1)
    ap.add_argument("--max-pairs", type=int, default=400)
    ap.add_argument("--dump", default="")
    ap.add_argument("--no-refine", action="store_true", help="the correlative match alone")
    a = ap.parse_args()
    lasers = read_log(a.log).lasers
    ref = read_tum(a.reference)
    ref_by_t = {round(t, 3): p for t, p in zip(ref.stamps, ref.poses)}
    recs = [(r, ref_by_t.get(round(r.ipc_stamp_ns * 1e-9, 3))) for r in lasers]
    recs = [(r, p) for r, p in recs if p is not None]
    cfg = BackendConfig()
    if a.mode == "motion":
        import dataclasses

        cfg = dataclasses.replace(
            cfg,
            scan_link_resolution=0.05,
            scan_link_sigma=0.05,
            scan_link_window_xy=0.3,
            scan_link_window_theta=0.15,
            scan_link_max_range=10.0,
            scan_link_min_overlap=0.5,
        )
    ccfg = cfg.to_cpp()
    ccfg.scan_link_refine = not a.no_refine
    idx = list(range(0, len(recs) - a.gap))
    if len(idx) > a.max_pairs:
        idx = idx[:: max(1, len(idx) // a.max_pairs)][: a.max_pairs]
    rows = []
    for i in idx:
        (r0, p0), (r1, p1) = recs[i], recs[i + a.gap]
        mount = r0.robot_pose.inverse_compose(r0.laser_pose)
        M = np.array([mount.x, mount.y, mount.theta])
        rel_ref = between(compose(p0, M), compose(p1, M))
        rel_odo = between(np.array(tuple(r0.laser_pose)), np.array(tuple(r1.laser_pose)))
        s0, s1 = scan_ranges(r0), scan_ranges(r1)
        inc = r0.angular_res
        if a.mode == "motion":
            s0, inc0 = upsample(s0), inc / 4
        else:
            inc0 = inc
        if a.mode == "motion":
            # the binding takes one geometry for both scans: the scan on the reference's 4x beam grid with only its
            # own beams valid (the same endpoints as the motion check's)
            d = np.full(4 * (len(s1) - 1) + 1, np.inf, dtype=np.float32)
            d[::4] = s1
            s1 = d
        ok, rel, cov, overlap = _core.match_scans(
            [float(v) for v in s0], [float(v) for v in s1], r0.start_angle, inc0, 0.0, r0.max_range, rel_odo, ccfg
        )
        e_odo = rel_odo - rel_ref
        e_odo[2] = wrap(e_odo[2])
        row = dict(i=i, ok=ok, e_odo=e_odo)
        if ok:
            e = np.asarray(rel) - rel_ref
            e[2] = wrap(e[2])
            row.update(e=e, cov=np.asarray(cov), bounded=bool(np.all(np.diag(cov) < 100.0)))
        rows.append(row)
    ok = [r for r in rows if r["ok"]]
    print(
        "%s mode=%s gap=%d pairs=%d valid=%.2f"
        % (os.path.basename(a.log), a.mode, a.gap, len(rows), len(ok) / len(rows))
    )

    def stats(name, es):
        es = np.asarray(es)
        th = np.abs(es[:, 2])
        tr = np.hypot(es[:, 0], es[:, 1])
        print(
            "  %-9s heading med %.4f p90 %.4f rad | trans med %.4f p90 %.4f m"
            % (name, np.median(th), np.percentile(th, 90), np.median(tr), np.percentile(tr, 90))
        )

    stats("odometry", [r["e_odo"] for r in ok])
    stats("match", [r["e"] for r in ok])
    b = [r for r in ok if r["bounded"]]
    if b:
        nees = [float(r["e"] @ np.linalg.solve(r["cov"], r["e"])) for r in b]
        nth = [r["e"][2] ** 2 / r["cov"][2, 2] for r in b]
        sd = np.array([np.sqrt(np.diag(r["cov"])) for r in b])
        print(
            "  bounded %d: NEES mean %.2f median %.2f (ideal 3 / 2.37); heading NEES mean %.2f median %.2f; "
            "claimed sigma med theta %.4f x %.4f y %.4f"
            % (len(b), np.mean(nees), np.median(nees), np.mean(nth), np.median(nth), *np.median(sd, axis=0))
        )
    if a.dump:
        np.save(a.dump, rows, allow_pickle=True)


if __name__ == "__main__":
    main()
