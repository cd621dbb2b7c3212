"""Issue 13's simulator loop end to end through the real node on a roscore: the world `loop_short` (a 68 m corridor
ring whose carpeted north corridor makes the odometry over-read by 14 %: 3.4 m of drift at closure, outside the
filter's gate) with the LDS scan and lds.yaml, played through bag.launch. Only the back end can close this loop: the
filter alone and odometry map the start corridor a second time (asserted on the same bag with the offline runner).
Through the node, /map after the closure must match the world's true walls (no doubled walls), differ from the
pre-closure map, and map->odom must jump once, by the closure's correction, and agree with the ground truth after it.
"""

import math

import numpy as np
import pytest

from conftest import bag_odometry, read_tum, record_sim_bag
from test_ros_node import with_stationary_tail

rospy = pytest.importorskip("rospy")
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from ekf_rgbd_slam import map_scoring, offline  # noqa: E402
from ekf_rgbd_slam.config import config_dir, load_config  # noqa: E402
from ekf_rgbd_slam.rosprocess import wait_for  # noqa: E402
from ekf_rgbd_slam.sim.world import load_world  # noqa: E402

RATE = 6.0  # playback speed (the bag holds 203 s: ~35 s of playback)
TAIL = 6.0  # [s] stationary tail: > map_update_interval (5 s), so a map after the closure is published
# Measured (offline runner, this bag, lds.yaml, 10 cm walls; maps aligned by trajectory as bench_backend does): back
# end optimized ATE 0.021 m; filter alone 0.168 m mean distance of occupied cells to the walls, 13.9 % ghost cells
# (> 0.25 m from any wall), ATE 0.914 m; odometry ATE 1.635 m. Through the node at 6x: one jump of 2.08 m; /map before
# the closure 11.2 % ghosts (0.145 m mean), after it 0.0 % (0.026 m).
MAX_GHOST_FRACTION = 0.03  # after the closure
MAX_MEAN_DISTANCE = 0.10  # [m] after the closure
MIN_GHOST_FRACTION_WITHOUT_CLOSURE = 0.10  # the filter alone, its map in the ground-truth frame (measured 13.9 %)
MIN_GHOST_FRACTION_BEFORE = 0.08  # the node's last map before the closure (measured 11.2 %)
MIN_ODOMETRY_ATE = 1.0  # [m] the bag's odometry is this far off (else the world proves nothing)
MIN_FILTER_ATE = 0.6  # [m] ... and the filter alone (measured 0.914 m)
JUMP = 1.0  # [m] a change of map->odom between consecutive transforms counted as a jump
MAX_POSE_ERROR_AFTER = 0.3  # [m] map->odom (+) odometry against the ground truth after the jump


@pytest.fixture(scope="module")
def loop_bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp("loop_short")
    bag = record_sim_bag(
        folder / "loop_short.bag",
        "--world",
        "loop_short",
        "--sensor",
        "lds",
        "--seed",
        "0",
        "--tum",
        str(folder / "loop_short.tum"),
    )
    return bag, folder


def walls():
    return map_scoring.world_reference(load_world("loop_short"), 0.05).walls


def grid_points(msg):
    """Centres [m] of the occupied cells of an OccupancyGrid (map frame, origin without rotation)."""
    data = np.asarray(msg.data, dtype=np.int16).reshape(msg.info.height, msg.info.width)
    j, i = np.nonzero(data == 100)
    res = msg.info.resolution
    return np.column_stack([msg.info.origin.position.x + (i + 0.5) * res, msg.info.origin.position.y + (j + 0.5) * res])


def map_to_odom(tf_messages):
    """(stamps [s], (N, 3) x, y, yaw) of every map -> odom transform received."""
    out = []
    for m in tf_messages:
        for t in m.transforms:
            if t.header.frame_id == "map" and t.child_frame_id == "odom":
                q = t.transform.rotation
                yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
                out.append((t.header.stamp.to_sec(), t.transform.translation.x, t.transform.translation.y, yaw))
    out.sort()
    a = np.array(out)
    return a[:, 0], a[:, 1:]


def test_only_the_back_end_closes_the_loop(loop_bag, tmp_path):
    """The same bag offline: the filter alone maps the start corridor twice, odometry is far off."""
    bag, folder = loop_bag
    config, _ = load_config({"backend": {"enabled": False}}, "%s/lds.yaml" % config_dir())
    result = offline.run_bag(
        str(bag), config, str(tmp_path / "filter"), ground_truth_topic="/ground_truth", progress=False
    )
    points, _ = map_scoring.map_occupied_points(str(tmp_path / "filter" / "map.yaml"))
    score = map_scoring.score_points(points, walls())
    print(
        "filter alone: ghosts %.1f %%, mean %.3f m, ATE %.3f m, odometry ATE %.3f m"
        % (
            100 * score.ghost_fraction,
            score.mean,
            result["metrics"]["ate_rmse_estimate"],
            result["metrics"]["ate_rmse_odometry"],
        )
    )
    assert score.ghost_fraction > MIN_GHOST_FRACTION_WITHOUT_CLOSURE
    assert result["metrics"]["ate_rmse_odometry"] > MIN_ODOMETRY_ATE
    assert result["metrics"]["ate_rmse_estimate"] > MIN_FILTER_ATE


def test_node_closes_the_loop_on_map_and_tf(ros, loop_bag):
    bag, folder = loop_bag
    tail_bag, end_stamp = with_stationary_tail(bag, folder / "loop_short_tail.bag", TAIL)
    with ros.run(
        lambda: ros.bag_launch(
            tail_bag, RATE, "config:=%s/lds.yaml" % config_dir(), "base_frame:=base_footprint", name="loop_bag_launch"
        ),
        maps=("/map", OccupancyGrid),
        tf=("/tf", TFMessage),
    ) as run:
        ros.wait_slam_ready()
        ros.unpause()
        wait_for(
            lambda: run.maps.messages and run.maps.messages[-1].header.stamp.to_sec() > end_stamp - TAIL,
            40.0 + 2.0 * (end_stamp - read_tum(folder / "loop_short.tum")[0, 0]) / RATE,
            what="a map from the stationary tail",
        )
    stamps, m2o = map_to_odom(run.tf.messages)
    step = np.hypot(*np.diff(m2o[:, :2], axis=0).T)
    jumps = np.nonzero(step > JUMP)[0]
    print("map->odom: %d transforms, jumps %s m at %s s" % (len(stamps), step[jumps].round(2), stamps[jumps + 1]))
    assert len(jumps) == 1, "map->odom should jump once (the closure), jumped at %s" % stamps[jumps + 1]
    closure = stamps[jumps[0] + 1]
    # Consistently: after the jump, map->odom composed with the odometry is the ground truth (the map frame is the
    # ground truth's), and it does not move back.
    after = m2o[jumps[0] + 1 :]
    assert np.max(np.hypot(*(after[:, :2] - after[-1, :2]).T)) < JUMP
    odom_t, odom = bag_odometry(bag)
    truth = read_tum(folder / "loop_short.tum")
    errors = []
    for t, (x, y, th) in zip(stamps[jumps[0] + 1 :], after):
        i, k = np.argmin(abs(odom_t - t)), np.argmin(abs(truth[:, 0] - t))
        ox, oy = odom[i, 0], odom[i, 1]
        px, py = x + math.cos(th) * ox - math.sin(th) * oy, y + math.sin(th) * ox + math.cos(th) * oy
        errors.append(math.hypot(px - truth[k, 1], py - truth[k, 2]))
    print("pose after the closure vs ground truth: max %.3f m over %d transforms" % (max(errors), len(errors)))
    assert max(errors) < MAX_POSE_ERROR_AFTER
    reference = walls()
    maps = run.maps.messages
    before = [m for m in maps if m.header.stamp.to_sec() < closure]
    assert before, "no /map before the closure"
    final = maps[-1]
    s_before = map_scoring.score_points(grid_points(before[-1]), reference)
    s_after = map_scoring.score_points(grid_points(final), reference)
    print(
        "/map before the closure: ghosts %.1f %%, mean %.3f m; after: ghosts %.1f %%, mean %.3f m"
        % (100 * s_before.ghost_fraction, s_before.mean, 100 * s_after.ghost_fraction, s_after.mean)
    )
    assert s_after.ghost_fraction <= MAX_GHOST_FRACTION
    assert s_after.mean <= MAX_MEAN_DISTANCE
    assert s_before.ghost_fraction > MIN_GHOST_FRACTION_BEFORE
    # The map after the closure is not the pre-closure one with more cells: it was rendered again.
    occupied = lambda m: set(map(tuple, np.round(grid_points(m) / m.info.resolution).astype(int)))  # noqa: E731
    lost = occupied(before[-1]) - occupied(final)
    assert len(lost) > 0.1 * len(occupied(before[-1]))
