"""CARMEN log parsing and CARMEN -> ROS 1 bag conversion, read back with rosbags (bagio) and with ROS's rosbag."""

import math
import os
import subprocess

import numpy as np
import pytest
import yaml

from ekf_rgbd_slam import bagio, carmen
from slam_core.geometry import wrap_angle

N_RECORDS = 30  # the Intel log's first records; its ipc_timestamp runs backwards at record 20


@pytest.fixture(scope="module")
def intel_log(shared_data):
    return shared_data / "carmen" / "intel-lab.openloop.log"


@pytest.fixture(scope="module")
def small_log(intel_log, tmp_path_factory):
    lines, n = [], 0
    with open(str(intel_log)) as f:
        for line in f:
            lines.append(line)
            n += not line.startswith("#")
            if n == N_RECORDS:
                break
    path = tmp_path_factory.mktemp("carmen") / "intel-head.log"
    path.write_text("".join(lines))
    return path


@pytest.fixture(scope="module")
def small_bag(small_log, tmp_path_factory):
    out = tmp_path_factory.mktemp("bag") / "intel-head.bag"
    summary = carmen.write_bag(carmen.read_log(str(small_log)), str(out))
    return out, summary


def test_parse_intel_record_fields(small_log):
    log = carmen.read_log(str(small_log))
    assert len(log.records) == N_RECORDS and log.skipped == {}
    r = log.records[0]
    assert r.kind == "ROBOTLASER1" and r.line_no == 3  # two comment lines first
    assert len(r.ranges) == 180 and r.remissions == ()
    assert r.start_angle == pytest.approx(-math.pi / 2, abs=1e-6)
    assert r.angular_res == pytest.approx(math.radians(1.0), abs=1e-6)
    assert r.max_range == 50.0
    assert r.ranges[:3] == (81.83, 3.36, 3.34)
    assert (r.robot_pose.x, r.robot_pose.y, r.robot_pose.theta) == (4.775, -5.841, -1.686332)
    assert r.ipc_stamp_ns == 976053557767368000  # exact, not through a float
    assert r.logger_timestamp == pytest.approx(700.430084)


def test_flaser_rlaser_odom_and_unknown_records(tmp_path):
    p = tmp_path / "old.log"
    p.write_text(
        "PARAM robot_front_laser_max 50.0\n"
        "ODOM 1.0 2.0 0.5 0.3 0.1 0.0 100.25 host 1.0\n"
        "FLASER 4 1.0 2.0 90.0 3.0 1.1 2.0 0.5 1.0 2.0 0.5 100.5 host 1.5\n"
        "RLASER 2 1.0 2.0 0.9 2.0 3.14 1.0 2.0 0.0 100.75 host 1.75\n"
    )
    log = carmen.read_log(str(p), flaser_max_range=80.0)
    assert log.skipped == {"PARAM": 1}
    odom, front, rear = log.records
    assert (odom.pose.x, odom.tv, odom.rv, odom.ipc_stamp_ns) == (1.0, 0.3, 0.1, 100250000000)
    assert front.kind == "FLASER" and front.ranges == (1.0, 2.0, 90.0, 3.0)
    assert front.angular_res == pytest.approx(math.pi / 4) and front.max_range == 80.0
    mount = rear.robot_pose.inverse_compose(rear.laser_pose)  # laser 0.1 m behind, turned by pi
    assert (mount.x, mount.y) == (pytest.approx(-0.1), pytest.approx(0.0, abs=1e-12))
    assert abs(mount.theta) == pytest.approx(3.14, abs=1e-9)
    out = tmp_path / "old.bag"
    summary = carmen.write_bag(log, str(out))
    assert summary.scans == 2 and summary.static_mounts == ("laser", "rear_laser")
    with bagio.open_bag(str(out), scan_topic="rear_scan", odom_topic="odom") as bag:
        assert bag.topics["/scan"].count == 1 and bag.topics["/odom"].count == 3
        scans = [e for e in bag.messages() if isinstance(e, bagio.ScanEvent)]
    assert [s.frame_id for s in scans] == ["rear_laser"]
    with bagio.open_bag(str(out)) as bag:
        front_scan = next(e for e in bag.messages() if isinstance(e, bagio.ScanEvent))
    assert front_scan.ranges.tolist() == [1.0, 2.0, math.inf, 3.0]  # 90 m >= 80 m: no return


def test_moving_mount_goes_on_tf_per_scan(tmp_path):
    p = tmp_path / "moving.log"
    p.write_text(
        "FLASER 2 1.0 2.0 0.1 0.0 0.0 0.0 0.0 0.0 1.0 host 1.0\n"
        "FLASER 2 1.0 2.0 1.3 1.0 0.2 1.0 1.0 0.0 2.0 host 2.0\n"
    )
    out = tmp_path / "moving.bag"
    assert carmen.write_bag(carmen.read_log(str(p)), str(out)).static_mounts == ()
    with bagio.open_bag(str(out)) as bag:
        assert "/tf_static" not in bag.topics
        mounts = [e for e in bag.messages() if isinstance(e, bagio.TfEvent) and e.child == "laser"]
    assert [(m.parent, m.static) for m in mounts] == [("base_link", False)] * 2
    assert [m.translation[0] for m in mounts] == [pytest.approx(0.1), pytest.approx(0.3)]
    assert mounts[1].yaw == pytest.approx(0.2)


@pytest.mark.parametrize(
    "bad, what",
    [
        ("ROBOTLASER1 0 -1.57 3.14 0.0174 50 0.1 0 3 1.0 2.0", "ends before"),
        ("ROBOTLASER1 0 -1.57 3.14 0.0174 50 0.1 0 2 1.0 2,5 0", "'2,5'"),
        ("ODOM 1 2 3 0 0 0 12.5 host 1.0 extra", "extra fields"),
        ("FLASER 1 nan 0 0 0 0 0 0 1.0 host 1.0", "not finite"),
    ],
)
def test_corrupt_line_names_file_and_line(small_log, tmp_path, bad, what):
    lines = small_log.read_text().splitlines(True)
    lines.insert(7, bad + "\n")
    p = tmp_path / "corrupt.log"
    p.write_text("".join(lines))
    with pytest.raises(carmen.CarmenParseError) as e:
        carmen.read_log(str(p))
    assert str(e.value).startswith("%s:8:" % p) and what in str(e.value)
    out = tmp_path / "x.bag"
    assert carmen.main([str(p), str(out), "--no-progress"]) == 2
    assert not out.exists()


def test_monotonic_stamps():
    ms = 1000000
    stamps, adjusted = carmen.monotonic_stamps([10 * ms, 20 * ms, 15 * ms, 20 * ms, 20 * ms + 1, 40 * ms])
    assert stamps == [10 * ms, 20 * ms, 21 * ms, 22 * ms, 23 * ms, 40 * ms]
    assert adjusted == 3


def test_bag_clock_monotonic_and_original_stamps_kept(small_log, small_bag):
    bag_path, summary = small_bag
    log = carmen.read_log(str(small_log))
    ipc = [r.ipc_stamp_ns for r in log.records]
    assert sum(b < a for a, b in zip(ipc, ipc[1:])) == 1  # the slice does run backwards once
    assert summary.records == summary.scans == N_RECORDS and summary.stamps_adjusted >= 1
    with bagio.open_bag(str(bag_path)) as bag:
        scans = [e for e in bag.messages() if isinstance(e, bagio.ScanEvent)]
    stamps = [s.stamp_ns for s in scans]
    assert all(b - a >= carmen.MIN_STAMP_STEP_NS for a, b in zip(stamps, stamps[1:]))
    assert [s.bag_time_ns for s in scans] == stamps
    mapping = carmen.original_stamps(str(bag_path))
    assert [mapping[s] for s in stamps] == ipc
    assert sum(mapping[s] != s for s in stamps) == summary.stamps_adjusted


def test_estimate_restamped_to_the_original_stamps(small_log, small_bag, tmp_path):
    """What score_intel does: a TUM estimate stamped with bag stamps goes back to each record's ipc_timestamp
    (through a TUM file's 6 decimals); poses at stamps the bag does not know are left out."""
    from ekf_rgbd_slam.trajectory import Trajectory2D, read_tum, write_tum

    bag_path, _ = small_bag
    with bagio.open_bag(str(bag_path)) as bag:
        stamps = np.array([e.stamp_ns for e in bag.messages() if isinstance(e, bagio.ScanEvent)]) * 1e-9
    poses = np.column_stack([np.arange(len(stamps)), np.zeros(len(stamps)), np.zeros(len(stamps))])
    path = str(tmp_path / "est.tum")
    write_tum(path, Trajectory2D(np.append(stamps, stamps[-1] + 5.0), np.vstack([poses, [[99.0, 0.0, 0.0]]])))
    restamped = carmen.restamped_to_original(read_tum(path), str(bag_path))
    ipc = [r.ipc_stamp_ns * 1e-9 for r in carmen.read_log(str(small_log)).records]
    np.testing.assert_allclose(restamped.stamps, ipc, atol=1e-6)
    np.testing.assert_array_equal(restamped.poses[:, 0], np.arange(len(stamps)))  # the extra pose is dropped


def _expected_ranges(rec):
    """REP 117, restated here (not carmen.scan_ranges): a reading at or beyond max_range is +inf."""
    logged = np.array(rec.ranges)
    return np.where(logged >= rec.max_range, np.inf, logged).astype(np.float32)


def test_round_trip_with_rosbags(small_log, small_bag):
    log = carmen.read_log(str(small_log))
    with bagio.open_bag(str(small_bag[0])) as bag:
        assert set(bag.topics) == {"/scan", "/odom", "/tf", "/tf_static", "/carmen/ipc_timestamp"}
        events = list(bag.messages())
    scans = [e for e in events if isinstance(e, bagio.ScanEvent)]
    odoms = [e for e in events if isinstance(e, bagio.OdomEvent)]
    static = [e for e in events if isinstance(e, bagio.TfEvent) and e.static]
    assert len(scans) == len(odoms) == N_RECORDS
    assert [(e.parent, e.child) for e in static] == [("base_link", "laser")]
    assert static[0].translation == pytest.approx((0.0, 0.0, 0.0), abs=1e-9) and static[0].yaw == pytest.approx(0.0)
    for rec, scan, odom in zip(log.records, scans, odoms):
        np.testing.assert_array_equal(scan.ranges, _expected_ranges(rec))
        assert scan.frame_id == "laser" and scan.range_max == pytest.approx(50.0)
        assert scan.angle_min == pytest.approx(rec.start_angle, abs=1e-6)
        assert scan.angle_increment == pytest.approx(rec.angular_res, abs=1e-7)
        assert odom.source == "tf" and odom.stamp_ns == scan.stamp_ns
        assert (odom.x, odom.y) == (pytest.approx(rec.robot_pose.x), pytest.approx(rec.robot_pose.y))
        assert wrap_angle(odom.theta - rec.robot_pose.theta) == pytest.approx(0.0, abs=1e-12)
    assert np.isinf(scans[0].ranges).sum() == sum(r >= 50.0 for r in log.records[0].ranges) > 0


def test_round_trip_with_ros_rosbag(small_log, small_bag):
    rosbag = pytest.importorskip("rosbag")
    log = carmen.read_log(str(small_log))
    mapping = carmen.original_stamps(str(small_bag[0]))
    with rosbag.Bag(str(small_bag[0])) as bag:
        scans = [(m, t) for _, m, t in bag.read_messages(topics=["/scan"])]
        odoms = [m for _, m, _ in bag.read_messages(topics=["/odom"])]
        tf_static = [m for _, m, _ in bag.read_messages(topics=["/tf_static"])]
        refs = [m for _, m, _ in bag.read_messages(topics=["/carmen/ipc_timestamp"])]
    assert len(scans) == len(odoms) == len(refs) == N_RECORDS
    assert tf_static[0].transforms[0].child_frame_id == "laser"
    for rec, (scan, t), odom, ref in zip(log.records, scans, odoms, refs):
        assert scan.header.stamp == t == ref.header.stamp == odom.header.stamp
        np.testing.assert_array_equal(np.asarray(scan.ranges, dtype=np.float32), _expected_ranges(rec))
        assert ref.time_ref.to_nsec() == rec.ipc_stamp_ns == mapping[t.to_nsec()]
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        assert (p.x, p.y) == (rec.robot_pose.x, rec.robot_pose.y)
        assert 2.0 * math.atan2(q.z, q.w) == pytest.approx(rec.robot_pose.theta, abs=1e-12)
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")


def test_rosbag_info_reads_the_full_intel_conversion(intel_log, tmp_path):
    out = tmp_path / "intel.bag"
    out.write_text("stale")  # replaced atomically
    assert carmen.main([str(intel_log), str(out), "--no-progress"]) == 0
    info = subprocess.run(
        ["rosbag", "info", "--yaml", str(out)], stdout=subprocess.PIPE, check=True, universal_newlines=True
    ).stdout
    info = yaml.safe_load(info)
    assert info["version"] == 2.0 and info["messages"] == 4 * 2672 + 1
    assert {t["topic"]: (t["type"], t["messages"]) for t in info["topics"]} == {
        "/scan": ("sensor_msgs/LaserScan", 2672),
        "/odom": ("nav_msgs/Odometry", 2672),
        "/tf": ("tf2_msgs/TFMessage", 2672),
        "/tf_static": ("tf2_msgs/TFMessage", 1),
        "/carmen/ipc_timestamp": ("sensor_msgs/TimeReference", 2672),
    }
    assert info["start"] == pytest.approx(976053557.767368) and info["duration"] == pytest.approx(1984.227272)
    assert [f for f in os.listdir(str(tmp_path)) if f.startswith(".")] == []
    mapping = carmen.original_stamps(str(out))
    assert sum(k != v for k, v in mapping.items()) == 113  # 97 backward steps + 16 steps under 1 ms
