"""The SLAM node against hostile input under a real roscore (issue 15): one long beam, bad scans of seven kinds, a
2e9 m and a 10 km odometry jump, in one bag; then kill -9 while ~save_map loops.

Faults in a copy of the 30 s simulated office bag (sim time 100..130):
  [103, 104)  range_max 1e30 with one reading of 1e29 m (hung the node at 100 % CPU, overflowed the grid)
  [106, 111)  every scan bad, in turn: range_min > range_max, NaN angle_min, zero increment, inf range_max,
              negative range_min, a fan wider than 2 pi, 200 000 beams (only 5 of 35 were warned, 3 kinds never)
  [114, end)  odom -> base_footprint moved by 2e9 m (232 tracebacks)
  [122, end)  ... and by 10 km more (growth refused silently)
"""
import dataclasses
import os
import signal
import threading
import time
import xmlrpc.client

import numpy as np
import pytest

from conftest import SLAM_NODE, rewrite_bag
from test_ros_faults import run_node, short_bag, stamps_of, warnings_in  # noqa: F401 (short_bag: a fixture)

rospy = pytest.importorskip("rospy")
from map_msgs.srv import SaveMap  # noqa: E402
from nav_msgs.srv import GetMap  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from ekf_rgbd_slam import saveset  # noqa: E402
from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402

S = 1000000000
LONG_BEAM = (103.0, 104.0)
BAD_SCANS = (106.0, 111.0)
JUMP_AT = 114.0
JUMP = 2e9  # [m]
GROW_AT = 122.0
GROW = 1e4  # [m]
BAD_KINDS = [
    ("range_min >= range_max", dict(range_min=5.0, range_max=1.0)),
    ("angle_min and angle_increment must be finite", dict(angle_min=float("nan"))),
    ("angle_increment must not be zero", dict(angle_increment=0.0)),
    ("range_max is not finite", dict(range_max=float("inf"))),
    ("range_min is not finite and >= 0", dict(range_min=-1.0)),
    ("beams cover more than 2*pi", "fan"),
    ("more than max_beams", "many"),
]


def hostile(topic, t_ns, msg):
    t = t_ns / S
    if topic == "/scan":
        if LONG_BEAM[0] <= t < LONG_BEAM[1]:
            ranges = msg.ranges.copy()
            ranges[len(ranges) // 2] = 1e29
            return [(topic, t_ns, dataclasses.replace(msg, ranges=ranges, range_max=1e30))]
        if BAD_SCANS[0] <= t < BAD_SCANS[1]:
            _, change = BAD_KINDS[int(round((t - BAD_SCANS[0]) * 10)) % len(BAD_KINDS)]
            if change == "fan":
                change = dict(angle_increment=100.0 * msg.angle_increment)
            elif change == "many":
                change = dict(ranges=np.full(200000, 2.0, dtype=np.float32))
            return [(topic, t_ns, dataclasses.replace(msg, **change))]
    elif topic == "/tf" and t >= JUMP_AT:
        transforms = []
        for tr in msg.transforms:
            if tr.child_frame_id == "base_footprint":
                shift = JUMP + (GROW if t >= GROW_AT else 0.0)
                translation = dataclasses.replace(tr.transform.translation, x=tr.transform.translation.x + shift)
                tr = dataclasses.replace(tr, transform=dataclasses.replace(tr.transform, translation=translation))
            transforms.append(tr)
        return [(topic, t_ns, dataclasses.replace(msg, transforms=transforms))]
    return [(topic, t_ns, msg)]


@pytest.fixture(scope="module")
def hostile_run(ros, short_bag, tmp_path_factory):  # noqa: F811
    bag = rewrite_bag(short_bag, tmp_path_factory.mktemp("hostile") / "hostile.bag", hostile)
    return run_node(ros, [(bag, 2.0)], "hostile")


def test_node_survives_hostile_input_without_a_traceback(hostile_run):
    assert hostile_run.alive and len(hostile_run.map_response.map.data) > 0
    assert "Traceback" not in hostile_run.log and "process has died" not in hostile_run.log
    stamps = stamps_of(hostile_run.poses)
    assert stamps[-1] > 129.0 and np.all(np.diff(stamps) > 0)


def test_long_beam_costs_nothing_and_mapping_goes_on(hostile_run):
    stamps = stamps_of(hostile_run.poses)
    assert np.sum((stamps >= LONG_BEAM[0]) & (stamps < LONG_BEAM[1])) >= 5  # those scans are mapped ...
    assert np.sum((stamps > LONG_BEAM[1]) & (stamps < BAD_SCANS[0])) >= 10  # ... and the next ones
    assert warnings_in(hostile_run.log, "step_budget") == []
    info = hostile_run.map_response.map.info
    assert abs(info.origin.position.x) < 100.0 and info.width * info.height < 16777216


def test_every_kind_of_bad_scan_is_warned(hostile_run):
    for text, _ in BAD_KINDS:
        assert len(warnings_in(hostile_run.log, text)) >= 1, text
    stamps = stamps_of(hostile_run.poses)
    assert np.sum((stamps >= BAD_SCANS[0] + 0.05) & (stamps < BAD_SCANS[1] - 0.05)) == 0
    assert np.sum((stamps > BAD_SCANS[1]) & (stamps < JUMP_AT)) >= 10


def test_odometry_jump_is_one_warning_and_the_map_goes_on(hostile_run):
    jumps = warnings_in(hostile_run.log, "odometry jumped by")
    assert len(jumps) == 1 and "re-anchored" in jumps[0]
    stamps = stamps_of(hostile_run.poses)
    assert np.sum((stamps > JUMP_AT + 0.5) & (stamps < GROW_AT)) >= 10
    last = hostile_run.poses.messages[-1].pose.pose.position
    assert abs(last.x) < 1e5  # the map pose did not follow the 2e9 m jump


def test_grid_growth_refusal_is_warned(hostile_run):
    refused = warnings_in(hostile_run.log, "growing it would exceed grid/max_cells = 16777216")
    assert 1 <= len(refused) <= 3  # rate-limited, not one per scan


# --- item 8: kill -9 during a save loop -----------------------------------------------------------------------------

def node_pid(ros):
    import rosgraph
    uri = rosgraph.Master("/pytest_kit", master_uri=ros.master.env["ROS_MASTER_URI"]).lookupNode(SLAM_NODE)
    return xmlrpc.client.ServerProxy(uri).getPid("/pytest_kit")[2]


def test_kill_9_during_save_loop_leaves_consistent_sets(ros, short_bag):  # noqa: F811
    prefix = os.path.join(ros.home, "killed_save")
    rng = np.random.default_rng(8)
    for round_ in range(3):
        proc = ros.launch("ekf_rgbd_slam", "ekf_rgbd_slam.launch", "base_frame:=base_footprint",
                          name="kill_save_%d" % round_)
        try:
            ros.wait_slam_ready()
            # The previous round's kill is repaired at start: one whole set, no temp file, no journal.
            if round_:
                assert saveset.check_set(prefix) == []
                assert [n for n in os.listdir(ros.home) if n.endswith(".tmp") or n.endswith(".journal")] == []
            player = ros.play(short_bag, "-r", "4", "-u", "6", name="kill_save_play%d" % round_)
            wait_for(lambda: player.poll() is not None, 60.0, what="rosbag play")
            save = rospy.ServiceProxy("/ekf_rgbd_slam/save_map", SaveMap)
            save(String(data="killed_save"))
            stop = threading.Event()

            def save_loop():
                while not stop.is_set():
                    try:
                        save(String(data="killed_save"))
                    except (rospy.ServiceException, OSError):
                        return
            thread = threading.Thread(target=save_loop, daemon=True)
            thread.start()
            time.sleep(0.2 + 0.5 * rng.random())
            os.kill(node_pid(ros), signal.SIGKILL)
            stop.set()
            thread.join(10.0)
        finally:
            ros.stop(proc)
    proc = ros.launch("ekf_rgbd_slam", "ekf_rgbd_slam.launch", "base_frame:=base_footprint", name="kill_save_check")
    try:
        ros.wait_slam_ready()
        assert saveset.check_set(prefix) == []
        assert [n for n in os.listdir(ros.home) if n.endswith(".tmp") or n.endswith(".journal")] == []
    finally:
        ros.stop(proc)


def test_slow_steps_are_logged_with_their_phases(ros, short_bag, tmp_path):  # noqa: F811
    """A step over input/step_budget (here 0.1 ms: every step) is one rate-limited warning naming its phases."""
    import yaml
    from ekf_rgbd_slam.config import config_dir
    with open(os.path.join(config_dir(), "kinect.yaml")) as f:
        params = yaml.safe_load(f)
    params.setdefault("input", {})["step_budget"] = 1e-4
    config = tmp_path / "tight_budget.yaml"
    config.write_text(yaml.safe_dump(params))
    proc = ros.launch("ekf_rgbd_slam", "ekf_rgbd_slam.launch", "base_frame:=base_footprint", "config:=%s" % config,
                      name="tight_budget")
    try:
        ros.wait_slam_ready()
        player = ros.play(short_bag, "-r", "2", "-u", "4", name="tight_budget_play")
        wait_for(lambda: player.poll() is not None, 60.0, what="rosbag play")
        assert rospy.ServiceProxy("/dynamic_map", GetMap)().map.info.width > 0
    finally:
        ros.stop(proc)
    slow = warnings_in(ros.log(proc), "over input/step_budget = 0.0001 s")
    assert 1 <= len(slow) <= 2, ros.log(proc)[-3000:]  # rate-limited: not one per scan
    for phase in ("tf wait", "filter", "map update (EKF covariance, grid)", "640 beams/pixels", "features"):
        assert phase in slow[0], phase
