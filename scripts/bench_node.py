#!/usr/bin/env python3
"""Benchmark of the running node: per-scan latency and CPU while `roslaunch slam_launch bag.launch` plays a bag
through a real roscore (ekf_rgbd_slam.rosprocess.RosMaster).

  python3 scripts/bench_node.py --bag10 SIM10HZ.bag --bag30 SIM30HZ.bag --intel-bag INTEL.bag [--repeats 3]

A probe node in this process (wall clock, not sim time; tcp_nodelay subscriptions) stamps, with
time.perf_counter() at callback entry:
  t_scan(s)  /scan with header stamp s arrives (the node receives it at the same moment: same publisher);
  t_pose(s)  /ekf_rgbd_slam/pose stamped s arrives (published right after the pipeline step, inside the lock
             under which the node also updates the map -> odom it broadcasts);
  t_tf(s)    the first map -> odom /tf message that arrives after t_pose(s) (the broadcast thread's next tick,
             every transform_publish_period, carries the updated transform).
Latency to estimate = t_pose - t_scan ("the node's latency"; target applies to it); latency to tf = t_tf - t_scan
(adds up to one transform_publish_period by design, as in GMapping). Scans the node dropped (queue_size=1 while it
is busy) have no pose and count as dropped. The node's own ~processing_time (pipeline seconds) is reported too.
The >= 200-feature target is read on "idle arrivals": scans that arrive >= IDLE_GAP_S after the previous one. The
p99 over all scans, which includes the Intel log's pairs 1 ms apart (one queues behind the other's step), is
reported next to it.
CPU = (utime + stime of the node process from /proc/<pid>/stat) / wall time, between the first and the last scan
seen by the probe, in % of one core.
Writes bench_results/node.json.
"""

import argparse
import json
import os
import pathlib
import struct
import sys
import threading
import time
import xmlrpc.client

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
TARGET_P99_MS = 5.0
TARGET_CPU_PERCENT_10HZ = 10.0
# [s] a scan that arrives sooner than this after the previous one queues behind that one's step (the Intel log has
# pairs 1 ms apart where carmen_to_bag made its backwards-running stamps monotonic); "idle arrivals" leave them out.
IDLE_GAP_S = 0.05
PROBE_GIL_SWITCH_INTERVAL = 0.0005  # [s]
FAST_RATE = 1000.0  # rosbag play -r: far beyond what the player can keep up with = as fast as possible
CLK_TCK = os.sysconf("SC_CLK_TCK")
HEADER_STAMP = struct.Struct("<II")  # secs, nsecs


def process_cpu_seconds(pid):
    with open("/proc/%d/stat" % pid) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime (fields 14, 15 of proc(5))


class Probe:
    def __init__(self, rospy):
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from std_msgs.msg import Float64
        from tf2_msgs.msg import TFMessage

        self.lock = threading.Lock()
        self.reset()
        # Raw bytes: the stamp is read from the header without deserializing the ranges, so that the probe keeps up
        # with the fastest playback (a LaserScan subscriber fell behind there, and its scans arrived after their poses).
        rospy.Subscriber("/scan", rospy.AnyMsg, self.on_scan, queue_size=1000, buff_size=1 << 24, tcp_nodelay=True)
        rospy.Subscriber(
            "/ekf_rgbd_slam/pose", PoseWithCovarianceStamped, self.on_pose, queue_size=1000, tcp_nodelay=True
        )
        rospy.Subscriber(
            "/ekf_rgbd_slam/processing_time", Float64, self.on_processing_time, queue_size=1000, tcp_nodelay=True
        )
        rospy.Subscriber("/tf", TFMessage, self.on_tf, queue_size=10000, tcp_nodelay=True)

    def reset(self):
        with self.lock:
            self.scans, self.poses, self.tf_after = {}, {}, {}
            self.waiting_for_tf = []
            self.processing = []

    def on_scan(self, msg):
        now = time.perf_counter()
        secs, nsecs = HEADER_STAMP.unpack_from(msg._buff, 4)  # std_msgs/Header: uint32 seq, then the stamp
        with self.lock:
            self.scans.setdefault(secs * 1000000000 + nsecs, now)

    def on_pose(self, msg):
        now = time.perf_counter()
        with self.lock:
            key = msg.header.stamp.to_nsec()
            self.poses[key] = now
            self.waiting_for_tf.append(key)

    def on_processing_time(self, msg):
        with self.lock:
            self.processing.append(msg.data)

    def on_tf(self, msg):
        now = time.perf_counter()
        if any(
            t.header.frame_id.lstrip("/") == "map" and t.child_frame_id.lstrip("/") == "odom" for t in msg.transforms
        ):
            with self.lock:
                for key in self.waiting_for_tf:
                    self.tf_after[key] = now
                self.waiting_for_tf = []


def node_pid(master_uri, name="/ekf_rgbd_slam"):
    import rosgraph

    uri = rosgraph.Master("/bench_probe", master_uri=master_uri).lookupNode(name)
    return xmlrpc.client.ServerProxy(uri).getPid("/bench_probe")[2]


def percentiles_ms(seconds):
    ms = np.asarray(seconds) * 1e3
    if len(ms) == 0:
        return None
    return {
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "min_ms": float(ms.min()),
        "max_ms": float(ms.max()),
        "n": int(len(ms)),
    }


def play(master, probe, bag, rate, launch_args, idle_s=2.0, first_scan_timeout=60.0):
    """One roslaunch bag.launch run; per-scan latencies and CPU of the node."""
    from ekf_rgbd_slam.rosprocess import wait_for

    probe.reset()
    launch = master.spawn(
        [
            "roslaunch",
            "slam_launch",
            "bag.launch",
            "bag:=%s" % os.path.abspath(bag),
            "rate:=%g" % rate,
            "rviz:=false",
            "delay:=3.0",
        ]
        + launch_args,
        "bench_launch",
    )
    try:
        pid = wait_for(lambda: _try_pid(master), 90.0, 0.2, "the node to register")
        cpu_samples = []  # (wall, cpu seconds)
        deadline = time.perf_counter() + first_scan_timeout
        while not probe.scans and time.perf_counter() < deadline:
            cpu_samples.append((time.perf_counter(), process_cpu_seconds(pid)))
            time.sleep(0.05)
        if not probe.scans:
            raise RuntimeError("no /scan within %.0f s; see %s" % (first_scan_timeout, launch.log_path))
        while True:
            cpu_samples.append((time.perf_counter(), process_cpu_seconds(pid)))
            with probe.lock:
                last_scan = max(probe.scans.values())
            if time.perf_counter() - last_scan > idle_s:
                break
            time.sleep(0.05)
        time.sleep(0.3)  # the last pose and tf
    finally:
        master.stop(launch)
    return summarize(probe, cpu_samples, rate)


def summarize(probe, cpu_samples, rate):
    """Per-scan latencies (probe) and the node's CPU share over the scans' wall-clock span."""
    with probe.lock:
        scans, poses, tf_after = dict(probe.scans), dict(probe.poses), dict(probe.tf_after)
        processing = list(probe.processing)
    first, last = min(scans.values()), max(scans.values())
    window = [(w, c) for w, c in cpu_samples if first - 0.06 <= w <= last + 0.06]
    cpu = 100.0 * (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0]) if len(window) > 1 else None
    to_pose = [poses[k] - t for k, t in scans.items() if k in poses]
    to_tf = [tf_after[k] - t for k, t in scans.items() if k in tf_after]
    return {
        "rate": rate,
        "scans_seen": len(scans),
        "scans_processed": len(to_pose),
        # the probe received the pose before the scan: it was behind, and those latencies are too short
        "probe_behind": int(sum(1 for d in to_pose if d < 0.0)),
        "processed_fraction": len(to_pose) / len(scans),
        "wall_s": last - first,
        "scan_rate_hz": (len(scans) - 1) / (last - first) if last > first else None,
        "cpu_percent_one_core": cpu,
        "latency_to_estimate": percentiles_ms(to_pose),
        "latency_to_tf": percentiles_ms(to_tf),
        "processing_time": percentiles_ms(processing),
        "per_scan": per_scan(scans, poses),
    }


def per_scan(scans, poses):
    """Stamps, latencies and arrival gaps (to the previous scan seen, dropped ones included) of processed scans."""
    keys = sorted(scans)
    gaps = {k: (scans[k] - scans[keys[i - 1]] if i else float("inf")) for i, k in enumerate(keys)}
    done = [k for k in keys if k in poses]
    return {
        "stamp_ns": done,
        "to_estimate_ms": [round(1e3 * (poses[k] - scans[k]), 4) for k in done],
        "arrival_gap_ms": [round(1e3 * gaps[k], 3) if gaps[k] != float("inf") else None for k in done],
    }


def play_warm_then_1x(master, probe, bag, warm_until, measure_for, warm_rate, launch_args):
    """The node maps the bag's first `warm_until` seconds at `warm_rate`, then the same node (same map, time going
    on) gets the next `measure_for` seconds at 1x, where the latencies are taken: the per-scan cost at the map
    size reached, without the queueing that fast playback adds."""
    from ekf_rgbd_slam.rosprocess import wait_for

    probe.reset()
    master.set_param("/use_sim_time", True)
    node = master.spawn(["roslaunch", "ekf_rgbd_slam", "ekf_rgbd_slam.launch"] + launch_args, "bench_node")
    try:
        pid = wait_for(lambda: _try_pid(master), 90.0, 0.2, "the node to register")
        time.sleep(2.0)  # subscribed
        warm = master.spawn(
            ["rosbag", "play", "--clock", "-q", "-r", "%g" % warm_rate, "-u", "%g" % warm_until, os.path.abspath(bag)],
            "bench_warm",
        )
        warm.wait(timeout=3.0 * warm_until / warm_rate + 60.0)
        time.sleep(1.0)
        probe.reset()
        measure = master.spawn(
            [
                "rosbag",
                "play",
                "--clock",
                "-q",
                "-s",
                "%g" % warm_until,
                "-u",
                "%g" % measure_for,
                os.path.abspath(bag),
            ],
            "bench_measure",
        )
        cpu_samples = []
        while measure.poll() is None:
            cpu_samples.append((time.perf_counter(), process_cpu_seconds(pid)))
            time.sleep(0.05)
        time.sleep(0.5)
        cpu_samples.append((time.perf_counter(), process_cpu_seconds(pid)))
    finally:
        master.stop(node)
    return summarize(probe, cpu_samples, 1.0)


def _try_pid(master):
    try:
        return node_pid(master.env["ROS_MASTER_URI"])
    except Exception:  # noqa: BLE001 - not registered yet
        return None


def median_min_max(values):
    return {"median": float(np.median(values)), "min": float(min(values)), "max": float(max(values))}


def combine(runs):
    """Median (min-max) over repeated runs of each run's median and p99 latency, CPU and processed fraction."""
    out = {"runs": len(runs)}
    for key in ("latency_to_estimate", "latency_to_tf", "processing_time"):
        for stat in ("median_ms", "p99_ms"):
            values = [r[key][stat] for r in runs if r[key]]
            if values:
                out["%s_%s" % (key, stat)] = median_min_max(values)
    for key in ("cpu_percent_one_core", "processed_fraction", "scan_rate_hz", "wall_s"):
        out[key] = median_min_max([r[key] for r in runs if r[key] is not None])
    out["probe_behind"] = sum(r.get("probe_behind", 0) for r in runs)
    return out


def print_row(name, c):
    median, p99, tf_p99 = (
        c["latency_to_estimate_median_ms"],
        c["latency_to_estimate_p99_ms"],
        c.get("latency_to_tf_p99_ms"),
    )
    print(
        "  %-22s %4d run(s) %6.1f Hz: to estimate median %6.2f ms p99 %6.2f ms (%.2f-%.2f), to tf p99 %6.2f ms,"
        " CPU %5.1f %%, processed %3.0f %%%s"
        % (
            name,
            c["runs"],
            c["scan_rate_hz"]["median"],
            median["median"],
            p99["median"],
            p99["min"],
            p99["max"],
            tf_p99["median"] if tf_p99 else float("nan"),
            c["cpu_percent_one_core"]["median"],
            100 * c["processed_fraction"]["median"],
            ", probe behind %d times" % c["probe_behind"] if c["probe_behind"] else "",
        )
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag10", required=True, help="simulator bag, Kinect-like scans at 10 Hz")
    parser.add_argument("--bag30", required=True, help="simulator bag, Kinect-like scans at 30 Hz")
    parser.add_argument("--intel-bag", help="Intel lab log as a bag: latency with 200+ features")
    parser.add_argument("--intel-rate", type=float, default=20.0)
    parser.add_argument("--intel-duration", type=float, default=0.0, help="[s] of the Intel bag to play; 0 = all")
    parser.add_argument("--intel-features", help="pipeline.json with the offline per-scan feature counts")
    parser.add_argument(
        "--intel-warm-until",
        type=float,
        default=750.0,
        help="[s] of the Intel bag mapped at --intel-rate before the 1x latency window",
    )
    parser.add_argument("--intel-measure-for", type=float, default=90.0, help="[s] of the 1x latency window")
    parser.add_argument("--repeats", type=int, default=3, help="runs of the 10x, fastest and Intel 1x playback")
    parser.add_argument("--out", default=str(REPO / "bench_results" / "node.json"))
    args = parser.parse_args(argv)

    from ekf_rgbd_slam.rosprocess import RosMaster, init_test_node

    # The probe's own threads (/scan, /tf, ~pose receivers) hand the GIL over every 0.5 ms instead of Python's 5 ms,
    # so that its receive stamps do not add up to 5 ms of its own to the node's latency.
    sys.setswitchinterval(PROBE_GIL_SWITCH_INTERVAL)
    master = RosMaster()
    results = {
        "targets": {"latency_p99_ms_max": TARGET_P99_MS, "cpu_percent_10hz_max": TARGET_CPU_PERCENT_10HZ},
        "definition": __doc__.split("\n\n", 2)[2].split("Writes")[0].strip(),
        "runs": {},
    }
    try:
        rospy = init_test_node(master, "bench_probe")  # before bag.launch sets /use_sim_time: the probe uses wall time
        probe = Probe(rospy)
        time.sleep(0.5)
        plan = [
            ("sim10_1x", args.bag10, 1.0, 1),
            ("sim10_10x", args.bag10, 10.0, args.repeats),
            ("sim10_fastest", args.bag10, FAST_RATE, args.repeats),
            ("sim30_1x", args.bag30, 1.0, 1),
            # diagnosis: the same 1x run with /clock at 1 kHz instead of rosbag's 100 Hz (see the report)
            ("sim10_1x_clock1khz", args.bag10, 1.0, 1, ["player_args:=--hz=1000"]),
        ]
        if args.intel_bag:
            extra = ["config:=%s" % (REPO / "src/ekf_rgbd_slam/config/sick_lms.yaml"), "base_frame:=base_link"]
            if args.intel_duration > 0:
                extra.append("player_args:=-u %g" % args.intel_duration)
            plan.append(("intel_%gx" % args.intel_rate, args.intel_bag, args.intel_rate, 1, extra))
        if args.intel_bag:
            # The target's case: >= 200 features at the log's own rate (warm-up at 20x to get there).
            plan.append(("intel_1x_after_warmup", args.intel_bag, 1.0, args.repeats, extra[:2], "warm"))
        print("node latency and CPU (bag.launch through a roscore; wall-clock probe)")
        for item in plan:
            name, bag, rate, repeats = item[:4]
            if len(item) > 5 and item[5] == "warm":
                runs = [
                    play_warm_then_1x(
                        master, probe, bag, args.intel_warm_until, args.intel_measure_for, args.intel_rate, item[4]
                    )
                    for _ in range(repeats)
                ]
            else:
                runs = [play(master, probe, bag, rate, item[4] if len(item) > 4 else []) for _ in range(repeats)]
            c = combine(runs)
            c["bag"], c["rate"] = os.path.basename(bag), rate
            c["per_run"] = [{k: v for k, v in r.items() if k != "per_scan"} for r in runs]
            if name.startswith("intel") and args.intel_features:
                c["with_200_features"] = combine_200([intel_200(r, args.intel_features) for r in runs])
            results["runs"][name] = c
            print_row(name, c)
            sys.stdout.flush()
    finally:
        master.close()
    targets_line(results)
    out = pathlib.Path(args.out)
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=1) + "\n")
    print("wrote", out)


def intel_200(run, pipeline_json):
    """Latency of the Intel scans whose map (in the offline run of the same log) had >= 200 features: all of them,
    and those that arrived with the node idle (>= IDLE_GAP_S after the previous scan)."""
    steps = json.loads(pathlib.Path(pipeline_json).read_text())["step_vs_features"]["per_scan"]
    features = dict(zip(steps["stamp_ns"], steps["features"]))
    rows = [
        (ms / 1e3, gap)
        for k, ms, gap in zip(
            run["per_scan"]["stamp_ns"], run["per_scan"]["to_estimate_ms"], run["per_scan"]["arrival_gap_ms"]
        )
        if features.get(k, 0) >= 200
    ]
    out = percentiles_ms([seconds for seconds, _ in rows])
    if out is not None:
        out["idle_arrivals"] = percentiles_ms(
            [seconds for seconds, gap in rows if gap is None or gap >= 1e3 * IDLE_GAP_S]
        )
    return out


def combine_200(per_run):
    """Median (min-max) over runs of the p99 at >= 200 features, all scans and idle arrivals."""
    per_run = [r for r in per_run if r and r.get("idle_arrivals")]
    if not per_run:
        return None
    idle = [r["idle_arrivals"] for r in per_run]
    return {
        "runs": len(per_run),
        "n": int(np.median([r["n"] for r in per_run])),
        "n_idle": int(np.median([r["n"] for r in idle])),
        "median_ms": median_min_max([r["median_ms"] for r in per_run]),
        "p99_ms": median_min_max([r["p99_ms"] for r in per_run]),
        "idle_median_ms": median_min_max([r["median_ms"] for r in idle]),
        "idle_p99_ms": median_min_max([r["p99_ms"] for r in idle]),
        "per_run": per_run,
    }


def targets_line(results):
    runs = results["runs"]
    intel = runs.get("intel_1x_after_warmup") or next((v for k, v in runs.items() if k.startswith("intel")), None)
    at_200 = intel.get("with_200_features") if intel else None
    p99 = at_200["idle_p99_ms"]["median"] if at_200 else runs["sim10_1x"]["latency_to_estimate_p99_ms"]["median"]
    where = (
        "Intel log at 1x after a 20x warm-up, scans with >= 200 features arriving >= %.0f ms after the "
        "previous one" % (1e3 * IDLE_GAP_S)
        if at_200
        else "sim 10 Hz 1x"
    )
    cpu = runs["sim10_1x"]["cpu_percent_one_core"]["median"]
    results["meets_targets"] = {"latency_p99": p99 <= TARGET_P99_MS, "cpu_10hz": cpu <= TARGET_CPU_PERCENT_10HZ}
    results["target_values"] = {"latency_p99_ms": p99, "latency_p99_where": where, "cpu_percent_10hz": cpu}
    if at_200:
        results["target_values"]["latency_p99_ms_all_scans"] = at_200["p99_ms"]["median"]
    print(
        "  target: latency p99 <= %.0f ms at 200 features (%s): %.2f ms -> %s"
        % (TARGET_P99_MS, where, p99, "met" if p99 <= TARGET_P99_MS else "MISSED")
    )
    print(
        "  target: CPU <= %.0f %% of one core at 10 Hz: %.1f %% -> %s"
        % (TARGET_CPU_PERCENT_10HZ, cpu, "met" if cpu <= TARGET_CPU_PERCENT_10HZ else "MISSED")
    )


if __name__ == "__main__":
    main()
