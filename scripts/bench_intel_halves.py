#!/usr/bin/env python3
"""Intel lab log: map the first half, localize the second half on that map, against mapping the
whole log.

  python3 scripts/bench_intel_halves.py [--bag INTEL.bag] [--work DIR]

Runs the offline runner (sick_lms.yaml): the first half (to HALF s) mapped and saved; the second
half in mode localization on it (a) from the first session's last optimized pose carried by the
odometry to the second half's first scan (the last mapped scan is 0.5 s and 0.32 rad of turning
before it: given as it is, that pose is off by 18 deg at the first scan), sigma 2 cm / 0.01 rad;
(b) the same with map/lost_scans 0 (no loss detection, no global search); (c) from no guess
(map/global_localization). Scored on the relations (Kuemmerle et al. 2009) whose both poses are
in the second half, next to the whole log mapped in one go cut to the same poses. Writes
bench_results/intel_halves.json. Run from the repo root after `source scripts/env.sh`.
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
sys.path.insert(0, str(REPO / "src" / "ekf_rgbd_slam" / "src"))
from slam_core.geometry import between, compose  # noqa: E402

from ekf_rgbd_slam import offline, scoring  # noqa: E402
from ekf_rgbd_slam.carmen import restamped_to_original  # noqa: E402
from ekf_rgbd_slam.config import load_config  # noqa: E402
from ekf_rgbd_slam.trajectory import read_tum  # noqa: E402

HALF = 991.5  # [s] into the log: the first session ends here
SICK = str(REPO / "src" / "ekf_rgbd_slam" / "config" / "sick_lms.yaml")


def last_row(path):
    t = read_tum(path)
    return t.stamps[-1], t.poses[-1]


def first_row(path):
    t = read_tum(path)
    return t.stamps[0], t.poses[0]


def score(bag, tum, relations, after):
    """{section: [trans_mean, trans_std, rot_mean_deg, count]} on the poses of tum from stamp
    `after` on."""
    est = restamped_to_original(read_tum(tum), bag)
    keep = est.stamps >= after
    est = type(est)(est.stamps[keep], est.poses[keep])
    return {
        s.section: [s.trans_mean, s.trans_std, float(np.degrees(s.rot_mean)), s.used]
        for s in scoring.score_relations(est, relations)
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", help="the Intel log converted by carmen_to_bag (default: converted here)")
    parser.add_argument("--work", help="folder for the runs (default: a temporary one)")
    parser.add_argument("--relations", default=str(DATA / "reference" / "intel-lab.relations"))
    args = parser.parse_args(argv)
    work = args.work or tempfile.mkdtemp(prefix="bench_intel_halves_")
    bag = args.bag
    if not bag:
        bag = os.path.join(work, "intel.bag")
        subprocess.run(
            [
                sys.executable,
                str(REPO / "scripts" / "carmen_to_bag"),
                str(DATA / "carmen" / "intel-lab.openloop.log"),
                bag,
            ],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    relations = scoring.read_relations(args.relations)

    def run(name, end=None, start=None, **params):
        out = os.path.join(work, name)
        offline.run_bag(bag, load_config(params, SICK)[0], out, start=start, end=end, progress=False)
        return out

    whole = run("whole")
    half = run("first_half", end=HALF)
    prefix = os.path.join(half, "map")
    probe = run("probe", start=HALF, end=HALF + 1.0, mode="localization", map={"load_path": prefix})
    _, pose_end = last_row(os.path.join(half, "trajectory_optimized.tum"))
    _, odom_end = last_row(os.path.join(half, "trajectory_odometry.tum"))
    second_start, odom_first = first_row(os.path.join(probe, "trajectory_odometry.tum"))
    carried = compose(pose_end, between(odom_end, odom_first))
    turned = float(between(odom_end, odom_first)[2])
    given = {"initial_pose": [float(v) for v in carried], "initial_sigma_xy": 0.02, "initial_sigma_theta": 0.01}
    runs = {
        "localized, last pose carried to the first scan": run(
            "carried", start=HALF, mode="localization", map=dict(given, load_path=prefix)
        ),
        "localized, same, no loss detection (lost_scans 0)": run(
            "carried_nolost", start=HALF, mode="localization", map=dict(given, load_path=prefix, lost_scans=0)
        ),
        "localized, last pose as it is (0.5 s before the first scan)": run(
            "as_is",
            start=HALF,
            mode="localization",
            map=dict(given, load_path=prefix, initial_pose=[float(v) for v in pose_end]),
        ),
        "localized, from no guess (global search)": run(
            "global", start=HALF, mode="localization", map={"load_path": prefix, "global_localization": True}
        ),
    }
    # The relations of the second half: both poses at or after its first scan (ipc stamps).
    after = restamped_to_original(
        read_tum(os.path.join(runs["localized, from no guess (global search)"], "trajectory_estimate.tum")), bag
    ).stamps[0]
    rows = {
        "whole log mapped (filtered)": score(bag, os.path.join(whole, "trajectory_estimate.tum"), relations, after),
        "whole log mapped (optimized)": score(bag, os.path.join(whole, "trajectory_optimized.tum"), relations, after),
    }
    for name, out in runs.items():
        rows[name] = score(bag, os.path.join(out, "trajectory_estimate.tum"), relations, after)
        metrics = json.load(open(os.path.join(out, "metrics.json")))
        rows[name]["times_lost"] = metrics.get("times_lost")
        rows[name]["found"] = sum("found on the map" in e for e in metrics.get("mode_events", []))
    print(
        "second half from %.1f s (bag stamp %.3f); the odometry turned %.3f rad between the last mapped and the "
        "first localized scan" % (HALF, second_start, turned)
    )
    print("%-62s %26s %26s" % ("second half of the Intel log", "loop [m] (deg, n)", "local [m] (deg, n)"))
    for name, r in rows.items():
        print(
            "%-62s %8.3f +- %.3f (%.2f, %d) %8.3f +- %.3f (%.2f, %d)%s"
            % (
                name,
                *r["loop"],
                *r["local"],
                "  lost %s, found %s" % (r["times_lost"], r["found"]) if "found" in r else "",
            )
        )
    out = REPO / "bench_results"
    out.mkdir(exist_ok=True)
    (out / "intel_halves.json").write_text(
        json.dumps({"half_s": HALF, "odometry_turn_rad": turned, "rows": rows}, indent=1) + "\n"
    )


if __name__ == "__main__":
    main()
