#!/usr/bin/env python3
"""Where the filtered output's loop error comes from: each loop relation (Kümmerle et al. 2009) of a CARMEN log
scored on the filtered trajectory (trajectory_estimate.tum, the poses as published) and the optimized one, split by
when its later pose t_j was published relative to the loop closures the back end kept.

  python3 scripts/filtered_loop_diag.py RUN_DIR BAG RELATIONS [--plot OUT.png]

RUN_DIR is an offline run (scripts/slam_offline BAG --out RUN_DIR: trajectory_estimate.tum, trajectory_optimized.tum,
metrics.json); BAG the converted log (scripts/carmen_to_bag: its original stamps); RELATIONS the log's .relations.
Prints, per group of loop relations (t_j before the first kept closure: published before the back end knew any loop;
a closure between t_i and t_j; none since t_i), the filtered and optimized mean error, the group's share of the
filtered error, and the mean filtered-vs-optimized position offset at t_i and t_j; then that offset along the run and
the error by t_j in 20 s bins. A filtered pose is never revised: a relation whose t_i was published with drift keeps
that error whatever the filter does later.
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src", "ekf_rgbd_slam", "src"))

from ekf_rgbd_slam import scoring  # noqa: E402
from ekf_rgbd_slam.carmen import restamped_to_original  # noqa: E402
from ekf_rgbd_slam.trajectory import read_tum  # noqa: E402


def kept_closure_stamps(metrics, restamped, original):
    """Original stamps [s] of the scans at which a loop closure was kept (metrics.json backend_events)."""
    out = []
    for event in metrics.get("backend_events", []):
        stamp, what = float(event.split()[0]), event
        if "loop closure" in what and "kept" in what:
            k = int(np.argmin(np.abs(restamped.stamps - stamp)))
            out.append(original.stamps[min(k, len(original.stamps) - 1)])
    return np.array(sorted(out))


def diagnose(run_dir, bag, relations_path):
    restamped = read_tum(os.path.join(run_dir, "trajectory_estimate.tum"))
    filt = restamped_to_original(restamped, bag)
    opt = restamped_to_original(read_tum(os.path.join(run_dir, "trajectory_optimized.tum")), bag)
    with open(os.path.join(run_dir, "metrics.json")) as f:
        closures = kept_closure_stamps(json.load(f), restamped, filt)
    rel = scoring.read_relations(relations_path)["loop"]
    e_f, _, used = scoring.relation_errors(filt, rel)
    e_o, _, used_o = scoring.relation_errors(opt, rel)
    if not np.array_equal(used, used_o):
        raise SystemExit("the filtered and optimized trajectories cover different relations")
    t_i, t_j = rel.t_i[used], rel.t_j[used]

    def offset(stamps):
        i = scoring.nearest_indices(filt.stamps, stamps, 0.05)
        j = scoring.nearest_indices(opt.stamps, stamps, 0.05)
        return np.hypot(*(filt.poses[i, :2] - opt.poses[j, :2]).T)

    d_i, d_j = offset(t_i), offset(t_j)
    first = closures[0] if len(closures) else np.inf
    between = np.array([np.any((closures > a) & (closures <= b)) for a, b in zip(t_i, t_j)], dtype=bool)
    t0 = filt.stamps[0]
    print(
        "%d loop relations: filtered %.4f m, optimized %.4f m; closures kept at t = %s s"
        % (len(e_f), e_f.mean(), e_o.mean(), np.round(closures - t0, 1).tolist())
    )
    groups = [
        ("t_j before the first closure", t_j < first),
        ("a closure in (t_i, t_j]", between),
        ("no closure in (t_i, t_j]", (t_j >= first) & ~between),
    ]
    for name, m in groups:
        if m.any():
            print(
                "  %-30s n %4d  filtered %.3f  optimized %.3f  share %.2f  |f - o| at t_i %.3f, t_j %.3f m"
                % (name, m.sum(), e_f[m].mean(), e_o[m].mean(), e_f[m].sum() / e_f.sum(), d_i[m].mean(), d_j[m].mean())
            )
    d_run = offset(filt.stamps)
    picks = np.linspace(0, len(d_run) - 1, 11).astype(int)
    print(
        "  |f - o| along the run (t s: m): " + " ".join("%.0f: %.2f" % (filt.stamps[k] - t0, d_run[k]) for k in picks)
    )
    edges = np.arange(0.0, t_j.max() - t0 + 20.0, 20.0)
    for a, b in zip(edges[:-1], edges[1:]):
        m = (t_j - t0 >= a) & (t_j - t0 < b)
        if m.any():
            print(
                "  t_j in [%4.0f, %4.0f) s  n %3d  t_i %4.0f..%4.0f s  filtered %.3f  optimized %.3f"
                % (a, b, m.sum(), t_i[m].min() - t0, t_i[m].max() - t0, e_f[m].mean(), e_o[m].mean())
            )
    return dict(t_i=t_i - t0, t_j=t_j - t0, e_f=e_f, e_o=e_o, closures=closures - t0, t=filt.stamps - t0, d=d_run)


def plot(d, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    a.scatter(d["t_j"], d["e_f"], s=8, label="filtered")
    a.scatter(d["t_j"], d["e_o"], s=8, label="optimized")
    a.set_ylabel("loop relation error [m]")
    a.legend()
    b.plot(d["t"], d["d"])
    b.set_ylabel("|filtered - optimized| [m]")
    b.set_xlabel("t_j / t [s]")
    for ax in (a, b):
        for c in d["closures"]:
            ax.axvline(c, color="k", lw=0.6, ls="--")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("bag")
    ap.add_argument("relations")
    ap.add_argument("--plot", help="a PNG of the errors by t_j and the offset along the run (closures dashed)")
    a = ap.parse_args(argv)
    d = diagnose(a.run_dir, a.bag, a.relations)
    if a.plot:
        plot(d, a.plot)


if __name__ == "__main__":
    main()
