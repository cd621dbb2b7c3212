"""The EKF's active window (features far from the robot leave the state and come back with the
same id) and JCBB's incremental joint test against a dense NumPy oracle of the search it
replaced."""

import dataclasses
import math

import numpy as np
import pytest

from slam_core import LineSet
from slam_core.ekf import EkfConfig, EkfSlam, chi2_quantile_even, measurement_model, motion_model, motion_noise
from slam_core.geometry import between

R_LINE = np.diag([4e-4, 3e-4])  # [m^2], [rad^2] observation noise (above the default floors)
ROOM_SPACING = 50.0  # [m]


def room_walls(cx):
    """Six map-frame segments of a room centred at (cx, 0): four walls of 8 x 6 m and two slanted
    partitions."""
    pts = [
        ((cx - 4, -3), (cx + 4, -3)),
        ((cx + 4, -3), (cx + 4, 3)),
        ((cx + 4, 3), (cx - 4, 3)),
        ((cx - 4, 3), (cx - 4, -3)),
        ((cx - 2, -2), (cx, 1.5)),
        ((cx + 1.5, -2.5), (cx + 3, 0.5)),
    ]
    return [(np.array(a, float), np.array(b, float)) for a, b in pts]


def observe_segments(segments, pose, rng, R=R_LINE):
    """The segments seen from `pose` as robot-frame lines with noise R (rho >= 0, the exact
    endpoints)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rot = np.array([[c, s], [-s, c]])
    rows = []
    for a, b in segments:
        ra, rb = rot @ (a - pose[:2]), rot @ (b - pose[:2])
        t = (rb - ra) / np.linalg.norm(rb - ra)
        n = np.array([t[1], -t[0]])
        rho = float(n @ ra)
        if rho < 0:
            n, rho = -n, -rho
        alpha = math.atan2(n[1], n[0])
        noise = rng.multivariate_normal(np.zeros(2), R)
        rows.append((rho + noise[0], alpha + noise[1], [ra, rb]))
    k = len(rows)
    return LineSet(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([R] * k),
        np.array([r[2] for r in rows]).reshape(k, 2, 2),
        np.full(k, 50),
        np.zeros(k),
    )


def window_config(**kw):
    return EkfConfig(
        min_observations=1,
        window_radius=10.0,
        window_keep_scans=2,
        motion_k_d=1e-4,
        motion_k_theta=1e-4,
        motion_k_d_theta=1e-6,
        **kw,
    )


def drive(slam, truth, u, rng):
    """Move the true pose by u and predict with odometry drawn from the filter's own motion
    noise."""
    u = np.asarray(u, float)
    noisy = u + rng.multivariate_normal(np.zeros(3), motion_noise(slam.config, u))
    slam.predict(noisy)
    return motion_model(truth, u)[0]


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_features_leave_the_window_and_come_back_with_their_ids_and_marginals():
    rng = np.random.default_rng(3)
    slam = EkfSlam(window_config())
    truth = np.zeros(3)
    room_a, room_b = room_walls(0.0), room_walls(ROOM_SPACING)
    for _ in range(4):
        slam.observe(observe_segments(room_a, truth, rng))
    ids_a = slam.features().ids.copy()
    assert len(ids_a) == len(room_a)
    truth = drive(slam, truth, [ROOM_SPACING, 0.0, 0.0], rng)
    left = 0
    for _ in range(4):
        res = slam.observe(observe_segments(room_b, truth, rng))
        left += res.num_deactivated
    np.testing.assert_array_equal(slam.dormant_ids(), np.sort(ids_a))
    assert slam.num_features == len(room_b) and len(slam.state) == 3 + 2 * len(room_b)
    assert left == len(ids_a)  # ObserveResult counts the moves
    # The stored marginals are in the snapshot as 2x2 blocks (the dense covariance holds the active
    # features only), and go on unchanged while dormant.
    snap = slam.get_snapshot()
    assert snap["covariance"].shape == (3 + 2 * len(room_b),) * 2
    np.testing.assert_array_equal(snap["dormant_ids"], np.sort(ids_a))
    stored = {int(i): snap["dormant_covariance"][k].copy() for k, i in enumerate(snap["dormant_ids"])}
    truth = drive(slam, truth, [-ROOM_SPACING, 0.0, 0.0], rng)
    res = slam.observe(observe_segments([], truth, rng))  # no lines: the window alone
    assert res.num_reactivated == len(ids_a)
    f = slam.features()
    back = {int(i): k for k, i in enumerate(f.ids)}
    assert set(ids_a) <= set(back)
    P = slam.covariance
    for i in ids_a:
        k = back[int(i)]
        r = 3 + 2 * k
        # Re-entered with its stored marginal inflated (not more confident than when it left),
        # uncorrelated.
        inflation = slam.config.window_reentry_inflation
        np.testing.assert_allclose(f.covariance[k], inflation * stored[int(i)], rtol=1e-12)
        assert not np.any(P[r : r + 2, :3])
    eig = np.linalg.eigvalsh(P)
    assert eig.min() > 0.0
    res = slam.observe(observe_segments(room_a, truth, rng))
    assert sorted(res.matched_feature_ids) == sorted(ids_a) and len(res.promoted_ids) == 0


def test_pose_after_returning_to_dormant_features_is_not_overconfident():
    """NEES of the pose after a trip away and back (the room's features re-enter from the dormant
    store): the mean over seeded runs stays below the 97.5 % chi^2 bound (3 dof). Measured: 2.91
    (the window off: 4.13)."""
    runs = 20
    nees = []
    unmatched = 0
    for seed in range(runs):
        rng = np.random.default_rng(100 + seed)
        slam = EkfSlam(window_config())
        truth = np.zeros(3)
        room_a, room_b = room_walls(0.0), room_walls(ROOM_SPACING)
        for _ in range(3):
            slam.observe(observe_segments(room_a, truth, rng))
        truth = drive(slam, truth, [ROOM_SPACING, 0.0, 0.3], rng)
        for _ in range(4):
            slam.observe(observe_segments(room_b, truth, rng))
        assert slam.num_dormant == len(room_a)
        truth = drive(slam, truth, between(truth, [0.5, -0.2, 0.1]), rng)
        for _ in range(2):
            res = slam.observe(observe_segments(room_a, truth, rng))
        unmatched += len(room_a) - len(res.matched_lines)
        e = slam.pose - truth
        e[2] = wrap(e[2])
        nees.append(float(e @ np.linalg.solve(slam.pose_covariance, e)))
    assert unmatched <= 0.1 * runs * len(room_walls(0.0))  # measured 5 of 120
    assert np.mean(nees) <= chi2_quantile_even(3 * runs, 0.975) / runs  # 4.16
    assert np.mean(nees) >= 0.2  # and not absurdly conservative


def test_state_size_stays_bounded_while_the_map_grows():
    rng = np.random.default_rng(7)
    slam = EkfSlam(window_config())
    truth = np.zeros(3)
    rooms = 15
    max_state = 0
    for k in range(rooms):
        if k:
            truth = drive(slam, truth, [ROOM_SPACING, 0.0, 0.0], rng)
        for _ in range(4):
            slam.observe(observe_segments(room_walls(k * ROOM_SPACING), truth, rng))
            max_state = max(max_state, len(slam.state))
    walls = len(room_walls(0.0))
    # This room's features and, for window_keep_scans, the last room's.
    assert max_state <= 3 + 2 * 2 * walls
    assert slam.num_features + slam.num_dormant == rooms * walls
    all_ids = np.concatenate([slam.features().ids, slam.dormant_ids()])
    assert len(np.unique(all_ids)) == rooms * walls
    # A saved filter holds every feature: the active ones with their dense covariance, the dormant
    # ones as 2x2 blocks (O(n) bytes, not a (3+2n)^2 matrix); restored with the window on they are
    # dormant again, bit for bit.
    snap = slam.get_snapshot()
    assert snap["state"].shape == (3 + 2 * slam.num_features,)
    assert snap["dormant_covariance"].shape == (slam.num_dormant, 2, 2)
    restored = EkfSlam(slam.config)
    restored.set_snapshot(snap)
    assert restored.num_features == slam.num_features and restored.num_dormant == slam.num_dormant
    for name, value in restored.get_snapshot().items():
        assert value.tobytes() == snap[name].tobytes(), name
    # With the window off (localization) every feature is in the state, the dormant ones uncorrelated.
    off = EkfSlam(dataclasses.replace(slam.config, window_radius=0.0))
    off.set_snapshot(snap)
    assert off.num_features == rooms * walls and off.num_dormant == 0
    P = off.covariance
    n_active = slam.num_features
    assert not np.any(P[3 + 2 * n_active :, : 3 + 2 * n_active])
    # A snapshot of the older format (every feature in state and covariance, no dormant_* fields)
    # still loads: every feature counting as seen then, the window applies after window_keep_scans.
    old = {k: v for k, v in off.get_snapshot().items() if not k.startswith("dormant_")}
    restored = EkfSlam(slam.config)
    restored.set_snapshot(old)
    assert restored.num_features == rooms * walls and restored.num_dormant == 0
    for _ in range(slam.config.window_keep_scans + 2):
        restored.observe(observe_segments(room_walls((rooms - 1) * ROOM_SPACING), truth, rng))
    assert restored.num_features == walls and restored.num_dormant == (rooms - 1) * walls


def test_a_dormant_feature_bad_block_is_refused_and_the_filter_unchanged():
    rng = np.random.default_rng(5)
    slam = EkfSlam(window_config())
    truth = np.zeros(3)
    for k in range(2):
        if k:
            truth = drive(slam, truth, [ROOM_SPACING, 0.0, 0.0], rng)
        for _ in range(4):
            slam.observe(observe_segments(room_walls(k * ROOM_SPACING), truth, rng))
    snap = slam.get_snapshot()
    assert len(snap["dormant_ids"]) == len(room_walls(0.0))
    for name, edit, message in (
        ("dormant_covariance", lambda a: -a, "not symmetric positive definite"),
        ("dormant_lines", lambda a: a * np.nan, "not finite"),
        ("dormant_ids", lambda a: np.r_[a[:-1], snap["feature_ids"][0]], "duplicate feature ids"),
        ("dormant_hits", lambda a: a[:-1], "dormant arrays must have d rows"),
    ):
        bad = dict(snap, **{name: edit(snap[name].copy())})
        with pytest.raises(ValueError, match=message):
            slam.set_snapshot(bad)
        for key, value in slam.get_snapshot().items():
            assert value.tobytes() == snap[key].tobytes(), (name, key)


def test_repeated_trips_do_not_compound_the_reentry_inflation():
    """A feature re-enters with its stored marginal C times k = window_reentry_inflation; leaving
    again without being observed it stores C again (not k C), so the k-th return is k C, not k^n C;
    a visit with observations stores less than C."""
    rng = np.random.default_rng(11)
    slam = EkfSlam(window_config())
    k = slam.config.window_reentry_inflation
    truth = np.zeros(3)
    room_a, room_b = room_walls(0.0), room_walls(ROOM_SPACING)
    for _ in range(4):
        slam.observe(observe_segments(room_a, truth, rng))
    ids_a = np.sort(slam.features().ids)

    def stored():
        s = slam.get_snapshot()
        rows = {int(i): j for j, i in enumerate(s["dormant_ids"])}
        return np.array([s["dormant_covariance"][rows[int(i)]] for i in ids_a])

    def away_and_back(observe_a):
        nonlocal truth
        truth = drive(slam, truth, [ROOM_SPACING, 0.0, 0.0], rng)
        for _ in range(4):
            slam.observe(observe_segments(room_b, truth, rng))
        before = stored()
        truth = drive(slam, truth, [-ROOM_SPACING, 0.0, 0.0], rng)
        for _ in range(slam.config.window_keep_scans + 2):
            slam.observe(observe_segments(room_a if observe_a else [], truth, rng))
        f = slam.features()
        back = {int(i): j for j, i in enumerate(f.ids)}
        return before, np.array([f.covariance[back[int(i)]] for i in ids_a])

    first, entered = away_and_back(False)
    assert slam.num_dormant == len(room_b)
    np.testing.assert_allclose(entered, k * first, rtol=1e-12)
    for _ in range(3):
        again, entered = away_and_back(False)
        np.testing.assert_allclose(again, first, rtol=1e-9)  # not k C, k^2 C, ...
        np.testing.assert_allclose(entered, k * first, rtol=1e-9)
    # A visit that observes the room: the stored marginal shrinks (C - C_new positive semi-definite).
    away_and_back(True)
    truth = drive(slam, truth, [ROOM_SPACING, 0.0, 0.0], rng)
    for _ in range(4):
        slam.observe(observe_segments(room_b, truth, rng))
    after = stored()
    for c_old, c_new in zip(first, after):
        assert np.linalg.eigvalsh(c_old - c_new).min() >= -1e-15
    assert np.all(after[:, 0, 0] < first[:, 0, 0])


# -- JCBB: the incremental joint test against a dense oracle of the search
# ------------------------------------------


def _gated(slam, obs, gate):
    """Individually compatible (obs, feature, d2, v, H (2 x N)) as the filter gates them (every
    extent overlaps in these scenes)."""
    x, P = slam.state, slam.covariance
    n = (len(x) - 3) // 2
    out = []
    for i in range(len(obs.rho)):
        z = np.array([obs.rho[i], obs.alpha[i]])
        for j in range(n):
            zh, J_xr, J_m = measurement_model(x[:3], x[3 + 2 * j : 5 + 2 * j])
            v = np.array([z[0] - zh[0], wrap(z[1] - zh[1])])
            if abs(v[1]) > 0.5 * math.pi:  # opposite-normal form: rho_z + rho_h ~ 6 m, far outside
                continue
            H = np.zeros((2, len(x)))
            H[:, :3], H[:, 3 + 2 * j : 5 + 2 * j] = J_xr, J_m
            d2 = float(v @ np.linalg.solve(H @ P @ H.T + obs.covariance[i], v))
            if d2 < gate:
                out.append((i, j, d2, v, H))
    return out


def _jcbb_oracle(slam, obs, confidence=0.95):
    """The depth-first JCBB the filter ran before, refactoring the dense joint S at every node."""
    gate = chi2_quantile_even(2, confidence)
    options = [
        sorted([c for c in _gated(slam, obs, gate) if c[0] == i], key=lambda c: c[2]) for i in range(len(obs.rho))
    ]
    P = slam.covariance
    best = {"pairs": [], "d2": math.inf}

    def joint_d2(pairs):
        H = np.vstack([c[4] for c in pairs])
        R = np.zeros((2 * len(pairs), 2 * len(pairs)))
        for k, c in enumerate(pairs):
            R[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = obs.covariance[c[0]]
        v = np.concatenate([c[3] for c in pairs])
        return float(v @ np.linalg.solve(H @ P @ H.T + R, v))

    def search(i, current, d2):
        if i == len(options):
            more = len(current) > len(best["pairs"])
            if more or (len(current) == len(best["pairs"]) and d2 < best["d2"]):
                best["pairs"], best["d2"] = list(current), d2
            return
        used = {c[1] for c in current}
        for c in options[i]:
            if c[1] in used:
                continue
            jd2 = joint_d2(current + [c])
            if jd2 < chi2_quantile_even(2 * (len(current) + 1), confidence):
                search(i + 1, current + [c], jd2)
        if len(current) + len(options) - i - 1 >= len(best["pairs"]):
            search(i + 1, current, d2)

    search(0, [], 0.0)
    return {c[0]: c[1] for c in best["pairs"]}


def _parallel_walls_filter(rng):
    """Twelve features: six pairs of parallel walls 0.35 m apart, a correlated P with a loose pose,
    and the filter's pose off the truth; the truth sees the first wall of each pair."""
    alphas = np.arange(6) * math.pi / 3 + rng.uniform(-0.1, 0.1, 6)
    rho = np.ravel(np.c_[np.full(6, 3.0), np.full(6, 3.35)])
    alpha = np.repeat(alphas, 2)
    n = len(rho)
    N = 3 + 2 * n
    B = rng.standard_normal((N, 6)) * 0.02
    P = B @ B.T + np.diag(np.r_[0.03, 0.03, 0.004, np.full(2 * n, 2e-4)])
    offset = np.r_[rng.uniform(-0.15, 0.15, 2), rng.uniform(-0.03, 0.03)]
    state = np.r_[offset, np.ravel(np.c_[rho, alpha])]
    t = np.c_[-np.sin(alpha), np.cos(alpha)]
    foot = rho[:, None] * np.c_[np.cos(alpha), np.sin(alpha)]
    slam = EkfSlam(EkfConfig(association="jcbb", window_radius=0.0))
    slam.set_snapshot(
        dict(
            state=state,
            covariance=P,
            feature_ids=np.arange(n),
            feature_extents=np.c_[foot - 20 * t, foot + 20 * t],
            feature_hits=np.ones(n, int),
            feature_misses=np.zeros(n, int),
            tentative_ids=np.zeros(0, int),
            tentative_lines=np.zeros((0, 5)),
            tentative_extents=np.zeros((0, 4)),
            tentative_counts=np.zeros(0, int),
            tentative_last_seen=np.zeros(0, int),
            next_id=np.array(n),
            scan_count=np.array(0),
            num_matched_last=np.array(0),
        )
    )
    segments = [(foot[j] - 1.0 * t[j], foot[j] + 1.0 * t[j]) for j in range(0, n, 2)]
    return slam, observe_segments(segments, np.zeros(3), rng)


@pytest.mark.parametrize("seed", range(6))
def test_jcbb_pairs_equal_the_dense_oracle(seed):
    rng = np.random.default_rng(seed)
    slam, obs = _parallel_walls_filter(rng)
    expected = _jcbb_oracle(slam, obs)
    res = slam.observe(obs)
    got = {int(i): int(j) for i, j in zip(res.matched_lines, res.matched_feature_ids)}
    assert got == expected
    assert len(expected) >= 3  # a scene where the joint test has something to decide
