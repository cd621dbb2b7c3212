"""The depth path end to end under a real roscore: `roslaunch slam_launch sim.launch sensor:=kinect_depth` (the
simulator's Kinect publishes 16UC1 depth images + camera_info, the node turns them into scans and maps them).

One run (module fixture): 40 s of the office route (corridor, then room S1's loop past its desk and bench) at 2.5x,
headless. The SLAM's map frame starts at the first odometry pose, the simulator's ground-truth (`map` = start pose)
frame, so ~pose and the map are compared with the ground truth and the world file directly.
"""

import math

import numpy as np
import pytest

from conftest import SLAM_NODE

rospy = pytest.importorskip("rospy")
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid, Odometry  # noqa: E402
from std_msgs.msg import Bool, Float64  # noqa: E402

from ekf_rgbd_slam.conversions import pose2_from_pose  # noqa: E402
from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402
from ekf_rgbd_slam.sim import load_sim_config, load_world  # noqa: E402
from slam_core.geometry import wrap_angle  # noqa: E402

SPEED = 2.5
DURATION = 40.0  # [s] sim time
DEPTH_TOPIC = "/camera/depth/image_raw"
# Pose vs ground truth, with odometry alone on the same run. Measured (seed 0, every image received; the offline
# runner on the same route gives the same numbers): final position error 0.041 m (odometry alone 0.089 m), max
# yaw error 2.4 deg; max position error over the run 0.36 m at t = 21 s (odometry 0.09 m). That maximum is an
# estimator limitation, not plumbing: approaching room S1's desk, its top (0.70 m) leaves the camera's vertical
# field of view (camera at 0.3 m, +-24.6 deg: under 0.87 m away) and the line the depth scan gives there jumps from
# the desk edge to what is behind it; the filter takes it as the same line. With depth/max_height 0.35 (no table
# tops) the maximum is 0.14 m, on the camera's scan 0.09 m. So only the final pose is asserted tighter than odometry.
MAX_FINAL_POSITION_ERROR = 0.07  # [m] 1.7x measured, below odometry's 0.089
MAX_FINAL_FRACTION_OF_ODOMETRY = 0.8  # final SLAM error / final odometry error (measured 0.46)
MIN_ODOMETRY_FINAL_ERROR = 0.05  # [m] the odometry drifts at least this (else the comparison proves nothing)
MAX_POSITION_ERROR = 0.5  # [m] over the run, 1.4x measured (the desk; worse than odometry, see above)
MAX_YAW_ERROR = math.radians(4.0)  # [rad] 1.7x measured


@pytest.fixture(scope="module")
def depth_run(ros):
    with ros.run(
        lambda: ros.launch(
            "slam_launch",
            "sim.launch",
            "rviz:=false",
            "sensor:=kinect_depth",
            "speed:=%g" % SPEED,
            "duration:=%g" % DURATION,
            "exit_when_done:=false",
            name="sim_depth",
        ),
        poses=(SLAM_NODE + "/pose", PoseWithCovarianceStamped),
        truth=("/ground_truth", Odometry),
        odom=("/odom", Odometry),
        processing_time=(SLAM_NODE + "/processing_time", Float64),
        maps=("/map", OccupancyGrid),
        done=("/simulator/done", Bool),
    ) as run:
        wait_for(
            lambda: ros.node_alive(SLAM_NODE) and SLAM_NODE in ros.subscribers(DEPTH_TOPIC),
            60.0,
            what="%s subscribed to %s" % (SLAM_NODE, DEPTH_TOPIC),
        )
        wait_for(
            lambda: any(m.data for m in run.done.messages),
            3.0 * DURATION / SPEED + 60.0,
            what="the simulator to finish",
        )
        # the robot stands still now; one more `map` (map_update_interval 5 s) holds every integrated image
        n_maps = len(run.maps)
        wait_for(lambda: len(run.maps) > n_maps, 60.0, what="a map after the end of the route")
    return run


def _at(messages, stamps):
    """Poses of `messages` at `stamps` (all inside the messages' time span)."""
    t = np.array([m.header.stamp.to_sec() for m in messages])
    xyt = np.array([pose2_from_pose(m.pose.pose) for m in messages])
    idx = np.clip(np.searchsorted(t, stamps), 0, len(t) - 1)
    assert np.max(np.abs(t[idx] - stamps)) < 1e-6  # ground truth every step, images on steps: exact stamps
    return xyt[idx]


def test_depth_images_are_mapped_and_pose_follows_ground_truth(depth_run):
    run = depth_run
    assert "rejected" not in run.log
    stamps = np.array([m.header.stamp.to_sec() for m in run.poses.messages])
    estimate = np.array([pose2_from_pose(m.pose.pose) for m in run.poses.messages])
    assert len(stamps) >= 0.8 * DURATION * load_sim_config("kinect_depth").depth_camera.rate
    # our subscriptions may connect a moment after the node's: compare where all three streams were received
    first = max(run.truth.messages[0].header.stamp.to_sec(), run.odom.messages[0].header.stamp.to_sec())
    assert first - stamps[0] < 5.0
    # ... and at the end: the simulator's last image can come with no /odom after it (a clean-clone run's last
    # /odom was 20 ms before its last image)
    last = min(run.truth.messages[-1].header.stamp.to_sec(), run.odom.messages[-1].header.stamp.to_sec())
    assert stamps[-1] - last < 1.0
    inside = (stamps >= first) & (stamps <= last + 1e-9)
    stamps, estimate = stamps[inside], estimate[inside]
    truth = _at(run.truth.messages, stamps)
    odom = _at(run.odom.messages, stamps)  # odom frame = map frame at the start
    odom_error = np.hypot(*(odom[:, :2] - truth[:, :2]).T)
    position_error = np.hypot(*(estimate[:, :2] - truth[:, :2]).T)
    yaw_error = np.abs(wrap_angle(estimate[:, 2] - truth[:, 2]))
    print(
        "depth run: %d poses, max position error %.3f m at %.1f s (final %.3f m; odometry max %.3f m, final %.3f m),"
        " max yaw error %.2f deg, processing %.2f ms mean, %.2f ms max"
        % (
            len(stamps),
            position_error.max(),
            stamps[np.argmax(position_error)] - stamps[0],
            position_error[-1],
            odom_error.max(),
            odom_error[-1],
            math.degrees(yaw_error.max()),
            1e3 * np.mean([m.data for m in run.processing_time.messages]),
            1e3 * np.max([m.data for m in run.processing_time.messages]),
        )
    )
    assert np.max(np.hypot(*truth[:, :2].T)) > 5.0  # the robot did go somewhere
    assert odom_error[-1] > MIN_ODOMETRY_FINAL_ERROR
    assert position_error[-1] < MAX_FINAL_POSITION_ERROR
    assert position_error[-1] < MAX_FINAL_FRACTION_OF_ODOMETRY * odom_error[-1]
    assert position_error.max() < MAX_POSITION_ERROR
    assert yaw_error.max() < MAX_YAW_ERROR
    assert len(run.maps) >= DURATION / 5.0 - 1


def _cells(grid, points):
    info = grid.info
    i = np.floor((points[:, 0] - info.origin.position.x) / info.resolution).astype(int)
    j = np.floor((points[:, 1] - info.origin.position.y) / info.resolution).astype(int)
    return np.asarray(grid.data, dtype=np.int16).reshape(info.height, info.width)[j, i]


def test_the_map_has_the_desk_top_that_a_scan_at_camera_height_misses(depth_run):
    world = load_world("office")
    x0, y0, x1, y1 = world.config.tables[0].box  # room S1's desk, top at 0.70-0.75 m, against the south wall
    start = world.start  # map = start pose frame (yaw 0 here)
    assert start[2] == 0.0
    grid = depth_run.maps.messages[-1]
    # the desk's free edge (y = y1) between its legs, within the estimate's position error (up to 0.36 m measured,
    # while the desk leaves the view): a scan at 0.31 m would leave these cells free (it sees the wall at y = 0 through
    # the desk and the legs at the ends of this edge)
    xs = np.arange(x0 + 0.15, x1 - 0.15, 0.05)
    edge = np.array([(x, y) for x in xs for y in np.arange(y1 - 0.25, y1 + 0.26, 0.05)]) - start[:2]
    occupied = _cells(grid, edge) == 100
    columns = occupied.reshape(len(xs), -1).any(axis=1)
    print("desk edge: %d of %d columns have an occupied cell" % (columns.sum(), len(xs)))
    assert columns.mean() > 0.8
    # in front of the desk (where the robot drove) is free
    front = np.array([(x, y1 + 0.45) for x in xs]) - start[:2]
    assert np.mean(_cells(grid, front) == 0) > 0.8
