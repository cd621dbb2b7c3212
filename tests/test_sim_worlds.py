"""The loop and campus worlds: geometry, routes in free space, ground truth, floor odometry errors, and the loop
world's drift at closure beyond the filter's gate (no ROS)."""

import dataclasses
import math
import os

import numpy as np
import pytest
from scipy.stats import chi2
from slam_core.geometry import between

from ekf_rgbd_slam.config import config_dir, load_config
from ekf_rgbd_slam.sim import (
    FloorConfig,
    SimConfig,
    Simulator,
    World,
    WorldConfig,
    load_sim_config,
    load_world,
    route_length,
)
from ekf_rgbd_slam.sim.recorder import record_bag
from ekf_rgbd_slam.sim.route import closed_route


def route_cycles(waypoints):
    """Lengths [m] of the loops of a closed route, by loop erasure: whenever the route comes back to a waypoint
    still on the path, the cycle since that visit is cut out."""
    path, lengths, cycles = [], [0.0], []
    for p in map(tuple, closed_route(waypoints, 1)):
        if p in path:
            i = path.index(p)
            cycles.append(lengths[-1] + math.dist(path[-1], p) - lengths[i])
            del path[i + 1 :], lengths[i + 1 :]
            continue
        if path:
            lengths.append(lengths[-1] + math.dist(path[-1], p))
        path.append(p)
    return cycles


def all_outlines(world):
    """Walls and every obstacle outline, at any height (the robot's body must clear tables too)."""
    return np.vstack([world.segments, world.prisms.segments()])


@pytest.mark.parametrize("name", ["loop", "loop_short", "campus"])
def test_route_stays_in_free_space(name):
    world = load_world(name)
    pts = closed_route(world.route, 1)
    # the polyline sampled every 5 cm: a wall crossing would come within 2.5 cm of a sample
    samples = np.vstack(
        [
            a + np.linspace(0.0, 1.0, max(2, int(math.dist(a, b) / 0.05)))[:, None] * (b - a)
            for a, b in zip(pts[:-1], pts[1:])
        ]
    )
    outlines = all_outlines(world)
    clearance = np.concatenate(
        [world.distance_to_walls(chunk, outlines) for chunk in np.array_split(samples, max(1, len(samples) // 500))]
    )
    assert clearance.min() > SimConfig().robot.radius + 0.2
    assert np.allclose(world.route[0], world.start[:2])


def test_loop_world_has_a_loop_of_150_m():
    world = load_world("loop")
    assert route_cycles(world.route) == pytest.approx([160.0, 24.0])  # the ring, then out along it and back
    assert route_length(world.route) == pytest.approx(184.0)


def test_loop_short_world_is_the_loop_world_at_a_tests_size():
    """The ROS-level loop-closure test's world (tests/test_ros_loop_closure.py): a 68 m ring, then 5 m out along
    the start corridor and back."""
    world = load_world("loop_short")
    assert route_cycles(world.route) == pytest.approx([68.0, 10.0])
    assert route_length(world.route) == pytest.approx(78.0)


def test_campus_route_has_three_loops_of_300_m():
    world = load_world("campus")
    assert route_length(world.route) >= 1500.0
    cycles = route_cycles(world.route)
    assert sum(c >= 300.0 for c in cycles) >= 3, cycles
    assert sum(cycles) == pytest.approx(route_length(world.route), abs=5.0)  # every metre belongs to a loop
    xy = world.segments.reshape(-1, 2)
    assert np.ptp(xy[:, 0]) > 200.0 and np.ptp(xy[:, 1]) > 140.0


def test_route_cycles_of_a_figure_eight():
    square = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
    assert route_cycles(square) == pytest.approx([40.0])
    eight = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0), (0.0, 0.0), (-10.0, 0.0), (-10.0, -10.0), (0.0, -10.0)]
    assert route_cycles(eight) == pytest.approx([40.0, 40.0])


def fast_sim_config(world, **kw):
    """sim_lds with a slow sensor: the scans do not matter here, the motion and odometry do."""
    cfg = load_sim_config("lds")
    return dataclasses.replace(cfg, world=world, sensor=dataclasses.replace(cfg.sensor, rate=0.5), **kw)


def closure_drift(config, world=None, min_distance=100.0):
    """Run the route to the first return to the start after 100 m. Returns (distance travelled [m], odometry pose
    error at closure (x, y, theta) in the map frame, along-track drift (2,) [m]): the sum over steps of the
    odometry's excess distance along the true heading, i.e. the drift a filter whose walls fix heading and
    cross-track position still has in corridors that show only their long walls."""
    sim = Simulator(config, world)
    distance, along, last = 0.0, np.zeros(2), None
    for frame in sim.run():
        if last is not None:
            distance += math.dist(frame.true_pose[:2], last.true_pose[:2])
            excess = (frame.odom_twist[0] - frame.true_twist[0]) * config.dt
            along += excess * np.array([math.cos(last.true_pose[2]), math.sin(last.true_pose[2])])
        last = frame
        if distance > min_distance and math.hypot(*frame.ground_truth[:2]) < 0.3:
            return distance, np.array(between(frame.ground_truth, frame.odom_pose)), along
    raise AssertionError("the route never came back to the start")


# (world, loop length [m], least along-corridor drift at closure [m]: the carpet's over-read of its corridor)
DRIFT_CASES = [("loop", 160.0, 4.5), ("loop_short", 68.0, 3.0)]  # measured 5.21, 3.37 m


@pytest.mark.parametrize("name, length, min_drift", DRIFT_CASES)
def test_loop_drift_at_closure_exceeds_the_filter_gate(name, length, min_drift):
    """The filter can re-identify the walls of the start only if the along-corridor drift lies within its
    new-feature gate (chi^2, 2 dof, new_feature_confidence) for a pose variance of at most motion_k_d * distance
    (dead reckoning over the whole loop, the most the filter's own motion model allows). The carpet makes the
    drift exceed that; the same run without the carpet stays inside it."""
    ekf = load_config(yaml_path=os.path.join(config_dir(), "lds.yaml"))[0].ekf
    gate = chi2.ppf(ekf.new_feature_confidence, 2)
    config = fast_sim_config(name, seed=0)
    distance, _, along = closure_drift(config, min_distance=0.6 * length)
    assert length - 5.0 < distance < length + 5.0
    d2 = float(along @ along) / (ekf.motion_k_d * distance)
    print("%s: along-corridor drift %.2f m, d2 %.1f (gate %.1f)" % (name, np.linalg.norm(along), d2, gate))
    # loop: 10 % of the 52 m north corridor, loop_short: 14 % of its 24 m one, plus the wheels' own scale errors
    assert np.linalg.norm(along) > min_drift
    assert d2 > gate
    world = load_world(name)
    plain = World(dataclasses.replace(world.config, floors=()))
    _, _, along_plain = closure_drift(config, plain, min_distance=0.6 * length)
    assert float(along_plain @ along_plain) / (ekf.motion_k_d * distance) < gate


def test_same_seed_same_run_and_ground_truth_in_the_start_frame():
    config = fast_sim_config("loop", seed=3, duration=20.0)
    runs = [[(f.odom_pose, f.ground_truth, f.true_pose) for f in Simulator(config).run()] for _ in range(2)]
    assert runs[0] == runs[1]
    other = [f.odom_pose for f in Simulator(dataclasses.replace(config, seed=4)).run()]
    assert other != [r[0] for r in runs[0]]
    start = load_world("loop").start
    assert runs[0][0][1] == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    for _, gt, true_pose in runs[0]:
        np.testing.assert_allclose(between(start, true_pose), gt, atol=1e-12)
    assert runs[0][-1][1][0] > 5.0  # driven east along the first corridor


def test_floor_scales_the_odometry_only_where_it_lies():
    walls = (((-5.0, -5.0), (50.0, -5.0), (50.0, 5.0), (-5.0, 5.0), (-5.0, -5.0)),)
    base = WorldConfig(name="strip", walls=walls, route=((0.0, 0.0), (20.0, 0.0)))
    config = fast_sim_config(
        "strip",
        duration=30.0,
        odometry_noise=dataclasses.replace(
            SimConfig().odometry_noise, slip_sigma=0.0, left_scale_error=0.0, right_scale_error=0.0
        ),
    )

    def odometry(floors):
        return np.array([f.odom_pose for f in Simulator(config, World(dataclasses.replace(base, floors=floors))).run()])

    plain = odometry(())
    np.testing.assert_array_equal(odometry((FloorConfig(box=(30.0, -1.0, 40.0, 1.0), scale_error=0.1),)), plain)
    carpet = odometry((FloorConfig(box=(-1.0, -1.0, 40.0, 1.0), scale_error=0.1),))
    moved = plain[-1, 0] - plain[0, 0]
    assert moved > 10.0
    assert carpet[-1, 0] - carpet[0, 0] == pytest.approx(1.1 * moved, rel=1e-6)
    with pytest.raises(ValueError):
        FloorConfig(box=(0.0, 0.0, -1.0, 1.0), scale_error=0.1)


def test_campus_records(tmp_path):
    config = dataclasses.replace(load_sim_config("lds"), world="campus", duration=5.0)
    summary = record_bag(config, str(tmp_path / "campus.bag"), str(tmp_path / "campus.tum"))
    assert summary.counts["/scan"] == 26 and summary.distance > 1.0
    assert len((tmp_path / "campus.tum").read_text().splitlines()) == summary.counts["/ground_truth"]
