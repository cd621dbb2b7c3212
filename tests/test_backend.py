"""The keyframe back end (slam_core.backend): factor Jacobians, the solve on a synthetic loop, gauge, robust loss."""

import dataclasses
import math

import numpy as np
import pytest

from slam_core import backend as kf
from slam_core.ekf import EkfConfig, EkfSlam, augmentation_model, measurement_model
from slam_core.geometry import between, compose
from slam_core.lines import LineSet


def numeric_jacobian(f, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        diff = np.asarray(f(x + d)) - np.asarray(f(x - d))
        diff[-1] = math.remainder(diff[-1], 2 * math.pi) if diff.size in (2, 3) else diff[-1]
        cols.append(diff / (2 * eps))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize(
    "a,b,u",
    [
        ((0.3, -1.2, 0.4), (1.1, -0.7, 0.9), (0.5, 0.2, 0.1)),
        ((2.0, 1.0, 3.1), (1.5, 1.2, -3.0), (0.3, -0.1, 0.05)),  # across +-pi
        ((-4.0, 2.0, -1.7), (-4.5, 1.1, -2.2), (0.0, 0.0, 0.0)),
    ],
)
def test_odometry_factor_jacobians_match_finite_differences(a, b, u):
    r, J_r_a, J_r_b = kf.odometry_residual(a, b, u)
    d = between(np.array(a), np.array(b))
    np.testing.assert_allclose(r[:2], d[:2] - np.array(u[:2]), atol=1e-12)
    assert abs(math.remainder(r[2] - (d[2] - u[2]), 2 * math.pi)) < 1e-12
    np.testing.assert_allclose(J_r_a, numeric_jacobian(lambda x: kf.odometry_residual(x, b, u)[0], a), atol=1e-6)
    np.testing.assert_allclose(J_r_b, numeric_jacobian(lambda x: kf.odometry_residual(a, x, u)[0], b), atol=1e-6)


@pytest.mark.parametrize(
    "x,m,z",
    [
        ((1.0, 2.0, 0.3), (4.0, 0.2), (2.6, -0.1)),  # the robot on the origin's side of the line
        ((5.0, 1.0, -0.5), (2.0, 0.1), (2.9, 2.7)),  # on the far side: h flips to rho >= 0
        ((0.2, -0.1, 3.0), (0.05, 1.4), (0.2, -1.5)),  # a line through the origin's neighbourhood
    ],
)
def test_line_factor_is_the_ekf_model_with_its_jacobians(x, m, z):
    r, J_r_x, J_r_m = kf.line_residual(x, m, z)
    zh, J_h_xr, J_h_mj = measurement_model(x, m)
    assert zh[0] >= 0.0
    np.testing.assert_allclose(r[0], z[0] - zh[0], atol=1e-12)
    assert abs(math.remainder(r[1] - (z[1] - zh[1]), 2 * math.pi)) < 1e-12
    np.testing.assert_allclose(J_r_x, -J_h_xr, atol=0)
    np.testing.assert_allclose(J_r_m, -J_h_mj, atol=0)
    np.testing.assert_allclose(J_r_x, numeric_jacobian(lambda p: kf.line_residual(p, m, z)[0], x), atol=1e-6)
    np.testing.assert_allclose(J_r_m, numeric_jacobian(lambda p: kf.line_residual(x, p, z)[0], m), atol=1e-6)


# A 12 x 8 m room (map lines (rho, alpha), the room centred on the origin) and pillars' faces.
WORLD = np.array(
    [
        (6.0, 0.0),
        (6.0, math.pi),
        (4.0, math.pi / 2),
        (4.0, -math.pi / 2),
        (2.0, 0.0),
        (2.5, math.pi / 2),
        (1.5, math.pi),
    ]
)
SIGMA_Z = np.array([0.01, 0.005])  # [m], [rad]


def circle_route(steps=240, radius=3.0):
    t = np.linspace(0.0, 2.0 * math.pi, steps)
    return np.stack([radius * np.cos(t), 0.6 * radius * np.sin(t), t + math.pi / 2], axis=1)


def observe(pose, rng):
    rows = []
    for m in WORLD:
        z = measurement_model(pose, m)[0] + rng.normal(0.0, SIGMA_Z)
        if z[0] < 0.3:
            continue
        foot = z[0] * np.array([math.cos(z[1]), math.sin(z[1])])
        t = np.array([-math.sin(z[1]), math.cos(z[1])])
        rows.append((z[0], z[1], np.stack([foot - 1.5 * t, foot + 1.5 * t])))
    n = len(rows)
    cov = np.tile(np.diag(SIGMA_Z**2), (n, 1, 1))
    return LineSet(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        cov,
        np.array([r[2] for r in rows]),
        np.full(n, 50),
        np.zeros(n),
    )


def run_synthetic(
    config=kf.BackendConfig(loop_closure=False),
    corrupt=None,
    seed=3,
    truth=None,
    scan=(np.full(10, 3.0), -0.5, 0.1, 0.1, 10.0),
    after_scan=None,
    odometry=None,
):
    """The filter and the back end over the synthetic route (truth: default circle_route()) with drifting odometry;
    returns (truth, filter poses, backend, filter). corrupt(k, observed) may rewrite the filter's result handed to
    the back end at scan k; scan: (ranges, angle_min, angle_increment, range_min, range_max) of every scan;
    after_scan(k, backend) is called after each scan; odometry(k, u) may rewrite the noisy increment read at scan
    k (for the filter and the back end)."""
    rng = np.random.default_rng(seed)
    truth = circle_route() if truth is None else truth
    ekf_config = EkfConfig(
        min_observations=1, motion_k_d=0.004, motion_k_theta=0.004, motion_k_d_theta=0.004, prune_miss_limit=0
    )
    ekf = EkfSlam(ekf_config, truth[0])
    backend = kf.KeyframeBackend(config, ekf_config)
    filtered = []
    for k, pose in enumerate(truth):
        u = None
        if k:
            u = between(truth[k - 1], pose) + rng.normal(0.0, [0.01, 0.01, 0.01])
            if odometry is not None:
                u = odometry(k, u)
            ekf.predict(u)
        lines = observe(pose, rng)
        observed = ekf.observe(lines)
        filtered.append(ekf.pose.copy())
        if corrupt is not None:
            observed = corrupt(k, observed)
        backend.add_scan(0.1 * k, u, ekf, lines, observed, *scan)
        if after_scan is not None:
            after_scan(k, backend)
    return truth, np.array(filtered), backend, ekf


def solve_global(backend):
    result = kf.solve(backend.make_job(global_=True))
    return result, backend.apply(result)


def keyframe_errors(backend, truth):
    poses = backend.keyframe_poses()
    idx = np.rint(poses[:, 0] / 0.1).astype(int)
    return np.hypot(*(poses[:, 1:3] - truth[idx, :2]).T)


def odometry_errors(backend, truth, seed=3):
    """The keyframes' position error of dead reckoning with the same noise draws as run_synthetic."""
    rng = np.random.default_rng(seed)
    pose, dead = truth[0].copy(), [truth[0].copy()]
    for k in range(1, len(truth)):
        rng.normal(0.0, SIGMA_Z, size=(len(WORLD), 2))  # keep the draws aligned with run_synthetic's order
        pose = compose(pose, between(truth[k - 1], truth[k]) + rng.normal(0.0, [0.01, 0.01, 0.01]))
        dead.append(pose)
    dead = np.array(dead)
    idx = np.rint(backend.keyframe_poses()[:, 0] / 0.1).astype(int)
    return np.hypot(*(dead[idx, :2] - truth[idx, :2]).T)


def test_global_bundle_adjustment_beats_the_filter_and_holds_the_gauge():
    truth, filtered, backend, _ = run_synthetic()
    before = keyframe_errors(backend, truth)
    first = backend.keyframe_poses()[0].copy()
    result, correction = solve_global(backend)
    after = keyframe_errors(backend, truth)
    assert backend.num_keyframes >= 40 and result.num_observations >= 6 * backend.num_keyframes
    assert result.final_cost <= result.initial_cost, (result.initial_cost, result.final_cost)
    np.testing.assert_array_equal(backend.keyframe_poses()[0], first)  # gauge: the first keyframe is held
    # Measured (seed 3): odometry alone drifts to ~0.3 m; the filter's keyframe poses are 0.010 m off on average,
    # the optimized ones 0.013 m (keyframes carry less than every scan here, where the filter is consistent).
    odometry = odometry_errors(backend, truth)
    assert odometry.mean() > 0.1
    assert after.mean() < 0.02 and after.mean() < 0.1 * odometry.mean(), (after.mean(), odometry.mean())
    assert after.mean() < 1.5 * before.mean(), (before.mean(), after.mean())
    assert correction.applied and correction.max_shift_xy > 0.0
    # Every scan's pose through its keyframe, the whole route.
    trajectory = backend.trajectory()
    assert len(trajectory) == len(truth)
    err = np.hypot(*(trajectory[:, 1:3] - truth[:, :2]).T)
    assert err.mean() < 1.5 * np.hypot(*(filtered[:, :2] - truth[:, :2]).T).mean()


def test_odometry_biases_absorb_a_floor_s_scale_error():
    """Over the second half of the route the odometry over-reads by 10 % (a carpet), with little white noise (1 mm
    per step, as the simulator's wheels). With odometry_bias the solve keeps the odometry's factors tight (their
    white part) and reads them through scale biases that hold and jump: the poses come out better than with the
    loose factors of the filter's motion noise, and better than with the same tight factors and the biases pinned
    near 0 (walk and prior 1e-9: under the Cauchy loss a jump then costs ~40), which bend the route towards the
    over-read."""
    truth = circle_route()
    rng = np.random.default_rng(5)
    noise = rng.normal(0.0, 0.001, size=(len(truth), 3))

    def carpet(k, _u):
        return between(truth[k - 1], truth[k]) * (1.1 if k >= 120 else 1.0) + noise[k]

    results = {}
    for name, config in (
        ("loose", kf.BackendConfig(loop_closure=False)),
        ("biased", kf.BackendConfig(loop_closure=False, odometry_bias=True)),
        (
            "held",
            kf.BackendConfig(loop_closure=False, odometry_bias=True, odometry_bias_walk=1e-9, odometry_bias_prior=1e-9),
        ),
    ):
        _, _, backend, _ = run_synthetic(config, truth=truth, odometry=carpet)
        result, _ = solve_global(backend)
        assert result.final_cost <= result.initial_cost
        results[name] = keyframe_errors(backend, truth).mean()
    print("keyframe error mean [m]:", {k: round(v, 4) for k, v in results.items()})
    # Measured: loose 0.0124, biased 0.0052, held 0.0082 m (the walls, seen from everywhere, hold much of it).
    assert results["loose"] > 1.5 * results["biased"] and results["held"] > 1.3 * results["biased"], results


def odometry_start(backend):
    """The store with every keyframe at its dead-reckoned pose (the keyframes' odometry increments chained from the
    first) and every landmark placed from its first observation at that pose: the filter's work thrown away."""
    state = backend.export_state()
    poses = state["kf_pose"].copy()
    for k in range(1, len(poses)):
        poses[k] = compose(poses[k - 1], state["kf_odometry"][k])
    offsets = np.concatenate([[0], np.cumsum(state["kf_num_lines"])])
    line_keyframe = np.repeat(np.arange(len(poses)), state["kf_num_lines"])
    m = state["landmark_m"].copy()
    for j, landmark in enumerate(state["landmark_id"]):
        rows = np.flatnonzero(state["line_landmark"] == landmark)
        assert len(rows), landmark
        first = rows[np.argmin(line_keyframe[rows])]
        assert offsets[line_keyframe[first]] <= first < offsets[line_keyframe[first] + 1]
        m[j] = augmentation_model(poses[line_keyframe[first]], state["line_z"][first])[0]
    state.update(kf_pose=poses, landmark_m=m)
    backend.import_state(state)


def test_bundle_adjustment_recovers_the_truth_from_an_odometry_only_start():
    """The same problem, but the solve starts from dead reckoning (keyframes up to 1.2 m off, landmarks
    placed from it), not from the filter: only the line factors can bring it back to the truth."""
    truth, _, backend, _ = run_synthetic()
    odometry_start(backend)
    odometry = odometry_errors(backend, truth)
    before = keyframe_errors(backend, truth)
    np.testing.assert_allclose(before, odometry, atol=1e-9)  # the start is dead reckoning, exactly
    first = backend.keyframe_poses()[0].copy()
    result, _ = solve_global(backend)
    after = keyframe_errors(backend, truth)
    np.testing.assert_array_equal(backend.keyframe_poses()[0], first)
    # Measured (seed 3): the start 0.49 m mean (1.17 m max), optimized 0.013 m (0.022 m max) in 5 iterations;
    # landmarks within 0.011 m / 0.0025 rad of the true walls.
    assert odometry.mean() > 0.1 and odometry.max() > 0.2, (odometry.mean(), odometry.max())
    assert after.mean() < 0.02 and after.max() < 0.05, (after.mean(), after.max())
    assert result.final_cost < 0.01 * result.initial_cost, (result.initial_cost, result.final_cost)
    _, m, _ = backend.landmarks()
    world = WORLD[[world_index(mj) for mj in m]]
    rho_error = np.abs(m[:, 0] - world[:, 0])
    alpha_error = np.abs(np.angle(np.exp(1j * (m[:, 1] - world[:, 1]))))
    print("landmarks: rho max %.4f m, alpha max %.5f rad" % (rho_error.max(), alpha_error.max()))
    assert rho_error.max() < 0.03 and alpha_error.max() < 0.01, (rho_error.max(), alpha_error.max())


def test_a_wrong_association_is_absorbed_by_the_robust_loss():
    """One keyframe line handed to the back end with the id of another wall: Huber keeps the solve near the
    clean one (without a robust loss the same error would pull the poses by the full residual's weight)."""
    _, _, clean, _ = run_synthetic()
    solve_global(clean)

    def corrupt(k, observed):
        if k != 120 or len(observed.matched_feature_ids) < 2:
            return observed
        ids = observed.matched_feature_ids.copy()
        ids[0], ids[1] = ids[1], ids[0]  # two walls swapped: residuals of metres
        return observed._replace(matched_feature_ids=ids)

    truth, _, dirty, _ = run_synthetic(corrupt=corrupt)
    result, _ = solve_global(dirty)
    assert result.num_outliers >= 2
    shift = np.hypot(*(dirty.keyframe_poses()[:, 1:3] - clean.keyframe_poses()[:, 1:3]).T)
    assert shift.max() < 0.05, shift.max()
    assert keyframe_errors(dirty, truth).mean() < 0.02


def test_filter_continues_from_the_back_end():
    truth, _, backend, ekf = run_synthetic()
    before = np.hypot(*(ekf.pose[:2] - truth[-1, :2]))
    _, correction = solve_global(backend)
    backend.correct_filter(ekf, correction)
    ids, means, _ = backend.landmarks()
    by_id = dict(zip(ids.tolist(), means))
    features = ekf.features()
    shared = [i for i, fid in enumerate(features.ids) if int(fid) in by_id]
    assert len(shared) == len(features) >= 5
    for i in shared:  # the filter's map is the back end's now
        np.testing.assert_allclose([features.rho[i], features.alpha[i]], by_id[int(features.ids[i])], atol=1e-9)
    after = np.hypot(*(ekf.pose[:2] - truth[-1, :2]))
    assert after <= before + 1e-3, (before, after)
    assert np.all(np.linalg.eigvalsh(ekf.covariance) > -1e-12)


def test_config_is_checked():
    with pytest.raises(ValueError, match="keyframe_distance"):
        kf.KeyframeBackend(kf.BackendConfig(keyframe_distance=0.0), EkfConfig())
    with pytest.raises(ValueError, match="loop_min_score"):
        kf.KeyframeBackend(kf.BackendConfig(loop_min_score=1.5), EkfConfig())
    with pytest.raises(ValueError, match="odometry_bias_walk"):
        kf.KeyframeBackend(kf.BackendConfig(odometry_bias_noise_scale=0.0), EkfConfig())


def test_a_full_keyframe_store_is_named():
    """backend/max_keyframes reached: the pipeline says so (rate-limited notice naming the parameter)."""
    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.pipeline import SlamPipeline
    from test_pipeline import room_scan

    config, _ = load_config({"backend": {"max_keyframes": 2, "keyframe_distance": 0.01}})
    notices = []
    pipeline = SlamPipeline(config, notice=lambda key, message: notices.append((key, message)))
    for k in range(6):
        pipeline.process_scan(room_scan(0.1 * k, 0.05 * k), (0.05 * k, 0.0, 0.0))
    assert pipeline.backend.num_keyframes == 2
    assert pipeline.backend.counters.keyframes_dropped == 4
    assert [key for key, _ in notices].count("backend_max_keyframes") == 4
    assert "backend/max_keyframes = 2" in notices[-1][1]


def world_index(m):
    """The WORLD line nearest to a landmark (rho, alpha)."""
    d = np.abs(WORLD[:, 0] - m[0]) + 3.0 * np.abs(np.angle(np.exp(1j * (WORLD[:, 1] - m[1]))))
    return int(np.argmin(d))


def last_keyframe_lines(backend):
    """(line index, landmark id) of the newest keyframe's matched lines."""
    state = backend.export_state()
    first = int(state["kf_num_lines"][:-1].sum())
    ids = state["line_landmark"][first:]
    return [(i, int(lid)) for i, lid in enumerate(ids) if lid >= 0]


def check_closure(backend, keyframe, pose, associations):
    """The pipeline's check of a closure: a global solve without it, the closure, a global solve with it."""
    before = kf.solve(backend.make_job(global_=True, detect=False))
    backend.propose_closure(keyframe, pose, associations)
    assert backend.closure_pending
    after = kf.solve(backend.make_job(global_=True, detect=False))
    if backend.split_for_closure(after):  # closure_split (on by default), as the pipeline does
        after = kf.solve(backend.make_job(global_=True, detect=False))
    return backend.finish_closure(before, after)


RELABELLED = 1000  # from scan 150 on the back end is handed new ids for the same walls: the filter "lost" them


def relabel(k, observed):
    if k < 150:
        return observed
    return observed._replace(matched_feature_ids=np.asarray(observed.matched_feature_ids) + RELABELLED)


def test_an_injected_wrong_loop_closure_is_rolled_back_and_the_right_one_kept():
    """Closures handed to the back end from outside its detector go through the same check as detected ones (a
    global solve without and with the closure). The room is the same seen from a pose turned by pi about its
    centre, each wall taken for the opposite one: the four walls fit that closure exactly, the pillars and the
    odometry do not. It is rolled back and the map is as it was, bit for bit. The right closure, which gives the
    newest keyframe's walls back the ids they had before scan 150, merges them and is kept."""
    truth, _, backend, _ = run_synthetic(corrupt=relabel)
    solve_global(backend)
    ids, means, _ = backend.landmarks()
    old_id = {world_index(m): int(i) for i, m in zip(ids, means) if i < RELABELLED}
    assert len(old_id) == len(WORLD)
    lines = last_keyframe_lines(backend)
    assert len(lines) >= 5 and all(lid >= RELABELLED for _, lid in lines)
    keyframe = backend.num_keyframes - 1
    estimate = backend.keyframe_poses()[-1, 1:]
    poses_before = backend.keyframe_poses().copy()
    landmarks_before = backend.landmarks()

    # Wrong: turned by pi about the room's centre, every line taken for the world line it would be from there.
    turned = np.array([-estimate[0], -estimate[1], estimate[2] + math.pi])
    landmark_m = dict(zip(ids.tolist(), means))
    wrong = [(i, old_id[world_index((landmark_m[lid][0], landmark_m[lid][1] + math.pi))]) for i, lid in lines]
    walls = [p for p, (_, lid) in zip(wrong, lines) if world_index(landmark_m[lid]) < 4]
    assert len(walls) >= 3  # the walls alone would pass the detector's minimum of compatible lines
    correction = check_closure(backend, keyframe, turned, wrong)
    assert not correction.applied and not backend.closure_pending
    new_outliers, cost_without, cost_with = backend.last_closure_check
    # Measured: +150 outlying lines, cost per line 0.84 -> 68 (limits: 10 lines, 4x); the right closure: -1, 0.85.
    assert new_outliers > 10 or cost_with > 4.0 * cost_without, backend.last_closure_check
    assert backend.counters.loops_rolled_back == 1
    np.testing.assert_array_equal(backend.keyframe_poses(), poses_before)
    for got, want in zip(backend.landmarks(), landmarks_before):
        np.testing.assert_array_equal(got, want)

    # Right: the same keyframe at its estimate, its lines given their old ids.
    right = [(i, old_id[world_index(landmark_m[lid])]) for i, lid in lines]
    correction = check_closure(backend, keyframe, estimate, right)
    assert correction.applied, backend.last_closure_check
    assert len(correction.merges) == len(right)
    assert {kept for _, kept in correction.merges} == {lid for _, lid in right}
    assert backend.counters.loops_rolled_back == 1
    assert keyframe_errors(backend, truth).mean() < 0.02


def test_an_injected_closure_is_checked_for_what_it_names():
    _, _, backend, _ = run_synthetic()
    poses = backend.keyframe_poses().copy()
    pose = poses[-1, 1:]
    with pytest.raises(ValueError, match="keyframe 9999"):
        backend.propose_closure(9999, pose, [(0, 0)])
    with pytest.raises(ValueError, match="no line 99"):
        backend.propose_closure(backend.num_keyframes - 1, pose, [(99, 0)])
    with pytest.raises(ValueError, match="no landmark 123456"):
        backend.propose_closure(backend.num_keyframes - 1, pose, [(0, 123456)])
    assert not backend.closure_pending
    np.testing.assert_array_equal(backend.keyframe_poses(), poses)


def test_a_closure_that_lowers_the_cost_per_line_holds_even_with_new_outliers():
    """finish_closure's test, on closure checks measured on Örebro (sensitivity runs; new outlying lines, lines,
    cost per line without -> with the closure). A closure whose global solve fits the map better than the solve
    without it is kept however many lines it exposes (lines the filter had matched to the wrong landmark before the
    loop closed); otherwise the outlier and cost limits decide."""
    from slam_core import _core

    config = kf.BackendConfig()
    assert config.closure_keep_cost_ratio == 1.0

    def holds(new_outliers, cost_before, cost_after, keep=1.0, lines=3000):
        cpp = dataclasses.replace(config, closure_keep_cost_ratio=keep).to_cpp()
        return _core.closure_holds(new_outliers, lines, cost_before, cost_after, cpp)

    # the first revisit, 0.75 m (score 1.00): +33 lines (limit 30) but the cost per line halves
    assert holds(33, 6.13, 3.07) and not holds(33, 6.13, 3.07, keep=0.0)
    assert holds(-48, 4.62, 3.28) and holds(6, 2.24, 4.42)  # within the limits either way
    assert not holds(515, 1.96, 120.97)  # the 21.5 m look-alike
    assert not holds(40, 2.0, 2.01) and not holds(20, 1.0, 4.5)  # more outliers / cost, and no gain
    assert holds(40, 2.0, 2.0) and not holds(40, 2.0, 2.0, keep=0.99)


def test_a_job_can_carry_its_own_iteration_limit():
    """make_job(max_iterations=n): the closure check's solves use backend/closure_max_iterations this way."""
    _, _, backend, _ = run_synthetic()
    capped = kf.solve(backend.make_job(global_=True, detect=False, max_iterations=1))
    free = kf.solve(backend.make_job(global_=True, detect=False, max_iterations=50))
    assert capped.iterations <= 2 < free.iterations  # (Ceres counts the initial evaluation as iteration 0)
    assert free.final_cost < capped.final_cost
    with pytest.raises(ValueError, match="closure_max_iterations"):
        kf.BackendConfig(closure_max_iterations=0).to_cpp()


def information_matrix(state, config):
    """The Gauss-Newton information J^T W J of the store's problem at its poses and landmarks (odometry factors,
    line factors weighted by Huber as Ceres does: rho' = delta / |r| beyond the radius), over keyframes 1.. (keyframe
    0 is the gauge) and the landmarks in export order."""
    poses, m = state["kf_pose"], state["landmark_m"]
    K = len(poses)
    column = {int(i): 3 * (K - 1) + 2 * j for j, i in enumerate(state["landmark_id"])}
    H = np.zeros((3 * (K - 1) + 2 * len(m),) * 2)

    def add(blocks, J, W):
        for a, Ja in blocks:
            for b, Jb in blocks:
                if a is not None and b is not None:
                    H[a : a + len(Ja.T), b : b + len(Jb.T)] += Ja.T @ W @ Jb

    for k in range(1, K):
        _, J_a, J_b = kf.odometry_residual(poses[k - 1], poses[k], state["kf_odometry"][k])
        W = np.linalg.inv(state["kf_odometry_covariance"][k])
        add([(3 * (k - 2) if k > 1 else None, J_a), (3 * (k - 1), J_b)], None, W)
    line_keyframe = np.repeat(np.arange(K), state["kf_num_lines"])
    for row, landmark in enumerate(state["line_landmark"]):
        if landmark < 0:
            continue
        k, j = line_keyframe[row], column[int(landmark)]
        r, J_x, J_m = kf.line_residual(poses[k], m[(j - 3 * (K - 1)) // 2], state["line_z"][row])
        W = np.linalg.inv(state["line_R"][row])
        whitened = math.sqrt(r @ W @ r)
        weight = 1.0 if whitened <= config.huber_delta else config.huber_delta / whitened
        add([(3 * (k - 1) if k > 0 else None, J_x), (j, J_m)], None, weight * W)
    return H, column


def test_the_solve_s_marginals_are_its_inverse_information():
    """make_job(marginals_for=ids): the global solve's marginal covariance of the newest keyframe and the filter's
    landmarks (Ceres) is the inverse of the problem's information, computed here independently from the factor
    models, with the robust loss's weights."""
    config = kf.BackendConfig(loop_closure=False)
    _, _, backend, ekf = run_synthetic(config)
    kf.solve(backend.make_job(global_=True, max_iterations=50))  # converge first: the check is at an optimum
    backend.apply(kf.solve(backend.make_job(global_=True, max_iterations=50)))
    ids = ekf.features().ids
    result = kf.solve(backend.make_job(global_=True, max_iterations=50, marginals_for=ids))
    backend.apply(result)
    assert result.marginal_keyframes == [backend.num_keyframes - 1] and not result.marginal_failed
    assert sorted(result.marginal_landmarks) == sorted(int(i) for i in ids)
    H, column = information_matrix(backend.export_state(), config)
    inverse = np.linalg.inv(H)
    K = backend.num_keyframes
    rows = [3 * (K - 2) + i for i in range(3)]
    for landmark in result.marginal_landmarks:
        rows += [column[landmark], column[landmark] + 1]
    want = inverse[np.ix_(rows, rows)]
    got = result.marginal_covariance
    assert got.shape == want.shape == (3 + 2 * len(ids),) * 2
    # Ceres evaluates the Jacobian at the solve's own optimum (the store keeps it, wrapped): equal to rounding.
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12 * np.abs(want).max())
    # and not the filter's: the two disagree by more than that
    assert not np.allclose(ekf.pose_covariance, got[:3, :3], rtol=0.05)
    # no marginals unless asked for
    assert kf.solve(backend.make_job(global_=True)).marginal_keyframes == []


def test_the_filter_continues_with_the_back_end_s_covariance():
    """correct_filter with a solve's marginals: the filter's pose covariance is the keyframe's marginal composed with
    the odometry's since it, the features' blocks and their cross-covariance with the pose are the back end's (rho's
    rows negated where the filter keeps the line as (-rho, alpha + pi)), the features not in the marginals keep their
    own block, uncorrelated with the rest; P stays positive semi-definite."""
    _, _, backend, ekf = run_synthetic()
    ids = ekf.features().ids[::2]  # half of them: the others keep the filter's own covariance
    P_before = ekf.covariance.copy()
    result = kf.solve(backend.make_job(global_=True, marginals_for=ids))
    correction = backend.apply(result)
    backend.correct_filter(ekf, correction)
    assert backend.counters.marginal_feedbacks == 1 and backend.counters.marginals_failed == 0
    P, C, x = ekf.covariance, result.marginal_covariance, ekf.state
    index = {int(i): j for j, i in enumerate(ekf.features().ids)}
    rows, sign = [0, 1, 2], [1.0, 1.0, 1.0]
    for i, mean in zip(result.marginal_landmarks, result.marginal_means):
        r = 3 + 2 * index[i]
        rows += [r, r + 1]
        sign += [-1.0 if abs(math.remainder(x[r + 1] - mean[1], 2 * math.pi)) > math.pi / 2 else 1.0, 1.0]
    others = [r for r in range(3, len(P)) if r not in rows]
    assert len(rows) >= 9 and len(others) >= 4
    want = np.outer(sign, sign) * C
    # the pose: keyframe (+) the motion since it (export_state's `since`), with the odometry's covariance of that
    state = backend.export_state()
    assert result.marginal_keyframes == [backend.num_keyframes - 1]
    theta, (dx, dy, _) = state["kf_pose"][-1, 2], state["since"]
    c, s = math.cos(theta), math.sin(theta)
    J_a = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    J_b = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    since = state["since_covariance"].reshape(3, 3)
    want[:3, :3] = J_a @ want[:3, :3] @ J_a.T + J_b @ since @ J_b.T
    want[:3, 3:] = J_a @ want[:3, 3:]
    want[3:, :3] = want[:3, 3:].T
    np.testing.assert_allclose(P[np.ix_(rows, rows)], want, rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(P[np.ix_(others, rows)], 0.0)
    np.testing.assert_allclose(np.abs(P[np.ix_(others, others)]), np.abs(P_before[np.ix_(others, others)]))
    assert np.linalg.eigvalsh(P).min() > -1e-12


def test_a_covariance_replacement_is_checked():
    _, _, _, ekf = run_synthetic()
    P = ekf.covariance.copy()
    good = P[:5, :5]
    with pytest.raises(ValueError, match="5 square"):
        ekf.replace_covariance([0], P[:4, :4])
    with pytest.raises(ValueError, match="repeated"):
        ekf.replace_covariance([0, 0], P[:7, :7])
    with pytest.raises(ValueError, match="out of range"):
        ekf.replace_covariance([len(ekf.features().ids)], good)
    for bad in (good - 2.0 * np.eye(5) * np.abs(good).max(), np.where(np.eye(5) > 0, np.nan, good)):
        with pytest.raises(ValueError, match="positive definite"):
            ekf.replace_covariance([0], bad)
    np.testing.assert_array_equal(ekf.covariance, P)  # nothing changed
    ekf.replace_covariance(list(range(len(ekf.features().ids))), P)
    np.testing.assert_allclose(ekf.covariance, P, rtol=0, atol=1e-15)  # every block, the same: unchanged
    ekf.replace_covariance([0], good)
    np.testing.assert_array_equal(ekf.covariance[:5, 5:], 0.0)  # the rest uncorrelated with pose and feature 0


def test_a_closure_is_judged_by_the_back_end_s_own_uncertainty():
    """closure_mahalanobis: the relative pose anchor -> keyframe a closure claims, against the marginal covariance of
    that relative pose in the solve without it (make_job(keyframes=...); checked here against the inverse information
    computed independently). The true relative pose is within a few sigma; one 1 m off, or the room turned by pi,
    is hundreds of sigma away."""
    import types

    config = kf.BackendConfig(loop_closure=False)
    truth, _, backend, _ = run_synthetic(config)
    for _ in range(2):
        backend.apply(kf.solve(backend.make_job(global_=True, max_iterations=50)))
    K = backend.num_keyframes
    anchor, keyframe = 5, K - 1
    result = kf.solve(backend.make_job(global_=True, max_iterations=50, keyframes=[keyframe, anchor]))
    assert result.marginal_keyframes == [keyframe, anchor] and result.marginal_landmarks == []
    relative, covariance = kf.relative_pose_covariance(result, anchor, keyframe)
    poses = backend.keyframe_poses()[:, 1:]
    np.testing.assert_allclose(relative, between(poses[anchor], poses[keyframe]), atol=1e-9)
    H, _ = information_matrix(backend.export_state(), config)
    inverse = np.linalg.inv(H)
    rows = [3 * (anchor - 1) + i for i in range(3)] + [3 * (keyframe - 1) + i for i in range(3)]
    eps = 1e-6
    J = np.zeros((3, 6))
    for i in range(6):  # the relative pose's Jacobian by central differences
        d = np.zeros(6)
        d[i] = eps
        plus = between(poses[anchor] + d[:3], poses[keyframe] + d[3:])
        minus = between(poses[anchor] - d[:3], poses[keyframe] - d[3:])
        J[:, i] = (plus - minus) / (2 * eps)
    np.testing.assert_allclose(covariance, J @ inverse[np.ix_(rows, rows)] @ J.T, rtol=1e-5, atol=1e-14)

    stamps = backend.keyframe_poses()[:, 0]
    true_pose = compose(poses[anchor], between(*truth[np.rint(stamps[[anchor, keyframe]] / 0.1).astype(int)]))
    loop = types.SimpleNamespace(anchor_keyframe=anchor, keyframe=keyframe, pose=true_pose)
    d2_true = kf.closure_mahalanobis(result, loop)
    off = compose(true_pose, np.array([1.0, 0.0, 0.0]))
    d2_off = kf.closure_mahalanobis(result, types.SimpleNamespace(anchor_keyframe=anchor, keyframe=keyframe, pose=off))
    turned = np.array([-true_pose[0], -true_pose[1], true_pose[2] + math.pi])
    d2_turned = kf.closure_mahalanobis(
        result, types.SimpleNamespace(anchor_keyframe=anchor, keyframe=keyframe, pose=turned)
    )
    print("d2: true %.2f, 1 m off %.0f, turned %.0f" % (d2_true, d2_off, d2_turned))
    assert d2_true < 16.27  # chi^2(3) at 99.9 %
    assert d2_off > 100.0 and d2_turned > 100.0
    # without the keyframes' marginals there is nothing to judge by
    assert kf.closure_mahalanobis(kf.solve(backend.make_job(global_=True)), loop) is None


def test_a_kept_closure_s_merge_of_two_walls_is_undone():
    """backend/closure_undo_outlying_merges: from scan 228 on the filter hands the back end a new id for the y = 4 m
    wall (it "lost" it). A closure kept (its check's limits opened here, so that the merge alone is judged) names
    that line as the y = 2.5 m pillar face, parallel 1.5 m away: merged, the wall's observations are all outlying in
    the solve with the closure. Undone, the wall keeps its own landmark on its line and the pillar face stays on its
    own; without the undo the two walls are one landmark for good."""
    lost = 5000

    def wall_id(backend, world):
        ids, means, _ = backend.landmarks()
        return [int(i) for i, m in zip(ids, means) if world_index(m) == world and i < lost][0]

    config = kf.BackendConfig(loop_closure=False, closure_max_cost_ratio=1e9, closure_max_new_outlier_fraction=1.0)
    _, _, reference, _ = run_synthetic(config)
    wall, pillar = wall_id(reference, 2), wall_id(reference, 5)

    def lose_the_wall(k, observed):
        if k < 228:
            return observed
        ids = np.asarray(observed.matched_feature_ids).copy()
        ids[ids == wall] += lost
        return observed._replace(matched_feature_ids=ids)

    for undo in (True, False):
        truth, _, backend, _ = run_synthetic(
            dataclasses.replace(config, closure_undo_outlying_merges=undo), corrupt=lose_the_wall
        )
        solve_global(backend)
        assert wall_id(backend, 2) == wall and wall_id(backend, 5) == pillar
        keyframe = backend.num_keyframes - 1
        line = [i for i, lid in last_keyframe_lines(backend) if lid == wall + lost][0]
        correction = check_closure(backend, keyframe, backend.keyframe_poses()[-1, 1:], [(line, pillar)])
        assert correction.applied, backend.last_closure_check  # kept: the limits are open
        ids, means, _ = backend.landmarks()
        landmark = dict(zip(ids.tolist(), means))
        assert world_index(landmark[pillar]) == 5
        np.testing.assert_allclose(landmark[pillar], WORLD[5], atol=0.05)
        if undo:
            assert backend.counters.closure_merges_undone == 1
            assert list(correction.merges) == []  # the filter keeps both walls
            np.testing.assert_allclose(landmark[wall + lost], WORLD[2], atol=0.05)
        else:
            assert backend.counters.closure_merges_undone == 0
            assert [tuple(m) for m in correction.merges] == [(wall + lost, pillar)]
            assert wall + lost not in landmark
        assert keyframe_errors(backend, truth).mean() < 0.05
