#!/usr/bin/env python3
"""The same pipeline step, back to back and after the machine sat idle: why a 1x node is slower per scan than the
offline runner.

  python3 scripts/bench_idle.py --intel-bag INTEL.bag [--idle 0.5] [--scans 100]

In one process with nothing else running: map the Intel log's first 1000 scans, then time SlamPipeline.process_scan
on the next `scans` scans three ways, each from the same state (a snapshot of the filter): back to back; with
`idle` seconds of sleep before each step (a 1-2 Hz laser at 1x); with a 64 MB buffer written before each step (caches
cleared, no sleep). Writes bench_results/idle.json: median and p99 [ms] of each and their ratios to back to back.
"""

import argparse
import json
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--intel-bag", required=True)
    parser.add_argument("--config", default=str(REPO / "src" / "ekf_rgbd_slam" / "config" / "sick_lms.yaml"))
    parser.add_argument("--warm-scans", type=int, default=1000)
    parser.add_argument("--scans", type=int, default=100)
    parser.add_argument("--idle", type=float, default=0.5, help="[s] sleep before each step")
    parser.add_argument("--out", default=str(REPO / "bench_results" / "idle.json"))
    args = parser.parse_args(argv)

    from ekf_rgbd_slam import bagio
    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.pipeline import ScanInput, SlamPipeline

    config, _ = load_config({}, args.config)
    scans, odometry = [], {}
    with bagio.open_bag(args.intel_bag, base_frame=config.base_frame) as bag:
        for ev in bag.messages():
            if isinstance(ev, bagio.ScanEvent):
                scans.append(ev)
            elif isinstance(ev, bagio.OdomEvent) and ev.source == "tf":
                odometry[ev.stamp_ns] = (ev.x, ev.y, ev.theta)
    scans = [s for s in scans if s.stamp_ns in odometry][: args.warm_scans + args.scans]
    if len(scans) < args.warm_scans + args.scans:
        print(
            "error: %s has %d scans with odometry, need %d"
            % (args.intel_bag, len(scans), args.warm_scans + args.scans),
            file=sys.stderr,
        )
        return 1

    def step_input(ev):
        return ScanInput(ev.stamp, ev.ranges, ev.angle_min, ev.angle_increment, ev.range_min, ev.range_max)

    pipeline = SlamPipeline(config)
    for ev in scans[: args.warm_scans]:
        pipeline.process_scan(step_input(ev), odometry[ev.stamp_ns])
    start = pipeline.slam.get_snapshot()
    start_odom, start_stamp = pipeline.last_odom, pipeline.last_stamp
    big = np.zeros(8 * 1024 * 1024)  # 64 MB

    def timed(before_step):
        pipeline.slam.set_snapshot(start)
        pipeline.last_odom, pipeline.last_stamp = start_odom, start_stamp
        out = []
        for ev in scans[args.warm_scans :]:
            before_step()
            t0 = time.perf_counter()
            pipeline.process_scan(step_input(ev), odometry[ev.stamp_ns])
            out.append(time.perf_counter() - t0)
        return np.array(out) * 1e3

    def evict():
        big[:] += 1.0

    cases = {
        "back_to_back": timed(lambda: None),
        "after_idle": timed(lambda: time.sleep(args.idle)),
        "after_cache_flush": timed(evict),
    }
    base = cases["back_to_back"]
    result = {
        "idle_s": args.idle,
        "scans": args.scans,
        "features": int(pipeline.slam.num_features),
        "cases": {
            k: {
                "median_ms": float(np.median(v)),
                "p99_ms": float(np.percentile(v, 99)),
                "median_ratio": float(np.median(v) / np.median(base)),
                "p99_ratio": float(np.percentile(v, 99) / np.percentile(base, 99)),
            }
            for k, v in cases.items()
        },
    }
    out = pathlib.Path(args.out)
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print("pipeline step on the Intel log (%d features), %d scans:" % (result["features"], args.scans))
    for k, v in result["cases"].items():
        print(
            "  %-18s median %.3f ms (x%.2f), p99 %.3f ms (x%.2f)"
            % (k, v["median_ms"], v["median_ratio"], v["p99_ms"], v["p99_ratio"])
        )
    print("wrote", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
