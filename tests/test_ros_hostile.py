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

from conftest import SLAM_NODE, edited_yaml, rewrite_bag
from test_ros_faults import run_node, short_bag, stamps_of, warnings_in  # noqa: F401 (short_bag: a fixture)

rospy = pytest.importorskip("rospy")
from map_msgs.srv import SaveMap  # noqa: E402
from nav_msgs.srv import GetMap  # noqa: E402
from rospy.numpy_msg import numpy_msg  # noqa: E402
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
    from slam_core.grid import GridConfig

    refused = warnings_in(hostile_run.log, "growing it would exceed grid/max_cells = %d" % GridConfig().max_cells)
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
        proc = ros.launch(
            "ekf_rgbd_slam", "ekf_rgbd_slam.launch", "base_frame:=base_footprint", name="kill_save_%d" % round_
        )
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
    from ekf_rgbd_slam.config import config_dir

    config = edited_yaml(
        os.path.join(config_dir(), "kinect.yaml"),
        tmp_path / "tight_budget.yaml",
        lambda params: params.setdefault("input", {}).update(step_budget=1e-4),
    )
    proc = ros.launch(
        "ekf_rgbd_slam",
        "ekf_rgbd_slam.launch",
        "base_frame:=base_footprint",
        "config:=%s" % config,
        name="tight_budget",
    )
    try:
        ros.wait_slam_ready()
        player = ros.play(short_bag, "-r", "2", "-u", "4", name="tight_budget_play")
        wait_for(lambda: player.poll() is not None, 60.0, what="rosbag play")
        assert rospy.ServiceProxy("/dynamic_map", GetMap)().map.info.width > 0
    finally:
        ros.stop(proc)
    slow = warnings_in(ros.log(proc), "over input/step_budget = 0.0001 s")
    assert 1 <= len(slow) <= 2, ros.log(proc)[-3000:]  # rate-limited: not one per scan
    for phase in ("tf wait", "filter", "640 beams/pixels", "features"):
        assert phase in slow[0], phase
    # A step that published has its map update named too. The first scan, when odometry is already there as it
    # comes, only starts the filter (no pose published, no map update yet: "features 0, grid none") and can be the
    # warned one (seen once in a clean-clone CI run); which scan is first warned is the race of tf and scans.
    if "features 0, grid none" not in slow[0]:
        assert "map update (EKF covariance, grid)" in slow[0], slow[0]


# --- a long scan step: tf and services keep answering (the GIL is released in the core) ---------------------------
LONG_STEPS = (101.0, 102.0)  # [s] sim time: scans replaced by 600 000-beam circles at a 2 mm grid (~5-10 s each here)
LONG_BEAMS = 600000
# [s] the time a call needs left in the step to be judged: ~save_map waits 2 s for the lock, the lookups take 1 s
NEEDS = {"dynamic_map": 0.5, "save_map": 3.0, "tf lookup": 1.5}


def long_scans(topic, t_ns, msg):
    if topic == "/scan" and LONG_STEPS[0] <= t_ns / S < LONG_STEPS[1]:
        ranges = np.full(LONG_BEAMS, min(3.9, 0.9 * msg.range_max), dtype=np.float32)
        return [
            (
                topic,
                t_ns,
                dataclasses.replace(
                    msg,
                    angle_min=-np.pi,
                    angle_increment=2 * np.pi / LONG_BEAMS,
                    ranges=ranges,
                    intensities=np.zeros(0, dtype=np.float32),
                ),
            )
        ]
    return [(topic, t_ns, msg)]


class GetMapNumpy(GetMap):
    """GetMap whose reply decodes into numpy: a 16 M-cell map as a tuple of ints held this process's GIL for
    seconds, starving its /tf subscriber (the node was not the one stalling then)."""

    _response_class = numpy_msg(GetMap._response_class)


class Probe:
    """Wall times of what the node sends during a run: map -> odom broadcasts, ~pose (the start of a step's map
    update), ~processing_time (its end), and the service calls made as each long step's map update starts."""

    def __init__(self, ros):
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from std_msgs.msg import Float64
        from tf2_msgs.msg import TFMessage

        self.tf, self.poses, self.done, self.calls = [], [], [], []
        self.lock = threading.Lock()
        self.long_pose = threading.Event()
        self.buffer = None
        self.subs = [
            rospy.Subscriber("/tf", TFMessage, self._tf, queue_size=1000),
            rospy.Subscriber(SLAM_NODE + "/pose", PoseWithCovarianceStamped, self._pose, queue_size=100),
            rospy.Subscriber(SLAM_NODE + "/processing_time", Float64, self._done, queue_size=100),
        ]

    def _tf(self, msg):
        if any(t.header.frame_id == "map" and t.child_frame_id == "odom" for t in msg.transforms):
            self.tf.append(time.monotonic())

    def _pose(self, msg):
        self.poses.append((time.monotonic(), msg.header.stamp.to_sec()))
        if LONG_STEPS[0] <= msg.header.stamp.to_sec() < LONG_STEPS[1]:
            self.long_pose.set()

    def _done(self, msg):
        self.done.append(time.monotonic())

    def call(self, name, fn):
        t0 = time.monotonic()
        try:
            outcome = fn()
        except rospy.ServiceException as err:
            outcome = "error: %s" % err
        with self.lock:
            self.calls.append((name, t0, time.monotonic(), outcome))

    def call_services_in_long_steps(self, stop):
        """At each long step's ~pose: dynamic_map, ~save_map and a tf2 buffer lookup of map -> odom, each in its
        own thread (a call that hangs must not hold up the others)."""
        import tf2_ros

        self.buffer = tf2_ros.Buffer(cache_time=rospy.Duration(60.0))
        listener = tf2_ros.TransformListener(self.buffer)
        dynamic_map = rospy.ServiceProxy("/dynamic_map", GetMapNumpy)
        save_map = rospy.ServiceProxy(SLAM_NODE + "/save_map", SaveMap)

        def lookups():  # the newest map -> odom the buffer holds, 20 times over a second
            stamps = []
            for _ in range(20):
                try:
                    stamps.append(self.buffer.lookup_transform("map", "odom", rospy.Time(0)).header.stamp.to_sec())
                except tf2_ros.TransformException:
                    pass
                time.sleep(0.05)
            return "lookups %d, stamps %s" % (len(set(stamps)), sorted(set(stamps)))

        threads = []
        while not stop.is_set():
            if not self.long_pose.wait(0.1):
                continue
            self.long_pose.clear()
            for name, fn in (
                ("dynamic_map", lambda: "map %d cells" % len(dynamic_map().map.data)),
                ("save_map", lambda: save_map(String("long_step_map")) and "saved"),
                ("tf lookup", lookups),
            ):
                thread = threading.Thread(target=self.call, args=(name, fn), daemon=True)
                thread.start()
                threads.append(thread)
        for thread in threads:
            thread.join(30.0)
        listener.unregister()

    def unregister(self):
        for sub in self.subs:
            sub.unregister()

    def map_updates(self):
        """(start, end) wall times of each step's part after ~pose (EKF covariance, grid: the long C++ call)."""
        out = []
        for t_pose, stamp in self.poses:
            end = next((t for t in self.done if t > t_pose), None)
            if end is not None and LONG_STEPS[0] <= stamp < LONG_STEPS[1]:
                out.append((t_pose, end))
        return out


def test_tf_and_services_answer_while_a_long_scan_step_runs(ros, short_bag, tmp_path):  # noqa: F811
    """600 000-beam scans on a 2 mm grid: each map update is one long C++ call (~5-10 s here). While it runs, map -> odom
    keeps being broadcast (and a tf2 buffer sees new stamps), dynamic_map answers from the last map and ~save_map
    says "busy" (it needs the step's lock), before the step ends; the watchdog names the step's slow phase. With the
    GIL held in the core (before), nothing answered until the call returned."""
    from ekf_rgbd_slam.config import config_dir

    bag = rewrite_bag(short_bag, tmp_path / "long_steps.bag", long_scans)

    def long_steps(params):
        params.update(delta=0.002, xmin=-4.0, xmax=4.0, ymin=-4.0, ymax=4.0, temporalUpdate=0.0)
        params.setdefault("extractor", {})["max_beams"] = 1000000
        params["grid"] = dict(max_beams=1000000)
        params["backend"] = dict(enabled=False)  # every scan goes into the grid (not only keyframes)
        params["output"] = dict(map_dir=str(tmp_path))

    config = edited_yaml(os.path.join(config_dir(), "kinect.yaml"), tmp_path / "long_steps.yaml", long_steps)
    probe = Probe(ros)
    stop = threading.Event()
    caller = threading.Thread(target=probe.call_services_in_long_steps, args=(stop,), daemon=True)
    proc = ros.launch(
        "ekf_rgbd_slam", "ekf_rgbd_slam.launch", "base_frame:=base_footprint", "config:=%s" % config, name="long_steps"
    )
    try:
        ros.wait_slam_ready()
        caller.start()
        player = ros.play(bag, "-u", "28", name="long_steps_play")
        wait_for(lambda: player.poll() is not None, 120.0, what="rosbag play")
        clock_stopped = time.monotonic()  # map -> odom advances with /clock only: steps after this are not judged
        # The steps under way when the bag ends finish, then the node is idle.
        wait_for(lambda: probe.done and len(probe.done) >= len(probe.poses), 60.0, what="the last step to end")
        stop.set()
        caller.join(60.0)
    finally:
        stop.set()
        probe.unregister()
        ros.stop(proc)
    log = ros.log(proc)
    updates = [u for u in probe.map_updates() if u[1] < clock_stopped - 0.5]
    assert updates, "no long step ended while the bag played: %s" % log[-3000:]
    start, end = max(updates, key=lambda u: u[1] - u[0])
    seconds = end - start
    # The watchdog names the step and its slow phase.
    slow = warnings_in(log, "over input/step_budget = 1 s")
    assert slow and "mostly map update (EKF covariance, grid)" in slow[0] and "%d beams" % LONG_BEAMS in slow[0], log[
        -3000:
    ]
    # map -> odom went on during the longest map update: broadcasts all through it, none of the gaps a large part
    # of it (a broadcast every transform_publish_period = 0.05 s is meant).
    inside = [t for t in probe.tf if start < t < end]
    gaps = np.diff([start] + inside + [end])
    assert len(inside) >= 5 and gaps.max() < seconds / 4, (seconds, len(inside), gaps.max())
    # Services: called as a long step's map update began; each answered before that step ended.
    calls = {}
    for name, t0, t1, outcome in probe.calls:
        step = next(((s, e) for s, e in updates if s <= t0 < e), None)
        if step is not None and step[1] - t0 > NEEDS[name]:  # e.g. the step outlasted ~save_map's lock timeout
            calls.setdefault(name, []).append((t1 < step[1], outcome))
    assert set(calls) == {"dynamic_map", "save_map", "tf lookup"}, probe.calls
    for name, results in calls.items():
        for answered_in_step, outcome in results:
            assert answered_in_step, (name, outcome, probe.calls)
    assert all(outcome.startswith("map ") for _, outcome in calls["dynamic_map"]), calls
    assert all("busy, a scan step has been running" in outcome for _, outcome in calls["save_map"]), calls
    # The tf2 buffer saw map -> odom advance during the step (the broadcasts are stamped with the advancing clock).
    assert all(
        not outcome.startswith("lookups 0") and not outcome.startswith("lookups 1,")
        for _, outcome in calls["tf lookup"]
    ), calls
