"""Undoing a wrong re-identification in the back end (backend/closure_split): a landmark whose outlying observations
are one contiguous run of keyframes seeing a parallel wall beside it is split, the run relabelled to the landmark of
the wall it saw; a single wall, scattered outliers and a wrong closure that tears many landmarks are never split.

Synthetic: a 3 m wide corridor (walls y = +1.5 and y = -1.5) with cross walls and pillars, the robot driving along it
with the filter; from scan FROM to scan TO the back end is handed, for the lower wall's lines, the upper wall's id
(the filter took the opposite wall for it, as on the campus route at keyframe 1161)."""

import math

import numpy as np

from slam_core import backend as kf
from slam_core.ekf import EkfConfig, EkfSlam, measurement_model
from slam_core.geometry import between
from slam_core.lines import LineSet
from test_backend import last_keyframe_lines

# (rho, alpha) map lines: the corridor's walls, its end walls, pillar faces across it.
WORLD = np.array(
    [
        (1.5, math.pi / 2),  # upper wall y = +1.5
        (1.5, -math.pi / 2),  # lower wall y = -1.5, 3 m away
        (1.0, math.pi),  # x = -1
        (13.0, 0.0),  # x = 13
        (4.0, 0.0),  # a door frame x = 4
        (8.0, 0.0),  # x = 8
    ]
)
UPPER, LOWER = 0, 1
SIGMA_Z = np.array([0.01, 0.005])  # [m], [rad]
SCANS = 300
FROM, TO = 180, 260


def route():
    """Along the corridor and back: x 0 -> 11 -> 0 at y = 0.2 sin, heading along the motion."""
    s = np.linspace(0.0, 1.0, SCANS)
    x = 11.0 * np.where(s < 0.5, 2.0 * s, 2.0 - 2.0 * s)
    y = 0.2 * np.sin(2.0 * math.pi * 3.0 * s)
    theta = np.where(s < 0.5, 0.0, math.pi)
    return np.stack([x, y, theta], axis=1)


def observe(pose, rng):
    rows = []
    for j, m in enumerate(WORLD):
        z = measurement_model(pose, m)[0] + rng.normal(0.0, SIGMA_Z)
        if z[0] < 0.3 or z[0] > 12.0:
            continue
        foot = z[0] * np.array([math.cos(z[1]), math.sin(z[1])])
        t = np.array([-math.sin(z[1]), math.cos(z[1])])
        half = 1.2 if j < 2 else 0.8  # the walls' segments [m] either side of the foot
        rows.append((j, z[0], z[1], np.stack([foot - half * t, foot + half * t])))
    n = len(rows)
    lines = LineSet(
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows]),
        np.tile(np.diag(SIGMA_Z**2), (n, 1, 1)),
        np.array([r[3] for r in rows]),
        np.full(n, 50),
        np.zeros(n),
    )
    return lines, [r[0] for r in rows]


def walls_of(ekf):
    """{feature id: the WORLD line nearest to it}."""
    f = ekf.features()
    d = np.abs(WORLD[None, :, 0] - f.rho[:, None]) + 3.0 * np.abs(
        np.angle(np.exp(1j * (WORLD[None, :, 1] - f.alpha[:, None])))
    )
    return dict(zip(f.ids.tolist(), np.argmin(d, axis=1).tolist()))


def run(swap=True, scatter=False, seed=5):
    """The filter and the back end over the corridor. swap: scans FROM..TO hand the lower wall's lines to the
    back end with the upper wall's id (and the upper wall's own line unmatched); scatter: instead every 7th scan of the whole run does (isolated outliers)."""
    rng = np.random.default_rng(seed)
    truth = route()
    ekf_config = EkfConfig(
        min_observations=1, motion_k_d=0.004, motion_k_theta=0.004, motion_k_d_theta=0.004, prune_miss_limit=0
    )
    ekf = EkfSlam(ekf_config, truth[0])
    backend = kf.KeyframeBackend(
        kf.BackendConfig(loop_closure=False, closure_split=True, keyframe_cover_distance=0.0), ekf_config
    )
    for k, pose in enumerate(truth):
        u = None
        if k:
            u = between(truth[k - 1], pose) + rng.normal(0.0, [0.005, 0.005, 0.002])
            ekf.predict(u)
        lines, _ = observe(pose, rng)
        observed = ekf.observe(lines)
        wrong = (swap and FROM <= k < TO) or (scatter and k % 7 == 0)
        if wrong:
            ids = np.asarray(observed.matched_feature_ids).copy()
            wall = walls_of(ekf)
            walls = [wall.get(int(i), -1) for i in ids]
            if UPPER in walls and LOWER in walls:
                # The lower wall's line matched to the upper wall, the upper wall's line left unmatched.
                keep = np.arange(len(ids)) != walls.index(UPPER)
                ids[walls.index(LOWER)] = ids[walls.index(UPPER)]
                observed = observed._replace(
                    matched_lines=np.asarray(observed.matched_lines)[keep],
                    matched_feature_ids=ids[keep],
                    mahalanobis_sq=np.asarray(observed.mahalanobis_sq)[keep],
                )
        backend.add_scan(0.1 * k, u, ekf, lines, observed, np.full(10, 3.0), -0.5, 0.1, 0.1, 10.0)
    return backend, {w: i for i, w in walls_of(ekf).items()}


def observations_of(backend, landmark):
    state = backend.export_state()
    keyframe = np.repeat(np.arange(len(state["kf_stamp"])), state["kf_num_lines"])
    return keyframe[state["line_landmark"] == landmark]


def test_a_run_of_the_parallel_wall_is_split_off_to_that_wall():
    backend, ids = run(swap=True)
    upper, lower = ids[UPPER], ids[LOWER]
    stamps = backend.export_state()["kf_stamp"]
    wrong = observations_of(backend, upper)
    wrong = wrong[(stamps[wrong] >= 0.1 * FROM) & (stamps[wrong] < 0.1 * TO)]
    assert len(wrong) >= 20
    solved = kf.solve(backend.make_job(global_=True, detect=False))
    assert solved.num_outliers >= len(wrong) // 2, (solved.num_outliers, len(wrong))
    found = backend.split_landmarks(solved, split=False)
    # Measured (seed 5): 23 of 420 lines outlying; one split, the upper wall's 20 observations of the lower wall ->
    # the lower wall; solved again 3 outlying.
    assert [(a, b) for a, b, _ in found] == [(upper, lower)], found
    assert abs(found[0][2] - len(wrong)) <= 2, (found, len(wrong))
    before = observations_of(backend, upper)
    assert backend.split_landmarks(solved, split=True) == found
    after = observations_of(backend, upper)
    assert len(after) == len(before) - found[0][2]
    assert not np.any((stamps[after] >= 0.1 * (FROM + 1)) & (stamps[after] < 0.1 * (TO - 1)))
    # Solved again: the store is consistent (the lower wall's lines sit on the lower wall).
    again = kf.solve(backend.make_job(global_=True, detect=False))
    assert again.num_outliers < 0.2 * solved.num_outliers, (solved.num_outliers, again.num_outliers)
    by_id = dict(zip(*backend.landmarks()[:2]))
    np.testing.assert_allclose(abs(by_id[upper][0]), 1.5, atol=0.05)
    np.testing.assert_allclose(abs(by_id[lower][0]), 1.5, atol=0.05)


def test_a_single_wall_is_never_split():
    backend, _ = run(swap=False)
    solved = kf.solve(backend.make_job(global_=True, detect=False))
    assert backend.split_landmarks(solved, split=False) == []


def test_scattered_wrong_observations_are_not_a_run():
    backend, ids = run(swap=False, scatter=True)
    solved = kf.solve(backend.make_job(global_=True, detect=False))
    assert solved.num_outliers >= 10  # the wrong lines are outlying, but one here, one there
    assert backend.split_landmarks(solved, split=False) == []


def test_a_split_pair_is_not_merged_back_by_a_closure():
    backend, ids = run(swap=True)
    upper, lower = ids[UPPER], ids[LOWER]
    solved = kf.solve(backend.make_job(global_=True, detect=False))
    assert backend.split_landmarks(solved, split=True) == [(upper, lower, 20)]
    kf.solve(backend.make_job(global_=True, detect=False))
    # A closure at a keyframe of the run naming its lower-wall line the upper wall again.
    state = backend.export_state()
    offsets = np.concatenate([[0], np.cumsum(state["kf_num_lines"])])
    line_keyframe = np.repeat(np.arange(len(offsets) - 1), state["kf_num_lines"])
    in_run = (state["kf_stamp"][line_keyframe] > 0.1 * FROM) & (state["kf_stamp"][line_keyframe] < 0.1 * TO)
    keyframe = int(line_keyframe[(state["line_landmark"] == lower) & in_run][-1])
    lines = state["line_landmark"][offsets[keyframe] : offsets[keyframe + 1]]
    line = int(np.flatnonzero(lines == lower)[0])
    count = len(observations_of(backend, upper))
    before = kf.solve(backend.make_job(global_=True, detect=False))
    backend.propose_closure(keyframe, backend.keyframe_poses()[keyframe, 1:], [(line, upper)])
    after = kf.solve(backend.make_job(global_=True, detect=False))
    correction = backend.finish_closure(before, after)
    assert correction.applied and (lower, upper) not in correction.merges
    assert len(observations_of(backend, upper)) == count
    assert backend.resolve(lower) == lower


def test_a_wrong_closure_is_still_rolled_back():
    """test_backend's injected wrong closure (the room turned by pi, every wall taken for the opposite one) with
    closure_split on: it tears many landmarks at once, nothing is split and it is rolled back bit for bit."""
    import test_backend as tb

    _, _, backend, _ = tb.run_synthetic(
        config=kf.BackendConfig(loop_closure=False, closure_split=True), corrupt=tb.relabel
    )
    tb.solve_global(backend)
    ids, means, _ = backend.landmarks()
    old_id = {tb.world_index(m): int(i) for i, m in zip(ids, means) if i < tb.RELABELLED}
    lines = tb.last_keyframe_lines(backend)
    estimate = backend.keyframe_poses()[-1, 1:]
    poses_before = backend.keyframe_poses().copy()
    landmark_m = dict(zip(ids.tolist(), means))
    turned = np.array([-estimate[0], -estimate[1], estimate[2] + math.pi])
    wrong = [(i, old_id[tb.world_index((landmark_m[lid][0], landmark_m[lid][1] + math.pi))]) for i, lid in lines]
    correction = tb.check_closure(backend, backend.num_keyframes - 1, turned, wrong)
    assert not correction.applied and backend.counters.loops_rolled_back == 1
    assert backend.last_closure_splits == []
    np.testing.assert_array_equal(backend.keyframe_poses(), poses_before)


def test_a_split_made_for_a_closure_that_is_rolled_back_is_undone():
    """split_for_closure runs between the solve with a tentative closure and finish_closure (the pipeline hands the
    re-solve to its worker): when the closure is then rolled back, the split goes with it (store and split pairs)."""
    backend, ids = run(swap=True)
    upper, lower = ids[UPPER], ids[LOWER]
    labels = backend.export_state()["line_landmark"].copy()
    before = kf.solve(backend.make_job(global_=True, detect=False))
    assert not backend.split_for_closure(before)  # no closure pending: nothing to split for
    keyframe = backend.num_keyframes - 1
    (line, landmark), *_ = last_keyframe_lines(backend)
    backend.propose_closure(keyframe, backend.keyframe_poses()[keyframe, 1:], [(line, landmark)])
    after = kf.solve(backend.make_job(global_=True, detect=False))
    assert backend.split_for_closure(after)
    assert [(a, b) for a, b, _ in backend.last_closure_splits] == [(upper, lower)]
    resplit = kf.solve(backend.make_job(global_=True, detect=False))
    # Judged against a solve with many more outlying lines than its own (the unsplit one): rolled back.
    correction = backend.finish_closure(resplit, after)
    assert not correction.applied
    np.testing.assert_array_equal(backend.export_state()["line_landmark"], labels)
    # The pair may be split again (the split pairs were restored too).
    again = kf.solve(backend.make_job(global_=True, detect=False))
    assert [(a, b) for a, b, _ in backend.split_landmarks(again, split=False)] == [(upper, lower)]
