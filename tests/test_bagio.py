"""bagio: typed, time-ordered events from ROS 1 bags, and one clear BagError for each kind of bad bag."""

import math
import shutil
import subprocess

import numpy as np
import pytest
from rosbags.rosbag1 import Writer

from ekf_rgbd_slam import bagio, carmen


def _record_log(n):
    """n ROBOTLASER1 lines: robot driving along x at 1 m/s from t = 100 s, 10 Hz, laser 0.2 m ahead."""
    lines = []
    for k in range(n):
        x = 0.1 * k
        ranges = " ".join("%.2f" % (1.0 + 0.01 * (b + k)) for b in range(5))
        lines.append(
            "ROBOTLASER1 0 -0.5 1.0 0.25 4.0 0.1 0 5 %s 0 %.3f 0.0 0.0 %.3f 0.0 0.0 1.0 0.0 0 0 0 "
            "%.6f host %.6f\n" % (ranges, x + 0.2, x, 100.0 + 0.1 * k, 0.1 * k)
        )
    return "".join(lines)


@pytest.fixture(scope="module")
def made_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("bagio")
    (d / "drive.log").write_text(_record_log(20))
    out = d / "drive.bag"
    carmen.write_bag(carmen.read_log(str(d / "drive.log")), str(out))
    return out


def test_topics_duration_and_event_order(made_bag):
    with bagio.open_bag(str(made_bag)) as bag:
        assert bag.scan_topic == "/scan" and bag.scan_count == 20
        assert bag.topics["/scan"] == bagio.TopicInfo("sensor_msgs/LaserScan", 20)
        assert bag.duration == pytest.approx(1.9) and bag.start_time == pytest.approx(100.0)
        events = list(bag.messages())
    times = [e.bag_time_ns for e in events]
    assert times == sorted(times)
    kinds = [type(e).__name__ for e in events]
    assert kinds[:4] == ["TfEvent", "TfEvent", "OdomEvent", "ScanEvent"]  # static mount, odom tf, its odom, scan
    scans = [e for e in events if isinstance(e, bagio.ScanEvent)]
    np.testing.assert_allclose(scans[3].ranges, [1.03, 1.04, 1.05, 1.06, 1.07], rtol=1e-6)
    np.testing.assert_allclose(scans[3].bearings(), [-0.5, -0.25, 0.0, 0.25, 0.5])
    static = [e for e in events if isinstance(e, bagio.TfEvent) and e.static]
    assert [(e.parent, e.child, e.translation) for e in static] == [("base_link", "laser", (0.2, 0.0, 0.0))]
    odoms = [e for e in events if isinstance(e, bagio.OdomEvent)]
    assert [round(o.x, 6) for o in odoms] == [round(0.1 * k, 6) for k in range(20)]


def test_odometry_from_topic_ground_truth_and_window(made_bag):
    with bagio.open_bag(str(made_bag), scan_topic="/scan", odom_topic="odom", ground_truth_topic="/odom") as bag:
        events = list(bag.messages(start=100.45, end=100.95))
    odoms = [e for e in events if isinstance(e, bagio.OdomEvent)]
    gts = [e for e in events if isinstance(e, bagio.GroundTruthEvent)]
    assert [o.source for o in odoms] == ["topic"] * 5 and len(gts) == 5
    assert [round(o.stamp, 3) for o in odoms] == [100.5, 100.6, 100.7, 100.8, 100.9]
    assert (odoms[0].frame_id, odoms[0].child_frame_id, odoms[0].x, odoms[0].theta) == ("odom", "base_link", 0.5, 0.0)
    assert (gts[-1].x, gts[-1].y) == (pytest.approx(0.9), 0.0)


def test_missing_file(tmp_path):
    p = tmp_path / "nope.bag"
    with pytest.raises(bagio.BagNotFoundError, match="nope.bag: no such bag file"):
        bagio.open_bag(str(p))


def test_truncated_bag(made_bag, tmp_path):
    data = made_bag.read_bytes()
    for keep in (len(data) // 2, len(data) - 10, 20):
        p = tmp_path / ("cut%d.bag" % keep)
        p.write_bytes(data[:keep])
        with pytest.raises(bagio.BagTruncatedError) as e:
            bagio.open_bag(str(p))
        assert str(p) in str(e.value) and "truncated" in str(e.value)


def test_unindexed_bag_suggests_reindex(made_bag, tmp_path):
    data = bytearray(made_bag.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)
    p = tmp_path / "unindexed.bag"
    p.write_bytes(bytes(data))
    with pytest.raises(bagio.BagTruncatedError, match="never indexed.*rosbag reindex"):
        bagio.open_bag(str(p))


def test_unsupported_version(made_bag, tmp_path):
    data = made_bag.read_bytes()
    assert data.startswith(b"#ROSBAG V2.0\n")
    p = tmp_path / "old.bag"
    p.write_bytes(b"#ROSBAG V1.2\n" + data[len(b"#ROSBAG V2.0\n") :])
    with pytest.raises(bagio.BagVersionError) as e:
        bagio.open_bag(str(p))
    assert str(p) in str(e.value) and "version 1.2 is not supported" in str(e.value)
    assert isinstance(e.value, bagio.BagError)


def test_no_scan_topic_lists_topics(tmp_path):
    store = bagio.ros1_typestore()
    p = tmp_path / "noscan.bag"
    with Writer(str(p)) as w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for k in range(3):
            w.write(
                c, 1000 + k, store.serialize_ros1(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")
            )
    with pytest.raises(bagio.BagTopicError) as e:
        bagio.open_bag(str(p))
    assert str(e.value) == "%s: no topic 'scan'; the bag has: /chatter (std_msgs/String, 3 msgs)" % p
    with pytest.raises(bagio.BagTopicError, match="topic /chatter is std_msgs/String, expected sensor_msgs/LaserScan"):
        bagio.open_bag(str(p), scan_topic="chatter")


def test_real_bag_with_bad_index_then_rewritten(shared_data, tmp_path, monkeypatch):
    real = shared_data / "bags" / "laser_scan_matcher_demo.bag"
    # Without ROS's rosbag module to fall back on: an error naming the file, the cause and the fix.
    monkeypatch.setattr(bagio._RosbagApiReader, "open", classmethod(lambda cls, path: None))
    with pytest.raises(bagio.BagIndexError) as e:
        bagio.open_bag(str(real))
    monkeypatch.undo()
    msg = str(e.value)
    assert msg.startswith(str(real)) and "index size mismatch" in msg and "rosbag filter" in msg
    if shutil.which("rosbag") is None:
        pytest.skip("ROS's rosbag is not on PATH")
    fixed = tmp_path / "fixed.bag"
    subprocess.run(["rosbag", "filter", str(real), str(fixed), "True"], check=True, stdout=subprocess.DEVNULL)
    with bagio.open_bag(str(fixed)) as bag:  # its 2010 definitions name roslib/Header: decoded by md5 match
        assert bag.topics == {"/scan": bagio.TopicInfo("sensor_msgs/LaserScan", 360)}
        assert bag.duration == pytest.approx(35.8, abs=0.05)
        scans = list(bag.messages())
    assert len(scans) == 360 and all(len(s.ranges) == len(scans[0].ranges) > 0 for s in scans)
    assert scans[0].angle_increment > 0 and math.isfinite(scans[0].range_max)


def test_compact_index_reads_as_rosbags(tmp_path):
    """The reader's int64 index (bagio._CompactIndex) gives rosbags' own messages, in its order, at 24 bytes an
    entry: many chunks, two topics with equal stamps, stamps out of order within a topic, a time window."""
    from rosbags.rosbag1 import Reader

    path = tmp_path / "chunks.bag"
    rng = np.random.default_rng(3)
    with Writer(path) as writer:
        writer.chunk_threshold = 300  # bytes: a new chunk every few messages
        conns = [writer.add_connection(t, "std_msgs/msg/String", typestore=bagio.ros1_typestore()) for t in "ab"]
        for k in range(400):
            t = 10**9 + 10**6 * int(k + rng.integers(-3, 4))  # out of order by a few ms, often equal
            data = bytes([5, 0, 0, 0]) + ("%05d" % k).encode()
            writer.write(conns[k % 2], t, data)
            if k % 7 == 0:
                writer.write(conns[1 - k % 2], t, data)  # the same stamp on the other topic
    plain = Reader(path)
    plain.open()
    compact = bagio._compact_index_reader()(path)
    compact.open()
    try:
        assert len(compact.chunk_infos) > 20
        assert [c[:6] for c in compact.connections] == [c[:6] for c in plain.connections]  # with message counts

        def read(reader, **window):
            return [(c.id, t, bytes(d)) for c, t, d in reader.messages(**window)]

        assert read(compact) == read(plain) and len(read(plain)) == 458
        window = dict(start=10**9 + 10**6 * 50, stop=10**9 + 10**6 * 120)
        assert read(compact, **window) == read(plain, **window)
        for c in compact.connections:
            assert compact.indexes[c.id]._rows.nbytes == 24 * c.msgcount
    finally:
        plain.close()
        compact.close()
