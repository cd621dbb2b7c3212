#!/usr/bin/env python3
"""Regenerate the README's generated parts (run under `source scripts/env.sh`): the parameter tables from the
config tree, and the performance section from bench_results/results.md (written by `make bench`)."""

import pathlib
import re
import sys

from ekf_rgbd_slam.config_doc import markdown_tables

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS = ROOT / "bench_results" / "results.md"

PERFORMANCE_INTRO = """`make bench` (about 20 minutes) writes `bench_results/results.{{json,md,png}}` with the machine's description; every
figure is the median (min-max) of several runs, ratios are from the same run. Quoted from the last run on this
2-core machine ({load}).

Node latency is measured by a probe node: wall-clock time from receiving a scan to receiving the `~pose` of that
scan. The target's case (>= 200 features) is `intel_1x_after_warmup`: the node maps the Intel log's first 750 s at
20x, then gets the next 90 s at the log's own rate. The node publishes `~pose` halfway through its step: after line
extraction, association and the EKF's mean update, before the covariance update (O(n^2)), merging, pruning, new
features and the grid. `~processing_time` is the whole step, so its p99 can exceed the latency; the rest of the
latency is rospy (receiving, converting, publishing). The target is read on the scans that arrive >= 50 ms after the
previous one. The log also has pairs of scans 1 ms apart (where `carmen_to_bag` made its backwards-running stamps
monotonic); the second of a pair waits for the first one's step, which no real 1-2 Hz laser does to a node, so the
p99 over all scans is given next to it. The probe is a rospy node as well, and its receive times jitter by up to
~2 ms: a scan it receives late makes that latency too short (a pose received before its scan is counted under the
node table). In one run checked against the node's own callback-entry times (a temporary diagnostic, not in the
code), the idle-arrival p99 was 3.94 ms measured from the node's receipt of the scan and 3.91 ms from the probe's.
`intel_20x` plays the whole log at 20x (27 scans/s), so scans queue behind the steps and some are dropped (queue size
1). At 1x the node's pipeline step takes 2-3x what the offline runner's does at the same map size: on this virtual
machine a step after 0.5 s of sleep runs 3x slower than back to back, and clearing the caches explains only 1.4x of
it ("Pipeline step after idling" below). That table's back-to-back row is also a speed reference for the run: this
virtual machine's speed changes by up to 1.5x within an hour (the same step took 0.79-1.27 ms back to back in three
runs on 2026-12-13, and the offline runner gave 610x and 492x on one commit), so compare runs by it.
"""


def section(text, title):
    """The '## title' section of results.md (up to the next '## '), headed one level lower."""
    match = re.search(r"^## %s.*?(?=^## |\Z)" % re.escape(title), text, flags=re.S | re.M)
    return match.group(0).replace("## ", "#### ", 1) if match else ""


def performance():
    text = RESULTS.read_text()
    load = re.search(r"^Load average.*$", text, flags=re.M)
    load = load.group(0).rstrip(".") if load else "load not recorded"
    parts = [PERFORMANCE_INTRO.format(load=load[0].lower() + load[1:])]
    for title in (
        "Targets",
        "Line extraction",
        "EKF scan step",
        "Node,",
        "Pipeline step after idling",
        "Offline runner",
        "Memory",
    ):
        parts.append(section(text, title))
    parts.append("![benchmarks](bench_results/results.png)\n")
    return "\n".join(p.rstrip() + "\n" for p in parts if p)


def replace(text, begin, end, body):
    return re.sub(
        r"(%s\n).*?(%s)" % (re.escape(begin), re.escape(end)),
        lambda m: m.group(1) + body + m.group(2),
        text,
        flags=re.S,
    )


def main():
    text = README.read_text()
    new = replace(
        text, "<!-- BEGIN PARAMETER TABLES (generated) -->", "<!-- END PARAMETER TABLES -->", markdown_tables() + "\n"
    )
    if RESULTS.exists():
        new = replace(new, "<!-- BEGIN PERFORMANCE -->", "<!-- END PERFORMANCE -->", performance())
    if new != text:
        README.write_text(new)
        print("README.md updated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
