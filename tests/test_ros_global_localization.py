"""The node in mode localization with map/global_localization and no initial pose, under a real roscore: the 60 s
office bag (conftest.office_bag) mapped offline and saved, then its first BAG_SECONDS played again through
bag.launch. The global search runs on its own thread; until it answers the node publishes no ~pose and holds
map -> odom, then ~pose tracks the ground truth on the fixed map, better than odometry alone.

The SLAM map frame is the ground truth's up to the mapping run's own error (it started at the first odometry pose):
poses compare with the ground truth through the SE(2) alignment of the mapping run's trajectory, as in
test_ros_localization.py.
"""

import math
import os
import types

import numpy as np
import pytest

from conftest import edited_yaml, read_tum

rospy = pytest.importorskip("rospy")
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402

from ekf_rgbd_slam.config import config_dir  # noqa: E402
from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402

RATE = 3.0
BAG_SECONDS = 30.0  # of the bag played (10 s of wall time at RATE)
FOUND_WITHIN = 10.0  # [s] of driving (bag time from the first scan) until the search answers
SETTLE = 2.0  # [s] after the answer before the error counts (the filter absorbs the search's sigma)
FOUND = "found on the map by the global search"


@pytest.fixture(scope="module")
def global_run(ros, office_bag, office_mapped, tmp_path_factory):
    bag, tum = office_bag
    folder = tmp_path_factory.mktemp("global_localization")
    kinect = os.path.join(config_dir(), "kinect.yaml")
    run = types.SimpleNamespace()
    run.map_to_truth = office_mapped.map_to_truth
    run.ground_truth = read_tum(tum)
    # The mapping run's map frame is its odom frame at the start: odometry alone, in the map frame.
    run.odometry = read_tum(office_mapped.folder / "trajectory_odometry.tum")
    yaml_path = edited_yaml(
        kinect, folder / "kinect_global.yaml", lambda data: data.setdefault("map", {}).update(global_localization=True)
    )
    run.poses = ros.collect("/ekf_rgbd_slam/pose", PoseWithCovarianceStamped)
    run.proc = ros.bag_launch(
        bag,
        RATE,
        "config:=%s" % yaml_path,
        "mode:=localization",
        "map:=%s" % office_mapped.prefix,
        player_args="--pause -u %g" % BAG_SECONDS,
        name="global_localization_launch",
    )
    try:
        ros.wait_slam_ready()
        ros.unpause()
        end = run.ground_truth[0, 0] + BAG_SECONDS
        wait_for(lambda: FOUND in ros.log(run.proc), 60.0, what="the global search's answer in the node's log")
        wait_for(
            lambda: run.poses.messages and run.poses.messages[-1].header.stamp.to_sec() > end - 2.0,
            60.0,
            what="poses up to %.1f s into the bag" % (BAG_SECONDS - 2.0),
        )
        yield run
    finally:
        run.poses.unregister()
        run.log = ros.log(run.proc)
        ros.stop(run.proc)


def errors_at(stamps, xy, run):
    """Distance [m] of map-frame positions xy (N, 2) at stamps to the ground truth, where it has the stamp."""
    truth = {round(t, 3): row for t, *row in run.ground_truth}
    r, t = run.map_to_truth
    out = []
    for stamp, p in zip(stamps, xy):
        row = truth.get(round(stamp, 3))
        if row is not None:
            q = r @ p + t
            out.append((stamp, math.hypot(q[0] - row[0], q[1] - row[1])))
    return np.array(out).reshape(-1, 2)


def test_the_node_finds_the_robot_with_no_initial_pose(ros, global_run):
    run = global_run
    first_scan = run.ground_truth[0, 0]
    stamps = np.array([m.header.stamp.to_sec() for m in run.poses.messages])
    xy = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in run.poses.messages])
    # No ~pose before the answer: the first one published is at (about) the scan that took it.
    found_after = stamps[0] - first_scan
    assert found_after <= FOUND_WITHIN, "the first ~pose %.1f s into the bag" % found_after
    ours = errors_at(stamps, xy, run)
    late = ours[ours[:, 0] >= stamps[0] + SETTLE, 1]
    odom = run.odometry
    dead = errors_at(odom[:, 0], odom[:, 1:3], run)
    dead_late = dead[(dead[:, 0] >= stamps[0] + SETTLE) & (dead[:, 0] <= stamps[-1]), 1]
    rmse, dead_rmse = math.sqrt(np.mean(late**2)), math.sqrt(np.mean(dead_late**2))
    print(
        "global localization (node): first ~pose %.1f s into the bag (error %.3f m), from %.0f s after it RMSE "
        "%.4f m, max %.4f m over %d poses; odometry alone (from the true start) RMSE %.4f m over the same stretch"
        % (found_after, ours[0, 1], SETTLE, rmse, late.max(), len(late), dead_rmse)
    )
    assert len(late) > 150
    assert rmse <= 0.05 and late.max() <= 0.1
    # Odometry alone, even started at the true pose, drifts: measured RMSE 0.049 m against our 0.012 m.
    assert dead_rmse > rmse + 0.02
    log = ros.log(run.proc)
    assert "searching for the robot on the map" in log  # the rate-limited status while it searched
