"""rviz with the shipped config under Xvfb (software GL) against the office bag: no errors, and the map is drawn.

The screenshot is kept as output/test/rviz_office.png. Pixel classes come from rviz's `map` colour scheme drawn at
the config's alpha 0.8 over its background (48, 48, 48): free 0 -> white, occupied 100 -> black, unknown -1 ->
(112, 137, 134), each blended 80/20 with the background.
"""

import math
import re

import numpy as np
import pytest

from conftest import REPO

rospy = pytest.importorskip("rospy")
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from ekf_rgbd_slam.rosprocess import Xvfb, wait_for  # noqa: E402

RVIZ_CONFIG = REPO / "src" / "ekf_rgbd_slam" / "rviz" / "ekf_rgbd_slam.rviz"
SCREENSHOT = REPO / "output" / "test" / "rviz_office.png"
BACKGROUND = np.array([48, 48, 48])
ALPHA = 0.8
COLOURS = {  # rviz Map display, `map` scheme
    "free": np.array([255, 255, 255]),
    "occupied": np.array([0, 0, 0]),
    "unknown": np.array([112, 137, 134]),
}


def blended(colour):
    return ALPHA * colour + (1.0 - ALPHA) * BACKGROUND


def classify(rgb, tolerance=12.0):
    """Fraction of pixels within `tolerance` (per channel) of each blended map colour, and of the background."""
    pixels = rgb.reshape(-1, 3).astype(float)
    share = {}
    for name, colour in list(COLOURS.items()) + [("background", None)]:
        target = BACKGROUND if colour is None else blended(colour)
        share[name] = float(np.mean(np.all(np.abs(pixels - target) <= tolerance, axis=1)))
    return share


def test_rviz_follows_a_slam_node_named_slam_gmapping(ros):
    """slam_launch's rviz include under node_name:=slam_gmapping (GMapping's launch files name the node so): rviz
    subscribes to that node's pose, path and markers. Runs before rviz_run (one /rviz at a time)."""
    env = dict(ros.master.env)
    xvfb = Xvfb(env)
    include = REPO / "src" / "slam_launch" / "launch" / "includes" / "rviz.launch.xml"
    rviz = ros.spawn(["roslaunch", "--wait", str(include), "node_name:=slam_gmapping"], "rviz_gmapping", env=env)
    try:
        for topic in ("/slam_gmapping/pose", "/slam_gmapping/path", "/slam_gmapping/markers"):
            wait_for(lambda: "/rviz" in ros.subscribers(topic), 90.0, what="rviz subscribed to " + topic)
        assert not [
            t
            for t in ("/ekf_rgbd_slam/pose", "/ekf_rgbd_slam/path", "/ekf_rgbd_slam/markers")
            if "/rviz" in ros.subscribers(t)
        ]
    finally:
        ros.master.stop(rviz)
        wait_for(lambda: not ros.node_alive("/rviz"), 20.0, what="rviz to stop")
        xvfb.close()


@pytest.fixture(scope="module")
def rviz_run(ros, office_bag):
    bag, _tum = office_bag
    env = dict(ros.master.env)
    xvfb = Xvfb(env)
    poses = ros.collect("/ekf_rgbd_slam/pose", PoseWithCovarianceStamped)
    markers = ros.collect("/ekf_rgbd_slam/markers", MarkerArray)
    launch = ros.bag_launch(bag, 3, name="rviz_bag_launch")
    rviz = ros.spawn(["rosrun", "rviz", "rviz", "-d", str(RVIZ_CONFIG)], "rviz", env=env)
    try:
        ros.wait_slam_ready()
        wait_for(
            lambda: any(n.startswith("/rviz") for n in ros.subscribers("/map")), 90.0, what="rviz subscribed to /map"
        )
        ros.unpause()
        wait_for(
            lambda: poses.messages and poses.messages[-1].header.stamp.to_sec() > 159.0,
            150.0,
            what="the end of the bag",
        )
        wait_for(
            lambda: any(n.startswith("/rviz") for n in ros.subscribers("/ekf_rgbd_slam/markers")),
            10.0,
            what="rviz subscribed to the markers",
        )
        import time

        time.sleep(3.0)  # let rviz draw the last map (a render loop at 30 Hz; no message to wait for)
        assert rviz.poll() is None, ros.log(rviz)
        SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        xvfb.screenshot(str(SCREENSHOT), env)
        yield {"log": ros.log(rviz), "screenshot": SCREENSHOT, "markers": markers.messages}
    finally:
        poses.unregister()
        markers.unregister()
        ros.master.stop(rviz)
        ros.stop(launch)
        xvfb.close()


def test_rviz_logs_no_errors(rviz_run):
    lines = rviz_run["log"].splitlines()
    errors = [
        line
        for i, line in enumerate(lines)
        if re.search(r"\[\s*ERROR\]", line)
        # Mesa's llvmpipe fails to link rviz's 8-bit palette shader (an rviz/Mesa issue, not our config);
        # the Map display then falls back to plain grey levels.
        and not (line.rstrip().endswith(".vert") and "GLSL link" in "".join(lines[i : i + 4]))
    ]
    assert errors == []
    # Nothing about our displays or topics failing either (rviz reports those as warnings with "Status").
    for topic in ("ekf_rgbd_slam/markers", "ekf_rgbd_slam/path", "ekf_rgbd_slam/pose", "/map", "/scan"):
        assert not [line for line in rviz_run["log"].splitlines() if topic in line and "rror" in line]


def test_screenshot_shows_the_map(rviz_run):
    import matplotlib.image

    rgb = (matplotlib.image.imread(str(rviz_run["screenshot"]))[..., :3] * 255.0).round()
    share = classify(rgb)
    print("screenshot pixel shares: %s" % ", ".join("%s %.3f" % kv for kv in sorted(share.items())))
    # The map (25 m x 20 m at 30 px/m) covers about a third of the 1280 x 960 window; most of it is unknown,
    # the driven part is free with walls drawn dark, and the background shows around it.
    assert 0.10 < share["unknown"] < 0.6
    assert share["free"] > 0.01
    assert 0.0005 < share["occupied"] < share["free"]
    assert share["background"] > 0.1


def test_markers_pass_rviz_checks(rviz_run):
    """rviz's own marker checks (marker_utils.cpp): normalized quaternions, positive scales, even LINE_LIST point
    counts, visible colours, known frames."""
    assert len(rviz_run["markers"]) > 10
    problems = set()
    for array in rviz_run["markers"][-20:]:
        for m in array.markers:
            q = m.pose.orientation
            if abs(math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2) - 1.0) > 1e-3:
                problems.add("%s: unnormalized quaternion" % m.ns)
            if m.type == Marker.LINE_LIST:
                if m.scale.x <= 0:
                    problems.add("%s: zero width" % m.ns)
                if len(m.points) % 2:
                    problems.add("%s: odd point count" % m.ns)
            elif min(m.scale.x, m.scale.y, m.scale.z) <= 0:
                problems.add("%s: zero scale" % m.ns)
            if not 0 < m.color.a <= 1:
                problems.add("%s: alpha %g" % (m.ns, m.color.a))
            if m.header.frame_id not in ("map", "base_footprint"):
                problems.add("%s: frame %r" % (m.ns, m.header.frame_id))
            if not all(math.isfinite(v) for p in m.points for v in (p.x, p.y, p.z)):
                problems.add("%s: non-finite point" % m.ns)
    assert sorted(problems) == []


def display_name_colours(rgb):
    """Pixels of the Displays panel's name column: rviz writes a display's name in red when its status is Error."""
    names = rgb[80:330, 40:165].reshape(-1, 3).astype(float)
    red = np.sum((names[:, 0] > 150) & (names[:, 1] < 90) & (names[:, 2] < 90))
    blue = np.sum((names[:, 2] > 150) & (names[:, 0] < 90))
    return red, blue


def test_no_display_in_error(rviz_run):
    import matplotlib.image

    rgb = (matplotlib.image.imread(str(rviz_run["screenshot"]))[..., :3] * 255.0).round()
    red, blue = display_name_colours(rgb)
    assert blue > 200  # the (blue) display names are there: the panel is visible
    assert red < 20


def test_rviz_config_has_no_absolute_paths():
    text = RVIZ_CONFIG.read_text()
    assert not re.search(r"(^|[\s:])/(home|work|tmp|root|opt|usr)/", text)
    assert str(REPO) not in text
