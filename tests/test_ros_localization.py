"""The node in mode localization under a real roscore: the 60 s office bag mapped offline and saved, then played
again through bag.launch with mode:=localization map:=PREFIX.

Before any scan the loaded map is on /map, latched; /initialpose (as rviz's "2D Pose Estimate" sends it) places
the robot; ~pose and map -> odom then track the ground truth on the fixed map; ~save_map writes the map unchanged;
~set_pose answers. The SLAM map frame is the simulator's ground-truth frame (the mapping run started at the first
odometry pose), so poses compare with the ground truth directly.
"""

import math
import os
import time
import types

import numpy as np
import pytest

from conftest import SLAM_NODE, read_tum, tf_pose_errors

rospy = pytest.importorskip("rospy")
import tf2_ros  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from map_msgs.srv import SaveMap  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from nav_msgs.srv import SetMap  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from ekf_rgbd_slam import conversions, mapfile  # noqa: E402
from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402

RATE = 3.0
GUESS_OFFSET = (0.3, -0.2, math.radians(8.0))  # /initialpose this far from the true start pose


def yaw_of(q):
    return 2.0 * math.atan2(q.z, q.w)


def pose_msg(pose, frame="map", sigma_xy=0.3, sigma_theta=0.2):
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame
    msg.pose.pose = conversions.pose_msg(pose)
    covariance = np.zeros((6, 6))
    covariance[0, 0] = covariance[1, 1] = sigma_xy**2
    covariance[5, 5] = sigma_theta**2
    msg.pose.covariance = covariance.ravel().tolist()
    return msg


@pytest.fixture(scope="module")
def localization_run(ros, office_bag, office_mapped):
    bag, tum = office_bag
    run = types.SimpleNamespace()
    # The map's frame is the ground truth's to a few cm (the mapping run's own error): poses on the map compare
    # with the ground truth moved into the map's frame, by the SE(2) alignment of the mapping run's trajectory.
    run.map_to_truth = office_mapped.map_to_truth
    run.prefix = office_mapped.prefix
    run.saved = mapfile.load(run.prefix)
    run.ground_truth = read_tum(tum)
    run.poses = ros.collect("/ekf_rgbd_slam/pose", PoseWithCovarianceStamped)
    run.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(300.0))
    listener = tf2_ros.TransformListener(run.tf_buffer)
    run.proc = ros.bag_launch(bag, RATE, "mode:=localization", "map:=%s" % run.prefix, name="localization_launch")
    try:
        ros.wait_slam_ready()
        # Before any scan: the loaded map, latched.
        run.early_map = rospy.wait_for_message("/map", OccupancyGrid, timeout=10.0)
        run.early_pose_count = len(run.poses)
        start = run.ground_truth[0, 1:]
        guess = [start[0] + GUESS_OFFSET[0], start[1] + GUESS_OFFSET[1], start[2] + GUESS_OFFSET[2]]
        initial = rospy.Publisher("/initialpose", PoseWithCovarianceStamped, queue_size=1, latch=True)
        wait_for(lambda: SLAM_NODE in ros.subscribers("/initialpose"), 10.0, what="the node on /initialpose")
        wait_for(lambda: initial.get_num_connections() > 0, 10.0, what="/initialpose connected")
        initial.publish(pose_msg(guess))
        time.sleep(0.5)  # (wall clock: sim time is paused) the callback takes it
        # Latched, it would place every later node on this roscore (the session's) at the guess: gone now.
        initial.unregister()
        ros.unpause()
        end = run.ground_truth[-1, 0]
        wait_for(
            lambda: run.poses.messages and run.poses.messages[-1].header.stamp.to_sec() > end - 1.0,
            150.0,
            what="poses up to the end of the bag (%.1f)" % end,
        )
        run.guess = guess
        yield run
    finally:
        run.poses.unregister()
        listener.unregister()
        run.log = ros.log(run.proc)
        ros.stop(run.proc)


def test_the_loaded_map_is_published_latched_before_any_scan(localization_run):
    run = localization_run
    assert run.early_pose_count == 0
    data, info = run.saved.occupancy
    msg = run.early_map
    assert (msg.info.width, msg.info.height) == (info.width, info.height)
    assert msg.info.resolution == pytest.approx(info.resolution, rel=1e-6)
    assert msg.info.origin.position.x == pytest.approx(info.origin_x)
    assert np.array_equal(np.array(msg.data, dtype=np.int8), data)
    late = rospy.wait_for_message("/map", OccupancyGrid, timeout=10.0)  # still latched, still the same
    assert np.array_equal(np.array(late.data, dtype=np.int8), data)


def test_initial_pose_is_taken_and_the_pose_tracks_the_ground_truth(ros, localization_run):
    run = localization_run
    truth = {round(t, 3): row for t, *row in run.ground_truth}
    r, t = run.map_to_truth
    errors = []
    for msg in run.poses.messages:
        row = truth.get(round(msg.header.stamp.to_sec(), 3))
        if row is not None:
            p = r @ [msg.pose.pose.position.x, msg.pose.pose.position.y] + t
            errors.append(math.hypot(p[0] - row[0], p[1] - row[1]))
    errors = np.array(errors)
    assert len(errors) >= 0.9 * len(run.poses.messages) > 400
    first = run.poses.messages[0].pose.pose.position
    # The first scan starts from the guess (0.36 m off), not from the saved pose or the odometry origin.
    assert math.hypot(first.x - run.guess[0], first.y - run.guess[1]) < 0.2
    late = errors[len(errors) // 10 :]
    print(
        "localization (node): first %.3f m, after 10 %% of the bag RMSE %.4f m, max %.4f m (map frame: %.3f m, "
        "%.2f deg from the ground truth's)"
        % (errors[0], np.sqrt(np.mean(late**2)), late.max(), math.hypot(*t), math.degrees(math.atan2(r[1, 0], r[0, 0])))
    )
    assert np.sqrt(np.mean(late**2)) <= 0.05 and late.max() <= 0.1
    assert "/initialpose: robot at" in ros.log(run.proc)


def test_map_to_odom_is_broadcast_and_agrees_with_the_pose(localization_run):
    messages = localization_run.poses.messages[10:]
    found, errors = tf_pose_errors(localization_run.tf_buffer, messages)
    assert found >= 0.95 * len(messages)
    assert np.median(errors) < 0.02 and np.percentile(errors, 95) < 0.1


def test_save_map_in_localization_writes_the_loaded_map_unchanged(ros, localization_run):
    rospy.ServiceProxy("/ekf_rgbd_slam/save_map", SaveMap)(String(data="localized_copy"))
    prefix = os.path.join(ros.home, "localized_copy")
    with np.load(prefix + mapfile.SUFFIX) as after, np.load(localization_run.prefix + mapfile.SUFFIX) as before:
        assert mapfile.checksum(dict(after)) == mapfile.checksum(dict(before))
    assert open(prefix + ".pgm", "rb").read() == open(localization_run.prefix + ".pgm", "rb").read()


def test_set_pose_service(ros, localization_run):
    set_pose = rospy.ServiceProxy("/ekf_rgbd_slam/set_pose", SetMap)
    assert set_pose(initial_pose=pose_msg((1.0, 0.5, 0.2))).success
    assert not set_pose(initial_pose=pose_msg((1.0, 0.5, 0.2), frame="odom")).success  # wrong frame: refused
    assert ros.node_alive(SLAM_NODE)
