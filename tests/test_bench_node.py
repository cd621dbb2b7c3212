"""scripts/bench_node.py's bookkeeping without ROS: latencies from the probe's receive times, dropped scans, a probe
that fell behind, and the idle-arrival split the latency target is read on."""

import importlib.util
import json
import pathlib
import threading
import types

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "bench_node.py"


@pytest.fixture(scope="module")
def bench_node():
    spec = importlib.util.spec_from_file_location("bench_node", str(SCRIPT))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def probe(scans, poses):
    """A probe as Probe leaves it: {stamp ns: receive time [s]} of scans and poses."""
    return types.SimpleNamespace(
        lock=threading.Lock(), scans=dict(scans), poses=dict(poses), tf_after={}, processing=[0.001] * len(poses)
    )


# Scan 3 arrives 1 ms after scan 2 (a CARMEN pair) and queues behind it; scan 4 is dropped.
SCANS = {1: 10.0, 2: 11.0, 3: 11.001, 4: 12.0}
POSES = {1: 10.002, 2: 11.003, 3: 11.006}
CPU = [(9.0, 0.0), (10.0, 0.1), (12.0, 0.3), (13.0, 0.5)]  # (wall, the node's CPU seconds)


def test_latencies_drops_and_gaps(bench_node):
    s = bench_node.summarize(probe(SCANS, POSES), CPU, 1.0)
    assert s["scans_seen"] == 4 and s["scans_processed"] == 3 and s["processed_fraction"] == 0.75
    assert s["probe_behind"] == 0
    assert s["latency_to_estimate"]["median_ms"] == pytest.approx(3.0)
    assert s["latency_to_estimate"]["max_ms"] == pytest.approx(5.0)
    assert s["cpu_percent_one_core"] == pytest.approx(10.0)  # 0.2 s of CPU over the scans' 2 s
    assert s["per_scan"]["arrival_gap_ms"] == [None, 1000.0, 1.0]


def test_a_pose_received_before_its_scan_counts_the_probe_behind(bench_node):
    s = bench_node.summarize(probe(SCANS, {**POSES, 1: 9.999}), CPU, 1.0)
    assert s["probe_behind"] == 1
    assert bench_node.combine([s, s])["probe_behind"] == 2


def test_the_target_reads_idle_arrivals_at_200_features(bench_node, tmp_path):
    run = bench_node.summarize(probe(SCANS, POSES), CPU, 1.0)
    steps = tmp_path / "pipeline.json"
    steps.write_text(
        json.dumps({"step_vs_features": {"per_scan": {"stamp_ns": [1, 2, 3, 4], "features": [150, 250, 250, 250]}}})
    )
    at_200 = bench_node.intel_200(run, str(steps))
    assert at_200["n"] == 2 and at_200["max_ms"] == pytest.approx(5.0)  # scans 2 and 3
    assert at_200["idle_arrivals"]["n"] == 1 and at_200["idle_arrivals"]["max_ms"] == pytest.approx(3.0)
