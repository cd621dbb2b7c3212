#!/usr/bin/env python3
"""Merge the benchmark JSONs of one `make bench` run into bench_results/results.json, results.md and results.png.

Inputs (bench_results/): lines.json (bench_lines.py), ekf.json (bench_ekf.py), depth.json (bench_depth.py),
pipeline.json (bench_pipeline.py), idle.json (bench_idle.py), node.json (bench_node.py). Adds the machine's
description and every target next to its measured value with pass/fail. Run from the repo root after
`source scripts/env.sh`.
"""

import json
import os
import pathlib
import platform
import re
import subprocess
import sys

import numpy as np

import bench_lines

REPO = pathlib.Path(__file__).resolve().parents[1]
OUT = REPO / "bench_results"
TARGET_EKF_EXPONENT = 2.2


def machine():
    cpu = next(
        (line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
        platform.processor(),
    )
    mem_kb = next(int(line.split()[1]) for line in open("/proc/meminfo") if line.startswith("MemTotal"))
    os_name = platform.platform()
    if os.path.exists("/etc/os-release"):
        fields = dict(line.rstrip().split("=", 1) for line in open("/etc/os-release") if "=" in line)
        os_name = "%s (kernel %s)" % (fields.get("PRETTY_NAME", "").strip('"'), platform.release())
    flags = REPO / "build/slam_core_cpp/CMakeFiles/slam_core.dir/flags.make"
    cxx_flags = (
        next((line.split("=", 1)[1].strip() for line in open(flags) if line.startswith("CXX_FLAGS")), "?")
        if flags.exists()
        else "?"
    )
    cache = REPO / "build/CMakeCache.txt"
    build_type = compiler = "?"
    if cache.exists():
        text = cache.read_text()
        build_type = (re.search(r"^CMAKE_BUILD_TYPE:STRING=(.*)$", text, re.M) or [None, "?"])[1]
        compiler = (re.search(r"^CMAKE_CXX_COMPILER:FILEPATH=(.*)$", text, re.M) or [None, "?"])[1]
    try:
        compiler_version = subprocess.run([compiler, "--version"], capture_output=True, text=True).stdout.split("\n")[0]
    except OSError:
        compiler_version = "?"
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gb": round(mem_kb / 1048576.0, 1),
        "os": os_name,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "compiler": compiler_version,
        "build_type": build_type,
        "cxx_flags": cxx_flags,
        "load_average_1_5_15min": [round(v, 2) for v in os.getloadavg()],
    }  # other users of the cores


def load(name):
    path = OUT / name
    return json.loads(path.read_text()) if path.exists() else None


def verdict(ok):
    return "pass" if ok else "FAIL"


def mmm(d, fmt="%.2f"):
    return (fmt + " (" + fmt + "-" + fmt + ")") % (d["median"], d["min"], d["max"])


def targets(lines, ekf, pipeline, node):
    rows = []  # (what, target, measured, pass)
    if node:
        v = node["target_values"]
        measured = "%.2f ms" % v["latency_p99_ms"]
        if "latency_p99_ms_all_scans" in v:
            measured += " (all scans: %.2f ms)" % v["latency_p99_ms_all_scans"]
        rows.append(
            (
                "node latency p99, scan -> estimate (%s)" % v["latency_p99_where"],
                "<= 5 ms",
                measured,
                v["latency_p99_ms"] <= 5.0,
            )
        )
        rows.append(
            (
                "node CPU, 10 Hz Kinect-like scans at 1x",
                "<= 10 % of one core",
                "%.1f %%" % v["cpu_percent_10hz"],
                v["cpu_percent_10hz"] <= 10.0,
            )
        )
    if pipeline:
        x = pipeline["throughput"]["intel"]["x_real_time"]["median"]
        target = pipeline["targets"]["intel_x_real_time_min"]
        rows.append(("offline runner, Intel log", ">= %.0fx real time" % target, "%.0fx" % x, x >= target))
    if ekf:
        e = ekf["growth_exponent_n_ge_100"]
        rows.append(
            (
                "EKF scan step growth exponent (n = 100..800)",
                "<= %.1f" % TARGET_EKF_EXPONENT,
                "%.2f" % e,
                e <= TARGET_EKF_EXPONENT,
            )
        )
    if pipeline:
        m = pipeline["memory"]
        rows.append(
            (
                "peak RSS growth beyond the grid, %.0f h simulated" % m["sim_hours"],
                "<= 50 MB",
                "%.1f MB" % m["rss_growth_beyond_grid_mb"],
                m["rss_growth_beyond_grid_mb"] <= 50.0,
            )
        )
    if lines:
        k = lines["scans"]["kinect640"]["cpp_split_and_merge"]
        rows.append(
            (
                "line extraction, C++ split-and-merge, 640 beams (bench_lines)",
                "<= 30 us",
                "%.1f us" % k["median_us"],
                k["median_us"] <= 30.0,
            )
        )
    return rows


def markdown(result):
    r, m = result, result["machine"]
    md = [
        "# Benchmarks (`make bench`)",
        "",
        "Machine: %s, %d cores, %.0f GB, %s; Python %s, numpy %s; %s, %s `%s`."
        % (
            m["cpu"],
            m["cores"],
            m["memory_gb"],
            m["os"],
            m["python"],
            m["numpy"],
            m["compiler"],
            m["build_type"],
            m["cxx_flags"],
        ),
        "Load average at the end of the run (1/5/15 min, other processes on the same cores): %s."
        % (" / ".join("%.1f" % v for v in m["load_average_1_5_15min"])),
        "",
        "Each figure: median (min-max) over runs or repetitions; ratios are from the same run.",
        "",
        "## Targets",
        "",
        "| what | target | measured | |",
        "|---|---|---|---|",
    ]
    md += ["| %s | %s | %s | %s |" % (w, t, v, verdict(ok)) for w, t, v, ok in r["targets"]]
    if r.get("lines"):
        md += ["", "## Line extraction per scan [us]", ""] + bench_lines.table(r["lines"])
    if r.get("ekf"):
        e = r["ekf"]
        md += [
            "",
            "## EKF scan step vs map size (%d observed lines, %d repeats)" % (e["num_lines"], e["repeats"]),
            "",
            "| features n | state N | median ms | min-max ms | vs n=25 |",
            "|---|---|---|---|---|",
        ]
        for row in e["rows"]:
            md.append(
                "| %d | %d | %.3f | %.3f-%.3f | %.1fx |"
                % (
                    row["n"],
                    row["state_size"],
                    row["median_ms"],
                    row["min_ms"],
                    row["max_ms"],
                    row["median_ms"] / e["rows"][0]["median_ms"],
                )
            )
        md += ["", "Log-log growth exponent (n >= 100): %.2f." % e["growth_exponent_n_ge_100"]]
        w = e.get("window")
        if w:
            md += [
                "",
                "## EKF scan step (predict + observe) vs map size, the same view, active window",
                "",
                "| landmarks | window | state N | p50 ms | p99 ms | CPU p99 ms |",
                "|---|---|---|---|---|---|",
            ]
            for row in w["rows"]:
                md.append(
                    "| %d | %s | %d | %.3f | %.3f | %.3f |"
                    % (
                        row["landmarks"],
                        "%.0f m" % row["window_radius"] if row["window_radius"] else "off",
                        row["state_size"],
                        row["p50_ms"],
                        row["p99_ms"],
                        row["cpu_p99_ms"],
                    )
                )
            md += [
                "",
                "Window on: p99 max/min %.2f wall, %.2f thread CPU (target <= %.1f and <= %.1f "
                "ms)."
                % (
                    w["p99_ratio_max_over_min"],
                    w["cpu_p99_ratio_max_over_min"],
                    w["target_p99_ratio"],
                    w["target_p99_ms"],
                ),
            ]
    if r.get("node"):
        md += [
            "",
            "## Node, bag.launch through a roscore (wall-clock probe)",
            "",
            "Latency = probe receives the scan -> probe receives `~pose` of that scan (to estimate) or the next "
            "map->odom /tf after it (to tf; adds up to one transform_publish_period).",
            "",
            "| run | scans/s | to estimate median ms | p99 ms | to tf p99 ms | ~processing_time p99 ms "
            "| CPU % one core | processed |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, c in r["node"]["runs"].items():
            md.append(
                "| %s | %.0f | %s | %s | %s | %s | %s | %.0f %% |"
                % (
                    name,
                    c["scan_rate_hz"]["median"],
                    mmm(c["latency_to_estimate_median_ms"]),
                    mmm(c["latency_to_estimate_p99_ms"]),
                    mmm(c["latency_to_tf_p99_ms"]) if "latency_to_tf_p99_ms" in c else "-",
                    mmm(c["processing_time_p99_ms"]),
                    mmm(c["cpu_percent_one_core"], "%.1f"),
                    100 * c["processed_fraction"]["median"],
                )
            )
            w = c.get("with_200_features")
            if w:
                md.append(
                    "| %s, scans with >= 200 features | | %s | %s | | | | %d scans |"
                    % (name, mmm(w["median_ms"]), mmm(w["p99_ms"]), w["n"])
                )
                md.append(
                    "| %s, same, arriving >= 50 ms after the previous scan | | %s | %s | | | | %d scans |"
                    % (name, mmm(w["idle_median_ms"]), mmm(w["idle_p99_ms"]), w["n_idle"])
                )
        behind = [
            "%s (%d)" % (name, c["probe_behind"]) for name, c in r["node"]["runs"].items() if c.get("probe_behind")
        ]
        if behind:
            md += [
                "",
                "The probe received some poses before their scans, so it was behind and those latencies are too "
                "short: %s." % ", ".join(behind),
            ]
    if r.get("pipeline"):
        p = r["pipeline"]
        md += [
            "",
            "## Offline runner (`python3 -m ekf_rgbd_slam.offline`)",
            "",
            "| bag | scans | bag s | scans/s | x real time |",
            "|---|---|---|---|---|",
        ]
        for name, t in p["throughput"].items():
            md.append(
                "| %s | %d | %.0f | %s | %s |"
                % (name, t["scans"], t["bag_duration_s"], mmm(t["scans_per_s"], "%.0f"), mmm(t["x_real_time"], "%.0f"))
            )
        md += [
            "",
            "Pipeline step vs map features (Intel log):",
            "",
            "| features | scans | median ms | p99 ms |",
            "|---|---|---|---|",
        ]
        md += [
            "| %d-%d | %d | %.2f | %.2f |"
            % (b["features"][0], b["features"][1], b["scans"], b["median_ms"], b["p99_ms"])
            for b in p["step_vs_features"]["bands"]
        ]
        mem = p["memory"]
        md += [
            "",
            "## Memory, %.0f h simulated in-process (office route, 640 beams at 10 Hz, %d scans)"
            % (mem["sim_hours"], mem["scans"]),
            "",
            "| RSS first scan | peak | growth | grid growth | growth beyond grid | features max (cap) "
            "| covariance at max | path poses (cap) |",
            "|---|---|---|---|---|---|---|---|",
            "| %.1f MB | %.1f MB | %.1f MB | %.1f MB | %.1f MB | %d (%d) | %.1f MB | %d (%d) |"
            % (
                mem["rss_first_scan_mb"],
                mem["rss_peak_mb"],
                mem["rss_growth_mb"],
                mem["grid_growth_to_peak_mb"],
                mem["rss_growth_beyond_grid_mb"],
                mem["max_features_seen"],
                mem["max_features"],
                mem["covariance_mb_at_max_features_seen"],
                mem["trajectory_poses_at_end"],
                mem["path_max_poses"],
            ),
        ]
    if r.get("idle"):
        i = r["idle"]
        md += [
            "",
            "## Pipeline step after idling (bench_idle, Intel log, %d features, %d scans)"
            % (i["features"], i["scans"]),
            "",
            "The same steps from the same filter state: back to back as in the offline runner, after %.1f s of "
            "sleep each as at a laser's 1-2 Hz, and after writing 64 MB (caches cleared, no sleep)." % i["idle_s"],
            "",
            "| case | median ms | p99 ms | median / back to back | p99 / back to back |",
            "|---|---|---|---|---|",
        ]
        for name, c in i["cases"].items():
            md.append(
                "| %s | %.3f | %.3f | %.2f | %.2f |"
                % (name.replace("_", " "), c["median_ms"], c["p99_ms"], c["median_ratio"], c["p99_ratio"])
            )
    if r.get("depth"):
        d = r["depth"]
        md += [
            "",
            "Depth 640x480 -> scan (bench_depth): C++ %.3f ms median, NumPy %.1fx slower; grid integrate "
            "640 beams %.3f ms."
            % (
                d["depth_to_scan_cpp_32fc1"]["median_ms"],
                d["ratio_numpy_over_cpp_median"],
                d["grid_integrate_640_beams"]["median_ms"],
            ),
        ]
    return "\n".join(md) + "\n"


def plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(12, 9))
    if result.get("lines"):
        scans = list(result["lines"]["scans"])
        methods = ("cpp_split_and_merge", "cpp_ransac", "numpy_oracle")
        for i, meth in enumerate(methods):
            ax[0, 0].bar(
                np.arange(len(scans)) + 0.27 * (i - 1),
                [result["lines"]["scans"][s][meth]["median_us"] for s in scans],
                0.27,
                label=meth,
            )
        ax[0, 0].set_xticks(range(len(scans)))
        ax[0, 0].set_xticklabels(scans)
        ax[0, 0].set_yscale("log")
        ax[0, 0].set_ylabel("median per scan [us]")
        ax[0, 0].set_title("line extraction")
        ax[0, 0].legend()
    if result.get("ekf"):
        rows = result["ekf"]["rows"]
        n = [r["n"] for r in rows]
        ax[0, 1].loglog(n, [r["median_ms"] for r in rows], "o-", label="median")
        ax[0, 1].fill_between(n, [r["min_ms"] for r in rows], [r["max_ms"] for r in rows], alpha=0.2, label="min-max")
        ax[0, 1].set_xlabel("features n")
        ax[0, 1].set_ylabel("scan step [ms]")
        ax[0, 1].set_title("EKF step, exponent %.2f" % result["ekf"]["growth_exponent_n_ge_100"])
        ax[0, 1].legend()
    if result.get("node"):
        runs = result["node"]["runs"]
        names = list(runs)
        med = [runs[k]["latency_to_estimate_median_ms"]["median"] for k in names]
        p99 = [runs[k]["latency_to_estimate_p99_ms"]["median"] for k in names]
        proc = [runs[k]["processing_time_p99_ms"]["median"] for k in names]
        x = np.arange(len(names))
        ax[1, 0].bar(x - 0.27, med, 0.27, label="to estimate median")
        ax[1, 0].bar(x, p99, 0.27, label="to estimate p99")
        ax[1, 0].bar(x + 0.27, proc, 0.27, label="~processing_time p99")
        ax[1, 0].axhline(5.0, color="k", ls="--", lw=1, label="target p99 5 ms")
        ax[1, 0].set_xticks(x)
        ax[1, 0].set_xticklabels(names, rotation=20, fontsize=8)
        ax[1, 0].set_ylabel("[ms]")
        ax[1, 0].set_title("node latency per scan")
        ax[1, 0].legend(fontsize=8)
    if result.get("pipeline"):
        s = result["pipeline"]["memory"]["series"]
        hours = np.array(s["sim_s"]) / 3600.0
        ax[1, 1].plot(hours, s["rss_mb"], label="RSS [MB]")
        ax[1, 1].plot(hours, np.array(s["grid_cells"]) * 8e-6, label="grid [MB]")
        ax[1, 1].set_xlabel("sim time [h]")
        ax[1, 1].set_ylabel("[MB]")
        twin = ax[1, 1].twinx()
        twin.plot(hours, s["features"], "g:", label="features")
        twin.set_ylabel("features")
        ax[1, 1].set_title("memory, simulated run")
        ax[1, 1].legend(loc="center right")
    fig.tight_layout()
    fig.savefig(str(path), dpi=90)


def main():
    lines, ekf, depth, pipeline, idle, node = (
        load(n) for n in ("lines.json", "ekf.json", "depth.json", "pipeline.json", "idle.json", "node.json")
    )
    result = {
        "machine": machine(),
        "lines": lines,
        "ekf": ekf,
        "depth": depth,
        "pipeline": pipeline,
        "idle": idle,
        "node": node,
    }
    result["targets"] = targets(lines, ekf, pipeline, node)
    if pipeline:  # the per-scan series stay in pipeline.json
        pipeline["step_vs_features"].pop("per_scan", None)
    (OUT / "results.json").write_text(json.dumps(result, indent=1) + "\n")
    (OUT / "results.md").write_text(markdown(result))
    plot(result, OUT / "results.png")
    m = result["machine"]
    print(
        "machine: %s, %d cores, %.0f GB, %s, Python %s, numpy %s, %s %s"
        % (m["cpu"], m["cores"], m["memory_gb"], m["os"], m["python"], m["numpy"], m["build_type"], m["cxx_flags"])
    )
    for what, target, value, ok in result["targets"]:
        print("  %-70s target %-22s measured %-12s %s" % (what, target, value, verdict(ok)))
    print("wrote bench_results/results.json, results.md, results.png")


if __name__ == "__main__":
    main()
