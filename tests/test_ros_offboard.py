"""Off-board SLAM across two hosts: two network namespaces joined by a veth pair (addresses on that link only).

"robot" holds the master, offboard_robot.launch playing the office bag and a recorder; "workstation" runs
offboard_workstation.launch (the SLAM node). Scans and tf cross the link one way, map, map -> odom and ~pose the
other. Mid-run the link goes down for a few seconds: the node must survive, warn about the gap and map on when the
link is back; its trajectory must still match the single-host one (the offline runner on the same bag).
"""

import os
import shutil
import subprocess
import time

import numpy as np
import pytest

from conftest import read_tum, rewrite_bag

from ekf_rgbd_slam import rosprocess
from ekf_rgbd_slam.rosprocess import wait_for

RATE = 2.0  # bag playback rate
CUT_AFTER = 10.0  # [s] wall time into the playback when the link goes down
CUT_FOR = 4.0  # [s] wall time it stays down
# [m] every ~pose vs the single-host run on the scans the node processed (measured: 0.0000 m). Scans that came
# after the cut but before odometry did are skipped by both (input/max_odometry_gap), not placed by interpolation.
# The slack is for the back end, which solves on the node's worker thread and hands results over a scan or more later.
POSITION_TOLERANCE = 0.03


def netns_available():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return False
    probe = "ekf16probe%d" % os.getpid()
    ok = subprocess.run(["ip", "netns", "add", probe], stderr=subprocess.DEVNULL).returncode == 0
    if ok:
        subprocess.run(["ip", "netns", "del", probe])
    return ok


pytestmark = pytest.mark.skipif(not netns_available(), reason="needs root and network namespaces (ip netns)")


class Link:
    """Two namespaces `robot` and `workstation` joined by a veth pair; nothing else reaches them."""

    def __init__(self):
        tag = os.getpid() % 10000
        self.robot, self.workstation = "ekfr%d" % tag, "ekfw%d" % tag
        self.robot_dev, self.workstation_dev = "ekfvr%d" % tag, "ekfvw%d" % tag
        subnet = "10.217.%d" % (os.getpid() % 250)
        self.robot_ip, self.workstation_ip = subnet + ".1", subnet + ".2"
        for cmd in (
            ["netns", "add", self.robot],
            ["netns", "add", self.workstation],
            ["link", "add", self.robot_dev, "type", "veth", "peer", "name", self.workstation_dev],
            ["link", "set", self.robot_dev, "netns", self.robot],
            ["link", "set", self.workstation_dev, "netns", self.workstation],
            ["-n", self.robot, "addr", "add", self.robot_ip + "/24", "dev", self.robot_dev],
            ["-n", self.workstation, "addr", "add", self.workstation_ip + "/24", "dev", self.workstation_dev],
            ["-n", self.robot, "link", "set", "lo", "up"],
            ["-n", self.workstation, "link", "set", "lo", "up"],
        ):
            subprocess.run(["ip"] + cmd, check=True)
        self.set_up(True)

    def set_up(self, up):
        state = "up" if up else "down"
        subprocess.run(["ip", "-n", self.robot, "link", "set", self.robot_dev, state], check=True)
        subprocess.run(["ip", "-n", self.workstation, "link", "set", self.workstation_dev, state], check=True)

    def close(self):
        for ns in (self.robot, self.workstation):  # deleting a namespace deletes its end of the veth pair
            subprocess.run(["ip", "netns", "del", ns], stderr=subprocess.DEVNULL)


class Host:
    def __init__(self, link, ns, ip, home):
        self.ns = ns
        os.makedirs(home, exist_ok=True)
        self.home = home
        self.env = dict(
            os.environ,
            ROS_MASTER_URI="http://%s:11311" % link.robot_ip,
            ROS_IP=ip,
            ROS_HOME=home,
            ROS_LOG_DIR=os.path.join(home, "log"),
            PYTHONUNBUFFERED="1",
        )
        self.env.pop("ROS_HOSTNAME", None)
        self.processes = []

    def spawn(self, argv, name):
        log = open(os.path.join(self.home, name + ".log"), "w")
        proc = subprocess.Popen(
            ["ip", "netns", "exec", self.ns] + argv,
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        proc.log_path = log.name
        self.processes.append((proc, log))
        return proc

    def output(self, argv, timeout=30.0):
        result = subprocess.run(
            ["ip", "netns", "exec", self.ns] + argv,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            universal_newlines=True,
            timeout=timeout,
        )
        return result.stdout if result.returncode == 0 else ""

    @staticmethod
    def stop(proc, timeout=20.0):
        rosprocess.stop_process_group(proc, timeout)

    def close(self):
        for proc, log in reversed(self.processes):
            self.stop(proc)
            log.close()


def subscribed(host, topic, node):
    info = host.output(["rostopic", "info", topic])
    return node in info.split("Subscribers:", 1)[-1]


class Run:
    pass


@pytest.fixture(scope="module")
def offboard_run(office_bag, tmp_path_factory):
    bag, tum = office_bag
    folder = tmp_path_factory.mktemp("offboard")
    link = Link()
    robot = Host(link, link.robot, link.robot_ip, str(folder / "robot"))
    workstation = Host(link, link.workstation, link.workstation_ip, str(folder / "workstation"))
    run = Run()
    run.folder, run.ground_truth = folder, read_tum(tum)
    try:
        robot.spawn(["roscore", "-p", "11311"], "roscore")
        wait_for(
            lambda: robot.output(["rosparam", "set", "/use_sim_time", "true"]) is not None
            and "true" in robot.output(["rosparam", "get", "/use_sim_time"]),
            30.0,
            what="the robot's master",
        )
        slam = workstation.spawn(
            ["roslaunch", "--wait", "slam_launch", "offboard_workstation.launch", "rviz:=false"], "workstation"
        )
        wait_for(lambda: subscribed(robot, "/scan", "/ekf_rgbd_slam"), 60.0, what="the SLAM node across the link")
        recorder = robot.spawn(
            [
                "rosbag",
                "record",
                "-O",
                str(folder / "received.bag"),
                "/ekf_rgbd_slam/pose",
                "/map",
                "/tf",
                "__name:=recorder",
            ],
            "recorder",
        )
        wait_for(lambda: subscribed(robot, "/ekf_rgbd_slam/pose", "/recorder"), 30.0, what="the recorder")
        player = robot.spawn(
            ["roslaunch", "slam_launch", "offboard_robot.launch", "bag:=%s" % bag, "rate:=%g" % RATE], "robot"
        )
        time.sleep(CUT_AFTER)
        link.set_up(False)
        time.sleep(CUT_FOR)
        link.set_up(True)
        bag_seconds = 60.0
        time.sleep(max(0.0, bag_seconds / RATE - CUT_AFTER - CUT_FOR) + 8.0)
        run.alive = slam.poll() is None
        Host.stop(player)
        Host.stop(recorder)
        Host.stop(slam)
        with open(slam.log_path) as f:
            run.log = f.read()
        run.received = folder / "received.bag"
        yield run
    finally:
        robot.close()
        workstation.close()
        link.close()


def received(run, topic):
    from rosbags.highlevel import AnyReader
    from ekf_rgbd_slam.bagio import ros1_typestore

    with AnyReader([run.received], default_typestore=ros1_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]


def stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_node_survives_the_cut_and_warns(offboard_run):
    assert offboard_run.alive, offboard_run.log[-3000:]
    gaps = [line for line in offboard_run.log.splitlines() if "WARN" in line and "no scan for" in line]
    assert gaps, offboard_run.log[-3000:]


def test_map_tf_and_pose_arrive_across_the_link_and_mapping_resumes(offboard_run):
    poses = received(offboard_run, "/ekf_rgbd_slam/pose")
    maps = received(offboard_run, "/map")
    tfs = [
        t
        for m in received(offboard_run, "/tf")
        for t in m.transforms
        if (t.header.frame_id, t.child_frame_id) == ("map", "odom")
    ]
    assert maps and tfs and len(poses) > 200
    stamps = np.array([stamp(p) for p in poses])
    gap = np.argmax(np.diff(stamps))
    # The cut shows as one gap of seconds in ~pose, with poses on both sides up to the end of the bag.
    assert np.diff(stamps)[gap] > 2.0 and gap > 50 and len(stamps) - gap > 100
    assert stamps[-1] > offboard_run.ground_truth[-1, 0] - 2.0
    assert max(stamp(m) for m in maps) > stamps[gap + 1]  # maps after the cut too


def keep_processed_scans(bag, processed_stamps, out):
    """A copy of `bag` without the scans the node never processed (those lost to the cut): the single-host run on
    it sees what the workstation saw. Everything else (tf, odometry, clock) is copied as it is."""
    keep = {round(t, 3) for t in processed_stamps}
    dropped = []

    def edit(topic, t_ns, msg):
        if topic == "/scan" and round(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, 3) not in keep:
            dropped.append(t_ns)
            return []
        return [(topic, t_ns, msg)]

    rewrite_bag(bag, out, edit)
    return len(dropped)


def test_trajectory_matches_the_single_host_run(offboard_run, office_bag):
    """The off-board node's ~pose against the offline runner on the same scans (the ones that crossed the link):
    the network changes what arrives, never what is computed from it."""
    from ekf_rgbd_slam import offline
    from ekf_rgbd_slam.config import config_dir, load_config

    poses = received(offboard_run, "/ekf_rgbd_slam/pose")
    stamps = np.array([stamp(p) for p in poses])
    same_scans = offboard_run.folder / "same_scans.bag"
    dropped = keep_processed_scans(office_bag[0], stamps, same_scans)
    assert dropped >= 20  # the cut (~8 s of a 10 Hz scan at rate 2) is in it
    config, _ = load_config(yaml_path=os.path.join(config_dir(), "kinect.yaml"))
    result = offline.run_bag(
        str(same_scans), config, str(offboard_run.folder / "single_host"), progress=False, background=True
    )
    single = read_tum(os.path.join(result["out_dir"], "trajectory_estimate.tum"))
    rows = single[np.searchsorted(single[:, 0], stamps - 1e-4).clip(0, len(single) - 1)]
    assert np.abs(rows[:, 0] - stamps).max() < 1e-3  # every ~pose has its scan in the single-host run
    xy = np.array([[p.pose.pose.position.x, p.pose.pose.position.y] for p in poses])
    err = np.hypot(*(xy - rows[:, 1:3]).T)
    print(
        "off-board vs single host on the same scans: mean %.4f m, p95 %.4f m, max %.4f m; %d scans lost to the cut"
        % (err.mean(), np.percentile(err, 95), err.max(), dropped)
    )
    assert err.max() < POSITION_TOLERANCE, (err.mean(), np.percentile(err, 95), err.max())
