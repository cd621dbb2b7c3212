#!/usr/bin/env python3
"""Accuracy of the filter and of the keyframe back end side by side, on simulator worlds and the real CARMEN logs.

  python3 scripts/bench_backend.py [--only intel,office_kinect,...] [--out bench_results/backend]

Simulator rows: the recorded bag through the offline runner; ATE RMSE of the filtered estimate (what the node
publishes), of the optimized trajectory and of odometry, and the map (rendered at the optimized poses) scored against
the world's true walls (ekf_rgbd_slam.map_scoring); the loop world also with the back end off, where the filter alone
maps its first corridor twice. CARMEN rows: Kümmerle relations (loop and local translational mean) of estimate,
optimized and odometry, with one config for every log (sick_lms.yaml); the Intel map scored against the reference
grid. Writes OUT.json and OUT.md.
"""

import argparse
import dataclasses
import json
import os
import pathlib
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
CONFIGS = REPO / "src" / "ekf_rgbd_slam" / "config"

BEFORE_SIDES = {
    "ekf": {"line_sides": False},
    "backend": {
        "loop_line_sides": False,
        "odometry_bias": False,
        "loop_seen_anchors": False,
        "loop_search_angle_sigmas": 0.0,
    },
}
# sick_lms.yaml's loop closure undone one step at a time (2026-12-25: ambiguity check, free space, heading window)
ONE_HYPOTHESIS = {"backend": {"loop_verify_hypotheses": 1}}
NO_FREE_SPACE = {"backend": dict(ONE_HYPOTHESIS["backend"], loop_verify_free_space=False)}
SICK_BEFORE = {"backend": dict(NO_FREE_SPACE["backend"], loop_search_angle_sigmas=0.0)}
# Worlds recorded with other wall thickness than their file's: name -> (world, wall_thickness [m])
WORLD_VARIANTS = {"office_thick": ("office", 0.1)}
# (row, world, sim sensor config, slam config, seed, overrides)
SIM_CASES = [
    ("office_kinect", "office", "kinect", "kinect.yaml", 0, {}),
    ("office_kinect_seed1", "office", "kinect", "kinect.yaml", 1, {}),
    ("office_kinect_seed2", "office", "kinect", "kinect.yaml", 2, {}),
    # the office with 10 cm walls (a limitation: see the README)
    ("office_thick_kinect", "office_thick", "kinect", "kinect.yaml", 0, {}),
    ("office_thick_kinect_seed1", "office_thick", "kinect", "kinect.yaml", 1, {}),
    ("office_thick_kinect_seed2", "office_thick", "kinect", "kinect.yaml", 2, {}),
    ("office_lds", "office", "lds", "lds.yaml", 0, {}),
    ("office_lidar270", "office", "lidar270", "lidar270.yaml", 0, {}),
    ("corridor_kinect", "corridor", "kinect", "kinect.yaml", 0, {}),
    ("loop_lds", "loop", "lds", "lds.yaml", 0, {}),
    ("loop_lds_filter_only", "loop", "lds", "lds.yaml", 0, {"backend": {"enabled": False}}),
    # lds.yaml's scan links and closure medoid off (sick_lms.yaml keeps them off: see the README)
    (
        "loop_lds_no_scan_links",
        "loop",
        "lds",
        "lds.yaml",
        0,
        {"backend": {"scan_link": False, "closure_landmark_medoid": False}},
    ),
    # the ROS test's world (tests/test_ros_loop_closure.py): 68 m ring, 3.4 m of drift at closure
    ("loop_short_lds", "loop_short", "lds", "lds.yaml", 0, {}),
    ("loop_short_lds_filter_only", "loop_short", "lds", "lds.yaml", 0, {"backend": {"enabled": False}}),
    ("campus_lds", "campus", "lds", "lds.yaml", 0, {}),  # 1.63 km, four loops (issue: campus scale)
    # other seeds of the same routes (the robot's noise draws; the worlds' floors the same)
    ("loop_lds_seed1", "loop", "lds", "lds.yaml", 1, {}),
    ("loop_short_lds_seed1", "loop_short", "lds", "lds.yaml", 1, {}),
    ("campus_lds_seed1", "campus", "lds", "lds.yaml", 1, {}),
    # lds.yaml before the side rule, the odometry biases, the loop search's anchors and its odometry heading window
    ("loop_lds_before_sides", "loop", "lds", "lds.yaml", 0, BEFORE_SIDES),
    ("loop_short_lds_before_sides", "loop_short", "lds", "lds.yaml", 0, BEFORE_SIDES),
    ("campus_lds_before_sides", "campus", "lds", "lds.yaml", 0, BEFORE_SIDES),
    # the campus with a 180 deg SICK and the CARMEN logs' config: the campus-scale case of that sensor class
    ("campus_sick_lms", "campus", "sick_lms", "sick_lms.yaml", 0, {}),
    ("campus_sick_lms_seed1", "campus", "sick_lms", "sick_lms.yaml", 1, {}),
    ("campus_sick_lms_seed2", "campus", "sick_lms", "sick_lms.yaml", 2, {}),
    ("campus_sick_lms_seed3", "campus", "sick_lms", "sick_lms.yaml", 3, {}),
    ("campus_sick_lms_seed4", "campus", "sick_lms", "sick_lms.yaml", 4, {}),
    # one hypothesis verified (no ambiguity check), and neither that nor the free-space count (both since 2026-12-25)
    ("campus_sick_lms_one_hypothesis", "campus", "sick_lms", "sick_lms.yaml", 0, ONE_HYPOTHESIS),
    ("campus_sick_lms_one_hypothesis_seed1", "campus", "sick_lms", "sick_lms.yaml", 1, ONE_HYPOTHESIS),
    ("campus_sick_lms_one_hypothesis_seed2", "campus", "sick_lms", "sick_lms.yaml", 2, ONE_HYPOTHESIS),
    ("campus_sick_lms_no_free_space", "campus", "sick_lms", "sick_lms.yaml", 0, NO_FREE_SPACE),
    ("campus_sick_lms_no_free_space_seed1", "campus", "sick_lms", "sick_lms.yaml", 1, NO_FREE_SPACE),
    ("campus_sick_lms_no_free_space_seed2", "campus", "sick_lms", "sick_lms.yaml", 2, NO_FREE_SPACE),
    # sick_lms.yaml before 2026-12-25: none of the three, the loop search's heading window grew by loop_search_growth
    # per metre
    ("campus_sick_lms_before", "campus", "sick_lms", "sick_lms.yaml", 0, SICK_BEFORE),
    ("campus_sick_lms_before_seed1", "campus", "sick_lms", "sick_lms.yaml", 1, SICK_BEFORE),
]
# (row, log, reference name, carmen_to_bag options)
CARMEN_CASES = [
    ("intel", "intel-lab.openloop.log", "intel-lab", []),
    ("orebro", "orebro.log", "orebro", ["--flaser-max-range", "32.7"]),
    ("edmonton", "edmonton.log", "edmonton", []),
]


def run_sim(case, tmp):
    from ekf_rgbd_slam import map_scoring, offline
    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.sim.recorder import record_bag
    from ekf_rgbd_slam.sim.simulator import load_sim_config
    from ekf_rgbd_slam.sim.world import load_world
    from ekf_rgbd_slam.trajectory import read_tum

    name, world_name, sensor, slam_yaml, seed, overrides = case
    base, thickness = WORLD_VARIANTS.get(world_name, (world_name, None))
    world = load_world(base, wall_thickness=thickness)
    bag = os.path.join(tmp, "%s_%s_%d.bag" % (world_name, sensor, seed))
    if not os.path.exists(bag):
        record_bag(dataclasses.replace(load_sim_config(sensor), world=base, seed=seed), bag, world=world)
    config, _ = load_config(dict(overrides, base_frame="base_footprint"), str(CONFIGS / slam_yaml))
    out = os.path.join(tmp, name)
    result = offline.run_bag(bag, config, out, ground_truth_topic="/ground_truth", progress=False)
    m = result["metrics"]
    row = {
        k: m.get(k)
        for k in (
            "ate_rmse_estimate",
            "ate_rmse_optimized",
            "ate_rmse_odometry",
            "ground_truth_length",
            "loops_closed",
            "loops_rolled_back",
            "keyframes",
            "real_time_factor",
            "mean_step_ms",
            "grid_cells_allocated",
            "grid_cells_published",
            "dropped_by_cap",
        )
    }
    row["keyframe_scan_bytes_per_keyframe"] = (
        m["keyframe_scan_bytes"] / max(m["keyframes"], 1) if m.get("keyframes") else None
    )
    best = "optimized" if os.path.exists(os.path.join(out, "trajectory_optimized.tum")) else "estimate"
    reference = map_scoring.world_reference(world, config.delta)
    score = map_scoring.score_map(
        os.path.join(out, "map.yaml"),
        read_tum(os.path.join(out, "trajectory_%s.tum" % best)),
        read_tum(os.path.join(out, "trajectory_ground_truth.tum")),
        reference,
    )
    row["map"] = {"mean_m": score.mean, "p95_m": score.p95, "ghost_fraction": score.ghost_fraction}
    return name, row


def run_carmen(case, tmp):
    import subprocess

    import numpy as np
    from ekf_rgbd_slam import map_scoring, offline, scoring
    from ekf_rgbd_slam.carmen import read_log, restamped_to_original
    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.trajectory import Trajectory2D, read_tum

    name, log, ref, options = case
    bag = os.path.join(tmp, name + ".bag")
    subprocess.run(
        [sys.executable, str(REPO / "scripts" / "carmen_to_bag"), "--no-progress"]
        + options
        + [str(DATA / "carmen" / log), bag],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    config, _ = load_config({}, str(CONFIGS / "sick_lms.yaml"))
    out = os.path.join(tmp, name)
    result = offline.run_bag(bag, config, out, progress=False)
    relations = scoring.read_relations(str(DATA / "reference" / (ref + ".relations")))
    row = {
        "loops_closed": result["metrics"].get("loops_closed"),
        "loops_rolled_back": result["metrics"].get("loops_rolled_back"),
        "real_time_factor": result["metrics"]["real_time_factor"],
    }
    trajectories = {
        t: restamped_to_original(read_tum(os.path.join(out, "trajectory_%s.tum" % t)), bag)
        for t in ("estimate", "optimized", "odometry")
    }
    for trajectory, est in trajectories.items():
        row[trajectory] = {s.section: s.trans_mean for s in scoring.score_relations(est, relations)}
    # The filtered loop relations split by whether a kept closure corrected the filter between their two poses
    stamps = result["metrics"].get("loop_closure_stamps", [])
    closures = restamped_to_original(Trajectory2D(stamps, np.zeros((len(stamps), 3))), bag).stamps
    trans, _, used = scoring.relation_errors(trajectories["estimate"], relations["loop"])
    across = scoring.straddles(relations["loop"], closures)[used]
    row["estimate_loop_split"] = {
        part: {"n": int(mask.sum()), "mean": float(trans[mask].mean()) if mask.any() else None}
        for part, mask in (("across_closure", across), ("within", ~across))
    }
    if name == "intel":
        reference_traj = read_tum(str(DATA / "reference" / (ref + ".tum")))
        reference = map_scoring.carmen_reference(
            read_log(str(DATA / "carmen" / log)), reference_traj, config.grid_config(50.0), progress=False
        )
        score = map_scoring.score_map(
            os.path.join(out, "map.yaml"), trajectories["optimized"], reference_traj, reference
        )
        ref_score = map_scoring.score_reference_grid(reference)
        row["map"] = {
            "mean_m": score.mean,
            "p95_m": score.p95,
            "ghost_fraction": score.ghost_fraction,
            "coverage": score.coverage,
        }
        row["reference_grid_map"] = {
            "mean_m": ref_score.mean,
            "p95_m": ref_score.p95,
            "ghost_fraction": ref_score.ghost_fraction,
            "coverage": ref_score.coverage,
        }
    return name, row


def loops(row):
    if row.get("loops_closed") is None:
        return "-"
    return "%d (%d)" % (row["loops_closed"], row["loops_rolled_back"])


def markdown(results):
    md = [
        "# Filter and keyframe back end, side by side",
        "",
        "Simulator: ATE RMSE [m] of the filtered estimate (what the node publishes), the optimized trajectory and "
        "odometry; the map (at the optimized poses) against the world's true walls.",
        "",
        "| run | estimate | optimized | odometry | loops closed by the back end (rolled back) | map mean [m] | "
        "map p95 [m] | ghost cells | grid memory / map box | scan bytes per keyframe | x real time |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    fmt = lambda v: "-" if v is None else "%.3f" % v  # noqa: E731
    for name, r in results.items():
        if "ate_rmse_estimate" not in r:
            continue
        memory = (
            "-"
            if not r.get("grid_cells_published")
            else "%.0f %%" % (100.0 * r["grid_cells_allocated"] / r["grid_cells_published"])
        )
        per_kf = (
            "-" if r.get("keyframe_scan_bytes_per_keyframe") is None else "%.0f" % r["keyframe_scan_bytes_per_keyframe"]
        )
        md.append(
            "| %s | %s | %s | %s | %s | %.3f | %.3f | %.1f %% | %s | %s | %.0f |"
            % (
                name,
                fmt(r["ate_rmse_estimate"]),
                fmt(r["ate_rmse_optimized"]),
                fmt(r["ate_rmse_odometry"]),
                loops(r),
                r["map"]["mean_m"],
                r["map"]["p95_m"],
                100 * r["map"]["ghost_fraction"],
                memory,
                per_kf,
                r["real_time_factor"],
            )
        )
    md += [
        "",
        "CARMEN logs, `sick_lms.yaml` for all: Kümmerle relations, translational mean [m], loop (local). *Estimate's "
        "loop relations, within / across a closure*: those whose two poses the filter published between the same kept "
        "loop closures, and those with a closure's correction between them (a pose published before it against one "
        "after), mean [m] (count).",
        "",
        "| log | estimate | optimized | odometry | loops closed by the back end (rolled back) | estimate's loop "
        "relations, within / across a closure | x real time |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        if "estimate" not in r:
            continue
        cell = lambda t: "%.3f (%.3f)" % (r[t]["loop"], r[t]["local"])  # noqa: E731
        part = lambda p: "-" if p["mean"] is None else "%.3f (%d)" % (p["mean"], p["n"])  # noqa: E731
        split = r.get("estimate_loop_split")
        split = "-" if split is None else "%s / %s" % (part(split["within"]), part(split["across_closure"]))
        md.append(
            "| %s | %s | %s | %s | %s | %s | %.0f |"
            % (name, cell("estimate"), cell("optimized"), cell("odometry"), loops(r), split, r["real_time_factor"])
        )
    if "intel" in results and "map" in results["intel"]:
        md += [
            "",
            "Intel map against the reference walls (endpoints of >= 2 scans at the reference poses):",
            "",
            "| map | mean [m] | p95 [m] | ghosts > 0.25 m | coverage |",
            "|---|---|---|---|---|",
        ]
        for label, key in (("ours (optimized poses)", "map"), ("reference grid", "reference_grid_map")):
            s = results["intel"][key]
            md.append(
                "| %s | %.4f | %.3f | %.2f %% | %.1f %% |"
                % (label, s["mean_m"], s["p95_m"], 100 * s["ghost_fraction"], 100 * s["coverage"])
            )
    return "\n".join(md) + "\n"


def main(argv=None):
    from tqdm import tqdm

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="comma-separated row names")
    parser.add_argument("--out", default=str(REPO / "bench_results" / "backend"))
    args = parser.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    cases = [("sim", c) for c in SIM_CASES] + [("carmen", c) for c in CARMEN_CASES]
    cases = [c for c in cases if only is None or c[1][0] in only]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind, case in tqdm(cases, unit="run", desc="backend bench"):
            name, row = (run_sim if kind == "sim" else run_carmen)(case, tmp)
            results[name] = row
            tqdm.write("%s: %s" % (name, json.dumps(row)))
    out = pathlib.Path(args.out)
    out.parent.mkdir(exist_ok=True)
    if only is not None and out.with_suffix(".json").exists():
        # --only updates those rows of the existing results and keeps the others
        merged = json.loads(out.with_suffix(".json").read_text())
        merged.update(results)
        results = merged
    out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(results))
    print(markdown(results))


if __name__ == "__main__":
    main()
