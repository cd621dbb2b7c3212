#!/usr/bin/env python3
"""Benchmark of line extraction per scan: C++ split-and-merge and C++ RANSAC (both through the Python API) vs the
NumPy oracle (tests/line_oracle.py), on synthetic 640-beam Kinect-like, 360-beam LDS-like and 1081-beam lidar scans
of a furnished room. Prints median/min/max and ratios side by side with the targets; writes bench_results/lines.json
and bench_results/lines.md. Run from the repo root after `source scripts/env.sh` (or with PYTHONPATH set)."""

import json
import math
import os
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
import line_oracle  # noqa: E402
from slam_core.lines import LineExtractor, LineExtractorConfig  # noqa: E402

DEG = math.pi / 180.0
SCANS = {  # name: (angle_min, angle_increment, beams, range_max)
    "kinect640": (-29 * DEG, 58 * DEG / 639, 640, 4.5),
    "lds360": (0.0, 1.0 * DEG, 360, 12.0),
    "lidar1081": (-135 * DEG, 0.25 * DEG, 1081, 30.0),
}
TARGET_KINECT_US = 30.0  # [us] median C++ split-and-merge, 640 beams, incl. the Python call
TARGET_SPEEDUP = 30.0  # C++ split-and-merge vs the NumPy oracle


def room_scan(angle_min, increment, num, range_max, rng):
    walls = [
        [-2, -1.5, 4, -1.5],
        [4, -1.5, 4, 2.5],
        [4, 2.5, -2, 2.5],
        [-2, 2.5, -2, -1.5],
        [1.0, 0.5, 1.8, 0.5],
        [1.8, 0.5, 1.8, 1.2],
        [2.5, -1.0, 3.0, -0.6],
    ]
    ranges = line_oracle.simulate_scan(walls, angle_min + np.arange(num) * increment, (0.1, 0.2, 0.3), range_max)
    return ranges + rng.normal(0.0, 0.01, num)


def time_us(fn, reps):
    fn()  # warm up
    samples = np.empty(reps)
    for k in range(reps):
        t0 = time.perf_counter()
        fn()
        samples[k] = time.perf_counter() - t0
    return {
        "median_us": float(np.median(samples) * 1e6),
        "min_us": float(samples.min() * 1e6),
        "max_us": float(samples.max() * 1e6),
        "reps": reps,
    }


def main():
    rng = np.random.default_rng(0)
    sam, ransac = LineExtractor(), LineExtractor(LineExtractorConfig(method="ransac"))
    results = {
        "cpu_count": os.cpu_count(),
        "targets": {"kinect640_cpp_median_us": TARGET_KINECT_US, "speedup_vs_oracle": TARGET_SPEEDUP},
        "scans": {},
    }
    print(
        "%-10s %-16s %10s %10s %10s %6s %9s" % ("scan", "method", "median us", "min us", "max us", "lines", "x oracle")
    )
    for name, (angle_min, increment, num, range_max) in SCANS.items():
        ranges = room_scan(angle_min, increment, num, range_max, rng).astype(np.float32)
        args = (ranges, angle_min, increment, 0.05, range_max)
        rows = {
            "cpp_split_and_merge": (time_us(lambda: sam.extract(*args), 5000), len(sam.extract(*args))),
            "cpp_ransac": (time_us(lambda: ransac.extract(*args), 500), len(ransac.extract(*args))),
            "numpy_oracle": (time_us(lambda: line_oracle.extract(*args), 100), len(line_oracle.extract(*args))),
        }
        oracle_us = rows["numpy_oracle"][0]["median_us"]
        entry = {}
        for method, (timing, count) in rows.items():
            timing["lines"] = count
            timing["speedup_vs_oracle"] = oracle_us / timing["median_us"]
            entry[method] = timing
            print(
                "%-10s %-16s %10.1f %10.1f %10.1f %6d %9.1f"
                % (
                    name,
                    method,
                    timing["median_us"],
                    timing["min_us"],
                    timing["max_us"],
                    count,
                    timing["speedup_vs_oracle"],
                )
            )
        results["scans"][name] = entry
    kinect = results["scans"]["kinect640"]["cpp_split_and_merge"]
    results["meets_targets"] = {
        "kinect640_median_us": kinect["median_us"] <= TARGET_KINECT_US,
        "kinect640_speedup": kinect["speedup_vs_oracle"] >= TARGET_SPEEDUP,
    }
    print(
        "target: C++ 640-beam median <= %.0f us: %.1f us -> %s"
        % (
            TARGET_KINECT_US,
            kinect["median_us"],
            "met" if results["meets_targets"]["kinect640_median_us"] else "MISSED",
        )
    )
    print(
        "target: >= %.0fx faster than the NumPy oracle: %.1fx -> %s"
        % (
            TARGET_SPEEDUP,
            kinect["speedup_vs_oracle"],
            "met" if results["meets_targets"]["kinect640_speedup"] else "MISSED",
        )
    )

    out = REPO / "bench_results"
    out.mkdir(exist_ok=True)
    (out / "lines.json").write_text(json.dumps(results, indent=2) + "\n")
    md = [
        "# Line extraction per scan (synthetic furnished room, 1 cm noise)",
        "",
        "Median (min-max) [us] over many reps, incl. the Python call; ratio = NumPy oracle median / median.",
        "",
    ] + table(results)
    md += [
        "",
        "Targets: C++ 640-beam median <= %.0f us (%s), >= %.0fx faster than the oracle (%s)."
        % (
            TARGET_KINECT_US,
            "met" if results["meets_targets"]["kinect640_median_us"] else "missed",
            TARGET_SPEEDUP,
            "met" if results["meets_targets"]["kinect640_speedup"] else "missed",
        ),
    ]
    (out / "lines.md").write_text("\n".join(md) + "\n")


def table(results):
    """The markdown table of the per-scan timings (this script's lines.md and bench_report's results.md)."""
    md = [
        "| scan | C++ split-and-merge | C++ RANSAC (PCL) | NumPy oracle | S&M x oracle | RANSAC x oracle |",
        "|---|---|---|---|---|---|",
    ]
    for name, entry in results["scans"].items():
        cell = lambda m: "%.1f (%.1f-%.1f)" % (entry[m]["median_us"], entry[m]["min_us"], entry[m]["max_us"])  # noqa
        md.append(
            "| %s | %s | %s | %s | %.0fx | %.1fx |"
            % (
                name,
                cell("cpp_split_and_merge"),
                cell("cpp_ransac"),
                cell("numpy_oracle"),
                entry["cpp_split_and_merge"]["speedup_vs_oracle"],
                entry["cpp_ransac"]["speedup_vs_oracle"],
            )
        )
    return md


if __name__ == "__main__":
    main()
