"""A depth camera's bags in the offline runner, and bad point clouds in the shared front end (no roscore).

The simulator records one short bag with the camera's depth images (+ camera_info) and its point clouds (the same
frames back-projected, as a driver publishes both); the offline runner maps it from either topic through the node's
ScanFrontend. ROS-level runs of such bags through the node are in test_ros_depth_bags.py.
"""

import dataclasses
import math
import os

import numpy as np
import pytest
import rospy
import tf2_py as tf2

from conftest import rewrite_bag
from ekf_rgbd_slam import bagio, offline
from ekf_rgbd_slam.config import config_dir, load_config
from ekf_rgbd_slam.frontend import ScanFrontend
from ekf_rgbd_slam.ratelimit import RateLimitedLog
from ekf_rgbd_slam.sim import DepthCamera, World, WorldConfig, load_sim_config
from ekf_rgbd_slam.conversions import transform_msg
from ekf_rgbd_slam.sim.node import point_cloud_msg, static_transform_msgs
from ekf_rgbd_slam.sim.recorder import record_bag
from ekf_rgbd_slam.sim.simulator import BASE_FRAME, ODOM_FRAME
from ekf_rgbd_slam.trajectory import read_tum

DURATION = 4.0  # [s]
CAMERA = dict(width=160, height=120, focal_length=131.25, images=True, points=True)  # 62.6 deg, as a Kinect
HALF_FOV = math.atan2(79.5, 131.25)  # [rad] the first column's bearing
POINTS = {"angle_min": -HALF_FOV, "angle_max": HALF_FOV, "num_bins": 143}  # as depth/num_bins 0 bins these images
FRAMES = int(round(DURATION * 10.0)) + 1
SIM = dataclasses.replace(load_sim_config("kinect_depth"), duration=DURATION)
SIM = dataclasses.replace(SIM, depth_camera=dataclasses.replace(SIM.depth_camera, **CAMERA))


def kinect_config(kind, **params):
    config, _ = load_config(dict(params, points=POINTS), os.path.join(config_dir(), "kinect_%s.yaml" % kind))
    return config


@pytest.fixture(scope="module")
def camera_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("camera_bag") / "images_and_points.bag"
    summary = record_bag(SIM, str(path))
    assert summary.counts["/camera/depth/image_raw"] == summary.counts["/camera/depth/points"] == FRAMES
    return str(path)


def run(bag, config, out, **kwargs):
    result = offline.run_bag(bag, config, str(out), ground_truth_topic="/ground_truth", progress=False, **kwargs)
    return result["metrics"], read_tum(os.path.join(result["out_dir"], "trajectory_estimate.tum"))


def test_images_and_points_of_the_same_frames_give_the_same_trajectory(camera_bag, tmp_path):
    """Each topic found by the config's input/source; the points, back-projected from the millimetre image, bin into
    the scan the image gives: same trajectory (measured: equal to the file's 1e-6 m)."""
    depth_m, depth = run(camera_bag, kinect_config("depth"), tmp_path / "depth")
    points_m, points = run(camera_bag, kinect_config("points"), tmp_path / "points")
    for m in (depth_m, points_m):
        assert m["scans_processed"] == FRAMES and m["warnings"] == 0, m["warnings_by_cause"]
    assert np.array_equal(depth.stamps, points.stamps)
    np.testing.assert_allclose(points.poses, depth.poses, atol=2e-6)
    assert np.hypot(*depth.poses[-1, :2]) > 1.0  # the robot moved


def test_the_topic_type_sets_the_input_and_the_scan_path_is_unchanged(camera_bag, tmp_path, capsys):
    # kinect.yaml says input/source scan; the PointCloud2 topic makes it points
    scan_config = load_config({"points": POINTS}, os.path.join(config_dir(), "kinect.yaml"))[0]
    m, detected = run(camera_bag, scan_config, tmp_path / "detected", scan_topic="/camera/depth/points")
    assert m["scans_processed"] == FRAMES
    assert (
        "/camera/depth/points is sensor_msgs/PointCloud2: input/source points (the config says scan)"
        in capsys.readouterr().err
    )
    _, points = run(camera_bag, kinect_config("points"), tmp_path / "points")
    np.testing.assert_allclose(detected.poses, points.poses, atol=2e-6)
    # the same bag's LaserScan, as before
    m, _ = run(camera_bag, scan_config, tmp_path / "scan")
    assert m["scans_processed"] == FRAMES and m["warnings"] == 0


def test_slam_offline_cli_on_a_depth_bag(camera_bag, tmp_path, capsys):
    """kinect_depth.yaml's input/source depth picks camera/depth/image_raw and its camera_info; a wrong topic is
    named with those the bag has."""
    depth_yaml = os.path.join(config_dir(), "kinect_depth.yaml")
    code = offline.main([camera_bag, "--config", depth_yaml, "--out", str(tmp_path / "o"), "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0 and "scans %d," % FRAMES in out
    code = offline.main(
        [
            camera_bag,
            "--config",
            depth_yaml,
            "--scan-topic",
            "/camera/depth/image_raw",
            "--camera-info-topic",
            "/camera/info",
            "--out",
            str(tmp_path / "p"),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "/camera/info" in err and "/camera/depth/camera_info (sensor_msgs/CameraInfo" in err
    assert not (tmp_path / "p").exists()


def test_camera_info_is_paired_by_stamp_as_the_node_does(camera_bag, tmp_path):
    """The node's TimeSynchronizer pairs image and camera_info by exact stamp, whichever comes first; an image
    without its camera_info is not used."""

    def edit(topic, t_ns, msg):
        if topic != "/camera/depth/camera_info":
            return [(topic, t_ns, msg)]
        k = (msg.header.stamp.sec - 100) * 10 + round(msg.header.stamp.nanosec / 1e8)
        if k % 10 == 5:
            return []  # lost
        return [(topic, t_ns + 30000000 if k % 2 else t_ns, msg)]  # every other one 30 ms after its image

    edited = rewrite_bag(camera_bag, tmp_path / "edited.bag", edit)
    with bagio.open_bag(str(edited), scan_topic="/camera/depth/image_raw", base_frame="base_footprint") as bag:
        assert bag.scan_kind == "depth" and bag.camera_info_topic == "/camera/depth/camera_info"
        events = [e for e in bag.messages() if isinstance(e, bagio.CameraEvent)]
    assert len(events) == FRAMES - 4  # 0.5, 1.5, 2.5 and 3.5 s lost their camera_info
    assert all(e.kind == "depth" and e.info_raw and e.frame_id == "camera_depth_optical_frame" for e in events)
    assert [e.bag_time_ns - e.stamp_ns for e in events[:4]] == [0, 30000000, 0, 30000000]
    m, _ = run(str(edited), kinect_config("depth"), tmp_path / "run")
    assert m["scans_processed"] == FRAMES - 4


def test_a_depth_topic_without_camera_info(camera_bag):
    with pytest.raises(bagio.BagTopicError, match="camera_info"):
        bagio.open_bag(camera_bag, scan_topic="/camera/depth/image_raw", camera_info_topic="/camera/rgb/camera_info")


# --- the front end on crafted clouds -----------------------------------------------------------------------------

STAMP = rospy.Time(100)
WALL = World(WorldConfig(walls=(((3.0, -20.0), (3.0, 20.0)),)))


class Frontend:
    """A ScanFrontend over a tf2 BufferCore holding the simulator's mounts and odometry at STAMP; warnings logged."""

    def __init__(self):
        self.messages = []
        self.warn = RateLimitedLog(self.messages.append)
        core = tf2.BufferCore(rospy.Duration(10.0))
        for msg in static_transform_msgs(STAMP, SIM):
            core.set_transform_static(msg, "test")
        for t in (99.0, 101.0):
            core.set_transform(transform_msg(ODOM_FRAME, BASE_FRAME, (0.0, 0.0, 0.0), rospy.Time(t)), "test")
        self.frontend = ScanFrontend(kinect_config("points"), core, self.warn)

    def cloud(self, stamp=STAMP):
        camera = DepthCamera(SIM.depth_camera, SIM.robot.base_link_z, np.random.default_rng(0))
        return point_cloud_msg(stamp, camera.measure((0.0, 0.0, 0.0), WALL))


def test_a_good_cloud_sees_the_wall():
    f = Frontend()
    result = f.frontend.process_points(f.cloud())
    assert result is not None and result.status == "processed" and f.messages == []
    assert f.frontend.pipeline.processed_count == 1
    assert len(result.lines.endpoints) == 1  # the wall at x = 3 m, 2.9 m in front of the camera
    # robot frame; the nearest of a bin's ~100 noisy pixels (sigma 1.8 cm at 2.9 m) lies short: measured 2.96 m
    np.testing.assert_allclose(result.lines.endpoints[0][:, 0], 3.0, atol=0.06)


def _bad(how, msg):
    if how == "no z field":
        msg.fields = msg.fields[:2]
    elif how == "float64 field":
        msg.fields[2].datatype = 8
    elif how == "short point_step":
        msg.point_step = 8
    elif how == "short data":
        msg.data = msg.data[:-1]
    elif how == "NaN only":
        msg.data = np.full(len(msg.data) // 4, np.nan, dtype="<f4").tobytes()
    elif how == "unknown frame":
        msg.header.frame_id = "camera_rgb_optical_frame"
    elif how == "body frame":
        msg.header.frame_id = "camera_depth_frame"  # z up: not an optical frame
    elif how == "no odometry":
        msg.header.stamp = rospy.Time(105)
    return msg


@pytest.mark.parametrize(
    "how, warning, used",
    [
        ("no z field", "point cloud at 100.000 rejected: no z field (fields: x, y)", False),
        (
            "float64 field",
            "point cloud at 100.000 rejected: field z has datatype 8 and count 1; need one FLOAT32",
            False,
        ),
        ("short point_step", "point cloud at 100.000 rejected: field z at byte 8 does not fit in point_step 8", False),
        (
            "short data",
            "point cloud at 100.000 rejected: cloud data (307199 bytes, row_step 2560) does not hold 160x120",
            False,
        ),
        (
            "NaN only",
            "point cloud at 100.000 has no return between 0.05 and 1 m above the floor and 0.45 to 10 m away "
            "(0 of 19200 points finite); used as no-returns",
            True,
        ),
        (
            "unknown frame",
            "missing transform base_footprint -> camera_rgb_optical_frame (the point cloud's frame)",
            False,
        ),
        (
            "body frame",
            "point cloud at 100.000 in frame camera_depth_frame rejected: camera looks within 6 deg of "
            "straight up or down",
            False,
        ),
        ("no odometry", "missing transform odom -> base_footprint at scan time 105.000", False),
    ],
)
def test_bad_clouds_are_named_rate_limited_and_survived(how, warning, used):
    f = Frontend()
    for k in range(3):
        result = f.frontend.process_points(_bad(how, f.cloud(rospy.Time(100, k * 100000000))))
        assert (result is not None) == used
    assert len(f.messages) == 1 and warning in f.messages[0], f.messages  # once, not per cloud
    assert sum(f.warn.counts.values()) == 3
    good = f.frontend.process_points(f.cloud(rospy.Time(100, 500000000)))
    assert good is not None and good.status == "processed"  # and the next good cloud is mapped
