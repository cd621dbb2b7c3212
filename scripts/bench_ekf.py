#!/usr/bin/env python3
"""Benchmark of one EKF scan step (association + sparse update) against the number of map features.

n features on a ring of walls, 10 observed lines that match 10 of them; median of repeated observe() calls (Python
call included) with min/max, and the log-log growth exponent. Then the active window
(ekf/window_radius): maps of 100, 1 000 and 10 000 landmarks built by visiting rooms 50 m apart,
the robot back in the first room seeing the same 6 walls; p99 of the scan step (predict +
observe) side by side, target within 1.5x of each other and <= 2 ms. The view is the same in
every map: the first room is mapped first with the same noise draws in every map (one seed), and
each measured step hands the same lines to every filter, so the state the step works on is the
same (checked: equal feature counts in the window) and only the dormant store's size differs. Writes
bench_results/ekf.json and prints tables.
"""

import gc
import json
import math
import pathlib
import time

import numpy as np

from slam_core import LineSet
from slam_core.ekf import EkfConfig, EkfSlam, measurement_model
from slam_core.geometry import compose

SIZES = (25, 50, 100, 200, 400, 800)
NUM_LINES = 10
REPEATS = 50
TARGET_MS_AT_200 = 0.5
WINDOW_SIZES = (100, 1000, 10000)  # landmarks in the map
WINDOW_STEPS = 500  # measured scan steps in the same view
MAP_SEED = 1  # every map's noise draws (its first room, the measured view, is mapped first: the same in all)
WINDOW_P99_RATIO = 1.5
WINDOW_P99_MS = 2.0
ROOM_SPACING = 50.0  # [m]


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
    slam.set_snapshot(
        dict(
            state=state,
            covariance=P,
            feature_ids=np.arange(n),
            feature_extents=ext,
            feature_hits=np.ones(n, int),
            feature_misses=np.zeros(n, int),
            tentative_ids=np.zeros(0, int),
            tentative_lines=np.zeros((0, 2)),
            tentative_covariance=np.zeros((0, 2, 2)),
            tentative_extents=np.zeros((0, 2, 2)),
            tentative_counts=np.zeros(0, int),
            tentative_last_seen=np.zeros(0, int),
            next_id=np.array(n),
            scan_count=np.array(0),
            num_matched_last=np.array(0),
        )
    )
    return slam, foot, t


def scan(slam, foot, t, idx):
    rows = []
    for j in idx:
        z, _, _ = measurement_model(slam.pose, slam.state[3 + 2 * j : 5 + 2 * j])
        rows.append((z, foot[j] - t[j], foot[j] + t[j]))
    k = len(rows)
    return LineSet(
        np.array([r[0][0] for r in rows]),
        np.array([r[0][1] for r in rows]),
        np.tile(np.diag([1e-4, 1e-4]), (k, 1, 1)),
        np.array([[r[1], r[2]] for r in rows]),
        np.full(k, 50),
        np.zeros(k),
    )


def room_lines(centre):
    """Six map-frame lines (rho, alpha) of a room at `centre` with their extents: four walls of
    8 x 6 m and two slanted partitions."""
    cx, cy = centre
    ends = [
        ((-4, -3), (4, -3)),
        ((4, -3), (4, 3)),
        ((4, 3), (-4, 3)),
        ((-4, 3), (-4, -3)),
        ((-2, -2), (0, 1.5)),
        ((1.5, -2.5), (3, 0.5)),
    ]
    out = []
    for a, b in ends:
        a, b = np.add(a, (cx, cy)), np.add(b, (cx, cy))
        t = (b - a) / np.linalg.norm(b - a)
        n = np.array([t[1], -t[0]])
        if n @ a < 0:
            n = -n
        out.append((np.array([n @ a, math.atan2(n[1], n[0])]), a, b))
    return out


def room_scan(room, pose, rng, sigma=(0.01, 0.005)):
    """The room's lines seen from `pose` (robot frame, noisy), segments at their true endpoints."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rot = np.array([[c, s], [-s, c]])
    z = [measurement_model(pose, m)[0] + rng.normal(0.0, sigma) for m, _, _ in room]
    ends = [[rot @ (a - pose[:2]), rot @ (b - pose[:2])] for _, a, b in room]
    k = len(room)
    return LineSet(
        np.array([v[0] for v in z]),
        np.array([v[1] for v in z]),
        np.tile(np.diag(np.square(sigma)), (k, 1, 1)),
        np.array(ends),
        np.full(k, 50),
        np.zeros(k),
    )


def mapped_filter(num_landmarks, window_radius, rng):
    """A filter that mapped num_landmarks in rooms on a square grid, back in the first room (the
    pose given, so that every map size starts from the same uncertainty); (filter, the first
    room's lines)."""
    config = EkfConfig(
        min_observations=1,
        window_radius=window_radius,
        window_keep_scans=2,
        max_features=num_landmarks + 10,
        motion_k_d=1e-4,
        motion_k_theta=1e-4,
        motion_k_d_theta=1e-6,
    )
    slam = EkfSlam(config)
    rooms = int(math.ceil(num_landmarks / 6.0))
    side = int(math.ceil(math.sqrt(rooms)))
    centres = [(ROOM_SPACING * (k % side), ROOM_SPACING * (k // side)) for k in range(rooms)]
    for centre in centres:
        # Taken there with the pose given (an odometry jump of up to 2 km would drift the filter onto an
        # earlier room).
        pose = np.array([centre[0], centre[1], 0.0])
        slam.set_pose(pose, np.diag([1e-4, 1e-4, 1e-5]))
        for _ in range(3):
            slam.observe(room_scan(room_lines(centre), pose, rng))
    slam.set_pose(np.zeros(3), np.diag([1e-4, 1e-4, 1e-5]))
    return slam, room_lines(centres[0])


def window_bench(rng):
    """Scan steps of every case interleaved (step k of each case back to back), so that the
    machine's load falls on all of them alike, in an order rotated every step; the first 20 steps
    take the first room's features back into the state."""
    # Without the window too, but not at 10 000 (a 20 003^2 P).
    cases = [(n, 10.0) for n in WINDOW_SIZES] + [(n, 0.0) for n in WINDOW_SIZES[:2]]
    filters = [mapped_filter(n, w, np.random.default_rng(MAP_SEED)) for n, w in cases]
    totals = [slam.num_features + slam.num_dormant for slam, _ in filters]
    times = np.zeros((len(cases), WINDOW_STEPS + 20))
    cpu = np.zeros_like(times)  # the thread's CPU time: without the waits of a machine shared with others
    pose = np.zeros(3)
    groups = [[c for c, (_, w) in enumerate(cases) if (w > 0) == on] for on in (True, False)]

    def order(k):
        return [g[(k + i) % len(g)] for g in groups for i in range(len(g))]

    matched = np.zeros(len(cases))
    views = []  # features in the state after each step, per case
    gc.disable()
    try:
        for k in range(WINDOW_STEPS + 20):
            u = np.array([0.05 if (k // 20) % 2 == 0 else -0.05, 0.0, 0.01])
            pose = compose(pose, u)
            lines = room_scan(filters[0][1], pose, rng)  # the same lines for every map
            view = [0] * len(filters)
            # Each case first in turn: the first after the lines were made pays for the caches they flushed. The
            # windowed cases rotate among themselves, then the unwindowed ones: rotating one cyclic order of all five
            # ran the 100-landmark window case always right after the 1 000-landmark unwindowed one, whose 2 003^2
            # covariance (32 MB) evicts the caches, and its median came out ~2x the other window cases'.
            for c in order(k):
                slam = filters[c][0]
                t0, c0 = time.perf_counter(), time.thread_time()
                slam.predict(u)
                res = slam.observe(lines)
                times[c, k] = 1e3 * (time.perf_counter() - t0)
                cpu[c, k] = 1e3 * (time.thread_time() - c0)
                matched[c] += len(res.matched_lines)
                view[c] = slam.num_features
            views.append(view)
    finally:
        gc.enable()
    times, cpu = times[:, 20:], cpu[:, 20:]
    matched /= (WINDOW_STEPS + 20) * len(filters[0][1])
    assert np.all(matched > 0.9), matched  # the same view: the walls are matched (the 95 % gate)
    views = np.array(views)[20:]
    on_cases = [c for c, (_, w) in enumerate(cases) if w > 0]
    same_view = bool(np.all(views[:, on_cases] == views[:, on_cases[:1]]))
    rows = [
        dict(
            landmarks=int(total),
            window_radius=w,
            state_size=int(len(slam.state)),
            dormant=int(slam.num_dormant),
            p50_ms=float(np.percentile(t, 50)),
            p99_ms=float(np.percentile(t, 99)),
            max_ms=float(t.max()),
            cpu_p50_ms=float(np.percentile(tc, 50)),
            cpu_p99_ms=float(np.percentile(tc, 99)),
            matched_fraction=float(f),
            view_features_max=int(v.max()),
        )
        for (n, w), (slam, _), total, t, tc, f, v in zip(cases, filters, totals, times, cpu, matched, views.T)
    ]
    on = [r for r in rows if r["window_radius"] > 0]
    p99 = [r["p99_ms"] for r in on]
    ratio = max(p99) / min(p99)
    cpu_p99 = [r["cpu_p99_ms"] for r in on]
    cpu_ratio = max(cpu_p99) / min(cpu_p99)
    out = dict(
        benchmark="ekf scan step (predict + observe) vs map size, active window",
        steps=WINDOW_STEPS,
        rows=rows,
        same_view=same_view,
        p99_ratio_max_over_min=ratio,
        cpu_p99_ratio_max_over_min=cpu_ratio,
        target_p99_ratio=WINDOW_P99_RATIO,
        target_p99_ms=WINDOW_P99_MS,
        meets_target=bool(ratio <= WINDOW_P99_RATIO and max(p99) <= WINDOW_P99_MS),
        meets_target_cpu=bool(cpu_ratio <= WINDOW_P99_RATIO and max(cpu_p99) <= WINDOW_P99_MS),
    )
    print(
        "\n%10s %7s %7s %7s %8s %8s %8s %8s %8s"
        % ("landmarks", "window", "state N", "dormant", "p50 ms", "p99 ms", "max ms", "cpu p50", "cpu p99")
    )
    for r in rows:
        print(
            "%10d %7s %7d %7d %8.3f %8.3f %8.3f %8.3f %8.3f"
            % (
                r["landmarks"],
                "%.0f m" % r["window_radius"] if r["window_radius"] else "off",
                r["state_size"],
                r["dormant"],
                r["p50_ms"],
                r["p99_ms"],
                r["max_ms"],
                r["cpu_p50_ms"],
                r["cpu_p99_ms"],
            )
        )
    print(
        "window on: p99 %s ms, max/min %.2f (target <= %.1f, <= %.1f ms): %s"
        % (
            " / ".join("%.3f" % v for v in p99),
            ratio,
            WINDOW_P99_RATIO,
            WINDOW_P99_MS,
            "met" if out["meets_target"] else "NOT met",
        )
    )
    print(
        "window on, thread CPU time: p99 %s ms, max/min %.2f: %s"
        % (" / ".join("%.3f" % v for v in cpu_p99), cpu_ratio, "met" if out["meets_target_cpu"] else "NOT met")
    )
    print("the same features in the window in every map at every step: %s" % ("yes" if same_view else "NO"))
    return out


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
        rows.append(
            dict(
                n=n,
                state_size=3 + 2 * n,
                median_ms=float(np.median(times)),
                min_ms=float(np.min(times)),
                max_ms=float(np.max(times)),
            )
        )
    ns = np.array([r["n"] for r in rows], float)
    med = np.array([r["median_ms"] for r in rows])
    big = ns >= 100  # the O(n^2) update dominates there
    exponent = float(np.polyfit(np.log(ns[big]), np.log(med[big]), 1)[0])
    at_200 = next(r["median_ms"] for r in rows if r["n"] == 200)
    out = dict(
        benchmark="ekf scan step (associate + update)",
        num_lines=NUM_LINES,
        repeats=REPEATS,
        rows=rows,
        growth_exponent_n_ge_100=exponent,
        target_ms_at_200=TARGET_MS_AT_200,
        median_ms_at_200=at_200,
        meets_target=bool(at_200 <= TARGET_MS_AT_200),
    )
    path = pathlib.Path(__file__).resolve().parents[1] / "bench_results" / "ekf.json"
    path.parent.mkdir(exist_ok=True)
    print("%6s %6s %10s %10s %10s %8s" % ("n", "N", "median ms", "min ms", "max ms", "vs n=25"))
    for r in rows:
        print(
            "%6d %6d %10.3f %10.3f %10.3f %8.1f"
            % (r["n"], r["state_size"], r["median_ms"], r["min_ms"], r["max_ms"], r["median_ms"] / rows[0]["median_ms"])
        )
    print("growth exponent (log-log slope, n >= 100): %.2f (O(n^2) update -> 2)" % exponent)
    print(
        "n = 200: %.3f ms, target <= %.1f ms: %s"
        % (at_200, TARGET_MS_AT_200, "met" if out["meets_target"] else "NOT met")
    )
    out["window"] = window_bench(rng)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print("wrote", path)


if __name__ == "__main__":
    main()
