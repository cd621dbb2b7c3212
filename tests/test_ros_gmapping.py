"""Drop-in for a GMapping launch file: turtlebot_navigation's includes/gmapping/gmapping.launch.xml with our node in
place of slam_gmapping (same node name, all its 32 <param>s with their values, plus `inverted_laser: true`), over
the Kinect YAML.

The node must start, log the GMapping parameters that have no meaning for it once, map the simulated office
with the names it maps (delta, xmin..., maxUrange, linearUpdate...) and latch ~entropy as GMapping does. Unknown
keys in our own namespaces stay fatal.
"""

import math

import pytest

from conftest import bag_odometry, read_tum
from ekf_rgbd_slam.config import GMAPPING_IGNORED

rospy = pytest.importorskip("rospy")
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402

NODE = "/slam_gmapping"
# turtlebot_navigation (turtlebot_apps, indigo/kinetic) includes/gmapping/gmapping.launch.xml, values as shipped.
TURTLEBOT_GMAPPING = [
    ("base_frame", "base_footprint"),
    ("odom_frame", "odom"),
    ("map_update_interval", "5.0"),
    ("maxUrange", "6.0"),
    ("maxRange", "8.0"),
    ("sigma", "0.05"),
    ("kernelSize", "1"),
    ("lstep", "0.05"),
    ("astep", "0.05"),
    ("iterations", "5"),
    ("lsigma", "0.075"),
    ("ogain", "3.0"),
    ("lskip", "0"),
    ("minimumScore", "200"),
    ("srr", "0.01"),
    ("srt", "0.02"),
    ("str", "0.01"),
    ("stt", "0.02"),
    ("linearUpdate", "0.5"),
    ("angularUpdate", "0.436"),
    ("temporalUpdate", "-1.0"),
    ("resampleThreshold", "0.5"),
    ("particles", "80"),
    ("xmin", "-1.0"),
    ("ymin", "-1.0"),
    ("xmax", "1.0"),
    ("ymax", "1.0"),
    ("delta", "0.05"),
    ("llsamplerange", "0.01"),
    ("llsamplestep", "0.01"),
    ("lasamplerange", "0.005"),
    ("lasamplestep", "0.005"),
]
RATE = 3.0
# Final pose vs ground truth, with the bag's odometry at the same stamp. Measured: 0.045 m, odometry alone 0.133 m
# (the test accepted 0.5 m before). Tolerance ~2.2x measured, 0.75x the odometry's.
MAX_FINAL_POSITION_ERROR = 0.1  # [m]
MIN_ODOMETRY_ERROR = 0.1  # [m] the bag's odometry drifts at least this
MAX_FRACTION_OF_ODOMETRY = 0.6  # SLAM's error / odometry's (measured 0.34)


def gmapping_launch(path, params, name="slam_gmapping"):
    """The GMapping include with our node, and the sensor's YAML loaded first (as includes/gmapping.launch.xml
    does): the <param>s then override it, as they would GMapping's defaults."""
    lines = [
        '<launch>',
        '  <node pkg="ekf_rgbd_slam" type="ekf_rgbd_slam_node" name="%s" output="screen">' % name,
        '    <rosparam command="load" file="$(find ekf_rgbd_slam)/config/kinect.yaml"/>',
    ]
    lines += ['    <param name="%s" value="%s"/>' % kv for kv in params]
    lines += ['    <remap from="scan" to="scan"/>', '  </node>', '</launch>']
    path.write_text("\n".join(lines) + "\n")
    return str(path)


@pytest.fixture(scope="module")
def gmapping_run(ros, office_bag, tmp_path_factory):
    bag, tum = office_bag
    folder = tmp_path_factory.mktemp("gmapping")
    params = TURTLEBOT_GMAPPING + [("inverted_laser", "true")]
    assert len(params) == 33
    with ros.run(
        lambda: ros.spawn(["roslaunch", "--wait", gmapping_launch(folder / "gmapping.launch", params)], "gmapping"),
        poses=(NODE + "/pose", PoseWithCovarianceStamped),
        maps=("/map", OccupancyGrid),
    ) as run:
        run.bag = bag
        run.ground_truth = read_tum(tum)
        ros.wait_slam_ready(NODE)
        player = ros.play(bag, "-r", str(RATE), name="gmapping_play")
        wait_for(lambda: player.poll() is not None, 120.0, what="rosbag play")
        wait_for(lambda: len(run.maps) > 0, 10.0, what="a map")
        run.alive = ros.node_alive(NODE)
        # Subscribed after the last scan: only a latched topic still delivers.
        late = ros.collect(NODE + "/entropy", Float64)
        try:
            wait_for(lambda: len(late) > 0, 10.0, what="the latched ~entropy")
            run.late_entropy = late.messages[0].data
        finally:
            late.unregister()
    return run


def test_turtlebot_gmapping_parameters_accepted_and_ignored_ones_logged_once(gmapping_run):
    assert gmapping_run.alive, gmapping_run.log[-3000:]
    lines = [line for line in gmapping_run.log.splitlines() if "GMapping parameters ignored" in line]
    assert len(lines) == 1, gmapping_run.log[-3000:]
    ignored = {name for name, _ in TURTLEBOT_GMAPPING + [("inverted_laser", "true")] if name in GMAPPING_IGNORED}
    assert len(ignored) == 20
    listed = set(lines[0].split("): ", 1)[1].replace(",", " ").split())
    assert listed == ignored


def test_mapped_parameters_take_effect(gmapping_run):
    last = gmapping_run.maps.messages[-1]
    assert last.header.frame_id == "map" and last.info.resolution == pytest.approx(0.05)
    # xmin..ymax = +-1 m to start with: the grid grew to hold the office (about 10 m x 8 m explored).
    assert last.info.width * last.info.resolution > 6.0 and last.info.height * last.info.resolution > 4.0
    # map_update_interval 5 s: maps at least that far apart in bag time (60 s at 3x: 8 to 13 maps).
    stamps = [m.header.stamp.to_sec() for m in gmapping_run.maps.messages]
    assert min(b - a for a, b in zip(stamps, stamps[1:])) >= 5.0 - 1e-6


def test_maps_the_office_under_the_gmapping_name(gmapping_run):
    """The final pose beats the bag's odometry at the same stamp (odom = map = the start pose here)."""
    final = gmapping_run.poses.messages[-1]
    t = final.header.stamp.to_sec()
    truth = gmapping_run.ground_truth[abs(gmapping_run.ground_truth[:, 0] - t).argmin()]
    stamps, odometry = bag_odometry(gmapping_run.bag)
    odom = odometry[abs(stamps - t).argmin()]
    p = final.pose.pose
    error = math.hypot(p.position.x - truth[1], p.position.y - truth[2])
    odom_error = math.hypot(odom[0] - truth[1], odom[1] - truth[2])
    print("gmapping drop-in final pose error %.3f m, odometry alone %.3f m" % (error, odom_error))
    assert odom_error > MIN_ODOMETRY_ERROR
    assert error < MAX_FINAL_POSITION_ERROR and error < MAX_FRACTION_OF_ODOMETRY * odom_error


def test_entropy_is_latched(gmapping_run):
    assert math.isfinite(gmapping_run.late_entropy)


@pytest.mark.parametrize(
    "param",
    [("no_such_param", "1"), ("ekf/no_such_ekf_param", "1"), ("grid/no_such_grid_param", "1")],
    ids=lambda p: p[0],
)
def test_unknown_keys_of_ours_stay_fatal(ros, tmp_path, param):
    # Its own node name: parameters left on the session's master by another run must not mix in.
    launch = gmapping_launch(
        tmp_path / "bad.launch", TURTLEBOT_GMAPPING + [param], name="slam_gmapping_" + param[0].replace("/", "_")
    )
    proc = ros.spawn(["roslaunch", "--wait", launch], "gmapping_bad")
    try:
        wait_for(
            lambda: "process has died" in ros.log(proc) or "exit code" in ros.log(proc),
            60.0,
            what="the node to refuse %s" % param[0],
        )
        log = ros.log(proc)
    finally:
        ros.stop(proc)
    assert "bad parameter" in log and param[0].replace("/", ".") in log, log[-3000:]
