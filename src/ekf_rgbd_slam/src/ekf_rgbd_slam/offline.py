"""Offline runner: the node's pipeline over a ROS 1 bag read with rosbags, no roscore.

The bag's transforms go into a real tf2 BufferCore and each scan becomes the same sensor_msgs/LaserScan the node
receives, processed by the same ScanFrontend, so online (bag.launch) and offline results agree. A depth camera's
bag works the same way: the scan topic's message type says what it holds (LaserScan, depth Image + CameraInfo,
PointCloud2; the config's input/source follows it), and its messages, deserialized from the recorded bytes by ROS's
message classes, go through the node's ScanFrontend.process_depth / process_points. A scan is held back until
odometry newer than its stamp has been read (what the node's tf wait does online).

    scripts/slam_offline BAG [--config YAML] [--out DIR] [--scan-topic TOPIC [--camera-info-topic TOPIC]]
                             [--odom-topic odom] [--base-frame base_footprint] [--start S] [--end S]
                             [--ground-truth-topic ground_truth | --ground-truth-tum FILE]
                             [--mode mapping|continue|localization --map PREFIX] [--initial-pose X Y THETA]

The result folder holds the saved map (OUT/map.pgm, .yaml, .slam.npz, .manifest.json): `--mode continue --map
OUT/map` extends it with another bag, `--mode localization --map OUT/map` localizes on it.
"""

import argparse
import array
import collections
import dataclasses
import os
import sys
import time

import genpy
import numpy as np
import rospy
import tf2_py as tf2
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from ekf_rgbd_slam import bagio, outdir, outputs
from ekf_rgbd_slam.conversions import laser_scan_msg, time_from_ns, transform_msg
from ekf_rgbd_slam.config import load_config
from ekf_rgbd_slam.frontend import ScanFrontend
from ekf_rgbd_slam.ratelimit import RateLimitedLog
from ekf_rgbd_slam.odometry_buffer import OdometryBuffer
from ekf_rgbd_slam.trajectory import TumFormatError, read_tum
from ekf_rgbd_slam.typed_config import ConfigError

# The scan topic when none is given, by input/source: LaserScan as the node names it, a Kinect's (openni, simulator)
# depth topics as recorded (bag.launch's defaults too).
DEFAULT_SCAN_TOPICS = {"scan": "scan", "depth": "camera/depth/image_raw", "points": "camera/depth/points"}


class OfflineRun:
    """Feed bag events to a ScanFrontend in the node's order; collect ground truth."""

    def __init__(self, config, warn, background=False):
        self.config = config
        self.tf = tf2.BufferCore(rospy.Duration(120.0))
        self.odometry_buffer = OdometryBuffer() if config.input.odometry == "topic" else None
        self.frontend = ScanFrontend(
            config, self.tf, warn, self.odometry_buffer, on_time_jump=self._time_jump, background=background
        )
        self.pending = collections.deque()
        self.latest_odometry = None
        self.latest_bag_time = None
        self._ground_truth = array.array("d")  # (stamp, x, y, theta) rows, flat: 32 bytes a pose (204 761 on campus)
        self.resets = 0
        self._tf_msg = transform_msg("", "", (0.0, 0.0, 0.0), time_from_ns(0))

    @property
    def ground_truth(self):
        """The ground truth read so far: (n, 4) rows (stamp, x, y, theta), a copy of the flat store (a view would
        keep the store from growing)."""
        return np.frombuffer(self._ground_truth, dtype=np.float64).reshape(-1, 4).copy()

    def _transform_msg(self, ev):
        """The TfEvent as a TransformStamped: one message rewritten per event (tf2 and note_transforms copy what
        they keep; building ~10 genpy objects per transform was a fifth of a campus run's streaming time)."""
        msg = self._tf_msg
        msg.header.frame_id, msg.child_frame_id = ev.parent, ev.child
        msg.header.stamp.secs, msg.header.stamp.nsecs = divmod(int(ev.stamp_ns), 1000000000)
        t, q = msg.transform.translation, msg.transform.rotation
        t.x, t.y, t.z = ev.translation
        q.x, q.y, q.z, q.w = ev.rotation
        return msg

    def _time_jump(self, _stamp):
        self.resets += 1
        self.tf.clear()
        self.frontend.odometry_samples.clear()

    def feed(self, ev):
        self.latest_bag_time = ev.bag_time_ns
        if isinstance(ev, bagio.TfEvent):
            msg = self._transform_msg(ev)
            if ev.static:
                self.tf.set_transform_static(msg, "bag")
            else:
                self.tf.set_transform(msg, "bag")
                self.frontend.note_transforms((msg,))
        elif isinstance(ev, bagio.OdomEvent):
            if self.odometry_buffer is not None and ev.source == "topic":
                self.odometry_buffer.add(ev.stamp, (ev.x, ev.y, ev.theta))
            self.latest_odometry = ev.stamp_ns
        elif isinstance(ev, bagio.GroundTruthEvent):
            self._ground_truth.extend((ev.stamp, ev.x, ev.y, ev.theta))
        elif isinstance(ev, (bagio.ScanEvent, bagio.CameraEvent)):
            self.pending.append(ev)
        elif isinstance(ev, bagio.BadRecordEvent):
            self.frontend.warn(
                "bad_record " + ev.topic,
                "record on %s at bag time %.3f does not decode (%s); "
                "skipped" % (ev.topic, ev.bag_time_ns * 1e-9, ev.error),
            )
        # A scan waits for odometry past its stamp and for everything recorded at its own bag time (the latched
        # /tf_static of a recording's first instant may come right after the first scan).
        while (
            self.pending
            and self.latest_odometry is not None
            and self.latest_odometry >= self.pending[0].stamp_ns
            and self.latest_bag_time > self.pending[0].bag_time_ns
        ):
            self.process(self.pending.popleft())

    def finish(self):
        while self.pending:
            self.process(self.pending.popleft())

    def process(self, ev):
        """One scan, depth image or point cloud, through the node's front end."""
        if isinstance(ev, bagio.ScanEvent):
            return self.frontend.process(
                laser_scan_msg(
                    ev.frame_id,
                    time_from_ns(ev.stamp_ns),
                    ev.angle_min,
                    ev.angle_increment,
                    ev.ranges,
                    ev.range_min,
                    ev.range_max,
                )
            )
        try:
            if ev.kind == "depth":
                return self.frontend.process_depth(Image().deserialize(ev.raw), CameraInfo().deserialize(ev.info_raw))
            return self.frontend.process_points(PointCloud2().deserialize(ev.raw))
        except genpy.DeserializationError as err:
            self.frontend.warn(
                "bad_record " + ev.topic,
                "record on %s at bag time %.3f does not decode (%s); "
                "skipped" % (ev.topic, ev.bag_time_ns * 1e-9, err),
            )
            return None


def run_bag(
    bag_path,
    config,
    out_dir,
    scan_topic=None,
    odom_topic=None,
    start=None,
    end=None,
    ground_truth_topic=None,
    ground_truth_tum=None,
    progress=True,
    title=None,
    background=False,
    camera_info_topic=None,
):
    """Map a bag; write the result folder (see outputs.py). Raises bagio.BagError for unreadable bags.
    scan_topic: LaserScan, depth Image or PointCloud2 (default: DEFAULT_SCAN_TOPICS[config.input.source]); its type
    sets input/source. camera_info_topic: a depth image's (default: the image topic's sibling camera_info).
    background: the back end in this thread (False, the default); True: on a worker thread as in the node, results
    taken when they are done (a scan or more later)."""
    from tqdm import tqdm

    warnings = []

    def warn(message):
        warnings.append(message)
        tqdm.write("warning: " + message, file=sys.stderr)

    if odom_topic and config.input.odometry != "topic":
        config = dataclasses.replace(config, input=dataclasses.replace(config.input, odometry="topic"))
    # Read first: a bad file must fail before the mapping, not after.
    ground_truth = read_tum(ground_truth_tum) if ground_truth_tum else None
    limited = RateLimitedLog(warn)
    wall0 = time.perf_counter()
    failed = []  # what failed during or after mapping: reported, and what was mapped is written all the same
    scan_topic = scan_topic or DEFAULT_SCAN_TOPICS[config.input.source]
    with bagio.open_bag(
        bag_path,
        scan_topic=scan_topic,
        odom_topic=odom_topic,
        ground_truth_topic=ground_truth_topic,
        odom_frame=config.odom_frame,
        base_frame=config.base_frame,
        camera_info_topic=camera_info_topic,
    ) as bag:
        if bag.scan_kind != config.input.source:
            tqdm.write(
                "%s is %s: input/source %s (the config says %s)"
                % (bag.scan_topic, bag.topics[bag.scan_topic].msgtype, bag.scan_kind, config.input.source),
                file=sys.stderr,
            )
            config = dataclasses.replace(config, input=dataclasses.replace(config.input, source=bag.scan_kind))
        run = OfflineRun(config, limited, background=background)
        total = bag.scan_count
        bar = tqdm(total=total, unit="scan", desc=os.path.basename(bag_path), disable=not progress)
        t0 = bag.start_time
        try:
            if start:
                # /tf_static is latched: a subscriber joining mid-bag still gets it, so read it from before the window.
                for ev in bag.messages(end=t0 + start):
                    if isinstance(ev, bagio.TfEvent) and ev.static:
                        run.feed(ev)
            for ev in bag.messages(start=None if start is None else t0 + start, end=None if end is None else t0 + end):
                run.feed(ev)
                if isinstance(ev, (bagio.ScanEvent, bagio.CameraEvent)):
                    bar.update(1)
            run.finish()
        except Exception as err:  # noqa: B902 (a bad record or a bug mid-bag must not cost what was mapped)
            failed.append(
                "mapping stopped after %d scans: %s: %s"
                % (run.frontend.pipeline.processed_count, type(err).__name__, err)
            )
        bar.close()
        duration = bag.duration
    limited.flush()
    pipeline = run.frontend.pipeline
    if pipeline.processed_count == 0:
        raise bagio.BagError(
            "%s: no scan on %s could be processed (%d warnings%s; first: %s)"
            % (
                bag_path,
                scan_topic,
                limited.total,
                "; " + "; ".join(failed) if failed else "",
                warnings[0] if warnings else "none",
            )
        )
    mapped = time.perf_counter()
    optimized = None
    try:
        pipeline.finalize()
        optimized = pipeline.optimized_trajectory()
    except Exception as err:  # noqa: B902 (the map must be written whatever went wrong after mapping)
        failed.append("final optimization: %s: %s" % (type(err).__name__, err))
    done = time.perf_counter()
    wall = done - wall0  # the real-time factor counts the final optimization too
    if ground_truth is None and len(run.ground_truth):
        ground_truth = outputs.trajectory_of(run.ground_truth)
    metrics = {
        "bag": os.path.abspath(bag_path),
        "bag_duration_s": duration,
        "wall_time_s": wall,
        "real_time_factor": duration / wall if wall > 0 else float("inf"),
        "time_resets": run.resets,
        "warnings": limited.total,
        "warnings_by_cause": limited.table(),
        "final_optimization_s": done - mapped,
        "failed": failed,
    }
    return outputs.write_run(out_dir, pipeline, metrics, ground_truth, title or os.path.basename(bag_path), optimized)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag")
    parser.add_argument("--config", help="YAML of the node's parameters (default: config/kinect.yaml)")
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=YAML",
        help="override one parameter, e.g. --param base_frame=base_link --param ekf.gate_confidence=0.99",
    )
    parser.add_argument("--out", default="output/offline", help="result folder")
    parser.add_argument(
        "--scan-topic",
        default=None,
        help="sensor_msgs/LaserScan, depth sensor_msgs/Image or sensor_msgs/PointCloud2; its type "
        "sets input/source (default by input/source: scan, camera/depth/image_raw, "
        "camera/depth/points)",
    )
    parser.add_argument(
        "--camera-info-topic",
        default=None,
        help="sensor_msgs/CameraInfo of a depth image topic (default: its sibling camera_info)",
    )
    parser.add_argument("--odom-topic", default=None, help="nav_msgs/Odometry topic; default: odometry from /tf")
    parser.add_argument("--base-frame", default=None)
    parser.add_argument("--odom-frame", default=None)
    parser.add_argument("--start", type=float, default=None, help="[s] start this far into the bag")
    parser.add_argument("--end", type=float, default=None, help="[s] stop this far into the bag")
    gt = parser.add_mutually_exclusive_group()
    gt.add_argument("--ground-truth-topic", default=None)
    gt.add_argument("--ground-truth-tum", default=None)
    parser.add_argument(
        "--mode",
        choices=("mapping", "continue", "localization"),
        default=None,
        help="as the parameter mode (default: the config's)",
    )
    parser.add_argument("--map", default=None, metavar="PREFIX", help="the saved map to load (map/load_path)")
    parser.add_argument(
        "--initial-pose",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "THETA"),
        help="the robot on the loaded map at the first scan (map/initial_pose)",
    )
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)

    from ekf_rgbd_slam.config import config_dir, set_dotted
    from ekf_rgbd_slam.mapfile import MapFileError

    try:
        params = parse_params(args.param)
        for key, value in (
            ("base_frame", args.base_frame),
            ("odom_frame", args.odom_frame),
            ("mode", args.mode),
            ("map.load_path", args.map),
            ("map.initial_pose", args.initial_pose),
        ):
            if value:
                set_dotted(params, key, value)
        config, ignored = load_config(params, args.config or os.path.join(config_dir(), "kinect.yaml"))
        outdir.check_output_dir(args.out, "--out")
    except (ConfigError, OSError, outdir.OutputError) as err:
        print("error: %s" % err, file=sys.stderr)
        return 2
    for name in outdir.remove_stale(args.out, outdir.STAGING_DIR):
        print("removed %s, left in %s by a killed run" % (name, args.out), file=sys.stderr)
    try:
        result = run_bag(
            args.bag,
            config,
            args.out,
            args.scan_topic,
            args.odom_topic,
            args.start,
            args.end,
            args.ground_truth_topic,
            args.ground_truth_tum,
            progress=not args.no_progress,
            camera_info_topic=args.camera_info_topic,
        )
    except (bagio.BagError, TumFormatError, OSError, MapFileError) as err:
        print("error: %s" % err, file=sys.stderr)
        return 2
    print_summary(result)
    failed = result["metrics"].get("failed")
    if failed:
        print("error: %s; the map and trajectories mapped so far were written" % "; ".join(failed), file=sys.stderr)
        return 1
    return 0


def parse_params(items):
    """--param KEY=YAML items -> the nested dict load_config takes; ConfigError naming the bad item."""
    import yaml
    from ekf_rgbd_slam.config import set_dotted

    params = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError("--param %r: expected KEY=VALUE" % item)
        try:
            set_dotted(params, key, yaml.safe_load(value))
        except yaml.YAMLError as err:
            raise ConfigError("--param %s: value %r is not plain YAML (%s)" % (key, value, str(err).splitlines()[0]))
        except (AttributeError, TypeError):
            raise ConfigError("--param %s: %s is already a value, not a namespace" % (key, key.rsplit(".", 1)[0]))
    return params


def print_summary(result):
    m = result["metrics"]
    print("wrote %s: %s" % (result["out_dir"], ", ".join(result["files"])))
    print(
        "scans %d, features %d, final entropy %.2f, mean step %.2f ms"
        % (m["scans_processed"], m["features"], m["final_entropy"], m["mean_step_ms"])
    )
    if "real_time_factor" in m:
        print(
            "bag %.1f s in %.1f s wall: %.0fx real time"
            % (m["bag_duration_s"], m["wall_time_s"], m["real_time_factor"])
        )
    if "ate_rmse_estimate" in m:
        print(
            "ATE RMSE: estimate %.3f m, odometry %.3f m (ratio %.2f) over %.1f m of ground truth"
            % (m["ate_rmse_estimate"], m["ate_rmse_odometry"], m["ate_ratio"], m["ground_truth_length"])
        )
    if "ate_rmse_optimized" in m:
        print("ATE RMSE: optimized %.3f m" % m["ate_rmse_optimized"])


if __name__ == "__main__":
    sys.exit(main())
