"""CARMEN text logs: typed records, and their conversion to a ROS 1 bag (written with rosbags, no ROS needed).

Records read (one per line, `#` lines are comments, other record names such as PARAM or SYNC are counted and skipped):
  ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode n r_1..r_n m rem_1..rem_m
              laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv forward_safety side_safety turn_axis
              ipc_timestamp hostname logger_timestamp
  FLASER / RLASER n r_1..r_n laser_x laser_y laser_theta robot_x robot_y robot_theta ipc_timestamp hostname
              logger_timestamp   (old format: start −π/2, fov π, angular_res = fov / n as in the Intel ROBOTLASER1
              header, max_range given by the caller)
  ODOM x y theta tv rv accel ipc_timestamp hostname logger_timestamp
Poses are in the odometry frame: [m], [rad].

Bag layout written by `write_bag` (frames REP 105, ranges REP 117):
  /scan (FLASER, ROBOTLASER1) and /rear_scan (RLASER)   sensor_msgs/LaserScan, frame `laser` / `rear_laser`,
        angle_min = start_angle, angle_increment = angular_res, range_max = max_range, readings >= max_range = +inf
  /odom                     nav_msgs/Odometry odom -> base_link, from every record that carries a robot pose
  /tf                       odom -> base_link for the same records; base_link -> laser per scan if the mount moves
  /tf_static (latched)      base_link -> laser (and rear_laser) once, when the mount is constant over the log
  /carmen/ipc_timestamp     sensor_msgs/TimeReference, one per scan: header.stamp = that scan's header.stamp,
                            time_ref = the record's ORIGINAL ipc_timestamp (source "ipc_timestamp")
Clock: real logs have ipc_timestamp running backwards (the Intel log 97 times) and records a few ms apart, so every
record's bag time and header stamp is max(ipc, previous + 1 ms) over the file order (`monotonic_stamps`); scoring
needs the original stamps back, which `original_stamps(bag)` returns as {scan stamp [ns]: ipc_timestamp [ns]}.
"""

import argparse
import collections
import dataclasses
import decimal
import math
import os
import sys
from typing import Dict, Tuple, Union

import numpy as np
from slam_core.geometry import between, wrap_angle

from . import bagio, outdir
from .mapio import atomic_path
from .pipeline import ScanInput, SensorMount
from .rosbags_msgs import BagMessages
from .trajectory import Trajectory2D

MIN_STAMP_STEP_NS = 1000000  # [ns] smallest step between consecutive bag stamps
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
IPC_STAMP_TOPIC = "/carmen/ipc_timestamp"
_SCAN_TOPIC_FRAME = {
    "FLASER": ("/scan", "laser"),
    "ROBOTLASER1": ("/scan", "laser"),
    "RLASER": ("/rear_scan", "rear_laser"),
}


class CarmenParseError(ValueError):
    """A log line that does not parse; the message names the file and the line number."""


@dataclasses.dataclass(frozen=True)
class Pose2D:
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad]

    def __getitem__(self, i):
        """pose[0], pose[1], pose[2] = x, y, theta, as the message builders read a pose."""
        return (self.x, self.y, self.theta)[i]

    def inverse_compose(self, other):
        """`other` expressed in the frame of this pose (self^-1 * other)."""
        x, y, theta = between((self.x, self.y, self.theta), (other.x, other.y, other.theta))
        # + 0.0 turns -0.0 into 0.0, so a zero mount does not print as -0.0 in `rostopic echo`
        return Pose2D(x + 0.0, y + 0.0, theta + 0.0)


@dataclasses.dataclass(frozen=True)
class LaserRecord:
    kind: str  # ROBOTLASER1, FLASER or RLASER
    line_no: int  # 1-based line in the log
    start_angle: float  # [rad] bearing of the first beam
    fov: float  # [rad]
    angular_res: float  # [rad] between beams
    max_range: float  # [m] readings at or beyond it are no-returns
    ranges: Tuple[float, ...]  # [m] as logged
    remissions: Tuple[float, ...]
    laser_pose: Pose2D  # laser in the odom frame
    robot_pose: Pose2D  # base in the odom frame
    tv: float  # [m/s]
    rv: float  # [rad/s]
    ipc_stamp_ns: int  # [ns] the log's ipc_timestamp, exact to the logged digits
    logger_timestamp: float  # [s]


@dataclasses.dataclass(frozen=True)
class OdomRecord:
    line_no: int
    pose: Pose2D
    tv: float  # [m/s]
    rv: float  # [rad/s]
    accel: float  # [m/s^2]
    ipc_stamp_ns: int  # [ns]
    logger_timestamp: float  # [s]


Record = Union[LaserRecord, OdomRecord]


@dataclasses.dataclass(frozen=True)
class CarmenLog:
    path: str
    records: Tuple[Record, ...]  # in file order
    skipped: Dict[str, int]  # record name -> count of lines of types not read

    @property
    def lasers(self):
        return [r for r in self.records if isinstance(r, LaserRecord)]


MAX_STAMP_S = 2**32  # ROS time's seconds are uint32


def seconds_to_ns(token):
    """Exact decimal seconds string -> integer [ns] (a float would lose ~100 ns at 1e9 s); ValueError outside ROS
    time [0, 2^32) s."""
    seconds = decimal.Decimal(token)
    if not seconds.is_finite() or not 0 <= seconds < MAX_STAMP_S:
        raise ValueError("outside ROS time [0, 2^32) s")
    return int((seconds * 1000000000).to_integral_value(rounding=decimal.ROUND_HALF_EVEN))


class _Tokens:
    def __init__(self, tokens, where):
        self.tokens, self.i, self.where = tokens, 1, where

    def take(self, conv, what):
        if self.i >= len(self.tokens):
            raise CarmenParseError(
                "%s: %s record ends before %s (field %d)" % (self.where, self.tokens[0], what, self.i + 1)
            )
        tok = self.tokens[self.i]
        self.i += 1
        try:
            value = conv(tok)
        except (ValueError, decimal.InvalidOperation) as err:
            why = str(err) if conv is seconds_to_ns and "ROS time" in str(err) else "not a number"
            raise CarmenParseError(
                "%s: %s field %d (%s) is %r, %s" % (self.where, self.tokens[0], self.i, what, tok, why)
            ) from None
        if isinstance(value, float) and not math.isfinite(value):
            raise CarmenParseError(
                "%s: %s field %d (%s) is %r, not finite" % (self.where, self.tokens[0], self.i, what, tok)
            )
        return value

    def floats(self, n, what):
        return tuple(self.take(float, what) for _ in range(n))

    def count(self, what):
        n = self.take(int, what)
        if n < 0:
            raise CarmenParseError("%s: %s count %s is negative" % (self.where, self.tokens[0], what))
        return n

    def pose(self, what):
        return Pose2D(*self.floats(3, what))

    def stamps(self):
        ipc = self.take(seconds_to_ns, "ipc_timestamp")
        self.take(str, "hostname")
        logger = self.take(float, "logger_timestamp")
        if self.i != len(self.tokens):
            raise CarmenParseError(
                "%s: %s record has %d extra fields after logger_timestamp"
                % (self.where, self.tokens[0], len(self.tokens) - self.i)
            )
        return ipc, logger


def parse_line(line, line_no, path="<log>", flaser_max_range=80.0):
    """One log line -> LaserRecord, OdomRecord, or None (blank, comment). Unknown record names -> their name (str)."""
    tokens = line.split()
    if not tokens or tokens[0].startswith("#"):
        return None
    kind = tokens[0]
    t = _Tokens(tokens, "%s:%d" % (path, line_no))
    if kind == "ROBOTLASER1":
        t.take(int, "laser_type")
        start, fov, res, max_range, _accuracy = t.floats(5, "laser config")
        t.take(int, "remission_mode")
        ranges = t.floats(t.count("n_ranges"), "range")
        remissions = t.floats(t.count("n_remissions"), "remission")
        laser, robot = t.pose("laser pose"), t.pose("robot pose")
        tv, rv = t.floats(2, "velocity")
        t.floats(3, "safety/turn_axis")
        ipc, logger = t.stamps()
        return LaserRecord(
            kind, line_no, start, fov, res, max_range, ranges, remissions, laser, robot, tv, rv, ipc, logger
        )
    if kind in ("FLASER", "RLASER"):
        ranges = t.floats(t.count("num_readings"), "range")
        laser, robot = t.pose("laser pose"), t.pose("robot pose")
        ipc, logger = t.stamps()
        if not ranges:
            raise CarmenParseError("%s: %s record has no readings" % (t.where, kind))
        return LaserRecord(
            kind,
            line_no,
            -0.5 * math.pi,
            math.pi,
            math.pi / len(ranges),
            flaser_max_range,
            ranges,
            (),
            laser,
            robot,
            0.0,
            0.0,
            ipc,
            logger,
        )
    if kind == "ODOM":
        pose = t.pose("pose")
        tv, rv, accel = t.floats(3, "velocity")
        ipc, logger = t.stamps()
        return OdomRecord(line_no, pose, tv, rv, accel, ipc, logger)
    return kind


def read_log(path, flaser_max_range=80.0):
    """Parse a CARMEN log; raises CarmenParseError naming path:line for the first line that does not parse."""
    records, skipped = [], collections.Counter()
    with open(path, "rb") as f:
        for line_no, raw in enumerate(f, start=1):
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as err:
                raise CarmenParseError(
                    "%s:%d: not text: byte 0x%02x at column %d is not UTF-8 (a binary or damaged "
                    "file?)" % (path, line_no, raw[err.start], err.start + 1)
                ) from None
            rec = parse_line(line, line_no, path, flaser_max_range)
            if isinstance(rec, str):
                skipped[rec] += 1
            elif rec is not None:
                records.append(rec)
    return CarmenLog(str(path), tuple(records), dict(skipped))


def monotonic_stamps(stamps_ns, min_step_ns=MIN_STAMP_STEP_NS):
    """Each stamp -> max(stamp, previous output + min_step): a strictly increasing clock. Returns (stamps, n_adjusted)."""
    out, adjusted, prev = [], 0, None
    for s in stamps_ns:
        if prev is not None and s < prev + min_step_ns:
            s = prev + min_step_ns
            adjusted += 1
        out.append(s)
        prev = s
    return out, adjusted


# --- bag writing ---------------------------------------------------------------------------------------------------


def scan_ranges(rec):
    """A LaserRecord's ranges as float32 [m], readings at or beyond max_range = +inf (no return, REP 117)."""
    r = np.asarray(rec.ranges, dtype=np.float32)
    r[np.asarray(rec.ranges) >= rec.max_range] = np.inf
    return r


def scan_msg(msgs, seq, ns, frame, rec):
    """sensor_msgs/LaserScan (rosbags) of a LaserRecord."""
    r = scan_ranges(rec)
    intensities = rec.remissions if len(rec.remissions) == len(rec.ranges) else ()
    return msgs.laser_scan(
        ns,
        frame,
        rec.start_angle,
        rec.start_angle + (len(r) - 1) * rec.angular_res,
        rec.angular_res,
        0.0,
        rec.max_range,
        r,
        intensities,
        seq=seq,
    )


def laser_mounts(log):
    """frame -> base->laser Pose2D if constant over the log (within 1e-6), else None (published per scan)."""
    mounts = {}
    for rec in log.lasers:
        frame = _SCAN_TOPIC_FRAME[rec.kind][1]
        m = rec.robot_pose.inverse_compose(rec.laser_pose)
        first = mounts.setdefault(frame, m)
        if (
            first is not None
            and max(abs(first.x - m.x), abs(first.y - m.y), abs(wrap_angle(first.theta - m.theta))) > 1e-6
        ):
            mounts[frame] = None
    return mounts


@dataclasses.dataclass(frozen=True)
class ConversionSummary:
    records: int
    scans: int
    stamps_adjusted: int  # records whose stamp was moved forward to keep the clock monotonic
    static_mounts: Tuple[str, ...]  # laser frames published on /tf_static
    skipped: Dict[str, int]


def write_bag(log, out_path, min_step_ns=MIN_STAMP_STEP_NS, progress=False):
    """Write `log` (a CarmenLog) as a ROS 1 bag at out_path, atomically (mapio.atomic_path)."""
    from rosbags.rosbag1 import Writer

    store = bagio.ros1_typestore()
    msgs = BagMessages(store)
    stamps, adjusted = monotonic_stamps([r.ipc_stamp_ns for r in log.records], min_step_ns)
    mounts = laser_mounts(log)
    records = log.records
    if progress:
        from tqdm import tqdm

        records = tqdm(records, desc="writing %s" % os.path.basename(out_path), unit="rec")
    with atomic_path(out_path, reserve=False) as tmp, Writer(tmp) as w:
        conns = {}

        def conn(topic, msgtype, latching=None):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store, latching=latching)
            return conns[topic]

        def write(topic, msgtype, ns, msg, latching=None):
            w.write(conn(topic, msgtype, latching), ns, store.serialize_ros1(msg, msgtype))

        static = (
            [msgs.transform(stamps[0], BASE_FRAME, frame, m) for frame, m in sorted(mounts.items()) if m is not None]
            if stamps
            else []
        )
        if static:
            write("/tf_static", "tf2_msgs/msg/TFMessage", stamps[0], msgs.tf(static), latching=1)
        n_scans = collections.Counter()
        for seq, (rec, ns) in enumerate(zip(records, stamps)):
            robot = rec.robot_pose if isinstance(rec, LaserRecord) else rec.pose
            tfs = [msgs.transform(ns, ODOM_FRAME, BASE_FRAME, robot, seq=seq)]
            write(
                "/odom",
                "nav_msgs/msg/Odometry",
                ns,
                msgs.odometry(ns, ODOM_FRAME, BASE_FRAME, robot, (rec.tv, rec.rv), seq=seq),
            )
            if isinstance(rec, LaserRecord):
                topic, frame = _SCAN_TOPIC_FRAME[rec.kind]
                if mounts[frame] is None:
                    mount = robot.inverse_compose(rec.laser_pose)
                    tfs.append(msgs.transform(ns, BASE_FRAME, frame, mount, seq=seq))
            write("/tf", "tf2_msgs/msg/TFMessage", ns, msgs.tf(tfs))
            if isinstance(rec, LaserRecord):
                write(topic, "sensor_msgs/msg/LaserScan", ns, scan_msg(msgs, n_scans[topic], ns, frame, rec))
                write(
                    IPC_STAMP_TOPIC,
                    "sensor_msgs/msg/TimeReference",
                    ns,
                    msgs.time_reference(ns, frame, rec.ipc_stamp_ns, "ipc_timestamp", seq=sum(n_scans.values())),
                )
                n_scans[topic] += 1
    return ConversionSummary(
        len(log.records),
        sum(n_scans.values()),
        adjusted,
        tuple(f for f, m in sorted(mounts.items()) if m is not None),
        dict(log.skipped),
    )


def original_stamps(bag_path, topic=IPC_STAMP_TOPIC):
    """{scan header stamp [ns]: original CARMEN ipc_timestamp [ns]} from a bag written by write_bag."""
    return bagio.time_references(bag_path, topic)


def restamped_to_original(traj, bag_path):
    """Trajectory2D `traj` (stamped with a converted bag's scan header stamps) with every stamp replaced by the
    record's original ipc_timestamp [s], as relations and references of the log use; poses without one are left out.
    Stamps are matched to the microsecond (TUM files carry 6 decimals)."""
    mapping = {int(round(k * 1e-3)): v for k, v in original_stamps(bag_path).items()}
    keys = np.round(traj.stamps * 1e6).astype(np.int64)
    keep = np.array([k in mapping for k in keys], dtype=bool)
    stamps = np.array([mapping[k] * 1e-9 for k in keys[keep]])
    return Trajectory2D(stamps, traj.poses[keep])


def pipeline_inputs(lasers, min_step_ns=MIN_STAMP_STEP_NS):
    """What SlamPipeline.process_scan takes for each LaserRecord, in-process (no bag): yields (ScanInput on a
    monotonic clock (monotonic_stamps), odometry pose (x, y, theta), SensorMount, the record's original
    ipc_timestamp [s])."""
    stamps, _ = monotonic_stamps([rec.ipc_stamp_ns for rec in lasers], min_step_ns)
    for rec, ns in zip(lasers, stamps):
        mount = rec.robot_pose.inverse_compose(rec.laser_pose)
        scan = ScanInput(ns * 1e-9, scan_ranges(rec), rec.start_angle, rec.angular_res, 0.0, rec.max_range)
        yield scan, tuple(rec.robot_pose), SensorMount(mount.x, mount.y, mount.theta, False), rec.ipc_stamp_ns * 1e-9


def odometry_trajectory(log):
    """The robot poses of the log's laser records, stamped with their ORIGINAL ipc_timestamp [s], in file order."""
    lasers = log.lasers
    return Trajectory2D(
        np.array([r.ipc_stamp_ns * 1e-9 for r in lasers]),
        np.array([(r.robot_pose.x, r.robot_pose.y, r.robot_pose.theta) for r in lasers]).reshape(-1, 3),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description="Convert a CARMEN log (ROBOTLASER1/FLASER/RLASER/ODOM) to a ROS 1 bag.")
    ap.add_argument("log", help="CARMEN text log")
    ap.add_argument("bag", help="output .bag (replaced atomically)")
    ap.add_argument(
        "--flaser-max-range",
        type=float,
        default=80.0,
        help="max range [m] for old FLASER/RLASER records, which do not log it (default 80)",
    )
    ap.add_argument(
        "--min-step",
        type=float,
        default=MIN_STAMP_STEP_NS * 1e-9,
        help="smallest step [s] between consecutive bag stamps (default 0.001)",
    )
    ap.add_argument(
        "--odometry-tum",
        help="also write the laser records' robot poses with their original "
        "ipc_timestamp to this TUM file (the odometry baseline for score_trajectory)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    try:
        outdir.check_output_file(args.bag, "output bag")
        if args.odometry_tum:
            outdir.check_output_file(args.odometry_tum, "--odometry-tum")
        log = read_log(args.log, args.flaser_max_range)
    except (CarmenParseError, OSError, outdir.OutputError) as e:
        print("carmen_to_bag: error: %s" % e, file=sys.stderr)
        return 2
    if not log.records:
        print("carmen_to_bag: error: %s has no ROBOTLASER1/FLASER/RLASER/ODOM records" % args.log, file=sys.stderr)
        return 2
    folder = os.path.dirname(os.path.abspath(args.bag))
    for name in outdir.remove_stale(folder, outdir.TEMP_FILE):
        print("carmen_to_bag: removed %s, left by a killed conversion" % name, file=sys.stderr)
    try:
        s = write_bag(log, args.bag, int(round(args.min_step * 1e9)), progress=not args.no_progress)
    except OSError as e:
        print("carmen_to_bag: error: writing %s: %s" % (args.bag, e), file=sys.stderr)
        return 2
    print("%s: %d records, %d scans -> %s" % (args.log, s.records, s.scans, args.bag))
    print(
        "monotonic clock: %d of %d stamps moved forward to max(ipc_timestamp, previous + %.3f s); originals on %s"
        % (s.stamps_adjusted, s.records, args.min_step, IPC_STAMP_TOPIC)
    )
    print("laser mount on /tf_static: %s" % (", ".join(s.static_mounts) or "none (per scan on /tf)"))
    if args.odometry_tum:
        from .trajectory import write_tum

        write_tum(args.odometry_tum, odometry_trajectory(log), "odometry of %s (original ipc_timestamp)" % args.log)
        print("odometry trajectory -> %s" % args.odometry_tum)
    if s.skipped:
        print("skipped records: %s" % ", ".join("%s x%d" % kv for kv in sorted(s.skipped.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
