#!/usr/bin/env python3
"""Benchmark of global localization (issue 18) in the simulated office (10 cm walls), LDS lidar (5 Hz, 3.5 m): map
the whole route (seed 0) and save; then for seeds 1..N a fresh bag (other odometry and range
noise), entered at a different point of the route each, localized on the saved map from no guess
(map/global_localization) for WINDOW seconds. Per run: time from the first scan to the search's
answer, pose error after it (RMSE, max), CPU time per scan message while tracking (x 10 Hz = CPU
%), the pipeline step's wall time (mean, p99: an upper bound of scan -> ~pose, which the node
publishes after the step's first half) while tracking and while searching. Prints a table next to
the targets; writes bench_results/global_loc.json. Run from the repo root after `source
scripts/env.sh`:
  python3 scripts/bench_global_loc.py [--runs 10] [--work DIR]"""

import argparse
import json
import math
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "ekf_rgbd_slam" / "src"))
from ekf_rgbd_slam import bagio, offline  # noqa: E402
from ekf_rgbd_slam.config import config_dir, load_config  # noqa: E402
from ekf_rgbd_slam.sim.recorder import record_bag  # noqa: E402
from ekf_rgbd_slam.sim.simulator import load_sim_config  # noqa: E402
from ekf_rgbd_slam.sim.world import load_world  # noqa: E402
import dataclasses  # noqa: E402

TARGET_CONVERGED = 9  # of 10 runs ...
TARGET_CONVERGE_S = 10.0  # [s] ... found within this much driving
TARGET_ERROR_M = 0.05  # [m] RMSE after convergence
TARGET_CPU_PERCENT = 5.0  # [% of one core] tracking at 10 Hz
TARGET_LATENCY_P99_MS = 5.0  # [ms] scan -> ~pose
WINDOW = 40.0  # [s] of each localization run
SETTLE = 2.0  # [s] after the answer before the error counts (the filter absorbs the search's sigma)
LDS = os.path.join(config_dir(), "lds.yaml")
WALL_THICKNESS = 0.1  # [m]


def config(**params):
    params = dict({"base_frame": "base_footprint", "output": {"path_max_poses": 100000}}, **params)
    return load_config(params, LDS)[0]


def localize(bag_path, prefix, start):
    """One localization run from no guess: dict of its numbers."""
    cfg = config(mode="localization", map={"load_path": prefix, "global_localization": True})
    run = offline.OfflineRun(cfg, lambda key, message: None)
    pipeline = run.frontend.pipeline
    # [s] wall time per step; CPU time per scan message (message to pose)
    search_steps, track_steps, track_cpu = [], [], []
    first = None
    with bagio.open_bag(
        bag_path, ground_truth_topic="/ground_truth", odom_frame=cfg.odom_frame, base_frame=cfg.base_frame
    ) as bag:
        t0 = bag.start_time
        for ev in bag.messages(end=t0 + start):
            if isinstance(ev, bagio.TfEvent) and ev.static:
                run.feed(ev)
        for ev in bag.messages(start=t0 + start, end=t0 + start + WINDOW):
            searching, count = pipeline.searching, pipeline.processed_count
            cpu0 = time.process_time()
            run.feed(ev)
            if pipeline.processed_count > count:
                first = pipeline.last_stamp if first is None else first
                (search_steps if searching else track_steps).append(pipeline.step_seconds[-1])
                if not searching:
                    track_cpu.append(time.process_time() - cpu0)
    found = [float(e[0]) for e in pipeline.mode_events if "found on the map" in e[1]]
    truth = {round(t, 3): p for t, *p in run.ground_truth}
    rows = [(t, x, y, th) + tuple(truth[round(t, 3)]) for t, x, y, th in pipeline.trajectory if round(t, 3) in truth]
    out = {
        "start_s": start,
        "first_scan": first,
        "found_after_s": found[0] - first if found else None,
        "searches": pipeline.searches,
        "search_s": pipeline.search_seconds,
        "search_step_ms_mean": 1e3 * float(np.mean(search_steps)) if search_steps else None,
        "track_step_ms_mean": 1e3 * float(np.mean(track_steps)) if track_steps else None,
        "track_step_ms_p99": 1e3 * float(np.percentile(track_steps, 99)) if track_steps else None,
        "track_cpu_ms_mean": 1e3 * float(np.mean(track_cpu)) if track_cpu else None,
    }
    if found:
        late = np.array([r for r in rows if r[0] >= found[0] + SETTLE])
        err = np.hypot(late[:, 1] - late[:, 4], late[:, 2] - late[:, 5])
        yaw = np.abs((late[:, 3] - late[:, 6] + math.pi) % (2 * math.pi) - math.pi)
        at = np.array([r for r in rows if r[0] >= found[0]][0])
        out.update(
            {
                "error_at_answer_m": float(math.hypot(at[1] - at[4], at[2] - at[5])),
                "rmse_after_m": float(np.sqrt(np.mean(err**2))),
                "max_after_m": float(err.max()),
                "yaw_p95_after_rad": float(np.percentile(yaw, 95)),
                "times_lost": pipeline.lost_count,
            }
        )
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--work", help="folder for the bags and maps (default: a temporary one)")
    args = parser.parse_args(argv)
    work = args.work or tempfile.mkdtemp(prefix="bench_global_loc_")
    os.makedirs(work, exist_ok=True)
    sim = load_sim_config("lds")
    # The office with 10 cm walls (lds.yaml sees a wall from one side: ekf/line_sides)
    world = load_world(sim.world, wall_thickness=WALL_THICKNESS)
    map_bag = os.path.join(work, "office_lds_seed0.bag")
    if not os.path.exists(map_bag):
        record_bag(sim, map_bag, world=world)
    map_dir = os.path.join(work, "map")
    if not os.path.exists(os.path.join(map_dir, "map.slam.npz")):
        offline.run_bag(map_bag, config(), map_dir, ground_truth_topic="/ground_truth", progress=False)
    prefix = os.path.join(map_dir, "map")
    runs = []
    for k in range(1, args.runs + 1):
        bag = os.path.join(work, "office_lds_seed%d.bag" % k)
        if not os.path.exists(bag):
            record_bag(dataclasses.replace(sim, seed=k), bag, world=world)
        start = 10.0 + (k - 1) * 40.0  # [s] entered at a different place of the route each
        wall = time.perf_counter()
        row = localize(bag, prefix, start)
        row.update(seed=k, wall_s=time.perf_counter() - wall)
        runs.append(row)
        print(
            "seed %2d start %5.0f s: found after %s s, error at answer %s m, RMSE after %s m (max %s m), "
            "%d searches %.2f s, tracking step %.2f ms mean, %.2f ms p99, lost %s"
            % (
                k,
                start,
                _f(row["found_after_s"], 1),
                _f(row.get("error_at_answer_m"), 3),
                _f(row.get("rmse_after_m"), 4),
                _f(row.get("max_after_m"), 3),
                row["searches"],
                row["search_s"],
                row["track_step_ms_mean"] or 0,
                row["track_step_ms_p99"] or 0,
                row.get("times_lost"),
            ),
            flush=True,
        )
    converged = [
        r
        for r in runs
        if r["found_after_s"] is not None
        and r["found_after_s"] <= TARGET_CONVERGE_S
        and r["rmse_after_m"] <= TARGET_ERROR_M
    ]
    track = [r["track_cpu_ms_mean"] for r in runs if r["track_cpu_ms_mean"]]
    p99 = [r["track_step_ms_p99"] for r in runs if r["track_step_ms_p99"]]
    summary = {
        "runs": len(runs),
        "converged": len(converged),
        "found_after_s_median": _median([r["found_after_s"] for r in runs]),
        "found_after_s_max": max([r["found_after_s"] for r in runs if r["found_after_s"] is not None] or [None]),
        "rmse_after_m_median": _median([r.get("rmse_after_m") for r in runs]),
        "rmse_after_m_max": max([r["rmse_after_m"] for r in runs if "rmse_after_m" in r] or [None]),
        # CPU time of a scan message (conversion + pipeline) x 10 Hz
        "cpu_percent_10hz_tracking": float(np.mean(track)) * 1e-3 * 10.0 * 100.0 if track else None,
        "step_ms_p99_tracking_max": max(p99) if p99 else None,
        "search_step_ms_mean": _median([r["search_step_ms_mean"] for r in runs]),
    }
    print(
        "converged (found <= %.0f s, RMSE after <= %.2f m): %d / %d (target >= %d / 10); found after median "
        "%s s, max %s s; RMSE after median %s m, max %s m"
        % (
            TARGET_CONVERGE_S,
            TARGET_ERROR_M,
            len(converged),
            len(runs),
            TARGET_CONVERGED,
            _f(summary["found_after_s_median"], 1),
            _f(summary["found_after_s_max"], 1),
            _f(summary["rmse_after_m_median"], 4),
            _f(summary["rmse_after_m_max"], 4),
        )
    )
    print(
        "tracking: CPU %s %% of one core at 10 Hz (target %.0f %%), step p99 %s ms (target %.0f ms); a search "
        "step %s ms mean"
        % (
            _f(summary["cpu_percent_10hz_tracking"], 2),
            TARGET_CPU_PERCENT,
            _f(summary["step_ms_p99_tracking_max"], 2),
            TARGET_LATENCY_P99_MS,
            _f(summary["search_step_ms_mean"], 1),
        )
    )
    out = REPO / "bench_results"
    out.mkdir(exist_ok=True)
    (out / "global_loc.json").write_text(
        json.dumps(
            {
                "summary": summary,
                "runs": runs,
                "targets": {
                    "converged": TARGET_CONVERGED,
                    "converge_s": TARGET_CONVERGE_S,
                    "error_m": TARGET_ERROR_M,
                    "cpu_percent": TARGET_CPU_PERCENT,
                    "latency_p99_ms": TARGET_LATENCY_P99_MS,
                },
            },
            indent=2,
        )
        + "\n"
    )


def _f(value, digits):
    return "-" if value is None else "%.*f" % (digits, value)


def _median(values):
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


if __name__ == "__main__":
    main()
