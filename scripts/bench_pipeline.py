#!/usr/bin/env python3
"""Benchmark of the ROS-free pipeline: offline-runner throughput, per-scan step time vs map size, bounded memory.

  python3 scripts/bench_pipeline.py --sim-bag SIM.bag --intel-bag INTEL.bag [--sim-config lds.yaml]
                                    [--hours 2] [--runs 3] [--throughput-only]

1. Throughput: ekf_rgbd_slam.offline.run_bag (the runner `python3 -m ekf_rgbd_slam.offline` calls) on a simulator
   bag and on the Intel lab log, `runs` times each: scans/s and x real time (bag duration / wall), median (min-max);
   the runner's default (the back end in its thread).
   --throughput-only stops after this part.
2. Step time vs features: the same OfflineRun over the Intel log in-process, recording each processed scan's
   pipeline seconds (StepResult.seconds) and the map's feature count; p50/p99 per feature-count band.
3. Memory: the simulator (office route, Kinect-like 640 beams at 10 Hz) driving SlamPipeline in-process for `hours`
   of sim time; RSS (/proc/self/status VmRSS) sampled every 100 scans, in a fresh interpreter. Growth = peak RSS -
   RSS after the first scan; beyond the grid = growth - the grid's own growth (cells x 8 bytes: float32 log odds +
   uint32 last-update stamp per cell).
Writes bench_results/pipeline.json. Run from the repo root after `source scripts/env.sh`.
"""

import argparse
import dataclasses
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
TARGET_INTEL_X_REAL_TIME = 1000.0  # issues 13 and 14: offline, back end included
TARGET_RSS_GROWTH_MB = 50.0
GRID_BYTES_PER_CELL = 8  # float32 log odds + uint32 last-update stamp (occupancy_grid.hpp)
FEATURE_BANDS = ((0, 50), (50, 100), (100, 150), (150, 200), (200, 250), (250, 300), (300, 400), (400, 10000))


def summary(values):
    values = np.asarray(values, float)
    return {
        "median": float(np.median(values)),
        "min": float(values.min()),
        "max": float(values.max()),
        "runs": int(len(values)),
    }


def load_node_config(yaml_name, base_frame=None):
    from ekf_rgbd_slam.config import config_dir, load_config

    params = {"base_frame": base_frame} if base_frame else {}
    config, _ = load_config(params, os.path.join(config_dir(), yaml_name))
    return config


def baseline_run(baseline, bag, yaml_name, base_frame):
    """The offline runner of another checkout (its own build), in a subprocess: its metrics.json."""
    out = tempfile.mkdtemp(prefix="bench_baseline_")
    try:
        command = [
            os.path.join(baseline, "scripts", "slam_offline"),
            bag,
            "--config",
            os.path.join(baseline, "src", "ekf_rgbd_slam", "config", yaml_name),
            "--out",
            out,
            "--no-progress",
        ] + (["--base-frame", base_frame] if base_frame else [])
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return json.loads(pathlib.Path(out, "metrics.json").read_text())
    finally:
        shutil.rmtree(out, ignore_errors=True)


def throughput(bag, yaml_name, base_frame, runs, baseline=None):
    """run_bag `runs` times (the back end in the runner's thread); scans/s and real-time factor per run. With
    baseline (another checkout's path), each run is followed by one of its runner, so that the load falls on both
    alike: its real-time factors and the ratio of the medians (this tree / the baseline)."""
    from ekf_rgbd_slam.offline import run_bag

    config = load_node_config(yaml_name, base_frame)
    rtf, rate, last, base_rtf = [], [], None, []
    for _ in range(runs):
        out = tempfile.mkdtemp(prefix="bench_offline_")
        try:
            last = run_bag(bag, config, out, progress=False)["metrics"]
        finally:
            shutil.rmtree(out, ignore_errors=True)
        rtf.append(last["real_time_factor"])
        rate.append(last["scans_processed"] / last["wall_time_s"])
        if baseline:
            base_rtf.append(baseline_run(baseline, bag, yaml_name, base_frame)["real_time_factor"])
    out = {
        "bag": os.path.basename(bag),
        "config": yaml_name,
        "bag_duration_s": last["bag_duration_s"],
        "scans": last["scans_processed"],
        "features_at_end": last["features"],
        "backend": "inline",
        "x_real_time": summary(rtf),
        "scans_per_s": summary(rate),
    }
    if baseline:
        out["baseline"] = {
            "commit": subprocess.run(
                ["git", "-C", baseline, "rev-parse", "--short", "HEAD"], capture_output=True, text=True
            ).stdout.strip(),
            "x_real_time": summary(base_rtf),
            "speedup_median": float(np.median(rtf) / np.median(base_rtf)),
        }
    return out


def step_time_vs_features(bag, yaml_name, base_frame):
    """Per processed scan: (pipeline seconds, features after the step, scan stamp) over one OfflineRun."""
    from ekf_rgbd_slam import bagio
    from ekf_rgbd_slam.ratelimit import RateLimitedLog
    from ekf_rgbd_slam.offline import OfflineRun

    config = load_node_config(yaml_name, base_frame)
    run = OfflineRun(config, RateLimitedLog(lambda message: None))
    frontend = run.frontend
    samples = []
    process = frontend.process

    def recording_process(msg):
        result = process(msg)
        if result is not None and result.status == "processed":
            samples.append((result.seconds, frontend.pipeline.slam.num_features, msg.header.stamp.to_nsec()))
        return result

    frontend.process = recording_process
    with bagio.open_bag(bag, odom_frame=config.odom_frame, base_frame=config.base_frame) as reader:
        for ev in reader.messages():
            run.feed(ev)
        run.finish()
    seconds = np.array([s[0] for s in samples])
    features = np.array([s[1] for s in samples])
    bands = []
    for lo, hi in FEATURE_BANDS:
        sel = (features >= lo) & (features < hi)
        if sel.sum() >= 5:
            ms = seconds[sel] * 1e3
            bands.append(
                {
                    "features": [lo, hi],
                    "scans": int(sel.sum()),
                    "median_ms": float(np.median(ms)),
                    "p99_ms": float(np.percentile(ms, 99)),
                    "max_ms": float(ms.max()),
                }
            )
    return {
        "bag": os.path.basename(bag),
        "scans": len(samples),
        "max_features": int(features.max()),
        "bands": bands,
        "per_scan": {
            "stamp_ns": [s[2] for s in samples],
            "features": features.tolist(),
            "step_ms": (seconds * 1e3).round(4).tolist(),
        },
    }


def profile_intel(bag, yaml_name, base_frame, top=12):
    """cProfile of one offline run: the functions with the most cumulative/own time (for where time goes)."""
    import cProfile
    import pstats
    from ekf_rgbd_slam.offline import run_bag

    config = load_node_config(yaml_name, base_frame)
    out = tempfile.mkdtemp(prefix="bench_profile_")
    profiler = cProfile.Profile()
    try:
        profiler.runcall(run_bag, bag, config, out, progress=False)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    stats = pstats.Stats(profiler)
    total = stats.total_tt
    rows = []
    for (filename, line, name), (_, calls, own, cumulative, _) in stats.stats.items():
        rows.append(
            {
                "function": "%s:%d(%s)"
                % (
                    os.path.relpath(filename, str(REPO))
                    if filename.startswith(str(REPO))
                    else os.path.basename(filename),
                    line,
                    name,
                ),
                "calls": calls,
                "own_s": own,
                "cumulative_s": cumulative,
            }
        )
    rows.sort(key=lambda r: -r["own_s"])
    return {"total_s": total, "top_own_time": rows[:top]}


def rss_bytes():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def keyframe_store_bytes(pipeline):
    """The keyframe store's size by structure (the arrays of its export_state: what it holds, flat), per keyframe
    and per m^2 of mapped area (the grid's known cells)."""
    backend = pipeline.backend
    if backend is None:
        return {}
    state = backend.export_state()
    groups = {
        "keyframes": "kf_",
        "lines": "line_",
        "scans": "scan_",
        "landmarks": "landmark_",
        "scan_records": "record_",
    }
    by = {name: int(sum(v.nbytes for k, v in state.items() if k.startswith(prefix))) for name, prefix in groups.items()}
    keyframes = backend.num_keyframes
    data = np.asarray(pipeline.grid.to_ros_data())
    area = float((data >= 0).sum()) * pipeline.grid.info.resolution**2
    per_place = by["keyframes"] + by["lines"] + by["scans"] + by["landmarks"]  # what follows the area
    return {
        "keyframes": int(keyframes),
        "keyframes_culled": int(backend.counters.keyframes_culled),
        "bytes": by,
        "scan_bytes": int(backend.scan_bytes),
        "bytes_per_keyframe": per_place / max(keyframes, 1),
        "scan_bytes_per_keyframe": backend.scan_bytes / max(keyframes, 1),
        "mapped_area_m2": area,
        "bytes_per_m2": per_place / area if area > 0 else float("nan"),
    }


def memory_run(hours, sample_every=100):
    """The simulator's office route for `hours` of sim time through SlamPipeline; RSS samples and bounds."""
    from ekf_rgbd_slam.pipeline import ScanInput, SensorMount, SlamPipeline
    from ekf_rgbd_slam.sim import Simulator, load_sim_config

    one_lap = Simulator(dataclasses.replace(load_sim_config("kinect"), laps=1, duration=0.0))
    for _ in one_lap.run():
        pass
    lap_s = one_lap.time - one_lap.config.start_time  # [s] sim time of one lap of the route
    sim_config = dataclasses.replace(load_sim_config("kinect"), laps=1000, duration=hours * 3600.0)
    config = load_node_config("kinect.yaml")
    pipeline = SlamPipeline(config)
    mx, my, _, myaw = sim_config.sensor.mount
    mount = SensorMount(mx, my, myaw, False)
    sim = Simulator(sim_config)
    samples = []  # (sim seconds, RSS bytes, grid cells, features, trajectory poses)
    wall0 = time.perf_counter()
    scans = 0
    for frame in sim.run():
        if frame.scan is None:
            continue
        s = frame.scan
        pipeline.process_scan(
            ScanInput(frame.stamp, s.ranges, s.angle_min, s.angle_increment, s.range_min, s.range_max),
            frame.odom_pose,
            mount,
        )
        scans += 1
        if scans % sample_every == 1:
            info = pipeline.grid.info
            samples.append(
                (
                    frame.stamp - sim_config.start_time,
                    rss_bytes(),
                    info.width * info.height,
                    pipeline.slam.num_features,
                    len(pipeline.trajectory),
                )
            )
    wall = time.perf_counter() - wall0
    store = keyframe_store_bytes(pipeline)
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples], float)
    cells = np.array([s[2] for s in samples])
    features = np.array([s[3] for s in samples])
    peak = int(np.argmax(rss))
    growth = float(rss[peak] - rss[0])  # from the first scan (grid of its initial size already allocated)
    grid_growth = float(cells[peak] - cells[0]) * GRID_BYTES_PER_CELL
    state_size = 3 + 2 * int(features.max())
    return {
        "sim_hours": hours,
        "lap_s": lap_s,
        "scans": scans,
        "wall_s": wall,
        "sample_every_scans": sample_every,
        "rss_first_scan_mb": rss[0] / 1e6,
        "rss_after_first_lap_mb": rss[min(int(np.searchsorted(t, lap_s)), len(rss) - 1)] / 1e6,
        "rss_peak_mb": rss[peak] / 1e6,
        "rss_end_mb": rss[-1] / 1e6,
        "rss_growth_mb": growth / 1e6,
        "grid_cells": int(cells[-1]),
        "grid_mb": int(cells[-1]) * GRID_BYTES_PER_CELL / 1e6,
        "grid_growth_to_peak_mb": grid_growth / 1e6,
        "rss_growth_beyond_grid_mb": (growth - grid_growth) / 1e6,
        "max_features_seen": int(features.max()),
        "covariance_mb_at_max_features_seen": state_size**2 * 8 / 1e6,
        "covariance_mb_at_cap": (3 + 2 * config.ekf.max_features) ** 2 * 8 / 1e6,
        "features_at_end": int(samples[-1][3]),
        "trajectory_poses_at_end": int(samples[-1][4]),
        "path_max_poses": config.output.path_max_poses,
        "max_features": config.ekf.max_features,
        "grid_max_cells": config.grid_config(sim_config.sensor.range_max).max_cells,
        "keyframe_store": store,
        "series": {
            "sim_s": t.round(1).tolist(),
            "rss_mb": (rss / 1e6).round(2).tolist(),
            "grid_cells": cells.tolist(),
            "features": [int(s[3]) for s in samples],
        },
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--memory-only", metavar="JSON", help="only the memory run, its result to JSON (internal)")
    parser.add_argument("--sim-bag", help="a simulator bag (scripts/sim_record)")
    parser.add_argument("--intel-bag", help="the Intel lab log as a bag (scripts/carmen_to_bag)")
    parser.add_argument("--sim-config", default="kinect.yaml", help="the simulator bag's config (lds.yaml: LDS)")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--throughput-only", action="store_true", help="stop after the throughput runs")
    parser.add_argument("--hours", type=float, default=2.0, help="[h] sim time of the memory run")
    parser.add_argument("--out", default=str(REPO / "bench_results" / "pipeline.json"))
    parser.add_argument(
        "--baseline",
        metavar="CHECKOUT",
        help="another built checkout (e.g. a worktree of main): its offline runner alternates with this tree's in the "
        "throughput runs, and the speed-up (ratio of median real-time factors) is reported",
    )
    args = parser.parse_args(argv)
    if args.memory_only:
        pathlib.Path(args.memory_only).write_text(json.dumps(memory_run(args.hours)))
        return

    results = {
        "targets": {
            "intel_x_real_time_min": TARGET_INTEL_X_REAL_TIME,
            "rss_growth_beyond_grid_mb_max": TARGET_RSS_GROWTH_MB,
        }
    }
    print("offline runner throughput (%d runs each)" % args.runs)
    results["load_average_before"] = os.getloadavg()  # the machine is shared: wall-clock ratios follow its load
    results["throughput"] = {
        "sim_" + args.sim_config.split(".")[0]: throughput(
            args.sim_bag,
            args.sim_config,
            "base_footprint" if args.sim_config != "kinect.yaml" else None,
            args.runs,
            args.baseline,
        ),
        "intel": throughput(args.intel_bag, "sick_lms.yaml", "base_link", args.runs, args.baseline),
    }
    for name, r in results["throughput"].items():
        x, s = r["x_real_time"], r["scans_per_s"]
        print(
            "  %-11s %5d scans %7.1f s: %7.0f scans/s (%.0f-%.0f), %6.0fx real time (%.0f-%.0f)"
            % (name, r["scans"], r["bag_duration_s"], s["median"], s["min"], s["max"], x["median"], x["min"], x["max"])
        )
        if "baseline" in r:
            b = r["baseline"]
            print(
                "  %-11s baseline %s: %6.0fx real time (%.0f-%.0f); this tree %.2fx as fast"
                % (
                    "",
                    b["commit"],
                    b["x_real_time"]["median"],
                    b["x_real_time"]["min"],
                    b["x_real_time"]["max"],
                    b["speedup_median"],
                )
            )
    intel_x = results["throughput"]["intel"]["x_real_time"]["median"]
    print(
        "  target: Intel log >= %.0fx real time: %.0fx -> %s"
        % (TARGET_INTEL_X_REAL_TIME, intel_x, "met" if intel_x >= TARGET_INTEL_X_REAL_TIME else "MISSED")
    )

    results["load_average_after_throughput"] = os.getloadavg()
    if args.throughput_only:
        write(results, args.out)
        return

    print("pipeline step vs features (Intel log, one run)")
    results["step_vs_features"] = step_time_vs_features(args.intel_bag, "sick_lms.yaml", "base_link")
    for b in results["step_vs_features"]["bands"]:
        print(
            "  features %3d-%-5d %5d scans: median %6.2f ms, p99 %6.2f ms, max %6.2f ms"
            % (b["features"][0], b["features"][1], b["scans"], b["median_ms"], b["p99_ms"], b["max_ms"])
        )
    if intel_x < TARGET_INTEL_X_REAL_TIME:
        results["intel_profile"] = profile_intel(args.intel_bag, "sick_lms.yaml", "base_link")
        print(
            "  cProfile of one Intel run (%.1f s under the profiler), most own time:"
            % (results["intel_profile"]["total_s"])
        )
        for r in results["intel_profile"]["top_own_time"][:8]:
            print(
                "    %6.2f s own %6.2f s cum %8d calls  %s" % (r["own_s"], r["cumulative_s"], r["calls"], r["function"])
            )

    print("memory: %.1f h simulated (office route, 640 beams at 10 Hz) in-process" % args.hours)
    # In a fresh interpreter, so the throughput runs' heap does not hide or inflate the growth.
    with tempfile.NamedTemporaryFile(suffix=".json") as tmp:
        subprocess.run([sys.executable, __file__, "--memory-only", tmp.name, "--hours", str(args.hours)], check=True)
        m = results["memory"] = json.load(open(tmp.name))
    print(
        "  %d scans in %.0f s wall; RSS first scan %.1f MB, after lap 1 %.1f MB, peak %.1f MB, end %.1f MB"
        % (
            m["scans"],
            m["wall_s"],
            m["rss_first_scan_mb"],
            m["rss_after_first_lap_mb"],
            m["rss_peak_mb"],
            m["rss_end_mb"],
        )
    )
    print(
        "  grid %d cells = %.2f MB (grew %.2f MB to the peak); features max %d (cap %d: covariance %.1f MB, "
        "at the cap %.1f MB); path %d poses (cap %d)"
        % (
            m["grid_cells"],
            m["grid_mb"],
            m["grid_growth_to_peak_mb"],
            m["max_features_seen"],
            m["max_features"],
            m["covariance_mb_at_max_features_seen"],
            m["covariance_mb_at_cap"],
            m["trajectory_poses_at_end"],
            m["path_max_poses"],
        )
    )
    k = m.get("keyframe_store")
    if k:
        print(
            "  keyframe store: %d keyframes (%d due ones culled), %.0f bytes per keyframe (scan %.0f), %.0f m^2 mapped: "
            "%.0f bytes/m^2; %s"
            % (
                k["keyframes"],
                k["keyframes_culled"],
                k["bytes_per_keyframe"],
                k["scan_bytes_per_keyframe"],
                k["mapped_area_m2"],
                k["bytes_per_m2"],
                ", ".join("%s %.2f MB" % (name, b / 1e6) for name, b in k["bytes"].items()),
            )
        )
    print(
        "  target: RSS growth beyond the grid <= %.0f MB: %.1f MB -> %s"
        % (
            TARGET_RSS_GROWTH_MB,
            m["rss_growth_beyond_grid_mb"],
            "met" if m["rss_growth_beyond_grid_mb"] <= TARGET_RSS_GROWTH_MB else "MISSED",
        )
    )
    write(results, args.out)


def write(results, path):
    out = pathlib.Path(path)
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=1) + "\n")
    print("wrote", out)


if __name__ == "__main__":
    main()
