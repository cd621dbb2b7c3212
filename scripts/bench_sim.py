#!/usr/bin/env python3
"""Benchmark of the built-in simulator: one scan (ray casting against all office walls) per sensor, and a whole
office lap (Kinect at 10 Hz) as a real-time factor. Prints medians next to the targets; writes
bench_results/sim.json. Run from the repo root after `source scripts/env.sh`."""

import json
import os
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "ekf_rgbd_slam" / "src"))
from ekf_rgbd_slam.sim import RangeSensor, Simulator, load_sim_config, load_world  # noqa: E402

TARGET_KINECT_SCAN_US = 1000.0  # [us] median 640-beam scan in the office
TARGET_REALTIME_FACTOR = 20.0  # a lap simulated this many times faster than real time


def main():
    world = load_world("office")
    poses = [(x, y, th) for x, y, th in zip(np.linspace(1, 19, 50), np.full(50, 7.5), np.linspace(-3, 3, 50))]
    results = {
        "cpu_count": os.cpu_count(),
        "segments": int(len(world.segments)),
        "targets": {"kinect_scan_us": TARGET_KINECT_SCAN_US, "realtime_factor": TARGET_REALTIME_FACTOR},
        "scan_us": {},
    }
    for name in ("kinect", "lds", "lidar270"):
        sensor = RangeSensor(load_sim_config(name).sensor, np.random.default_rng(0))
        samples = []
        for _ in range(10):
            for pose in poses:
                t0 = time.perf_counter()
                sensor.measure(pose, world.segments)
                samples.append(time.perf_counter() - t0)
        results["scan_us"][name] = float(np.median(samples) * 1e6)
    sim = Simulator(load_sim_config("kinect"))
    t0 = time.perf_counter()
    frames = sum(1 for _ in sim.run())
    wall = time.perf_counter() - t0
    results["lap"] = {
        "frames": frames,
        "sim_s": sim.time - sim.config.start_time,
        "wall_s": wall,
        "realtime_factor": (sim.time - sim.config.start_time) / wall,
    }
    for name, us in results["scan_us"].items():
        print(
            "scan %-9s median %7.1f us%s"
            % (
                name,
                us,
                "   (target %.0f us, ratio %.2f)" % (TARGET_KINECT_SCAN_US, us / TARGET_KINECT_SCAN_US)
                if name == "kinect"
                else "",
            )
        )
    lap = results["lap"]
    print(
        "office lap: %.0f s simulated in %.1f s wall = %.0fx real time (target %.0fx, ratio %.2f)"
        % (
            lap["sim_s"],
            lap["wall_s"],
            lap["realtime_factor"],
            TARGET_REALTIME_FACTOR,
            lap["realtime_factor"] / TARGET_REALTIME_FACTOR,
        )
    )
    out = REPO / "bench_results"
    out.mkdir(exist_ok=True)
    (out / "sim.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
