"""Shared fixtures: paths to the repo and to the real data in ../shared/data."""

import contextlib
import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = pathlib.Path(os.environ.get("EKF_RGBD_SLAM_DATA", REPO.parent / "shared" / "data"))


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "ros: runs ROS processes in real time (a roscore, roslaunch, bags played at a rate): scripts/test.sh runs "
        "these one at a time, the others on two workers",
    )


def pytest_collection_modifyitems(config, items):
    """The ROS-level tests: the test_ros_* files, every test that uses the `ros` fixture, and modules that say
    `pytestmark = pytest.mark.ros`."""
    for item in items:
        if item.path.name.startswith("test_ros_") or "ros" in item.fixturenames:
            item.add_marker(pytest.mark.ros)


def array_equal_nan(a, b):
    """np.array_equal(a, b, equal_nan=True), which needs numpy >= 1.19 (Noetic's is 1.17)."""
    import numpy as np

    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


@pytest.fixture(scope="session")
def shared_data():
    if not SHARED_DATA.is_dir():
        pytest.fail("real data not found at %s (set EKF_RGBD_SLAM_DATA)" % SHARED_DATA)
    return SHARED_DATA


@pytest.fixture(scope="session")
def intel_carmen_log(shared_data):
    """The Intel lab CARMEN log, parsed once for the session (carmen.read_log)."""
    from ekf_rgbd_slam import carmen

    return carmen.read_log(str(shared_data / "carmen" / "intel-lab.openloop.log"))


# --- ROS-level tests (tests/test_ros_*.py): one roscore and one rospy node for the whole session ---------------------
# rospy can init once per process, so every ROS test shares `ros`. The master has /use_sim_time set before anything
# starts: every run plays a bag with --clock (or runs the simulator), and each run starts its own SLAM node.
SLAM_NODE = "/ekf_rgbd_slam"


def edited_yaml(source, target, edit):
    """A copy of the YAML file `source` written to `target` after edit(data) changed its data in place (a shipped
    config with a test's settings); returns target."""
    import yaml

    with open(str(source)) as f:
        data = yaml.safe_load(f) or {}
    edit(data)
    pathlib.Path(target).write_text(yaml.safe_dump(data))
    return target


class RosKit:
    """Start/stop roslaunch and rosbag processes against the session master, read their logs, craft bags."""

    def __init__(self, master, rospy):
        self.master = master
        self.rospy = rospy
        self.home = master.home
        self.logs = []  # the TopicLogs of collect() not yet unregistered (wait_connected)

    def spawn(self, argv, name, env=None):
        """A child process logging to ROS_HOME/NAME.N.log, in the master's environment (or `env`), stopped at the
        end of the session."""
        if env is None:
            return self.master.spawn(argv, name)
        import subprocess

        log_path = os.path.join(self.home, "%s.%d.log" % (name, len(self.master.processes)))
        log = open(log_path, "w")
        proc = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        proc.log_path = log_path
        self.master.processes.append((proc, log))
        return proc

    def launch(self, package, launch_file, *args, name=None):
        return self.spawn(["roslaunch", "--wait", package, launch_file] + list(args), name or launch_file)

    def bag_launch(self, bag, rate, *args, player_args="--pause", name="bag_launch"):
        """slam_launch's bag.launch: the node playing BAG at RATE with no start delay, the player started with
        PLAYER_ARGS (paused: `unpause` starts it once the node is ready); ARGS are further `name:=value` args."""
        return self.launch(
            "slam_launch",
            "bag.launch",
            "bag:=%s" % bag,
            "rate:=%g" % rate,
            "delay:=0",
            "player_args:=%s" % player_args,
            *args,
            name=name,
        )

    def play(self, bag, *options, name="rosbag_play"):
        return self.spawn(["rosbag", "play", "--clock"] + list(options) + [str(bag)], name)

    def stop(self, proc):
        self.master.stop(proc, timeout=20.0)
        # A killed node may stay registered (until the next one of that name replaces it) but no longer answers.
        from ekf_rgbd_slam.rosprocess import wait_for

        wait_for(lambda: not self.node_alive(SLAM_NODE), 20.0, what="%s to stop" % SLAM_NODE)

    @staticmethod
    def log(proc):
        with open(proc.log_path, errors="replace") as f:
            return f.read()

    def _master_api(self):
        import rosgraph

        return rosgraph.Master("/pytest_kit", master_uri=self.master.env["ROS_MASTER_URI"])

    def node_registered(self, node):
        import rosgraph

        try:
            self._master_api().lookupNode(node)
            return True
        except rosgraph.MasterError:
            return False

    def node_alive(self, node=SLAM_NODE):
        """The node is registered and answers its XML-RPC getPid (a dead process would not)."""
        import xmlrpc.client
        import rosgraph

        try:
            uri = self._master_api().lookupNode(node)
            code, _msg, pid = xmlrpc.client.ServerProxy(uri).getPid("/pytest_kit")
            return code == 1 and pid > 0
        except (rosgraph.MasterError, OSError):
            return False

    def subscribers(self, topic):
        _pubs, subs, _srvs = self._master_api().getSystemState()
        return next((nodes for name, nodes in subs if name == topic), [])

    def wait_slam_ready(self, node=SLAM_NODE, timeout=60.0):
        """The SLAM node is up: subscribed to /scan and serving dynamic_map."""
        from ekf_rgbd_slam.rosprocess import wait_for

        wait_for(
            lambda: self.node_alive(node) and node in self.subscribers("/scan"),
            timeout,
            what="%s up and subscribed to /scan" % node,
        )
        self.rospy.wait_for_service("/dynamic_map", timeout=timeout)

    def inbound_connected(self, node, topic):
        """The node has a live inbound (subscriber) connection on topic (its XML-RPC getBusInfo)."""
        import xmlrpc.client
        import rosgraph

        try:
            uri = self._master_api().lookupNode(node)
            code, _msg, info = xmlrpc.client.ServerProxy(uri).getBusInfo("/pytest_kit")
        except (rosgraph.MasterError, OSError):
            return False
        # rospy: [connection id, publisher, direction, transport, topic, connected, ...]
        return code == 1 and any(c[2] == "i" and c[4] == topic and c[5] for c in info)

    def wait_connected(self, node=SLAM_NODE, timeout=30.0):
        """Before a paused bag starts: the node's /scan subscription is connected to the player (registered at the
        master is not enough: the TCP connection follows), and every collector of a topic that has publishers is
        connected, so that the first scans and the first poses are neither lost nor missed."""
        from ekf_rgbd_slam.rosprocess import wait_for

        def collectors_connected():
            pubs, _subs, _srvs = self._master_api().getSystemState()
            published = {name for name, nodes in pubs if nodes}
            return all(log.sub.get_num_connections() > 0 for log in self.logs if log.topic in published)

        if node in self.subscribers("/scan"):
            wait_for(lambda: self.inbound_connected(node, "/scan"), timeout, what="%s connected to /scan" % node)
        wait_for(collectors_connected, timeout, what="the test's subscribers connected to their publishers")

    def unpause(self, player="/player", timeout=30.0):
        from std_srvs.srv import SetBool

        self.wait_connected(timeout=timeout)
        self.rospy.wait_for_service(player + "/pause_playback", timeout=timeout)
        self.rospy.ServiceProxy(player + "/pause_playback", SetBool)(False)

    def collect(self, topic, msg_type):
        log = TopicLog(self.rospy, topic, msg_type)
        self.logs = [other for other in self.logs if other.sub is not None] + [log]
        return log

    @contextlib.contextmanager
    def run(self, start, **topics):
        """One run of a launched node: every topics[name] = (topic, type) is collected into run.<name> from before
        start() (which launches and returns the process, run.proc); on leaving, the collectors are unregistered,
        the process is stopped and its log read into run.log."""
        run = Run()
        for name, (topic, msg_type) in topics.items():
            setattr(run, name, self.collect(topic, msg_type))
        try:
            run.proc = start()
            yield run
        finally:
            for name in topics:
                getattr(run, name).unregister()
            if hasattr(run, "proc"):
                self.stop(run.proc)
                run.log = self.log(run.proc)


class Run:
    """What a ROS-level run collected and measured (attributes set by the run and the test)."""


class TopicLog:
    """Every message received on a topic, with the sim time of arrival; unregister() when done."""

    def __init__(self, rospy, topic, msg_type):
        self.messages = []
        self.rospy = rospy
        self.topic = rospy.resolve_name(topic)
        self.sub = rospy.Subscriber(topic, msg_type, self._add, queue_size=1000)

    def _add(self, msg):
        self.messages.append(msg)

    def __len__(self):
        return len(self.messages)

    def unregister(self):
        if self.sub is not None:
            self.sub.unregister()
            self.sub = None


@pytest.fixture(scope="session")
def ros():
    from ekf_rgbd_slam.rosprocess import RosMaster, init_test_node

    master = RosMaster()
    master.set_param("/use_sim_time", True)
    rospy = init_test_node(master)
    yield RosKit(master, rospy)
    master.close()
    rospy.signal_shutdown("tests done")


def record_sim_bag(path, *options):
    """scripts/sim_record (deterministic) into `path`; returns the path."""
    import subprocess
    import sys

    subprocess.run(
        [sys.executable, str(REPO / "scripts" / "sim_record"), "-o", str(path)] + list(options),
        check=True,
        stdout=subprocess.DEVNULL,
        timeout=300,
    )
    return path


def rewrite_bag(src, dst, edit=None, tail=None, duration=None):
    """Copy bag `src` to `dst` through edit(topic, t_ns, msg) -> [(topic, t_ns, msg), ...] (rosbags messages of
    the simulator's typestore), then append tail() -> [(topic, t_ns, msg)], called after the copy. Messages are
    written in time order, on the simulator's topics and those of `src`. duration [s]: copy only the messages of
    the bag's first `duration` seconds (a test that reads part of a long bag need not convert all of it)."""
    from rosbags.rosbag1 import Reader, Writer
    from ekf_rgbd_slam.bagio import ros1_typestore
    from ekf_rgbd_slam.sim.recorder import CALLER_ID, TOPICS

    store = ros1_typestore()
    out = []
    with Reader(str(src)) as reader:
        topics = dict(TOPICS, **{c.topic: c.msgtype for c in reader.connections})
        stop = None if duration is None else reader.start_time + int(duration * 1e9)
        for conn, t_ns, raw in reader.messages(stop=stop):
            msg = store.deserialize_ros1(raw, conn.msgtype)
            out.extend(edit(conn.topic, t_ns, msg) if edit else [(conn.topic, t_ns, msg)])
    out.extend(tail() if tail else [])
    out.sort(key=lambda item: item[1])
    if os.path.exists(str(dst)):
        os.remove(str(dst))
    with Writer(str(dst)) as writer:
        conns = {
            topic: writer.add_connection(
                topic, msgtype, typestore=store, callerid=CALLER_ID, latching=1 if topic == "/tf_static" else None
            )
            for topic, msgtype in topics.items()
        }
        for topic, t_ns, msg in out:
            writer.write(conns[topic], t_ns, store.serialize_ros1(msg, topics[topic]))
    return dst


def restamp(msg, t_ns):
    """A copy of a stamped rosbags message (or TFMessage: every transform) with header.stamp = t_ns."""
    import dataclasses

    stamp = dataclasses.replace(
        msg.header.stamp if hasattr(msg, "header") else msg.transforms[0].header.stamp,
        sec=t_ns // 1000000000,
        nanosec=t_ns % 1000000000,
    )
    if hasattr(msg, "header"):
        return dataclasses.replace(msg, header=dataclasses.replace(msg.header, stamp=stamp))
    return dataclasses.replace(
        msg,
        transforms=[dataclasses.replace(t, header=dataclasses.replace(t.header, stamp=stamp)) for t in msg.transforms],
    )


def tf_pose_errors(buf, messages, base_frame="base_footprint"):
    """For each ~pose message whose stamp tf2 buffer `buf` resolves map -> base_frame at: the distance [m] between
    the two. Returns (resolved count, errors)."""
    import math
    import tf2_ros

    found, errors = 0, []
    for msg in messages:
        try:
            t = buf.lookup_transform("map", base_frame, msg.header.stamp)
        except (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException):
            continue
        found += 1
        p = msg.pose.pose
        errors.append(math.hypot(t.transform.translation.x - p.position.x, t.transform.translation.y - p.position.y))
    return found, errors


def bag_odometry(bag, odom_topic="odom", base_frame="base_footprint"):
    """(stamps [s], (N, 3) poses x, y, yaw) of a bag's odometry topic, in bag order."""
    import numpy as np
    from ekf_rgbd_slam import bagio

    with bagio.open_bag(str(bag), odom_topic=odom_topic, base_frame=base_frame) as b:
        events = [ev for ev in b.messages() if isinstance(ev, bagio.OdomEvent) and ev.source == "topic"]
    return np.array([ev.stamp for ev in events]), np.array([(ev.x, ev.y, ev.theta) for ev in events])


def read_tum(path):
    """TUM file -> (N, 4) array of t [s], x, y, yaw [rad] (the package's reader, as an array)."""
    import numpy as np
    from ekf_rgbd_slam.trajectory import read_tum as read_trajectory

    trajectory = read_trajectory(str(path))
    return np.column_stack([trajectory.stamps, trajectory.poses])


@pytest.fixture(scope="session")
def office_bag(tmp_path_factory):
    """60 s of the simulated office with the Kinect-class scan, plus its ground truth (TUM, map frame)."""
    folder = tmp_path_factory.mktemp("office_bag")
    bag = record_sim_bag(
        folder / "office60.bag",
        "--sensor",
        "kinect",
        "--world",
        "office",
        "--seed",
        "0",
        "--duration",
        "60",
        "--tum",
        str(folder / "office60.tum"),
    )
    return bag, folder / "office60.tum"


@pytest.fixture(scope="session")
def office_mapped(office_bag, tmp_path_factory):
    """office_bag mapped by the offline runner (kinect.yaml): the output folder, its saved map's prefix, and
    map_to_truth, the SE(2) alignment (r, t) of the mapping run's trajectory onto the ground truth (the map's frame
    is the ground truth's up to the mapping run's own error). Read-only for the tests that share it."""
    import types

    from ekf_rgbd_slam import offline, scoring
    from ekf_rgbd_slam.config import config_dir, load_config
    from ekf_rgbd_slam.trajectory import read_tum as read_trajectory

    bag, tum = office_bag
    folder = tmp_path_factory.mktemp("office_mapped")
    config, _ = load_config({}, os.path.join(config_dir(), "kinect.yaml"))
    offline.run_bag(str(bag), config, str(folder), progress=False, ground_truth_tum=str(tum))
    ref_m, ours_m = scoring.associate(
        read_trajectory(str(tum)), read_trajectory(str(folder / "trajectory_optimized.tum")), 0.02
    )
    return types.SimpleNamespace(
        folder=folder,
        prefix=str(folder / "map"),
        map_to_truth=scoring.align_se2(ref_m.poses[:, :2], ours_m.poses[:, :2]),
    )
