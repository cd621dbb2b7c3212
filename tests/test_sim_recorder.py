"""The bag recorder: readable by rosbags and by ROS's own rosbag (API and `rosbag info`), deterministic by seed."""

import dataclasses
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import rosbag
import yaml
from rosbags.highlevel import AnyReader

from ekf_rgbd_slam.sim import SimConfig, load_sim_config, load_world
from ekf_rgbd_slam.bagio import ros1_typestore
from ekf_rgbd_slam.sim.recorder import record_bag
from ekf_rgbd_slam.sim.sensors import mount_pose_2d

DURATION = 6.0  # [s]
EXPECTED = {"/scan": 61, "/odom": 301, "/tf": 301, "/tf_static": 1, "/ground_truth": 301}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim_bags")
    config = SimConfig(duration=DURATION)
    bag = out / "a.bag"
    summary = record_bag(config, str(bag), str(out / "a.tum"))
    return config, out, summary


def test_summary_and_tum_file(recorded):
    config, out, summary = recorded
    assert summary.counts == EXPECTED
    assert summary.duration == pytest.approx(DURATION)
    tum = np.loadtxt(str(out / "a.tum"))
    assert tum.shape == (301, 8)
    np.testing.assert_allclose(tum[[0, -1], 0], [100.0, 106.0], atol=1e-9)
    np.testing.assert_allclose(tum[0, 1:], [0, 0, 0, 0, 0, 0, 1], atol=1e-12)  # map = the start pose's frame
    assert not list(out.glob(".*tmp*"))  # the temporary file was moved into place


def test_same_seed_is_byte_identical_other_seed_differs(recorded, tmp_path):
    config, out, _ = recorded
    record_bag(config, str(tmp_path / "b.bag"))
    record_bag(dataclasses.replace(config, seed=7), str(tmp_path / "c.bag"))
    a = (out / "a.bag").read_bytes()
    assert a == (tmp_path / "b.bag").read_bytes()
    assert a != (tmp_path / "c.bag").read_bytes()


def test_readable_by_rosbags_with_frames(recorded):
    config, out, _ = recorded
    store = ros1_typestore()
    with AnyReader([out / "a.bag"], default_typestore=store) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == EXPECTED
        latched = {c.topic: c.ext.latching for c in reader.connections}
        assert latched["/tf_static"] == 1
        first = {}
        for conn, t_ns, raw in reader.messages():
            if conn.topic not in first:
                first[conn.topic] = (t_ns, reader.deserialize(raw, conn.msgtype))
    t_ns, scan = first["/scan"]
    assert t_ns == 100 * 10**9 and scan.header.stamp.sec == 100
    assert scan.header.frame_id == "camera_depth_frame" and len(scan.ranges) == 640
    assert scan.angle_min == pytest.approx(-math.radians(29.0))
    assert scan.angle_min + 639 * scan.angle_increment == pytest.approx(scan.angle_max, abs=1e-6)
    odom = first["/odom"][1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_footprint")
    gt = first["/ground_truth"][1]
    assert (gt.header.frame_id, gt.child_frame_id) == ("map", "base_footprint")
    tf = first["/tf"][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_footprint")
    static = [
        (t.header.frame_id, t.child_frame_id, t.transform.translation.z) for t in first["/tf_static"][1].transforms
    ]
    assert static == [
        ("base_footprint", "base_link", pytest.approx(0.0102)),
        ("base_link", "camera_depth_frame", pytest.approx(0.3)),
    ]


def test_readable_by_ros_rosbag_api(recorded):
    config, out, _ = recorded
    with rosbag.Bag(str(out / "a.bag")) as bag:
        info = bag.get_type_and_topic_info()
        assert {t: v.message_count for t, v in info.topics.items()} == EXPECTED
        assert info.topics["/scan"].msg_type == "sensor_msgs/LaserScan"
        assert info.topics["/tf"].msg_type == "tf2_msgs/TFMessage"
        latching = {c.topic: c.header.get("latching") for c in bag._get_connections()}
        assert latching["/tf_static"] == b"1" and latching["/scan"] is None
        static = {}
        truth = {}
        scans = []
        for topic, msg, t in bag.read_messages(topics=["/tf_static", "/ground_truth", "/scan"]):
            if topic == "/tf_static":
                static = {tr.child_frame_id: tr.transform.translation for tr in msg.transforms}
            elif topic == "/ground_truth":
                q = msg.pose.pose.orientation
                truth[t.to_nsec()] = (msg.pose.pose.position.x, msg.pose.pose.position.y, 2.0 * math.atan2(q.z, q.w))
            else:
                scans.append((t.to_nsec(), msg))
    assert len(scans) == EXPECTED["/scan"]
    # scan points, placed through the bag's own ground truth and static tf, land on the world's walls
    world = load_world(config.world)
    mount = static["camera_depth_frame"]
    start = world.start
    for t_ns, scan in scans[::10]:
        gx, gy, gth = truth[t_ns]
        c, s = math.cos(start[2]), math.sin(start[2])
        pose = (start[0] + c * gx - s * gy, start[1] + s * gx + c * gy, start[2] + gth)
        sx, sy, syaw = mount_pose_2d(pose, (mount.x, mount.y, mount.z, 0.0))
        r = np.asarray(scan.ranges, dtype=float)
        a = scan.angle_min + scan.angle_increment * np.arange(r.size) + syaw
        ok = ~np.isnan(r)
        pts = np.c_[sx + r[ok] * np.cos(a[ok]), sy + r[ok] * np.sin(a[ok])]
        assert np.median(world.distance_to_walls(pts)) < 0.05  # Kinect noise is a few cm


def test_real_rosbag_info(recorded):
    _, out, _ = recorded
    info = yaml.safe_load(
        subprocess.run(
            ["rosbag", "info", "--yaml", str(out / "a.bag")],
            check=True,
            stdout=subprocess.PIPE,
            universal_newlines=True,
        ).stdout
    )
    assert info["messages"] == sum(EXPECTED.values())
    assert info["duration"] == pytest.approx(DURATION)
    assert {t["topic"]: t["messages"] for t in info["topics"]} == EXPECTED


def test_lds_sensor_recording(tmp_path):
    config = dataclasses.replace(load_sim_config("lds"), duration=2.0)
    summary = record_bag(config, str(tmp_path / "lds.bag"))
    assert summary.counts["/scan"] == 11  # 5 Hz over 2 s, plus the first frame
    with rosbag.Bag(str(tmp_path / "lds.bag")) as bag:
        _, scan, _ = next(bag.read_messages(topics=["/scan"]))
    assert scan.header.frame_id == "base_scan" and len(scan.ranges) == 360


def test_kinect_points_recording_is_what_a_ros_subscriber_reads(tmp_path):
    """sim_record --sensor kinect_points: camera/depth/points as openni publishes it (organized, optical frame, x y z
    FLOAT32 in 16 bytes per point), the depth_points of the same frames; no image topics."""
    from ekf_rgbd_slam.conversions import cloud_points
    from ekf_rgbd_slam.sim import Simulator, depth_points

    config = dataclasses.replace(load_sim_config("kinect_points"), duration=0.2)
    summary = record_bag(config, str(tmp_path / "points.bag"))
    assert summary.counts["/camera/depth/points"] == 3 and "/camera/depth/image_raw" not in summary.counts
    with rosbag.Bag(str(tmp_path / "points.bag")) as bag:
        clouds = [msg for _, msg, _ in bag.read_messages(topics=["/camera/depth/points"])]
    frames = [f.depth for f in Simulator(config).run() if f.depth is not None]
    cloud = clouds[-1]
    assert (cloud.header.frame_id, cloud.height, cloud.width, cloud.point_step) == (
        "camera_depth_optical_frame",
        480,
        640,
        16,
    )
    assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [
        ("x", 0, 7, 1),
        ("y", 4, 7, 1),
        ("z", 8, 7, 1),
    ]
    np.testing.assert_array_equal(cloud_points(cloud), depth_points(frames[-1])[..., :3].reshape(-1, 3))


def test_sim_record_cli(tmp_path):
    script = str(pathlib.Path(__file__).resolve().parents[1] / "scripts" / "sim_record")
    out = subprocess.run(
        [
            sys.executable,
            script,
            "--world",
            "corridor",
            "--sensor",
            "lidar270",
            "--duration",
            "1",
            "--seed",
            "3",
            "-o",
            str(tmp_path / "c.bag"),
            "--tum",
            str(tmp_path / "c.tum"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        universal_newlines=True,
    )
    assert out.returncode == 0, out.stderr
    assert "/scan 26" in out.stdout  # 25 Hz over 1 s, plus the first frame
    assert len((tmp_path / "c.tum").read_text().splitlines()) == 51
    bad = subprocess.run(
        [sys.executable, script, "--world", "nowhere", "-o", str(tmp_path / "d.bag")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        universal_newlines=True,
    )
    assert bad.returncode == 2 and "nowhere" in bad.stderr
    assert not (tmp_path / "d.bag").exists()


def test_sim_record_wall_thickness_overrides_the_worlds(tmp_path):
    """--wall-thickness 0.1 on the office (walls without thickness): the LDS beam to the corridor's north wall, 1 m
    from the start, is 5 cm shorter (the wall's near face); the same seed draws the same noise. Out of range: exit 2."""
    from ekf_rgbd_slam.sim.recorder import main

    def north_range(*options):
        bag = tmp_path / ("o%d.bag" % len(list(tmp_path.glob("*.bag"))))
        main(["--world", "office", "--sensor", "lds", "--duration", "0.2", "-o", str(bag)] + list(options))
        with rosbag.Bag(str(bag)) as reader:
            _, scan, _ = next(reader.read_messages(topics=["/scan"]))
        beam = int(round((math.pi / 2 - scan.angle_min) / scan.angle_increment))
        return scan.ranges[beam]

    thin, thick = north_range(), north_range("--wall-thickness", "0.1")
    assert thin == pytest.approx(1.0, abs=0.05)
    assert thin - thick == pytest.approx(0.05, abs=0.01)
    with pytest.raises(SystemExit) as exit_info:
        main(["--world", "office", "--wall-thickness", "2", "-o", str(tmp_path / "bad.bag")])
    assert exit_info.value.code == 2 and not (tmp_path / "bad.bag").exists()
