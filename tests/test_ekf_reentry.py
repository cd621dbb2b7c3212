"""EkfConfig.window_reentry_check: a dormant feature does not re-enter the filter while the wall beside it (a
distinct parallel landmark) lies within its gate, so that a drifted pose cannot re-identify it with the wrong
wall; the same wall in two segments, a wall without a parallel neighbour and a well-localised robot re-enter as
before."""

import numpy as np

from test_ekf_window import observe_segments, window_config

CORRIDOR = [  # a 3 m wide corridor (y = 0 and y = 3) closed by an end wall (x = 8)
    (np.array([0.0, 0.0]), np.array([8.0, 0.0])),
    (np.array([0.0, 3.0]), np.array([8.0, 3.0])),
    (np.array([8.0, 0.0]), np.array([8.0, 3.0])),
]
SPLIT_WALL = [  # one wall seen as two segments 0.2 m apart (a pillar, a doubled feature)
    (np.array([0.0, 0.0]), np.array([4.0, 0.0])),
    (np.array([5.0, 0.2]), np.array([9.0, 0.2])),
]
START = np.array([4.0, 1.5, 0.0])


def map_then_leave(walls, check, rng, growth=0.0):
    """Maps `walls` from START, travels 60 m away until they are dormant, comes back: the filter and the ids."""
    from slam_core.ekf import EkfSlam

    slam = EkfSlam(window_config(window_reentry_check=check, window_reentry_growth=growth), initial_pose=START)
    for _ in range(3):
        res = slam.observe(observe_segments(walls, START, rng))
    assert sorted(res.matched_lines.tolist()) == list(range(len(walls)))
    ids = res.matched_feature_ids[np.argsort(res.matched_lines)]  # wall k's landmark
    slam.predict([60.0, 0.0, 0.0])
    for _ in range(4):
        slam.observe(observe_segments([], START, rng))
    np.testing.assert_array_equal(slam.dormant_ids(), np.sort(ids))
    slam.predict([-60.0, 0.0, 0.0])
    return slam, ids


def test_a_drifted_robot_does_not_reidentify_a_corridor_wall_with_the_one_beside_it():
    sigma = 1.9  # [m] across the corridor, as after ~370 m of odometry on the campus route
    believed = START + np.array([0.0, 3.0, 0.0])  # the pose drifted one corridor width
    cov = np.diag([sigma**2, sigma**2, 1e-6])
    matched = {}
    for check in (False, True):
        rng = np.random.default_rng(5)
        slam, ids = map_then_leave(CORRIDOR, check, rng)
        slam.set_pose(believed, cov)
        res = slam.observe(observe_segments(CORRIDOR, START, rng))  # seen from the true pose
        matched[check] = dict(zip(res.matched_lines.tolist(), res.matched_feature_ids.tolist()))
        if check:
            # Both side walls stay dormant (gate half-width 2.45 x 1.9 m > 1.5 m, half the corridor); the end wall
            # has no parallel neighbour and comes back.
            assert res.num_reactivated == 1
            assert set(slam.dormant_ids().tolist()) == {int(ids[0]), int(ids[1])}
            assert slam.num_reentries_held == 2  # counted (metrics.json ekf_reentries_held)
        else:
            assert slam.num_reentries_held == 0
    # Without the check the wall at y = 0 is re-identified as the one at y = 3 (the mechanism is real) ...
    assert matched[False].get(0) == int(ids[1])
    # ... with it no side wall is matched to a side-wall landmark, right or wrong, and the end wall is matched.
    assert matched[True] == {2: int(ids[2])}


def test_a_well_localised_robot_and_a_split_wall_re_enter():
    # Localised (sigma 5 cm: gate half-width 0.12 m << 1.5 m): the corridor comes back and is matched correctly.
    rng = np.random.default_rng(6)
    slam, ids = map_then_leave(CORRIDOR, True, rng)
    slam.set_pose(START, np.diag([0.05**2, 0.05**2, 1e-6]))
    res = slam.observe(observe_segments(CORRIDOR, START, rng))
    assert res.num_reactivated == 3 and slam.num_reentries_held == 0
    assert dict(zip(res.matched_lines.tolist(), res.matched_feature_ids.tolist())) == {k: int(ids[k]) for k in range(3)}
    # Two segments of one wall 0.2 m apart (< window_reentry_min_separation) are not distinct walls: even with a
    # large pose uncertainty both re-enter.
    rng = np.random.default_rng(7)
    slam, ids = map_then_leave(SPLIT_WALL, True, rng)
    slam.set_pose(START, np.diag([1.9**2, 1.9**2, 1e-6]))
    res = slam.observe(observe_segments([], START, rng))
    assert res.num_reactivated == 2 and slam.num_dormant == 0


def test_the_gate_widens_with_the_distance_travelled_since_the_wall_left():
    # An overconfident filter (sigma 0.5 m: gate half-width 1.22 m < 1.5 m) drifted 2 m across the corridor after
    # a 60 m trip since the walls left (the campus route's wrong re-identification at 367 m of path: 2.0 m of drift, a gate narrower
    # than half the 3 m corridor). The wall at y = 0, seen at y = 2 in the map, is 1 m from the landmark of the
    # wall at y = 3 and 2 m from its own: without the growth the check lets both side walls in, the wrong one wins.
    believed = START + np.array([0.0, 2.0, 0.0])
    cov = np.diag([0.5**2, 0.5**2, 1e-6])
    matched, held = {}, {}
    for growth in (0.0, 0.02):
        rng = np.random.default_rng(8)
        slam, ids = map_then_leave(CORRIDOR, True, rng, growth=growth)
        slam.set_pose(believed, cov)
        res = slam.observe(observe_segments(CORRIDOR, START, rng))
        matched[growth] = dict(zip(res.matched_lines.tolist(), res.matched_feature_ids.tolist()))
        held[growth] = slam.num_reentries_held
    assert held[0.0] == 0 and matched[0.0].get(0) == int(ids[1])  # the wrong re-identification
    # 0.02 m/m x 60 m: 1.2 m of drift added along the normal, half-width 3.2 m > 1.5 m: the side walls are held,
    # the end wall (no parallel neighbour) re-enters and is matched.
    assert held[0.02] == 2 and matched[0.02] == {2: int(ids[2])}
    # The price: after the 60 m trip a well-localised robot's side walls are held too (the back end's verified
    # closure joins them to the walls mapped afresh); the end wall comes back.
    rng = np.random.default_rng(9)
    slam, ids = map_then_leave(CORRIDOR, True, rng, growth=0.02)
    slam.set_pose(START, np.diag([0.05**2, 0.05**2, 1e-6]))
    res = slam.observe(observe_segments(CORRIDOR, START, rng))
    assert res.num_reactivated == 1 and slam.num_reentries_held == 2
    # ... while with the growth off it re-enters all three walls (test_a_well_localised_robot_and_a_split_wall_re_enter).
