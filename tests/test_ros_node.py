"""The SLAM node under a real roscore: a simulated office bag through bag.launch, then its topics, tf and services.

One run (module fixture) plays 60 s of the office with the Kinect-class scan at 3x, plus a 6 s stationary tail (the
robot stands still, so the grid stops changing and the last `map` holds every integrated scan: `map`, dynamic_map
and ~save_map must then agree cell for cell). The SLAM's map frame starts at the first odometry pose, which is the
simulator's ground-truth frame here, so ~pose is compared with the bag's ground truth directly.
"""

import math
import os
import stat

import numpy as np
import pytest

from conftest import SLAM_NODE, bag_odometry, edited_yaml, read_tum, restamp, rewrite_bag, tf_pose_errors

rospy = pytest.importorskip("rospy")
import tf2_ros  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from map_msgs.srv import SaveMap  # noqa: E402
from nav_msgs.msg import MapMetaData, OccupancyGrid  # noqa: E402
from nav_msgs.srv import GetMap  # noqa: E402
from std_msgs.msg import Float64, String  # noqa: E402

from ekf_rgbd_slam import mapio, saveset  # noqa: E402
from ekf_rgbd_slam.config import config_dir, load_config  # noqa: E402
from ekf_rgbd_slam.conversions import pose2_from_pose  # noqa: E402
from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402
from slam_core.geometry import wrap_angle  # noqa: E402

RATE = 3.0  # playback speed
TAIL = 6.0  # [s] stationary tail: > map_update_interval (5 s), so one more `map` is published after the last motion
# Final pose vs ground truth, asserted together with odometry alone on the same bag (SLAM must beat dead reckoning).
# Measured (60 s office, kinect, 21.9 m driven): SLAM 0.034 m / 0.03-0.05 deg; odometry alone 0.133 m / 0.49 deg.
# Tolerances ~2.4x and ~5x the measured SLAM error, about half the odometry's (earlier states: 0.47 m; 2.2 m, 18 deg).
FINAL_POSITION_TOLERANCE = 0.08  # [m]
FINAL_YAW_TOLERANCE = math.radians(0.25)  # [rad]
MIN_ODOMETRY_POSITION_ERROR = 0.1  # [m] the bag's odometry drifts at least this (else the comparison proves nothing)
MIN_ODOMETRY_YAW_ERROR = math.radians(0.3)  # [rad]
MAX_FRACTION_OF_ODOMETRY = 0.6  # SLAM's final position / yaw error over odometry's (measured 0.26 / 0.06-0.1)
# sim.launch, 30 s at 3x. With the simulator's own odometry (0.047 m off after 12 m) SLAM (0.053 m) cannot show
# that it beats dead reckoning, so this run gives the simulated robot a worse odometry (sim_config:=; wheel scale
# errors 20x, track error 3x the shipped ones). Measured (offline runner, the same 30 s): odometry alone 0.87 m off
# at the end, SLAM 0.088 m (its heading error from before the map holds stays in the map).
SIM_ODOMETRY_NOISE = {
    "left_scale_error": 0.01,
    "right_scale_error": 0.004,
    "track_width_error": 0.01,
    "slip_sigma": 0.002,
}
# Real time at 3x: which scans are dropped, and so the early heading error the map keeps, differs from run to run.
# Measured 0.057, 0.150 (a clean-clone CI run) m; odometry alone 0.85-0.86 m.
SIM_FINAL_POSITION_TOLERANCE = 0.25  # [m]
SIM_MIN_ODOMETRY_ERROR = 0.2  # [m] the worse odometry's final error (else the comparison proves nothing)


def with_stationary_tail(src, dst, seconds):
    """The bag plus `seconds` more of every topic repeating its last message (robot at rest), same rates."""
    last = {}
    periods = {"/scan": 100000000, "/tf": 20000000, "/odom": 20000000, "/ground_truth": 20000000}  # [ns]

    def keep_last(topic, t_ns, msg):
        last[topic] = (t_ns, msg)
        return [(topic, t_ns, msg)]

    def tail():
        out = []
        for topic, period in periods.items():
            t0, msg = last[topic]
            out.extend(
                (topic, t0 + k * period, restamp(msg, t0 + k * period))
                for k in range(1, int(round(seconds * 1e9 / period)) + 1)
            )
        return out

    rewrite_bag(src, dst, keep_last, tail)
    return dst, last["/scan"][0] * 1e-9 + seconds


@pytest.fixture(scope="module")
def office_run(ros, office_bag, tmp_path_factory):
    bag, tum = office_bag
    folder = tmp_path_factory.mktemp("office_run")
    tail_bag, end_stamp = with_stationary_tail(bag, folder / "office_tail.bag", TAIL)
    with ros.run(
        lambda: ros.bag_launch(tail_bag, RATE),
        poses=("/ekf_rgbd_slam/pose", PoseWithCovarianceStamped),
        entropy_private=("/ekf_rgbd_slam/entropy", Float64),
        entropy=("/entropy", Float64),
        processing_time=("/ekf_rgbd_slam/processing_time", Float64),
        maps=("/map", OccupancyGrid),
    ) as run:
        run.ground_truth = read_tum(tum)
        run.end_stamp = end_stamp
        run.folder = folder
        run.bag = tail_bag
        run.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(300.0))
        listener = tf2_ros.TransformListener(run.tf_buffer)  # before the paused bag plays
        try:
            ros.wait_slam_ready()
            ros.unpause()
            wait_for(
                lambda: run.poses.messages and run.poses.messages[-1].header.stamp.to_sec() > end_stamp - 1.0,
                150.0,
                what="poses up to the end of the bag (%.1f)" % end_stamp,
            )
            wait_for(
                lambda: run.maps.messages and run.maps.messages[-1].header.stamp.to_sec() > end_stamp - TAIL,
                30.0,
                what="a map from the stationary tail",
            )
            run.config, _ = load_config(yaml_path=os.path.join(config_dir(), "kinect.yaml"))
            yield run
        finally:
            listener.unregister()


def test_dynamic_map_before_any_scan_fails_cleanly(ros):
    """Node up, no bag: dynamic_map answers with an error (not a hang, not an empty map), the node stays up."""
    proc = ros.launch("ekf_rgbd_slam", "ekf_rgbd_slam.launch", "base_frame:=base_footprint", name="no_bag")
    try:
        ros.wait_slam_ready()
        get_map = rospy.ServiceProxy("/dynamic_map", GetMap)
        with pytest.raises(rospy.ServiceException) as err:
            get_map()
        assert "no map yet" in str(err.value)
        save = rospy.ServiceProxy("/ekf_rgbd_slam/save_map", SaveMap)
        with pytest.raises(rospy.ServiceException, match="no map yet"):
            save(String(data="never_written"))
        assert not os.path.exists(str(ros.home) + "/never_written.pgm")
        assert ros.node_alive()
    finally:
        ros.stop(proc)


def test_every_scan_is_processed_and_published(office_run):
    scans = int(60 * 10 + TAIL * 10)
    stamps = np.array([m.header.stamp.to_sec() for m in office_run.poses.messages])
    assert len(stamps) >= 0.9 * scans  # queue_size 1 may drop a few at 3x
    assert np.all(np.diff(stamps) > 0)
    assert stamps[0] == pytest.approx(100.0, abs=0.5)  # the first scans were not missed (player started paused)
    assert all(m.header.frame_id == "map" for m in office_run.poses.messages)
    cov = np.array(office_run.poses.messages[-1].pose.covariance).reshape(6, 6)
    assert np.all(np.isfinite(cov)) and cov[0, 0] > 0 and cov[1, 1] > 0 and cov[5, 5] > 0
    assert np.allclose(cov, cov.T)


def test_entropy_and_processing_time(office_run):
    private = np.array([m.data for m in office_run.entropy_private.messages])
    public = np.array([m.data for m in office_run.entropy.messages])
    assert len(private) >= 0.9 * len(office_run.poses) and len(public) == pytest.approx(len(private), abs=5)
    # From the second scan on (the first one: see test_first_entropy_is_finite).
    assert np.all(np.isfinite(private[1:])) and np.all(np.isfinite(public[1:]))
    assert np.ptp(private[1:]) > 0  # it moves with the covariance
    seconds = np.array([m.data for m in office_run.processing_time.messages])
    assert len(seconds) >= 0.9 * len(office_run.poses)
    assert np.all(seconds > 0) and np.all(seconds < 5.0)


def test_first_entropy_is_finite(office_run):
    assert math.isfinite(office_run.entropy_private.messages[0].data)


def check_map(msg, delta):
    info = msg.info
    assert msg.header.frame_id == "map"
    assert info.resolution == pytest.approx(delta, rel=1e-6)
    assert info.width * info.height == len(msg.data)
    data = np.array(msg.data, dtype=np.int16)
    values, counts = np.unique(data, return_counts=True)
    assert set(values) <= {-1, 0, 100}
    count = dict(zip(values.tolist(), counts.tolist()))
    # 22 m driven through corridor and rooms: thousands of free cells, hundreds of wall cells, unknown elsewhere.
    assert count.get(0, 0) > 5000 and count.get(100, 0) > 500 and count.get(-1, 0) > 0
    assert count.get(100, 0) < count.get(0, 0)
    return data


def test_map_and_metadata_latched_and_consistent(ros, office_run):
    """A subscriber that connects after the last publication still gets both (latched), and they agree."""
    late_map = rospy.wait_for_message("/map", OccupancyGrid, timeout=10.0)
    late_meta = rospy.wait_for_message("/map_metadata", MapMetaData, timeout=10.0)
    data = check_map(late_map, office_run.config.delta)
    assert late_meta == late_map.info
    assert late_map.header.stamp == office_run.maps.messages[-1].header.stamp
    assert np.array_equal(data, np.array(office_run.maps.messages[-1].data, dtype=np.int16))
    # The map covers where the robot went (ground truth in the map frame) with free cells.
    info = late_map.info
    grid = data.reshape(info.height, info.width)
    gt = office_run.ground_truth[::50]
    cols = ((gt[:, 1] - info.origin.position.x) / info.resolution).astype(int)
    rows = ((gt[:, 2] - info.origin.position.y) / info.resolution).astype(int)
    inside = (cols >= 0) & (cols < info.width) & (rows >= 0) & (rows < info.height)
    assert inside.all()
    # Mapped around the robot's path: known (free or occupied) within 0.5 m of most ground-truth positions.
    r = int(0.5 / info.resolution)
    known = [np.any(grid[max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1] >= 0) for i, j in zip(rows, cols)]
    assert np.mean(known) > 0.9
    # Maps were published about every map_update_interval of sim time (5 s), not every scan.
    stamps = np.array([m.header.stamp.to_sec() for m in office_run.maps.messages])
    assert len(stamps) >= 10 and np.all(np.diff(stamps) >= office_run.config.map_update_interval - 1e-6)


def test_dynamic_map_returns_the_published_map(office_run):
    response = rospy.ServiceProxy("/dynamic_map", GetMap)()
    last = office_run.maps.messages[-1]
    assert response.map.info == last.info
    assert response.map.header.frame_id == "map"
    assert np.array_equal(np.array(response.map.data), np.array(last.data))


def test_map_to_odom_at_scan_stamps(office_run):
    """The test's own tf2 buffer resolves map -> odom at (almost) every scan stamp, and map -> odom -> base_footprint
    equals ~pose there to within a few cm (the correction moves a little between its 20 Hz broadcasts)."""
    buf = office_run.tf_buffer
    messages = office_run.poses.messages[10:]
    found, errors = tf_pose_errors(buf, messages)
    assert found >= 0.95 * len(messages)
    # map -> odom is broadcast at 20 Hz after the pose: give the last broadcast a moment to arrive (a loaded machine).
    wait_for(
        lambda: buf.can_transform("map", "odom", messages[-1].header.stamp), 10.0, what="map -> odom at the last scan"
    )
    assert np.median(errors) < 0.02 and np.percentile(errors, 95) < 0.1


def pose_errors(pose, reference):
    """(position [m], |yaw| [rad]) of (x, y, yaw) against (x, y, yaw)."""
    return math.hypot(pose[0] - reference[0], pose[1] - reference[1]), abs(wrap_angle(pose[2] - reference[2]))


def test_final_pose_beats_odometry_against_ground_truth(office_run):
    final = office_run.poses.messages[-1]
    t = final.header.stamp.to_sec()
    gt = office_run.ground_truth
    assert t > gt[-1, 0]  # in the stationary tail: the robot is at the last ground-truth pose
    truth = gt[-1, 1:]
    position_error, yaw_error = pose_errors(pose2_from_pose(final.pose.pose), truth)
    odometry = bag_odometry(office_run.bag)[1][-1]  # odom = map (the start pose) in the simulator's bags
    odom_position_error, odom_yaw_error = pose_errors(odometry, truth)
    print(
        "final pose error: SLAM %.3f m, %.2f deg; odometry alone %.3f m, %.2f deg"
        % (position_error, math.degrees(yaw_error), odom_position_error, math.degrees(odom_yaw_error))
    )
    assert odom_position_error > MIN_ODOMETRY_POSITION_ERROR and odom_yaw_error > MIN_ODOMETRY_YAW_ERROR
    assert position_error < FINAL_POSITION_TOLERANCE
    assert position_error < MAX_FRACTION_OF_ODOMETRY * odom_position_error
    assert yaw_error < FINAL_YAW_TOLERANCE
    assert yaw_error < MAX_FRACTION_OF_ODOMETRY * odom_yaw_error


def test_online_and_offline_runs_agree(office_run):
    """Issue 6: the offline runner (rosbags + tf2 BufferCore, no roscore) and the node on the same bag give the same
    trajectory. They share the front-end and pipeline; what differs is scheduling (the node may drop a scan while
    busy at 3x), so the poses agree to a few millimetres, not bit for bit."""
    from ekf_rgbd_slam import offline

    result = offline.run_bag(str(office_run.bag), office_run.config, str(office_run.folder / "offline"), progress=False)
    est = read_tum(os.path.join(result["out_dir"], "trajectory_estimate.tum"))
    index = {round(t, 3): row for t, row in zip(est[:, 0], est[:, 1:4])}
    diffs = []
    for m in office_run.poses.messages:
        row = index.get(round(m.header.stamp.to_sec(), 3))
        if row is not None:
            diffs.append(pose_errors(pose2_from_pose(m.pose.pose), row))
    diffs = np.array(diffs)
    assert len(diffs) >= 0.9 * len(office_run.poses.messages)  # the same scan stamps
    print(
        "online vs offline: median %.4f m, p95 %.4f m, max %.4f m"
        % (np.median(diffs[:, 0]), np.percentile(diffs[:, 0], 95), diffs[:, 0].max())
    )
    assert np.median(diffs[:, 0]) < 0.005 and np.percentile(diffs[:, 0], 95) < 0.02 and diffs[:, 0].max() < 0.05
    assert np.percentile(diffs[:, 1], 95) < math.radians(0.5)


def test_save_map_writes_what_map_server_reads(ros, office_run):
    os.makedirs(os.path.join(ros.home, "saved"), exist_ok=True)
    prefix = os.path.join(ros.home, "saved", "office")
    rospy.ServiceProxy("/ekf_rgbd_slam/save_map", SaveMap)(String(data="saved/office"))
    for suffix in (".pgm", ".yaml", ".slam.npz"):
        assert os.path.getsize(prefix + suffix) > 0
        assert stat.S_IMODE(os.stat(prefix + suffix).st_mode) == 0o644  # as map_saver's, under umask 022
    assert saveset.check_set(prefix) == []  # one set, as its manifest says
    data, width, height, resolution, origin = mapio.load_map_as_map_server(prefix + ".yaml")
    last = office_run.maps.messages[-1]
    assert (width, height) == (last.info.width, last.info.height)
    assert resolution == pytest.approx(last.info.resolution, rel=1e-6)
    assert origin[:2] == pytest.approx([last.info.origin.position.x, last.info.origin.position.y], abs=1e-6)
    assert origin[2] == pytest.approx(0.0)
    assert np.array_equal(data, np.array(last.data, dtype=np.int8))
    # A relative prefix goes under ROS_HOME, like map_saver's working directory.
    rospy.ServiceProxy("/ekf_rgbd_slam/save_map", SaveMap)(String(data="relative_map"))
    assert os.path.isfile(os.path.join(ros.home, "relative_map.yaml"))
    # Nothing outside it: no '..', no absolute path (without output/allow_absolute_paths), no folder made.
    outside = str(office_run.folder / "escaped")
    for name, why in (
        ("../../escaped", "'..' is not allowed"),
        (outside, "absolute paths are refused"),
        ("no_such_folder/map", "does not exist"),
    ):
        with pytest.raises(rospy.ServiceException, match=why):
            rospy.ServiceProxy("/ekf_rgbd_slam/save_map", SaveMap)(String(data=name))
    assert not os.path.exists(outside + ".pgm") and not os.path.exists(os.path.join(ros.home, "no_such_folder"))
    assert ros.node_alive(SLAM_NODE)


def test_sim_launch_end_to_end(ros, office_run, tmp_path):
    """sim.launch headless at 3x for 30 s of sim time, the simulator's robot given a worse odometry through
    sim_config:=: the node maps the simulator's scans and its final pose follows the simulator's /ground_truth
    better than the simulator's /odom at the same stamp does."""
    ros.stop(office_run.proc)  # the bag run's node has the same name (the module fixture outlives this test)
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Bool

    poses = ros.collect("/ekf_rgbd_slam/pose", PoseWithCovarianceStamped)
    truth = ros.collect("/ground_truth", Odometry)
    odom = ros.collect("/odom", Odometry)
    sim_yaml = edited_yaml(
        os.path.join(config_dir(), "sim_kinect.yaml"),
        tmp_path / "sim_worse_odometry.yaml",
        lambda sim: sim["odometry_noise"].update(SIM_ODOMETRY_NOISE),
    )
    proc = ros.launch(
        "slam_launch",
        "sim.launch",
        "rviz:=false",
        "speed:=3",
        "duration:=30",
        "sim_config:=%s" % sim_yaml,
        name="sim_launch",
    )
    try:
        done = wait_for(
            lambda: rospy.wait_for_message("/simulator/done", Bool, timeout=150.0).data,
            150.0,
            what="the simulator to finish",
        )
        assert done
        wait_for(lambda: len(poses) > 0, 5.0, what="poses")
        assert len(poses) >= 0.5 * 30 * 10  # at 3x on two cores some scans may be dropped, not most
        last = poses.messages[-1]
        t = last.header.stamp.to_sec()
        odom_at = {m.header.stamp: m for m in odom.messages}  # published with the ground truth, every step
        gt = min(
            (m for m in truth.messages if m.header.stamp in odom_at), key=lambda m: abs(m.header.stamp.to_sec() - t)
        )
        od = odom_at[gt.header.stamp]
        assert abs(gt.header.stamp.to_sec() - t) < 0.25  # ~0.1 m at 0.4 m/s, well inside the tolerance
        p, g, o = last.pose.pose.position, gt.pose.pose.position, od.pose.pose.position
        error, odom_error = math.hypot(p.x - g.x, p.y - g.y), math.hypot(o.x - g.x, o.y - g.y)
        print(
            "sim.launch final pose error: SLAM %.3f m, odometry alone %.3f m, after %d poses"
            % (error, odom_error, len(poses))
        )
        assert odom_error > SIM_MIN_ODOMETRY_ERROR, odom_error
        assert error < SIM_FINAL_POSITION_TOLERANCE
        assert error < MAX_FRACTION_OF_ODOMETRY * odom_error, (error, odom_error)
        assert math.hypot(g.x, g.y) > 2.0  # the robot did drive away from the start
        assert rospy.ServiceProxy("/dynamic_map", GetMap)().map.info.width > 0
    finally:
        poses.unregister()
        truth.unregister()
        odom.unregister()
        ros.stop(proc)
