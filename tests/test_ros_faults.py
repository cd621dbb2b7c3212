"""The SLAM node against bad input under a real roscore: it stays up, says what is wrong, and keeps mapping.

Faults are crafted into copies of a 30 s simulated office bag (sim time 100..130), each in its own window:
  [104, 106) every range NaN              [108, 110) no odom -> base_footprint tf at all
  [112, 113) scans in an unknown frame    [116, 120) every /tf message arrives 0.1 s late (< tf_timeout 0.2 s)
  [122, end) 320 beams instead of 640
and a bag restart: the same bag played twice into one node (time jumps back ~15 s).
"""

import dataclasses
import glob
import math
import os

import numpy as np
import pytest

from conftest import SLAM_NODE, record_sim_bag, rewrite_bag

rospy = pytest.importorskip("rospy")
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from nav_msgs.srv import GetMap  # noqa: E402

from ekf_rgbd_slam import saveset  # noqa: E402
from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402

S = 1000000000  # [ns] per s
NAN = (104.0, 106.0)
NO_TF = (108.0, 110.0)
WRONG_FRAME = (112.0, 113.0)
LATE_TF = (116.0, 120.0)
LATE_BY = 0.1  # [s]
FEWER_BEAMS_FROM = 122.0


def within(t_ns, window):
    return window[0] * S <= t_ns < window[1] * S


def faulty(topic, t_ns, msg):
    if topic == "/scan":
        if within(t_ns, NAN):
            msg = dataclasses.replace(msg, ranges=np.full_like(msg.ranges, np.nan))
        elif within(t_ns, WRONG_FRAME):
            msg = dataclasses.replace(msg, header=dataclasses.replace(msg.header, frame_id="unknown_laser"))
        elif t_ns >= FEWER_BEAMS_FROM * S:
            inc = 2.0 * msg.angle_increment
            msg = dataclasses.replace(
                msg,
                ranges=msg.ranges[::2].copy(),
                angle_increment=inc,
                angle_max=msg.angle_min + inc * (len(msg.ranges[::2]) - 1),
            )
    elif topic == "/tf":
        if within(t_ns, NO_TF):
            return []
        if within(t_ns, LATE_TF):
            t_ns += int(LATE_BY * S)  # header stamps unchanged: only the arrival is late
    return [(topic, t_ns, msg)]


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fault_bags")
    return record_sim_bag(folder / "office30.bag", "--sensor", "kinect", "--world", "office", "--duration", "30")


def stamps_of(log):
    return np.array([m.header.stamp.to_sec() for m in log.messages])


def run_node(ros, plays, name):
    """Start the SLAM node, play each (bag, rate) in turn, collect ~pose and map; returns the Run (logs read)."""
    with ros.run(
        lambda: ros.launch("ekf_rgbd_slam", "ekf_rgbd_slam.launch", "base_frame:=base_footprint", name=name),
        poses=("/ekf_rgbd_slam/pose", PoseWithCovarianceStamped),
        maps=("/map", OccupancyGrid),
    ) as run:
        ros.wait_slam_ready()
        for i, (bag, rate) in enumerate(plays):
            player = ros.play(bag, "-r", str(rate), name="%s_play%d" % (name, i))
            wait_for(lambda: player.poll() is not None, 120.0, what="rosbag play of %s" % bag)
            assert player.returncode == 0, ros.log(player)
        wait_for(lambda: len(run.poses) > 0, 10.0, what="any pose")
        run.alive = ros.node_alive(SLAM_NODE)
        run.map_response = rospy.ServiceProxy("/dynamic_map", GetMap)()  # services still answer
    return run


@pytest.fixture(scope="module")
def fault_run(ros, short_bag, tmp_path_factory):
    bag = rewrite_bag(short_bag, tmp_path_factory.mktemp("faulty") / "faulty.bag", faulty)
    return run_node(ros, [(bag, 2.0)], "faults")


def warnings_in(log, text):
    return [line for line in log.splitlines() if "WARN" in line and text in line]


def test_node_survives_every_fault(fault_run):
    assert fault_run.alive
    assert "process has died" not in fault_run.log and "Traceback" not in fault_run.log
    assert len(fault_run.map_response.map.data) > 0
    stamps = stamps_of(fault_run.poses)
    assert stamps[-1] > 129.0  # mapped to the end of the bag
    assert np.all(np.diff(stamps) > 0)


def test_nan_scans_warned_and_mapping_goes_on(fault_run):
    assert len(warnings_in(fault_run.log, "has no valid range")) >= 1
    stamps = stamps_of(fault_run.poses)
    assert np.sum((stamps > NAN[1]) & (stamps < NO_TF[0])) >= 10  # ~20 scans after the NaN window, before the next


def test_missing_odometry_tf_warned_by_name_and_mapping_resumes(fault_run):
    missing = warnings_in(fault_run.log, "missing transform odom -> base_footprint at scan time")
    assert 1 <= len(missing) <= 3  # rate-limited: not one line per scan (~20 scans had no tf)
    assert any(NO_TF[0] - 0.5 < float(line.split("scan time ")[1].split(":")[0]) < NO_TF[1] for line in missing)
    stamps = stamps_of(fault_run.poses)
    # Those scans were skipped, except the last ones: while they wait (tf_timeout 0.2 s) the tf after the gap comes
    # and tf2 interpolates across it, as it should.
    assert np.sum((stamps > NO_TF[0] + 0.1) & (stamps < NO_TF[1] - 0.25)) == 0
    assert np.sum((stamps > NO_TF[1] + 0.2) & (stamps < WRONG_FRAME[0])) >= 10  # ... and the next ones used


def test_unknown_scan_frame_warned_and_skipped(fault_run):
    assert len(warnings_in(fault_run.log, "scan frame changed from camera_depth_frame to unknown_laser")) == 1
    assert len(warnings_in(fault_run.log, "missing transform base_footprint -> unknown_laser")) >= 1
    stamps = stamps_of(fault_run.poses)
    assert np.sum((stamps >= WRONG_FRAME[0]) & (stamps < WRONG_FRAME[1])) == 0
    assert np.sum((stamps > WRONG_FRAME[1]) & (stamps < LATE_TF[0])) >= 10


def test_late_tf_within_timeout_loses_no_scan(fault_run):
    """GMapping's MessageFilter waits for tf; so does the node (tf_timeout): scans whose tf is 0.1 s late are used."""
    stamps = stamps_of(fault_run.poses)
    in_window = np.sum((stamps >= LATE_TF[0] + 0.2) & (stamps < LATE_TF[1]))
    assert in_window >= 0.5 * 38  # 38 scans in the window; queue_size 1 may drop some while one waits
    late_warnings = [
        line
        for line in warnings_in(fault_run.log, "missing transform odom -> base_footprint")
        if LATE_TF[0] <= float(line.split("scan time ")[1].split(":")[0]) < LATE_TF[1]
    ]
    assert late_warnings == []


def test_beam_count_change_warned_once_and_mapping_goes_on(fault_run):
    assert len(warnings_in(fault_run.log, "beam count changed from 640 to 320")) == 1
    stamps = stamps_of(fault_run.poses)
    assert np.sum(stamps > FEWER_BEAMS_FROM + 0.5) >= 30
    assert any(m.header.stamp.to_sec() > FEWER_BEAMS_FROM + 2.0 for m in fault_run.maps.messages)


@pytest.fixture(scope="module")
def restart_run(ros, tmp_path_factory):
    bag = record_sim_bag(tmp_path_factory.mktemp("restart") / "office15.bag", "--duration", "15")
    for path in glob.glob(os.path.join(ros.home, "ekf_rgbd_slam_before_reset_*")):
        os.remove(path)
    run = run_node(ros, [(bag, 3.0), (bag, 3.0)], "restart")
    run.backups = sorted(glob.glob(os.path.join(ros.home, "ekf_rgbd_slam_before_reset_*" + saveset.MANIFEST_SUFFIX)))
    return run


def test_time_jump_warned_once_saved_and_mapping_restarts(restart_run):
    jumps = warnings_in(restart_run.log, "time moved backwards (scan at")
    assert len(jumps) == 1, restart_run.log
    assert "ekf_rgbd_slam_before_reset_" in jumps[0] and "not saved" not in jumps[0]
    assert len(restart_run.backups) == 1  # one set, its files as its manifest lists them
    prefix = restart_run.backups[0][: -len(saveset.MANIFEST_SUFFIX)]
    assert prefix in jumps[0] and saveset.check_set(prefix) == []
    for suffix in (".pgm", ".yaml", ".slam.npz"):
        assert os.path.getsize(prefix + suffix) > 0
    stamps = stamps_of(restart_run.poses)
    back = np.flatnonzero(np.diff(stamps) < -1.0)
    assert len(back) == 1  # one restart ...
    first, second = stamps[: back[0] + 1], stamps[back[0] + 1 :]
    assert first[-1] > 114.0 and second[0] < 101.0
    assert len(second) >= 0.8 * len(first)  # ... and the second play is mapped as fully as the first
    assert second[-1] > 114.0
    assert np.all(np.diff(second) > 0)
    # A map from the second play (stamp earlier than the first play's last map) was published after the reset.
    map_stamps = [m.header.stamp.to_sec() for m in restart_run.maps.messages]
    assert any(s < map_stamps_max for s, map_stamps_max in zip(map_stamps[1:], np.maximum.accumulate(map_stamps)[:-1]))
    assert restart_run.alive


def test_time_jump_restarts_the_map_at_the_new_first_pose(restart_run):
    """After the reset the pose starts again near the bag's first pose (origin), not where the first play ended."""
    stamps = stamps_of(restart_run.poses)
    back = int(np.flatnonzero(np.diff(stamps) < -1.0)[0])
    first_after = restart_run.poses.messages[back + 1].pose.pose.position
    last_before = restart_run.poses.messages[back].pose.pose.position
    assert math.hypot(first_after.x, first_after.y) < 0.3
    assert math.hypot(last_before.x, last_before.y) > 1.0
