#!/usr/bin/env python3
"""How much the results on the real logs depend on the tuning: relation errors (Kümmerle et al. 2009) of the filtered
and the optimized (keyframe bundle adjustment) trajectory for sick_lms.yaml and for each setting changed on its own.

  python3 scripts/intel_sensitivity.py [--logs intel,orebro,edmonton] [--bag INTEL.bag] [--jobs 2]

Each run is the offline runner (ekf_rgbd_slam.offline.run_bag) on a CARMEN log of ../shared/data converted by
carmen_to_bag (in a temporary folder; --bag gives Intel's), scored like scripts/score_intel. Writes
bench_results/LOG_sensitivity.{json,md} (LOG: intel, orebro, edmonton; default: intel alone): per setting the loop
and local translational errors, then how many of the settings meet the issue's mark (Intel 0.10 m optimized; Örebro
and Edmonton 0.15 m).
"""

import argparse
import json
import multiprocessing
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
# log: (CARMEN file, reference name, carmen_to_bag options, target [m])
LOGS = {
    "intel": ("intel-lab.openloop.log", "intel-lab", [], 0.10),
    "orebro": ("orebro.log", "orebro", ["--flaser-max-range", "32.7"], 0.15),
    "edmonton": ("edmonton.log", "edmonton", [], 0.15),
}
# (parameter, values): the continuous settings at about x0.7 and x1.4, the discrete ones one step either side.
VARIATIONS = [
    ("ekf.motion_k_d", (0.0007, 0.0014)),
    ("ekf.motion_k_theta", (7e-5, 1.4e-4)),
    ("ekf.motion_k_d_theta", (7e-5, 1.4e-4)),
    ("ekf.noise_inflation", (2.8, 5.6)),
    ("ekf.var_floor_rho", (1.75e-4, 3.5e-4)),
    ("ekf.var_floor_alpha", (7e-5, 1.4e-4)),
    ("ekf.gate_confidence", (0.9, 0.99)),
    ("ekf.prune_miss_limit", (3, 10)),
    ("ekf.extent_margin", (0.1, 0.4)),
    ("extractor.split_thres", (0.07, 0.14)),
]


def run_one(job):
    """(name, {trajectory: {section: (trans_mean, rot_mean_deg)}}) of one setting."""
    name, params, bag, relations_path, config_path = job
    from ekf_rgbd_slam import offline, scoring
    from ekf_rgbd_slam.carmen import restamped_to_original
    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.trajectory import read_tum

    config, _ = load_config(params, config_path)
    relations = scoring.read_relations(relations_path)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        offline.run_bag(bag, config, tmp, progress=False)
        for trajectory in ("estimate", "optimized"):
            est = restamped_to_original(read_tum(os.path.join(tmp, "trajectory_%s.tum" % trajectory)), bag)
            out[trajectory] = {
                s.section: (s.trans_mean, float(np.degrees(s.rot_mean)))
                for s in scoring.score_relations(est, relations)
            }
    return name, out


def main(argv=None):
    from ekf_rgbd_slam.config import set_dotted

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", default="intel", help="comma-separated: intel, orebro, edmonton")
    parser.add_argument("--bag", help="the Intel log converted by carmen_to_bag (default: converted here)")
    parser.add_argument("--config", default=str(REPO / "src" / "ekf_rgbd_slam" / "config" / "sick_lms.yaml"))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out-dir", default=str(REPO / "bench_results"))
    args = parser.parse_args(argv)
    logs = [name.strip() for name in args.logs.split(",") if name.strip()]
    unknown = sorted(set(logs) - set(LOGS))
    if unknown:
        parser.error("unknown log(s) %s (known: %s)" % (", ".join(unknown), ", ".join(LOGS)))
    settings = [("sick_lms.yaml", {})] + [
        ("%s = %g" % (key, value), set_dotted({}, key, value)) for key, values in VARIATIONS for value in values
    ]
    for log in logs:
        sweep_log(log, settings, args)
    return 0


def sweep_log(log, settings, args):
    from tqdm import tqdm

    carmen, reference, convert_options, target = LOGS[log]
    relations = str(DATA / "reference" / (reference + ".relations"))
    with tempfile.TemporaryDirectory() as tmp:
        bag = args.bag if log == "intel" and args.bag else os.path.join(tmp, log + ".bag")
        if not os.path.exists(bag):
            subprocess.run(
                [sys.executable, str(REPO / "scripts" / "carmen_to_bag"), *convert_options]
                + ["--no-progress", str(DATA / "carmen" / carmen), bag],
                check=True,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        jobs = [(name, params, bag, relations, args.config) for name, params in settings]
        with multiprocessing.Pool(args.jobs) as pool:
            results = dict(tqdm(pool.imap(run_one, jobs), total=len(jobs), unit="run", desc=log + " sensitivity"))
    names = [job[0] for job in jobs]
    summary = {}
    for trajectory in ("estimate", "optimized"):
        loops = np.array([results[n][trajectory]["loop"][0] for n in names])
        summary[trajectory] = {
            "loop_median_m": float(np.median(loops)),
            "loop_min_m": float(loops.min()),
            "loop_max_m": float(loops.max()),
            "meets_target": int(np.sum(loops <= target)),
            "settings": len(loops),
        }
    out = pathlib.Path(args.out_dir) / ("%s_sensitivity" % log)
    out.parent.mkdir(exist_ok=True)
    out.with_suffix(".json").write_text(
        json.dumps({"log": log, "target_m": target, "summary": summary, "runs": results}, indent=1) + "\n"
    )
    md = [
        "# %s log: sensitivity of the relation errors to the tuning" % log.capitalize(),
        "",
        "Offline runner on the converted log, `sick_lms.yaml` and each setting changed on its own; translational "
        "relation error mean [m] (rotational [deg]). *Estimate*: the filtered poses (what the node publishes); "
        "*optimized*: `trajectory_optimized.tum` (keyframe bundle adjustment).",
        "",
        "| setting | loop, estimate | loop, optimized | local, estimate | local, optimized |",
        "|---|---|---|---|---|",
    ]
    for n in names:
        r = results[n]
        md.append(
            "| %s | %.3f (%.2f) | %.3f (%.2f) | %.3f | %.3f |"
            % (
                n,
                r["estimate"]["loop"][0],
                r["estimate"]["loop"][1],
                r["optimized"]["loop"][0],
                r["optimized"]["loop"][1],
                r["estimate"]["local"][0],
                r["optimized"]["local"][0],
            )
        )
    md.append("")
    for trajectory, s in summary.items():
        md.append(
            "- %s: loop error median %.3f m (%.3f-%.3f); <= %.2f m in %d of %d settings"
            % (
                trajectory,
                s["loop_median_m"],
                s["loop_min_m"],
                s["loop_max_m"],
                target,
                s["meets_target"],
                s["settings"],
            )
        )
    out.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    sys.exit(main())
