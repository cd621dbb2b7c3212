"""Issue 16 item 7: a depth camera's bags, live and offline. The simulator records a bag of depth images (16UC1 +
camera_info, `sim_record --sensor kinect_depth`) and one of point clouds (PointCloud2, `--sensor kinect_points`);
each is played through the node under a real roscore (bag.launch, rosbag play) and mapped by the offline runner,
and the two trajectories must agree, and both must beat the odometry against the ground truth.

The bags: 20 s of the office route (7.3 m), the Kinect-class camera at 320x240 (fx 262.5, the same 62.6 deg field
of view; a quarter of the bytes: 33 MB of images, 250 MB of clouds), odometry noisier than the default (5 % track
width, 2 % left wheel scale error) so that dead reckoning drifts 0.14 m ATE and cannot pass for SLAM.
"""

import math
import os

import numpy as np
import pytest

from conftest import SLAM_NODE, edited_yaml, read_tum, record_sim_bag

rospy = pytest.importorskip("rospy")
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402

from ekf_rgbd_slam import offline  # noqa: E402
from ekf_rgbd_slam.config import config_dir, load_config  # noqa: E402
from ekf_rgbd_slam.conversions import pose2_from_pose  # noqa: E402
from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402
from ekf_rgbd_slam.sim.simulator import sim_config_path  # noqa: E402
from slam_core.geometry import wrap_angle  # noqa: E402

DURATION = 20.0  # [s] sim time
RATE = 2.0  # playback speed
CAMERA = {"width": 320, "height": 240, "focal_length": 262.5}
ODOMETRY_NOISE = {"track_width_error": 0.05, "left_scale_error": 0.02}
HALF_FOV = math.atan2(159.5, 262.5)  # [rad] the first column's bearing at 320 px, fx 262.5
# The clouds binned as depth/num_bins 0 bins the images of this camera: 287 beams over +-HALF_FOV.
POINTS = {"angle_min": -HALF_FOV, "angle_max": HALF_FOV, "num_bins": 287}
TOPICS = {"depth": "/camera/depth/image_raw", "points": "/camera/depth/points"}
# Node vs offline: the same front end on the same messages. Measured (3 runs per input at 2x, every frame received):
# identical to the trajectory file's precision (max difference < 1e-6 m, 0.0000 deg). Exact agreement is asserted
# when the node received every frame; a frame dropped under load (queue size 1) makes the filters differ after it,
# by a few millimetres on the scan path (test_ros_node), for which 1 cm is allowed.
EXACT_POSITION = 1e-5  # [m]
EXACT_YAW = 1e-5  # [rad]
MAX_NODE_OFFLINE_POSITION = 0.01  # [m] with dropped frames
MAX_NODE_OFFLINE_YAW = math.radians(0.5)  # [rad] with dropped frames
# Against the ground truth (no alignment: the map frame is the start pose's). Measured, both inputs: the node's
# ATE 0.056 m, the odometry's 0.600 m (aligned, as the offline runner scores: 0.038 m and 0.141 m).
MAX_ATE = 0.1  # [m]
MAX_ATE_RATIO = 0.5  # estimate / odometry: dead reckoning fails this


@pytest.fixture(scope="module")
def camera_bags(tmp_path_factory):
    """{kind: (bag, ground-truth TUM, node config YAML)} for kind depth and points."""
    folder = tmp_path_factory.mktemp("camera_bags")
    out = {}
    for kind in ("depth", "points"):

        def camera_and_odometry(sim):
            sim["depth_camera"].update(CAMERA)
            sim["odometry_noise"].update(ODOMETRY_NOISE)

        sim_yaml = edited_yaml(sim_config_path("kinect_" + kind), folder / ("sim_%s.yaml" % kind), camera_and_odometry)
        bag = record_sim_bag(
            folder / ("%s.bag" % kind),
            "--config",
            str(sim_yaml),
            "--duration",
            str(DURATION),
            "--tum",
            str(folder / ("%s.tum" % kind)),
        )
        node_yaml = edited_yaml(
            os.path.join(config_dir(), "kinect_%s.yaml" % kind),
            folder / ("kinect_%s.yaml" % kind),
            lambda node: node.update(points=POINTS),
        )
        out[kind] = (bag, folder / ("%s.tum" % kind), node_yaml)
    return out


@pytest.fixture(scope="module", params=["depth", "points"])
def camera_run(request, ros, camera_bags, tmp_path_factory):
    kind = request.param
    bag, tum, node_yaml = camera_bags[kind]
    with ros.run(
        lambda: ros.bag_launch(bag, RATE, "config:=%s" % node_yaml, name="bag_" + kind),
        poses=(SLAM_NODE + "/pose", PoseWithCovarianceStamped),
    ) as run:
        run.kind = kind
        run.ground_truth = read_tum(tum)
        wait_for(
            lambda: ros.node_alive() and SLAM_NODE in ros.subscribers(TOPICS[kind]),
            60.0,
            what="%s subscribed to %s" % (SLAM_NODE, TOPICS[kind]),
        )
        ros.unpause()
        end = run.ground_truth[-1, 0]
        wait_for(
            lambda: run.poses.messages and run.poses.messages[-1].header.stamp.to_sec() >= end - 1e-6,
            3.0 * DURATION / RATE + 60.0,
            what="poses up to the end of the bag (%.1f)" % end,
        )
    config, _ = load_config(yaml_path=str(node_yaml))
    result = offline.run_bag(
        str(bag),
        config,
        str(tmp_path_factory.mktemp("offline_" + kind)),
        ground_truth_topic="/ground_truth",
        progress=False,
    )
    run.offline_metrics = result["metrics"]
    run.offline = read_tum(os.path.join(result["out_dir"], "trajectory_estimate.tum"))
    run.odometry = read_tum(os.path.join(result["out_dir"], "trajectory_odometry.tum"))
    return run


def at_stamps(trajectory, stamps):
    """Rows of an (N, 4) t x y yaw array at `stamps` (each present to the millisecond)."""
    index = {round(t, 3): row for t, row in zip(trajectory[:, 0], trajectory[:, 1:4])}
    return np.array([index[round(t, 3)] for t in stamps])


def test_node_and_offline_runner_agree_and_beat_odometry(camera_run):
    run = camera_run
    assert "rejected" not in run.log and "Traceback" not in run.log
    assert run.offline_metrics["warnings"] == 0, run.offline_metrics["warnings_by_cause"]
    frames = int(round(DURATION * 10.0)) + 1
    assert run.offline_metrics["scans_processed"] == frames
    stamps = np.array([m.header.stamp.to_sec() for m in run.poses.messages])
    node = np.array([pose2_from_pose(m.pose.pose) for m in run.poses.messages])
    assert len(stamps) >= 0.95 * frames  # queue size 1: a frame may be dropped while one is processed
    offline_rows = at_stamps(run.offline, stamps)
    position = np.hypot(*(node[:, :2] - offline_rows[:, :2]).T)
    yaw = np.abs(wrap_angle(node[:, 2] - offline_rows[:, 2]))
    truth = at_stamps(run.ground_truth, stamps)
    odometry = at_stamps(run.odometry, stamps)
    ate = math.sqrt(np.mean(np.sum((node[:, :2] - truth[:, :2]) ** 2, axis=1)))
    ate_odometry = math.sqrt(np.mean(np.sum((odometry[:, :2] - truth[:, :2]) ** 2, axis=1)))
    print(
        "%s: %d node poses of %d frames; node vs offline max %.5f m (median %.5f m), max %.4f deg; ATE node %.4f m, "
        "offline (aligned) %.4f m, odometry %.4f m"
        % (
            run.kind,
            len(stamps),
            frames,
            position.max(),
            np.median(position),
            math.degrees(yaw.max()),
            ate,
            run.offline_metrics["ate_rmse_estimate"],
            ate_odometry,
        )
    )
    if len(stamps) == frames:
        assert position.max() < EXACT_POSITION and yaw.max() < EXACT_YAW
    assert position.max() < MAX_NODE_OFFLINE_POSITION
    assert yaw.max() < MAX_NODE_OFFLINE_YAW
    assert ate < MAX_ATE
    assert ate < MAX_ATE_RATIO * ate_odometry
    m = run.offline_metrics
    assert m["ate_rmse_estimate"] < MAX_ATE_RATIO * m["ate_rmse_odometry"], m


def test_sim_launch_with_the_kinect_points_sensor(ros):
    """The simulator publishes camera/depth/points live (640x480 clouds, 4.9 MB each) and the node maps them."""
    from std_msgs.msg import Bool

    duration = 6.0
    poses = ros.collect(SLAM_NODE + "/pose", PoseWithCovarianceStamped)
    done = ros.collect("/simulator/done", Bool)
    proc = ros.launch(
        "slam_launch",
        "sim.launch",
        "rviz:=false",
        "sensor:=kinect_points",
        "duration:=%g" % duration,
        "exit_when_done:=false",
        name="sim_points",
    )
    try:
        wait_for(
            lambda: ros.node_alive() and SLAM_NODE in ros.subscribers(TOPICS["points"]),
            60.0,
            what="%s subscribed to %s" % (SLAM_NODE, TOPICS["points"]),
        )
        wait_for(lambda: any(m.data for m in done.messages), 3.0 * duration + 60.0, what="the simulator to finish")
        log = ros.log(proc)
    finally:
        poses.unregister()
        done.unregister()
        ros.stop(proc)
    print("sim.launch kinect_points: %d poses in %.0f s" % (len(poses), duration))
    assert "rejected" not in log and "Traceback" not in log
    assert len(poses) >= 0.5 * duration * 10.0  # 10 Hz; frames the node is busy for are dropped (queue size 1)
