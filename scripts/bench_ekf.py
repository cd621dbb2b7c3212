#!/usr/bin/env python3
"""Benchmark of one EKF scan step (association + sparse update) against the number of map features.

n features on a ring of walls, 10 observed lines that match 10 of them; median of repeated observe() calls (Python
call included) with min/max, and the log-log growth exponent. Writes bench_results/ekf.json and prints a table.
"""
import json
import math
import pathlib
import time

import numpy as np

from slam_core import LineSet
from slam_core.ekf import EkfConfig, EkfSlam, measurement_model

SIZES = (25, 50, 100, 200, 400, 800)
NUM_LINES = 10
REPEATS = 50
TARGET_MS_AT_200 = 0.5


def build(n, rng):
    """A filter holding n features (well separated lines) with a dense, correlated PSD covariance."""
    slam = EkfSlam(EkfConfig(min_observations=1, max_features=n))
    N = 3 + 2 * n
    alpha = ((np.arange(n) * 2.399963) % (2 * math.pi)) - math.pi  # golden-angle spread of normals
    rho = 2.0 + 10.0 * (np.arange(n) % 7) / 7.0
    state = np.concatenate([[0.0, 0.0, 0.0], np.ravel(np.c_[rho, alpha])])
    B = rng.standard_normal((N, 8)) * 0.01
    P = B @ B.T + np.diag(np.full(N, 1e-4))
    t = np.c_[-np.sin(alpha), np.cos(alpha)]
    foot = rho[:, None] * np.c_[np.cos(alpha), np.sin(alpha)]
    ext = np.stack([foot - 2 * t, foot + 2 * t], axis=1)  # (n, 2, 2)
    slam.set_snapshot(dict(state=state, covariance=P, feature_ids=np.arange(n), feature_extents=ext,
                           feature_hits=np.ones(n, int), feature_misses=np.zeros(n, int),
                           tentative_ids=np.zeros(0, int), tentative_lines=np.zeros((0, 2)),
                           tentative_covariance=np.zeros((0, 2, 2)),
                           tentative_extents=np.zeros((0, 2, 2)), tentative_counts=np.zeros(0, int),
                           tentative_last_seen=np.zeros(0, int), next_id=np.array(n), scan_count=np.array(0),
                           num_matched_last=np.array(0)))
    return slam, foot, t


def scan(slam, foot, t, idx):
    rows = []
    for j in idx:
        z, _, _ = measurement_model(slam.pose, slam.state[3 + 2 * j:5 + 2 * j])
        rows.append((z, foot[j] - t[j], foot[j] + t[j]))
    k = len(rows)
    return LineSet(np.array([r[0][0] for r in rows]), np.array([r[0][1] for r in rows]),
                   np.tile(np.diag([1e-4, 1e-4]), (k, 1, 1)),
                   np.array([[r[1], r[2]] for r in rows]), np.full(k, 50), np.zeros(k))


def main():
    rng = np.random.default_rng(0)
    rows = []
    for n in SIZES:
        slam, foot, t = build(n, rng)
        idx = rng.choice(n, NUM_LINES, replace=False)
        lines = scan(slam, foot, t, idx)
        times = []
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            res = slam.observe(lines)
            times.append(1e3 * (time.perf_counter() - t0))
        assert len(res.matched_lines) == NUM_LINES, res
        rows.append(dict(n=n, state_size=3 + 2 * n, median_ms=float(np.median(times)), min_ms=float(np.min(times)),
                         max_ms=float(np.max(times))))
    ns = np.array([r["n"] for r in rows], float)
    med = np.array([r["median_ms"] for r in rows])
    big = ns >= 100  # the O(n^2) update dominates there
    exponent = float(np.polyfit(np.log(ns[big]), np.log(med[big]), 1)[0])
    at_200 = next(r["median_ms"] for r in rows if r["n"] == 200)
    out = dict(benchmark="ekf scan step (associate + update)", num_lines=NUM_LINES, repeats=REPEATS, rows=rows,
               growth_exponent_n_ge_100=exponent, target_ms_at_200=TARGET_MS_AT_200, median_ms_at_200=at_200,
               meets_target=bool(at_200 <= TARGET_MS_AT_200))
    path = pathlib.Path(__file__).resolve().parents[1] / "bench_results" / "ekf.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print("%6s %6s %10s %10s %10s %8s" % ("n", "N", "median ms", "min ms", "max ms", "vs n=25"))
    for r in rows:
        print("%6d %6d %10.3f %10.3f %10.3f %8.1f" % (r["n"], r["state_size"], r["median_ms"], r["min_ms"],
                                                      r["max_ms"], r["median_ms"] / rows[0]["median_ms"]))
    print("growth exponent (log-log slope, n >= 100): %.2f (O(n^2) update -> 2)" % exponent)
    print("n = 200: %.3f ms, target <= %.1f ms: %s" % (at_200, TARGET_MS_AT_200, "met" if out["meets_target"] else
                                                       "NOT met"))
    print("wrote", path)


if __name__ == "__main__":
    main()
