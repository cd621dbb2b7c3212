"""EKF line-SLAM behaviour: prediction, data association cases, bookkeeping (tentative, extents, pruning, merging),
bad input, long-run covariance health, save/load."""

import dataclasses
import json
import math

import numpy as np
import pytest

from slam_core import LineSet
from slam_core.ekf import EkfConfig, EkfSlam, ViewCone
from slam_core.geometry import wrap_angle

R_DEFAULT = np.diag([1e-4, 1e-4])  # [m^2], [rad^2]


def lines(rows, R=R_DEFAULT):
    """rows: (rho, alpha, [[x0, y0], [x1, y1]]) robot frame."""
    n = len(rows)
    return LineSet(
        np.array([r[0] for r in rows], float),
        np.array([r[1] for r in rows], float),
        np.array([R] * n, float).reshape(n, 2, 2),
        np.array([r[2] for r in rows], float).reshape(n, 2, 2),
        np.full(n, 50),
        np.zeros(n),
    )


def wall_x(rho, y0=-1.0, y1=1.0):
    """Wall x = rho ahead (alpha = 0) in the robot frame."""
    return (rho, 0.0, [[rho, y0], [rho, y1]])


def immediate(**kw):
    return EkfConfig(min_observations=1, **kw)


def assert_symmetric_psd(P):
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() >= -1e-12 * max(1.0, np.abs(P).max())


def test_standing_still_does_not_grow_pose_covariance():
    slam = EkfSlam(EkfConfig(initial_sigma_xy=0.1, initial_sigma_theta=0.05))
    slam.observe(lines([wall_x(2.0), (1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]])]))
    P0 = slam.covariance
    for _ in range(10000):
        slam.predict(np.zeros(3))
    np.testing.assert_array_equal(slam.covariance, P0)


def test_prediction_grows_with_distance_and_only_touches_robot_rows():
    slam = EkfSlam(immediate())
    slam.observe(lines([wall_x(2.0), (1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]])]))
    P0 = slam.covariance
    slam.predict([0.5, 0.0, 0.1])
    P1 = slam.covariance
    np.testing.assert_array_equal(P1[3:, 3:], P0[3:, 3:])
    assert P1[0, 0] > P0[0, 0] and P1[2, 2] > P0[2, 2]
    np.testing.assert_allclose(slam.pose, [0.5, 0.0, 0.1])


def test_features_tentative_until_min_observations_then_promoted():
    slam = EkfSlam(EkfConfig(min_observations=3))
    obs = lines([wall_x(2.0)])
    r1, r2 = slam.observe(obs), slam.observe(obs)
    assert (r1.num_new_tentative, slam.num_features, slam.num_tentative) == (1, 0, 1)
    assert r2.num_new_tentative == 0 and len(r2.promoted_ids) == 0
    r3 = slam.observe(obs)
    assert list(r3.promoted_ids) == [slam.features().ids[0]]
    assert (slam.num_features, slam.num_tentative) == (1, 0)
    r4 = slam.observe(obs)
    assert list(r4.matched_feature_ids) == list(r3.promoted_ids) and slam.num_matched_last == 1


def test_extents_grow_from_matched_segments_in_map_frame():
    slam = EkfSlam(immediate(), initial_pose=(1.0, 2.0, math.pi / 2))
    slam.observe(lines([wall_x(2.0, -1.0, 1.0)]))  # the wall y = 4, x in [0, 2]
    slam.observe(lines([wall_x(2.0, -3.0, 0.0)]))  # ... seen further to the right: x up to 4
    ext = slam.features().extents[0]
    np.testing.assert_allclose(sorted(ext[:, 0]), [0.0, 4.0], atol=1e-6)
    np.testing.assert_allclose(ext[:, 1], [4.0, 4.0], atol=1e-6)


def test_parallel_walls_30cm_apart_are_kept_apart():
    slam = EkfSlam(immediate())
    slam.observe(lines([wall_x(2.0), wall_x(2.3)]))
    assert slam.num_features == 2
    ids = slam.features().ids
    for k in range(20):
        slam.predict([0.05, 0.0, 0.0])
        d = 0.05 * (k + 1)
        res = slam.observe(lines([wall_x(2.3 - d + 0.005), wall_x(2.0 - d - 0.005)]))
        np.testing.assert_array_equal(res.matched_lines, [0, 1] if res.matched_lines[0] == 0 else [1, 0])
        assert dict(zip(res.matched_lines, res.matched_feature_ids)) == {0: ids[1], 1: ids[0]}
    assert slam.num_features == 2
    np.testing.assert_allclose(sorted(slam.features().rho), [2.0, 2.3], atol=0.01)


def test_two_observations_compete_for_one_feature_smallest_d2_wins():
    slam = EkfSlam(immediate())
    slam.observe(lines([wall_x(2.0)]))
    res = slam.observe(lines([wall_x(2.012), wall_x(2.004)]))
    assert list(res.matched_lines) == [1] and list(res.rejected_lines) == [0]
    assert slam.num_features == 1 and slam.num_tentative == 0


def test_corridor_seen_from_both_ends_keeps_one_feature_per_wall():
    slam = EkfSlam(immediate())
    corridor = [
        (1.0, math.pi / 2, [[0.0, 1.0], [8.0, 1.0]]),
        (1.0, -math.pi / 2, [[0.0, -1.0], [8.0, -1.0]]),
        (8.0, 0.0, [[8.0, -1.0], [8.0, 1.0]]),
    ]
    slam.observe(lines(corridor))
    ids = slam.features().ids.copy()
    for _ in range(7):
        slam.predict([1.0, 0.0, 0.0])
    slam.predict([0.0, 0.0, math.pi])  # at x = 7, looking back
    # Now the wall y = +1 is on the robot's right (alpha -pi/2), y = -1 on its left, the end wall x = 8 behind.
    back = [
        (1.0, -math.pi / 2, [[1.0, -1.0], [-7.0, -1.0]]),
        (1.0, math.pi / 2, [[1.0, 1.0], [-7.0, 1.0]]),
        (1.0, math.pi, [[-1.0, 1.0], [-1.0, -1.0]]),
    ]
    res = slam.observe(lines(back))
    assert dict(zip(res.matched_lines, res.matched_feature_ids)) == {0: ids[0], 1: ids[1], 2: ids[2]}
    assert slam.num_features == 3 and res.num_new_tentative == 0


def test_wall_after_a_180_degree_turn_is_the_same_feature():
    slam = EkfSlam(immediate())
    slam.observe(lines([wall_x(3.0)]))
    fid = slam.features().ids[0]
    slam.predict([0.0, 0.0, math.pi])
    res = slam.observe(lines([(3.0, math.pi, [[-3.0, 1.0], [-3.0, -1.0]])]))
    assert list(res.matched_feature_ids) == [fid] and slam.num_features == 1
    slam.predict([0.0, 0.0, math.pi])
    assert list(slam.observe(lines([wall_x(3.0)])).matched_feature_ids) == [fid]


@pytest.mark.parametrize("association", ["nearest_neighbour", "jcbb"])
def test_feature_at_alpha_near_pi_matches_from_both_sides_of_the_cut(association):
    slam = EkfSlam(immediate(association=association))
    slam.observe(lines([(2.0, math.pi - 0.002, [[-2.0, 1.0], [-2.0, -1.0]])]))
    for k in range(10):
        a = math.pi - 0.002 if k % 2 else -math.pi + 0.002
        res = slam.observe(lines([(2.0, a, [[-2.0, 1.0], [-2.0, -1.0]])]))
        assert len(res.matched_lines) == 1 and res.mahalanobis_sq[0] < 1.0
    f = slam.features()
    assert len(f) == 1 and -math.pi < f.alpha[0] <= math.pi
    assert abs(wrap_angle(f.alpha[0] - math.pi)) < 1e-3


def test_collinear_wall_beyond_the_extent_margin_is_a_new_feature():
    slam = EkfSlam(immediate(extent_margin=0.5))
    slam.observe(lines([wall_x(2.0, -1.0, 1.0)]))
    res = slam.observe(lines([wall_x(2.0, 2.0, 4.0)]))  # same line, other side of a 1 m door
    assert len(res.matched_lines) == 0 and slam.num_features == 2
    res = slam.observe(lines([wall_x(2.0, 1.2, 1.8)]))  # within the margin of the first
    assert len(res.matched_lines) == 1


@pytest.mark.parametrize("association", ["nearest_neighbour", "jcbb"])
def test_jcbb_resolves_parallel_walls_that_fool_nearest_neighbour(association):
    # Walls x = 2.0 and x = 2.3; after 1 m of uncertain motion (sigma_x 0.1 m) the robot really moved 0.84 m. Line 0
    # (x = 2.0) is individually closer to the x = 2.3 wall's prediction: NN takes that and loses line 1; JCBB finds
    # the jointly compatible pairing (a common 0.16 m shift).
    slam = EkfSlam(immediate(association=association, motion_k_d=0.01))
    slam.observe(lines([wall_x(2.0), wall_x(2.3)]))
    ids = slam.features().ids
    slam.predict([1.0, 0.0, 0.0])
    res = slam.observe(lines([wall_x(1.16), wall_x(1.46)]))
    pairs = dict(zip(res.matched_lines, res.matched_feature_ids))
    if association == "jcbb":
        assert pairs == {0: ids[0], 1: ids[1]} and len(res.rejected_lines) == 0
        assert slam.pose[0] == pytest.approx(0.84, abs=0.01)
    else:
        assert pairs == {0: ids[1]} and list(res.rejected_lines) == [1]


def test_pruning_of_features_predicted_visible_but_never_matched():
    slam = EkfSlam(immediate(prune_miss_limit=3))
    slam.observe(lines([wall_x(2.0), (1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]])]))
    view = ViewCone(0.0, 0.0, 0.0, math.radians(30), 5.0)  # sees the wall ahead, not the one to the left
    total = 0
    for _ in range(3):
        total += slam.observe(lines([(1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]])]), view=view).num_pruned
    assert total == 1 and slam.num_features == 1
    assert abs(slam.features().alpha[0] - math.pi / 2) < 1e-6


def _scan_view(ranges_of_bearing, half_fov=math.radians(30), n=61, max_range=5.0):
    """A view cone with n beams over +-half_fov whose ranges come from ranges_of_bearing(bearing)."""
    bearings = np.linspace(-half_fov, half_fov, n)
    return ViewCone(
        0.0,
        0.0,
        0.0,
        half_fov,
        max_range,
        np.array([ranges_of_bearing(b) for b in bearings]),
        -half_fov,
        bearings[1] - bearings[0],
    )


@pytest.mark.parametrize("case, pruned", [("occluded", 0), ("through", 1), ("hit", 0), ("no_return", 0)])
def test_pruning_with_the_scan_counts_a_miss_only_where_beams_go_through(case, pruned):
    # A wall x = 3 in the state; the scan sees an occluder at 1 m, the empty space behind it, the wall itself (not
    # extracted as a line) or nothing at all: only beams passing beyond the wall are evidence that it is missing.
    slam = EkfSlam(immediate(prune_miss_limit=3, prune_range_margin=0.2))
    slam.observe(lines([wall_x(3.0)]))
    range_at = {
        "occluded": lambda b: 1.0 / math.cos(b),
        "through": lambda b: 4.5,
        "hit": lambda b: 3.0 / math.cos(b),
        "no_return": lambda b: float("nan"),
    }[case]
    view = _scan_view(range_at)
    unrelated = lines([(1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]])])  # a non-empty scan (empty ones never prune)
    total = sum(slam.observe(unrelated, view=view).num_pruned for _ in range(3))
    assert total == pruned
    assert (3.0 in np.round(slam.features().rho, 6)) == (pruned == 0)


def test_pruning_with_the_scan_ignores_a_wall_hidden_behind_a_nearer_one():
    # Two parallel walls ahead (x = 2 and x = 4, the far one behind the near one): the near one is matched every
    # scan, the far one is never seen but is occluded by it, so it stays; a cone-only view prunes it.
    for with_scan, expected in ((True, 2), (False, 1)):
        slam = EkfSlam(immediate(prune_miss_limit=3, merge_enabled=False))
        slam.observe(lines([wall_x(2.0), wall_x(4.0)]))
        view = _scan_view(lambda b: 2.0 / math.cos(b)) if with_scan else ViewCone(0.0, 0.0, 0.0, math.radians(30), 5.0)
        for _ in range(4):
            slam.observe(lines([wall_x(2.0)]), view=view)
        assert slam.num_features == expected


def test_view_with_ranges_needs_a_beam_increment():
    slam = EkfSlam(immediate())
    with pytest.raises(ValueError, match="increment"):
        slam.observe(lines([wall_x(2.0)]), view=ViewCone(0.0, 0.0, 0.0, 0.5, 5.0, np.ones(5), 0.0, 0.0))


def test_merge_of_the_same_wall_added_twice():
    slam = EkfSlam(immediate(initial_sigma_xy=0.5, merge_enabled=True))
    slam.observe(lines([wall_x(2.0)]))
    snap = slam.get_snapshot()
    # Duplicate feature 0 as a second, uncorrelated copy 3 cm away (what a missed loop closure leaves).
    P = snap["covariance"]
    n = P.shape[0]
    P2 = np.zeros((n + 2, n + 2))
    P2[:n, :n] = P
    P2[n:, n:] = P[3:5, 3:5]
    snap.update(
        state=np.concatenate([snap["state"], [2.03, 0.0]]),
        covariance=P2,
        feature_ids=np.array([0, 7]),
        feature_extents=np.vstack([snap["feature_extents"]] * 2),
        feature_facings=np.vstack([snap["feature_facings"]] * 2),
        feature_hits=np.array([1, 1]),
        feature_misses=np.array([0, 0]),
        next_id=np.array(8),
    )
    slam.set_snapshot(snap)
    assert slam.num_features == 2
    res = slam.observe(lines([wall_x(2.01)]))
    assert res.num_merged == 1 and slam.num_features == 1
    kept = int(slam.features().ids[0])
    assert res.merged_ids.tolist() == [[7 if kept == 0 else 0, kept]]
    assert_symmetric_psd(slam.covariance)
    assert abs(slam.features().rho[0] - 2.01) < 0.03


def test_no_merge_of_distinct_parallel_walls():
    slam = EkfSlam(immediate(merge_enabled=True, initial_sigma_xy=0.05))
    slam.observe(lines([wall_x(2.0), wall_x(2.3)]))
    for _ in range(5):
        assert slam.observe(lines([wall_x(2.0), wall_x(2.3)])).num_merged == 0
    assert slam.num_features == 2


def test_max_features_caps_the_state():
    slam = EkfSlam(immediate(max_features=2))
    res = slam.observe(
        lines([wall_x(2.0), (1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]]), (1.5, -math.pi / 2, [[-1, -1.5], [1, -1.5]])])
    )
    assert slam.num_features == 2 and list(res.rejected_lines) == [2]


@pytest.mark.parametrize(
    "bad",
    [
        lambda: lines([wall_x(2.01), (float("nan"), 0.0, [[2, -1], [2, 1]])]),
        lambda: lines([wall_x(2.01), (2.0, float("inf"), [[2, -1], [2, 1]])]),
        lambda: lines([wall_x(2.01), wall_x(2.0)], R=np.array([[np.nan, 0], [0, 1e-4]])),
        lambda: lines([wall_x(2.01), (2.0, 0.0, [[np.nan, -1], [2, 1]])]),
    ],
)
def test_bad_lines_raise_and_leave_the_filter_unchanged(bad):
    slam = EkfSlam(immediate(initial_sigma_xy=0.1))
    slam.observe(lines([wall_x(2.0)]))
    before = slam.get_snapshot()
    with pytest.raises(ValueError):
        slam.observe(bad())  # the first line is valid and would match: nothing of it may be applied
    after = slam.get_snapshot()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)


def test_singular_measurement_noise_raises_with_a_clear_message():
    slam = EkfSlam(immediate(var_floor_rho=0.0, var_floor_alpha=0.0))
    with pytest.raises(ValueError, match="not positive definite"):
        slam.observe(lines([wall_x(2.0)], R=np.zeros((2, 2))))
    assert slam.num_features == 0 and slam.num_tentative == 0


def test_non_finite_increment_raises_and_leaves_state():
    slam = EkfSlam(immediate())
    slam.predict([0.1, 0.0, 0.0])
    for u in ([np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]):
        with pytest.raises(ValueError, match="NaN or inf"):
            slam.predict(u)
    with pytest.raises(ValueError):
        slam.predict([0.1, 0.0])
    np.testing.assert_array_equal(slam.pose, [0.1, 0.0, 0.0])


def test_empty_scan_is_a_no_op_update():
    slam = EkfSlam(immediate(initial_sigma_xy=0.1))
    slam.observe(lines([wall_x(2.0)]))
    x, P = slam.state, slam.covariance
    res = slam.observe(lines([]), view=ViewCone(0, 0, 0, math.pi, 10.0))
    assert len(res.matched_lines) == 0 and res.num_pruned == 0 and slam.num_matched_last == 0
    np.testing.assert_array_equal(slam.state, x)
    np.testing.assert_array_equal(slam.covariance, P)


def test_bad_config_raises_naming_the_field():
    for kw, name in [
        (dict(gate_confidence=1.0), "gate_confidence"),
        (dict(min_observations=0), "min_observations"),
        (dict(constant_var_rho=0.0), "constant_var_rho"),
        (dict(motion_k_d=-1.0), "motion_k_d"),
    ]:
        with pytest.raises(ValueError, match=name):
            EkfSlam(EkfConfig(**kw))
    with pytest.raises(KeyError):
        EkfSlam(EkfConfig(association="icp"))


def test_constant_measurement_noise_uses_variances():
    slam = EkfSlam(
        immediate(
            measurement_noise="constant",
            constant_var_rho=0.04,
            constant_var_alpha=0.01,
            var_floor_rho=0.0,
            var_floor_alpha=0.0,
            initial_sigma_xy=0.0,
            initial_sigma_theta=0.0,
        )
    )
    slam.observe(lines([wall_x(2.0)], R=np.eye(2) * 1e-6))  # ignored in constant mode
    np.testing.assert_allclose(slam.features().covariance[0], np.diag([0.04, 0.01]), atol=1e-12)


def test_floor_and_inflation_of_line_noise():
    slam = EkfSlam(
        immediate(
            noise_inflation=4.0, var_floor_rho=1e-3, var_floor_alpha=0.0, initial_sigma_xy=0.0, initial_sigma_theta=0.0
        )
    )
    slam.observe(lines([wall_x(2.0)], R=np.diag([1e-5, 1e-4])))
    np.testing.assert_allclose(slam.features().covariance[0], np.diag([1e-3, 4e-4]), atol=1e-15)


def test_matches_report_the_measurement_the_update_used():
    """matched_z / matched_covariance: the line normalised to rho >= 0 and its R after inflation and floors (what
    fixed-map smoothing re-uses); an observation given with rho < 0 comes back flipped, its covariance sign too."""
    slam = EkfSlam(immediate(noise_inflation=4.0, var_floor_rho=1e-3, var_floor_alpha=0.0))
    slam.observe(lines([wall_x(2.0)]))
    R = np.array([[1e-5, 2e-6], [2e-6, 1e-4]])
    res = slam.observe(lines([(-2.0, math.pi, [[2.0, -1.0], [2.0, 1.0]])], R=R))
    assert res.matched_lines.tolist() == [0]
    np.testing.assert_allclose(res.matched_z[0], [2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(res.matched_covariance[0], [[1e-3, -8e-6], [-8e-6, 4e-4]], atol=1e-15)
    assert res.merged_ids.shape == (0, 2)


def test_entropy_of_the_pose_gaussian():
    slam = EkfSlam(EkfConfig(initial_sigma_xy=0.1, initial_sigma_theta=0.05))
    expected = 0.5 * math.log((2 * math.pi * math.e) ** 3 * 0.01 * 0.01 * 0.0025)
    assert slam.entropy == pytest.approx(expected, rel=1e-12)
    assert EkfSlam(EkfConfig(initial_sigma_xy=0.0, initial_sigma_theta=0.0)).entropy == -math.inf
    assert math.isfinite(EkfSlam(EkfConfig()).entropy)  # the default start is nearly, not exactly, certain


def test_covariance_symmetric_psd_after_10000_updates():
    rng = np.random.default_rng(0)
    # A 1-in-1000 line outside the new-feature gate starts a duplicate, which pruning removes again.
    slam = EkfSlam(EkfConfig(min_observations=1, prune_miss_limit=5))
    view = ViewCone(0.0, 0.0, 0.0, math.pi, 10.0)
    walls = [(3.0, 0.0), (2.0, math.pi / 2), (2.5, math.pi), (1.5, -math.pi / 2), (4.0, 0.7)]
    pose = np.zeros(3)
    for k in range(10000):
        if k:
            slam.predict([0.0, 0.0, 0.01])
            pose[2] = wrap_angle(pose[2] + 0.01)
        obs = []
        for rho, alpha in walls:
            a = wrap_angle(alpha - pose[2])
            obs.append(
                (
                    rho + 0.01 * rng.standard_normal(),
                    wrap_angle(a + 0.01 * rng.standard_normal()),
                    [
                        [rho * math.cos(a) + 5 * math.sin(a), rho * math.sin(a) - 5 * math.cos(a)],
                        [rho * math.cos(a) - 5 * math.sin(a), rho * math.sin(a) + 5 * math.cos(a)],
                    ],
                )
            )
        slam.observe(lines(obs), view=view)
    assert len(walls) <= slam.num_features <= len(walls) + 2 and slam.num_matched_last == len(walls)
    assert_symmetric_psd(slam.covariance)
    assert np.all(np.isfinite(slam.state))


@pytest.mark.parametrize("var_xy, var_theta", [(1e12, 310.0), (4.8e11, 23.0), (1e13, 1e3), (1e9, 1.0)])
def test_update_from_a_prior_beyond_double_precision_keeps_P_psd(var_xy, var_theta):
    # What absurd odometry leaves (found by the fuzzer): a position variance of 1e12 m^2 against lines of R 1e-4.
    # P - W W^T then loses the shrunk variances to rounding (P' had negative ones); the update is redone with a
    # noise floor, so P' stays PSD and still shrinks, and is never tighter than the measurements allow.
    walls = [wall_x(2.0), (1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]])]
    slam = EkfSlam(immediate())
    slam.observe(lines(walls))
    snap = slam.get_snapshot()
    P = snap["covariance"].copy()
    P[:3, :] = 0.0
    P[:, :3] = 0.0
    P[:3, :3] = np.diag([var_xy, 3.0 * var_xy, var_theta])
    snap.update(covariance=P)
    slam.set_snapshot(snap)
    slam.observe(lines(walls, R=np.diag([1e-4, 3e-5])))
    assert slam.num_matched_last == 2
    Q = slam.covariance
    np.testing.assert_array_equal(Q, Q.T)
    assert np.linalg.eigvalsh(Q).min() >= -1e-9 * max(1.0, np.abs(Q).max())
    assert np.all(np.diag(Q)[:3] > 1e-5) and np.all(np.diag(Q)[:3] < np.diag(P)[:3])
    EkfSlam(slam.config).set_snapshot(slam.get_snapshot())  # loadable: no negative variance


def test_save_load_roundtrip(tmp_path):
    slam = EkfSlam(EkfConfig(min_observations=2, initial_sigma_xy=0.1), initial_pose=(1.0, -1.0, 0.3))
    slam.observe(lines([wall_x(2.0), (1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]])]))
    slam.observe(lines([wall_x(2.0)]))
    slam.predict([0.2, 0.0, 0.05])
    path = tmp_path / "filter.npz"
    slam.save(path)
    assert list(tmp_path.iterdir()) == [path]  # the temp file was renamed, not left behind
    loaded = EkfSlam.load(path)
    assert loaded.config == slam.config
    a, b = slam.get_snapshot(), loaded.get_snapshot()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    scan = lines([(1.8, 0.0, [[1.8, -1], [1.8, 1]]), (1.5, math.pi / 2, [[-1, 1.5], [1, 1.5]])])
    r1, r2 = slam.observe(scan), loaded.observe(scan)
    np.testing.assert_array_equal(r1.matched_feature_ids, r2.matched_feature_ids)
    np.testing.assert_array_equal(slam.state, loaded.state)


def test_version_1_snapshot_layout_loads(tmp_path):
    """A filter saved before the (n, 2, 2) layout: tentative_lines (t, 5) = rho, alpha, var_rho,
    cov, var_alpha, extents (n, 4). It loads into the same filter, the covariance's sign kept."""
    slam = EkfSlam(EkfConfig(min_observations=3))
    R = [[1e-3, -8e-6], [-8e-6, 4e-4]]
    slam.observe(lines([wall_x(2.0)], R))
    slam.observe(lines([wall_x(2.0)], R))
    snap = slam.get_snapshot()
    c = snap["tentative_covariance"]
    assert c.shape == (1, 2, 2) and c[0, 0, 1] == c[0, 1, 0] != 0.0
    v1 = {k: v for k, v in snap.items() if k != "tentative_covariance"}
    v1.update(
        tentative_lines=np.c_[snap["tentative_lines"], c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]],
        feature_extents=snap["feature_extents"].reshape(-1, 4),
        tentative_extents=snap["tentative_extents"].reshape(-1, 4),
    )
    path = tmp_path / "v1.npz"
    np.savez(path, config_json=np.array(json.dumps(dataclasses.asdict(slam.config))), **v1)
    for restored in (EkfSlam.load(path), EkfSlam()):
        if restored.num_tentative == 0:
            restored.set_snapshot(v1)
        b = restored.get_snapshot()
        for k in snap:
            np.testing.assert_array_equal(snap[k], b[k], err_msg=k)
    asymmetric = dict(snap, tentative_covariance=c + np.array([[0.0, 1e-3], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="tentative_covariance must be symmetric"):
        EkfSlam().set_snapshot(asymmetric)


def test_set_snapshot_rejects_inconsistent_arrays():
    slam = EkfSlam(immediate())
    slam.observe(lines([wall_x(2.0)]))
    snap = slam.get_snapshot()
    bad = dict(snap, covariance=snap["covariance"][:3, :3])
    with pytest.raises(ValueError, match="covariance"):
        slam.set_snapshot(bad)
    assert slam.num_features == 1


def test_reset():
    slam = EkfSlam(immediate())
    slam.observe(lines([wall_x(2.0)]))
    slam.reset((1.0, 2.0, 4.0))
    np.testing.assert_allclose(slam.pose, [1.0, 2.0, wrap_angle(4.0)])
    assert slam.num_features == 0 and slam.state.shape == (3,)


def noisy_walls(walls, pose, rng, sigma=0.01):
    """Robot-frame lines of map walls (rho, alpha) seen from pose (x = y = 0), 10 m long, with noise."""
    obs = []
    for rho, alpha in walls:
        a = wrap_angle(alpha - pose[2])
        r = rho + sigma * rng.standard_normal()
        a = wrap_angle(a + sigma * rng.standard_normal())
        obs.append(
            (
                r,
                a,
                [
                    [r * math.cos(a) + 5 * math.sin(a), r * math.sin(a) - 5 * math.cos(a)],
                    [r * math.cos(a) - 5 * math.sin(a), r * math.sin(a) + 5 * math.cos(a)],
                ],
            )
        )
    return lines(obs)


def test_observe_in_two_halves_is_observe():
    """observe_begin + observe_end leave the filter bit for bit where observe does, through pruning, merging and
    features whose rho the update flips through 0; in between, pose and pose_covariance are the posterior."""
    config = EkfConfig(min_observations=2, prune_miss_limit=3, initial_sigma_xy=0.05)
    whole, halves = EkfSlam(config), EkfSlam(config)
    view = ViewCone(0.0, 0.0, 0.0, math.pi, 10.0)
    rng = np.random.default_rng(3)
    walls = [(3.0, 0.0), (2.0, math.pi / 2), (0.004, 2.0), (2.5, math.pi)]  # the third passes through the robot
    pose, flips, merged, pruned = np.zeros(3), 0, 0, 0
    for k in range(300):
        if k:
            for slam in (whole, halves):
                slam.predict([0.0, 0.0, 0.02])
            pose[2] = wrap_angle(pose[2] + 0.02)
        seen = walls if k % 50 < 40 else walls[:2]  # the others go missing for a while: pruned, added again
        if k == 150:  # a second, uncorrelated copy of a wall 2 cm away (a missed loop closure): merged
            snap = whole.get_snapshot()
            n = snap["covariance"].shape[0]
            P = np.zeros((n + 2, n + 2))
            P[:n, :n], P[n:, n:] = snap["covariance"], snap["covariance"][3:5, 3:5]
            snap.update(
                state=np.concatenate([snap["state"], snap["state"][3:5] + [0.02, 0.0]]),
                covariance=P,
                feature_ids=np.append(snap["feature_ids"], snap["next_id"]),
                feature_extents=np.vstack([snap["feature_extents"], snap["feature_extents"][:1]]),
                feature_facings=np.vstack([snap["feature_facings"], snap["feature_facings"][:1]]),
                feature_hits=np.append(snap["feature_hits"], 1),
                feature_misses=np.append(snap["feature_misses"], 0),
                next_id=snap["next_id"] + 1,
            )
            for slam in (whole, halves):
                slam.set_snapshot(snap)
        obs = noisy_walls(seen, pose, rng)
        r_whole = whole.observe(obs, view=view)
        before = halves.features() if halves.num_features else None
        halves.observe_begin(obs, view=view)
        pose, pose_covariance = halves.pose, halves.pose_covariance
        r_halves = halves.observe_end()
        merged += r_halves.num_merged
        pruned += r_halves.num_pruned
        if not r_halves.num_merged:  # a merge moves the pose a little more
            np.testing.assert_array_equal(pose, whole.pose)
            np.testing.assert_allclose(pose_covariance, halves.pose_covariance, rtol=1e-9, atol=1e-15)
        for a, b in zip(r_whole, r_halves):
            np.testing.assert_array_equal(a, b)
        after = halves.features()
        if before is not None:
            same = np.intersect1d(before.ids, after.ids)
            da = wrap_angle(after.alpha[np.isin(after.ids, same)] - before.alpha[np.isin(before.ids, same)])
            flips += int(np.sum(np.abs(da) > 2.0))
    s_whole, s_halves = whole.get_snapshot(), halves.get_snapshot()
    for name in s_whole:
        np.testing.assert_array_equal(s_whole[name], s_halves[name], err_msg=name)
    assert flips >= 1 and merged >= 1 and pruned >= 1, "not covered: flips %d, merges %d, prunes %d" % (
        flips,
        merged,
        pruned,
    )


def test_between_the_halves_what_needs_the_covariance_raises():
    slam = EkfSlam(immediate())
    slam.observe(lines([wall_x(2.0)]))
    slam.predict([0.1, 0.0, 0.0])
    before = slam.get_snapshot()
    with pytest.raises(ValueError, match="increment"):  # a bad view: refused before anything changes
        slam.observe_begin(lines([wall_x(1.9)]), view=ViewCone(0.0, 0.0, 0.0, 0.5, 5.0, np.ones(5), 0.0, 0.0))
    assert not slam.observe_pending
    for name, value in slam.get_snapshot().items():
        np.testing.assert_array_equal(value, before[name], err_msg=name)
    slam.observe_begin(lines([wall_x(1.9)]))
    assert slam.observe_pending
    for call in (
        lambda: slam.covariance,
        slam.features,
        slam.get_snapshot,
        lambda: slam.predict(np.zeros(3)),
        lambda: slam.observe(lines([])),
        lambda: slam.observe_begin(lines([])),
    ):
        with pytest.raises(RuntimeError, match="observe_end"):
            call()
    assert len(slam.observe_end().matched_lines) == 1 and not slam.observe_pending
    with pytest.raises(RuntimeError, match="observe_begin"):
        slam.observe_end()
    slam.observe_begin(lines([wall_x(1.9)]))
    slam.reset()  # drops the pending half
    assert not slam.observe_pending and slam.num_features == 0


def test_the_two_halves_are_the_dense_kalman_update():
    """x+ = x + K v and P+ = P - K S K^T from the prior, the reported z and R and the model's Jacobians, in NumPy;
    between the halves the pose and P_rr are already these."""
    from slam_core.ekf import measurement_model

    slam = EkfSlam(immediate(initial_sigma_xy=0.05, initial_sigma_theta=0.02))
    walls = [(3.0, 0.0), (2.0, math.pi / 2), (2.5, math.pi), (1.5, -2.0)]
    rng = np.random.default_rng(5)
    slam.observe(noisy_walls(walls, np.zeros(3), rng))
    slam.predict([0.0, 0.0, 0.05])
    x, P = slam.state, slam.covariance
    obs = noisy_walls(walls, np.array([0.0, 0.0, 0.05]), rng)
    slam.observe_begin(obs)
    pose_between, pose_covariance_between = slam.pose, slam.pose_covariance
    res = slam.observe_end()
    m = len(res.matched_lines)
    assert m >= 3 and res.num_merged == 0 and slam.num_features == len(walls)
    ids = list(slam.features().ids)
    H, v = np.zeros((2 * m, x.size)), np.zeros(2 * m)
    for k, (fid, z) in enumerate(zip(res.matched_feature_ids, res.matched_z)):
        r = 3 + 2 * ids.index(fid)
        zh, J_h_xr, J_h_mj = measurement_model(x[:3], x[r : r + 2])
        H[2 * k : 2 * k + 2, :3], H[2 * k : 2 * k + 2, r : r + 2] = J_h_xr, J_h_mj
        v[2 * k : 2 * k + 2] = z[0] - zh[0], wrap_angle(z[1] - zh[1])
    R = np.zeros((v.size, v.size))
    for k, Rk in enumerate(res.matched_covariance):
        R[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = Rk
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x_post, P_post = x + K @ v, P - K @ S @ K.T
    x_post[2::2] = wrap_angle(x_post[2::2])
    np.testing.assert_allclose(slam.state, x_post, atol=1e-12)
    np.testing.assert_allclose(slam.covariance, P_post, atol=1e-12)
    np.testing.assert_allclose(pose_between, x_post[:3], atol=1e-12)
    np.testing.assert_allclose(pose_covariance_between, P_post[:3, :3], atol=1e-12)
    assert np.abs(x_post - x).max() > 1e-4, "the update must move the state for the test to mean anything"


@pytest.mark.parametrize("line_sides", [False, True])
def test_a_wall_seen_from_its_other_side_is_another_line(line_sides):
    """ekf/line_sides: a wall mapped from its west (x = 2 ahead of the robot at the origin) and seen again from its
    east after odometry says the robot crossed it: without sides the same (rho, alpha) matches the feature; with
    them it is the other face, a new feature, and each face keeps matching from its own side."""
    slam = EkfSlam(immediate(line_sides=line_sides, initial_sigma_xy=0.01))
    slam.observe(lines([wall_x(2.0)]))
    west = slam.features().ids[0]
    slam.predict([4.0, 0.0, 0.0])  # at x = 4: the line x = 2 is 2 m behind
    behind = (2.0, math.pi, [[-2.0, 1.0], [-2.0, -1.0]])
    res = slam.observe(lines([behind]))
    if not line_sides:
        assert list(res.matched_feature_ids) == [west] and slam.num_features == 1
        return
    assert len(res.matched_lines) == 0 and list(res.rejected_lines) == [] and slam.num_features == 2
    east = [i for i in slam.features().ids if i != west][0]
    np.testing.assert_allclose(slam.features().rho, [2.0, 2.0], atol=1e-6)
    assert list(slam.observe(lines([behind])).matched_feature_ids) == [east]
    slam.predict([-4.0, 0.0, 0.0])
    assert list(slam.observe(lines([wall_x(2.0)])).matched_feature_ids) == [west]
    assert slam.num_features == 2  # the two faces, one line, never merged


def test_the_sides_of_a_saved_filter_are_restored():
    """The snapshot keeps each feature's side (feature_facings, dormant_facings): a restored filter still takes the
    line behind the robot for the wall's other face. A snapshot saved before them restores with the sides not known:
    the next match, from either side, sets it."""
    config = immediate(line_sides=True, initial_sigma_xy=0.01)
    slam = EkfSlam(config)
    slam.observe(lines([wall_x(2.0)]))
    west = slam.features().ids[0]
    slam.predict([4.0, 0.0, 0.0])
    snap = slam.get_snapshot()
    np.testing.assert_allclose(snap["feature_facings"], [[-1.0, 0.0]], atol=1e-9)
    behind = (2.0, math.pi, [[-2.0, 1.0], [-2.0, -1.0]])
    restored = EkfSlam(config)
    restored.set_snapshot(snap)
    assert len(restored.observe(lines([behind])).matched_lines) == 0 and restored.num_features == 2
    old = {k: v for k, v in snap.items() if k not in ("feature_facings", "dormant_facings")}
    restored = EkfSlam(config)
    restored.set_snapshot(old)
    assert list(restored.observe(lines([behind])).matched_feature_ids) == [west]
    with pytest.raises(ValueError, match="feature_facings"):
        EkfSlam(config).set_snapshot(dict(snap, feature_facings=np.zeros((3, 2))))
