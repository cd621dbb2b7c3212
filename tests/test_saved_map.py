"""Saved maps (mapfile.py) and the modes continue / localization, offline on the simulated office route.

The simulated office, Kinect-class scan, the whole route (438 s, 157 m): mapped whole; mapped to 219 s and saved,
then continued from there on the rest of the bag; localized on the whole-bag map from a wrong initial guess.
The SLAM map frame starts at the first odometry pose, which is the simulator's ground-truth frame: poses and maps
compare with the ground truth and the world's walls directly (no alignment).
"""

import json
import math
import os
import shutil

import numpy as np
import pytest

from slam_core import backend as kf_backend
from slam_core.ekf import EkfSlam

from ekf_rgbd_slam import map_scoring, mapfile, offline, saveset
from ekf_rgbd_slam.config import config_dir, load_config
from ekf_rgbd_slam.pipeline import SlamPipeline
from ekf_rgbd_slam.sim.recorder import record_bag
from ekf_rgbd_slam.sim.simulator import load_sim_config
from ekf_rgbd_slam.sim.world import load_world
from ekf_rgbd_slam.typed_config import ConfigError

from conftest import read_tum

KINECT = os.path.join(config_dir(), "kinect.yaml")
HALF = 219.0  # [s] the first session ends here
WRONG_GUESS = (0.8, 0.6, math.radians(20.0))  # 1 m and 20 deg from the true start pose (0, 0, 0)


def config(**params):
    params = dict({"output": {"path_max_poses": 100000}}, **params)
    return load_config(params, KINECT)[0]


@pytest.fixture(scope="module")
def office_bag(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("bags") / "office_kinect.bag")
    record_bag(load_sim_config("kinect"), path)
    return path


def run(bag, out, **kwargs):
    cfg = config(**kwargs.pop("params", {}))
    return offline.run_bag(bag, cfg, str(out), ground_truth_topic="/ground_truth", progress=False, **kwargs)


@pytest.fixture(scope="module")
def whole(office_bag, tmp_path_factory):
    return run(office_bag, tmp_path_factory.mktemp("whole"))


@pytest.fixture(scope="module")
def halfway(office_bag, tmp_path_factory):
    return run(office_bag, tmp_path_factory.mktemp("half"), end=HALF)


def last_pose(path):
    return read_tum(path)[-1, 1:]


@pytest.fixture(scope="module")
def continued(office_bag, halfway, tmp_path_factory):
    """The second half mapped into the first half's map, from where the first session ended (the robot did not
    move in between: the pose is known to 1 cm / 0.3 deg)."""
    prefix = os.path.join(halfway["out_dir"], "map")
    start = last_pose(os.path.join(halfway["out_dir"], "trajectory_optimized.tum"))
    return run(
        office_bag,
        tmp_path_factory.mktemp("continued"),
        start=HALF,
        params={
            "mode": "continue",
            "map": {
                "load_path": prefix,
                "initial_pose": [float(v) for v in start],
                "initial_sigma_xy": 0.01,
                "initial_sigma_theta": 0.005,
            },
        },
    )


@pytest.fixture(scope="module")
def localized(office_bag, whole, tmp_path_factory):
    prefix = os.path.join(whole["out_dir"], "map")
    return run(
        office_bag,
        tmp_path_factory.mktemp("localized"),
        params={"mode": "localization", "map": {"load_path": prefix, "initial_pose": list(WRONG_GUESS)}},
    )


def loaded_arrays(prefix):
    with np.load(prefix + mapfile.SUFFIX, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def test_the_saved_map_is_one_consistent_set(whole):
    out = whole["out_dir"]
    prefix = os.path.join(out, "map")
    assert saveset.check_set(prefix) == []
    arrays = loaded_arrays(prefix)
    assert int(arrays["format_version"]) == mapfile.FORMAT_VERSION
    assert arrays["kf/kf_pose"].shape[0] == whole["metrics"]["keyframes"] >= 200
    assert arrays["ekf/feature_ids"].size == whole["metrics"]["features"]
    assert arrays["kf/scan_ranges_mm"].dtype == np.uint16
    size = os.path.getsize(prefix + mapfile.SUFFIX)
    print(
        "saved map: %d keyframes, %d landmarks, %.2f MB"
        % (arrays["kf/kf_pose"].shape[0], arrays["ekf/feature_ids"].size, size / 1e6)
    )


def test_load_then_save_is_bit_identical_in_landmarks_and_keyframes(whole):
    """File -> EkfSlam.set_snapshot + KeyframeBackend.import_state -> get_snapshot / export_state: every array of
    the filter and the keyframe store comes back with the same dtype, shape and bytes."""
    saved = mapfile.load(os.path.join(whole["out_dir"], "map"))
    cfg = config()
    slam = EkfSlam(cfg.ekf)
    slam.set_snapshot(saved.ekf)
    store = kf_backend.KeyframeBackend(cfg.backend, cfg.ekf)
    store.import_state(saved.backend)
    for name, value in store.export_state().items():
        original = saved.backend[name]
        assert value.dtype == original.dtype and value.shape == original.shape, name
        assert value.tobytes() == original.tobytes(), name
    for name, value in slam.get_snapshot().items():
        original = np.asarray(saved.ekf[name])
        assert value.shape == original.shape and value.tobytes() == original.astype(value.dtype).tobytes(), name
    # The re-rendered grid is the saved one.
    grid, _ = kf_backend.render(saved.grid_config, store.render_job())
    assert np.array_equal(grid.to_ros_data(), saved.occupancy[0])


def test_a_version_1_file_loads_into_the_same_filter_and_store(whole, tmp_path):
    """Version 1 stored the same numbers as rows ((n, 4), (n, 9)) and tentative_lines (t, 5)."""
    prefix = os.path.join(whole["out_dir"], "map")
    arrays = loaded_arrays(prefix)
    v1 = {k: v for k, v in arrays.items() if k != "ekf/tentative_covariance"}
    for name in (
        "ekf/feature_extents",
        "ekf/tentative_extents",
        "kf/line_R",
        "kf/line_ends",
        "kf/landmark_ends",
        "kf/kf_odometry_covariance",
    ):
        v1[name] = arrays[name].reshape(arrays[name].shape[0], int(np.prod(arrays[name].shape[1:])))
    c = arrays["ekf/tentative_covariance"]
    lines = arrays["ekf/tentative_lines"]
    v1["ekf/tentative_lines"] = np.c_[lines, c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]]
    v1["format_version"] = np.array(1, dtype=np.int64)
    old = copy_set(prefix, str(tmp_path / "v1"))
    saveset.write_set(old, {mapfile.SUFFIX: lambda path: np.savez(open(path, "wb"), **v1)})
    cfg = config()
    states = []
    for saved in (mapfile.load(old), mapfile.load(prefix)):
        slam, store = EkfSlam(cfg.ekf), kf_backend.KeyframeBackend(cfg.backend, cfg.ekf)
        slam.set_snapshot(saved.ekf)
        store.import_state(saved.backend)
        kf = {"kf/" + k: v for k, v in store.export_state().items()}
        states.append(dict(slam.get_snapshot(), **kf))
    assert states[0].keys() == states[1].keys()
    for name in states[0]:
        assert states[0][name].tobytes() == states[1][name].tobytes(), name


def test_a_bad_import_leaves_the_keyframe_store_as_it_was(whole):
    saved = mapfile.load(os.path.join(whole["out_dir"], "map"))
    cfg = config()
    store = kf_backend.KeyframeBackend(cfg.backend, cfg.ekf)
    store.import_state(saved.backend)
    before = store.export_state()
    for field, edit, message in (
        ("kf_num_lines", lambda a: a + 1, "line_landmark must be"),
        ("line_R", lambda a: -a, "R is not symmetric positive definite"),
        ("record_keyframe", lambda a: a + 10**6, "keyframe index out of range"),
        ("kf_pose", lambda a: a * np.nan, "kf_pose is not finite"),
        ("landmark_keyframes", lambda a: a.astype(np.float64), "must hold integers"),
    ):
        bad = dict(saved.backend, **{field: edit(saved.backend[field].copy())})
        with pytest.raises(ValueError, match=message):
            store.import_state(bad)
        after = store.export_state()
        assert all(after[k].tobytes() == before[k].tobytes() for k in before), field


def copy_set(prefix, folder):
    os.makedirs(folder, exist_ok=True)
    for suffix in (".pgm", ".yaml", mapfile.SUFFIX, saveset.MANIFEST_SUFFIX):
        shutil.copy(prefix + suffix, os.path.join(folder, "map" + suffix))
    return os.path.join(folder, "map")


def test_corrupt_truncated_and_old_version_files_fail_naming_the_file(whole, tmp_path):
    prefix = os.path.join(whole["out_dir"], "map")
    original = open(prefix + mapfile.SUFFIX, "rb").read()

    # Changed after saving: the manifest says so.
    corrupt = copy_set(prefix, str(tmp_path / "corrupt"))
    with open(corrupt + mapfile.SUFFIX, "r+b") as f:
        f.seek(len(original) // 2)
        f.write(b"\xff" * 16)
    with pytest.raises(mapfile.MapFileError, match=r"corrupt/map\.slam\.npz: corrupt or changed since it was saved"):
        mapfile.load(corrupt)

    # Truncated, no manifest: the reader itself.
    truncated = copy_set(prefix, str(tmp_path / "truncated"))
    os.unlink(truncated + saveset.MANIFEST_SUFFIX)
    with open(truncated + mapfile.SUFFIX, "wb") as f:
        f.write(original[: len(original) // 3])
    with pytest.raises(mapfile.MapFileError, match=r"truncated/map\.slam\.npz: truncated or not a saved map"):
        mapfile.load(truncated)

    # Another format version.
    old = copy_set(prefix, str(tmp_path / "old"))
    arrays = loaded_arrays(old)
    arrays["format_version"] = np.array(0, dtype=np.int64)
    saveset.write_set(old, {mapfile.SUFFIX: lambda path: np.savez(open(path, "wb"), **arrays)})
    with pytest.raises(
        mapfile.MapFileError,
        match=r"old/map\.slam\.npz: format version 0, this build reads " r"version %d" % mapfile.FORMAT_VERSION,
    ):
        mapfile.load(old)

    # Consistent file, inconsistent content: the pipeline refuses it before replacing anything.
    inconsistent = copy_set(prefix, str(tmp_path / "inconsistent"))
    arrays = loaded_arrays(inconsistent)
    arrays["kf/kf_num_ranges"] = arrays["kf/kf_num_ranges"] * 2
    saveset.write_set(inconsistent, {mapfile.SUFFIX: lambda path: np.savez(open(path, "wb"), **arrays)})
    with pytest.raises(
        mapfile.MapFileError,
        match=r"inconsistent/map\.slam\.npz: does not load: import_state: " r"scan_ranges_mm must hold",
    ):
        SlamPipeline(config(mode="continue", map={"load_path": inconsistent}))

    missing = str(tmp_path / "nothing_here")
    with pytest.raises(mapfile.MapFileError, match="nothing_here.slam.npz: no such file"):
        mapfile.load(missing)
    # The saved map is untouched by all this.
    assert open(prefix + mapfile.SUFFIX, "rb").read() == original


def test_modes_need_a_map_and_the_offline_runner_names_a_bad_one(office_bag, tmp_path, capsys):
    with pytest.raises(ConfigError, match="mode localization needs map/load_path"):
        config(mode="localization")
    with pytest.raises(ConfigError, match="mode must be one of"):
        config(mode="navigate")
    assert (
        offline.main(
            [
                office_bag,
                "--out",
                str(tmp_path / "out"),
                "--mode",
                "localization",
                "--map",
                str(tmp_path / "absent"),
                "--no-progress",
            ]
        )
        == 2
    )
    assert "absent.slam.npz: no such file" in capsys.readouterr().err
    assert not os.path.exists(str(tmp_path / "out" / "map.pgm"))


def world_walls(resolution):
    cfg = load_sim_config("kinect")
    world = load_world(cfg.world)
    return map_scoring.world_reference(world, resolution, cfg.robot.base_link_z + cfg.sensor.mount[2]).walls


def test_continue_on_a_map_saved_halfway_agrees_with_mapping_the_whole_bag(whole, halfway, continued):
    events = continued["metrics"]["mode_events"]
    assert len(events) == 2 and "mapping continues" in events[1], events
    resumed = float(events[1].split()[0])
    assert resumed - float(events[0].split()[0]) <= 1.0  # a known pose is on the map within a second
    walls = world_walls(0.05)
    scores = {}
    for name, result in (("whole", whole), ("halfway", halfway), ("continued", continued)):
        points, res = map_scoring.map_occupied_points(os.path.join(result["out_dir"], "map.yaml"))
        scores[name] = map_scoring.score_points(points, walls)
        print(
            "%-9s occupied %5d, mean %.4f m, ghosts %.4f, coverage %.3f"
            % (name, scores[name].occupied, scores[name].mean, scores[name].ghost_fraction, scores[name].coverage)
        )
    w, c = scores["whole"], scores["continued"]
    assert scores["halfway"].coverage < w.coverage - 0.1  # the second half adds rooms ...
    assert abs(c.coverage - w.coverage) <= 0.01  # ... which the continued map has as the whole one does
    assert abs(c.mean - w.mean) <= 0.05 * 0.2  # within a fifth of a cell on average
    assert c.ghost_fraction <= w.ghost_fraction + 0.005
    # Cell for cell: the continued map's walls lie on the whole map's.
    ours, _ = map_scoring.map_occupied_points(os.path.join(continued["out_dir"], "map.yaml"))
    theirs, _ = map_scoring.map_occupied_points(os.path.join(whole["out_dir"], "map.yaml"))
    lo = np.minimum(ours.min(axis=0), theirs.min(axis=0)) - 1.0
    mask = np.zeros(
        tuple((np.ceil((np.maximum(ours.max(axis=0), theirs.max(axis=0)) + 1.0 - lo) / 0.05).astype(int))[::-1]),
        dtype=bool,
    )
    ij = np.floor((theirs - lo) / 0.05).astype(int)
    mask[ij[:, 1], ij[:, 0]] = True
    against_whole = map_scoring.score_points(ours, map_scoring.Raster(mask, 0.05, lo[0], lo[1]))
    print(
        "continued vs whole: mean %.4f m, ghosts %.4f, coverage %.3f"
        % (against_whole.mean, against_whole.ghost_fraction, against_whole.coverage)
    )
    assert against_whole.mean <= 0.05 and against_whole.coverage >= 0.95
    # One map: the saved keyframe store holds both sessions, the landmarks are the first session's and more.
    saved = loaded_arrays(os.path.join(continued["out_dir"], "map"))
    first = loaded_arrays(os.path.join(halfway["out_dir"], "map"))
    n_first = first["kf/kf_pose"].shape[0]
    assert saved["kf/kf_pose"].shape[0] > 1.5 * n_first
    assert set(first["ekf/feature_ids"]) <= set(saved["kf/landmark_id"]) | set(saved["kf/alias"][:, 0])


def pose_errors(result):
    truth = read_tum(os.path.join(result["out_dir"], "trajectory_ground_truth.tum"))
    est = read_tum(os.path.join(result["out_dir"], "trajectory_estimate.tum"))
    index = np.clip(np.searchsorted(truth[:, 0], est[:, 0]), 0, len(truth) - 1)
    assert np.max(np.abs(truth[index, 0] - est[:, 0])) < 0.011
    g = truth[index]
    xy = np.hypot(est[:, 1] - g[:, 1], est[:, 2] - g[:, 2])
    yaw = np.abs(np.arctan2(np.sin(est[:, 3] - g[:, 3]), np.cos(est[:, 3] - g[:, 3])))
    return est[:, 0] - est[0, 0], xy, yaw


def test_continue_from_no_guess_finds_the_robot_before_adding_landmarks(office_bag, halfway, tmp_path):
    """Continue on the halfway map with map/global_localization (20 s of the second half): the
    global search finds the robot, then the filter is on the map, then mapping resumes; the pose is
    centimetres from the truth."""
    result = run(
        office_bag,
        tmp_path / "continued_global",
        start=HALF,
        end=HALF + 20.0,
        params={
            "mode": "continue",
            "map": {"load_path": os.path.join(halfway["out_dir"], "map"), "global_localization": True},
        },
    )
    events = result["metrics"]["mode_events"]
    assert len(events) == 3 and "found on the map by the global search" in events[0], events
    assert "pose set to" in events[1] and "mapping continues" in events[2]
    found = float(events[0].split()[0])
    t, xy, _ = pose_errors(result)
    first = float(read_tum(os.path.join(result["out_dir"], "trajectory_estimate.tum"))[0, 0])
    after = t + first > found + 2.0
    print(
        "continue from no guess: found after %.1f s, then RMSE %.4f m, max %.4f m"
        % (found - first, math.sqrt(np.mean(xy[after] ** 2)), xy[after].max())
    )
    assert after.sum() > 100 and math.sqrt(np.mean(xy[after] ** 2)) <= 0.05


def test_localization_from_a_wrong_guess_converges(localized):
    """1 m / 20 deg off at the start: within 10 s of driving the error is below 5 cm and stays there (RMSE, p95;
    the map itself is good to about 2 cm)."""
    t, xy, yaw = pose_errors(localized)
    assert xy[0] > 0.7
    converged = t[np.argmax(xy <= 0.05)]
    after = t >= converged
    rmse = float(np.sqrt(np.mean(xy[after] ** 2)))
    print(
        "localization: converged after %.1f s; then RMSE %.4f m, p95 %.4f m, max %.4f m, yaw p95 %.4f rad; "
        "mean step %.2f ms"
        % (
            converged,
            rmse,
            np.percentile(xy[after], 95),
            xy[after].max(),
            np.percentile(yaw[after], 95),
            localized["metrics"]["mean_step_ms"],
        )
    )
    assert converged <= 10.0
    assert rmse <= 0.05 and np.percentile(xy[after], 95) <= 0.05 and np.percentile(yaw[after], 95) <= 0.02
    assert "trajectory_optimized.tum" not in localized["files"]  # no keyframes of its own


def test_localization_never_changes_the_loaded_map(whole, localized):
    before = loaded_arrays(os.path.join(whole["out_dir"], "map"))
    after = loaded_arrays(os.path.join(localized["out_dir"], "map"))
    assert mapfile.checksum(before) == mapfile.checksum(after)
    assert after["ekf/feature_ids"].size == before["ekf/feature_ids"].size
    for suffix in (".pgm", ".yaml"):
        assert (
            open(os.path.join(whole["out_dir"], "map" + suffix), "rb").read()
            == open(os.path.join(localized["out_dir"], "map" + suffix), "rb").read()
        )
    # ... while the pose moved over the whole route.
    assert not np.array_equal(before["ekf/state"][:3], after["ekf/state"][:3])
    metrics = json.load(open(os.path.join(localized["out_dir"], "metrics.json")))
    assert metrics["features"] == before["ekf/feature_ids"].size


def test_set_pose_is_checked_and_taken_at_the_next_scan(whole):
    pipeline = SlamPipeline(config(mode="localization", map={"load_path": os.path.join(whole["out_dir"], "map")}))
    with pytest.raises(ValueError, match="symmetric positive definite"):
        pipeline.set_pose((1.0, 2.0, 0.0), -np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        pipeline.set_pose((np.nan, 2.0, 0.0))
    pipeline.set_pose((1.0, 2.0, 0.5), np.diag([0.04, 0.04, 0.01]))
    assert pipeline.pose_request[0].tolist() == [1.0, 2.0, 0.5]
    assert pipeline.occupancy() is not None  # the loaded map, before any scan


def test_a_kidnapped_robot_is_reported_lost_and_found_again_by_the_global_search(office_bag, whole):
    """Localization; at scan 400 the pose jumps 2.9 m / 34 deg (set with a small covariance, as a
    wrong /initialpose would, or as a robot carried away looks to the filter): after map/lost_scans
    scans that match nothing the loss is reported once, by name; the global search then finds the
    robot on its own (no pose given) and the error is back to centimetres."""
    from ekf_rgbd_slam import bagio

    cfg = config(mode="localization", map={"load_path": os.path.join(whole["out_dir"], "map"), "lost_scans": 20})
    notices = []
    run = offline.OfflineRun(cfg, lambda key, message: notices.append((key, message)))
    pipeline = run.frontend.pipeline
    kidnapped_at = None
    with bagio.open_bag(
        office_bag, ground_truth_topic="/ground_truth", odom_frame=cfg.odom_frame, base_frame=cfg.base_frame
    ) as bag:
        for ev in bag.messages():
            run.feed(ev)
            if kidnapped_at is None and pipeline.processed_count == 400:
                kidnapped_at = pipeline.last_stamp
                x, y, theta = pipeline.pose
                pipeline.set_pose((x + 2.3, y + 1.7, theta + 0.6), np.diag([0.01**2, 0.01**2, 0.005**2]))
            found = [t for t, what in pipeline.mode_events if what.startswith("found on the map")]
            until = min(found + [kidnapped_at + 10.0]) + 30.0 if kidnapped_at is not None else None
            if until is not None and pipeline.last_stamp > until:
                break
    lost = [m for k, m in notices if k == "lost"]
    assert len(lost) == 1 and "lost: 20 scans in a row did not match the map" in lost[0]
    assert "searching the map globally" in lost[0] and pipeline.lost_count == 1
    found = [t for t, what in pipeline.mode_events if what.startswith("found on the map by the global search")]
    assert len(found) == 1 and not pipeline.searching
    assert found[0] - kidnapped_at < 10.0
    truth = dict((round(t, 3), p) for t, *p in run.ground_truth)
    late = [(t, x, y) for t, x, y, _ in pipeline.trajectory if t > found[0] + 2.0]
    errors = [
        math.hypot(x - truth[round(t, 3)][0], y - truth[round(t, 3)][1]) for t, x, y in late if round(t, 3) in truth
    ]
    rmse = math.sqrt(np.mean(np.square(errors)))
    print(
        "kidnap: found again %.1f s after (%d searches); from 2 s after that RMSE %.4f m, "
        "max %.4f m" % (found[0] - kidnapped_at, pipeline.searches, rmse, max(errors))
    )
    assert len(errors) > 100 and rmse <= 0.05 and max(errors) <= 0.1


def test_core_set_pose_and_restore_map_check_their_input(whole):
    saved = mapfile.load(os.path.join(whole["out_dir"], "map"))
    slam = EkfSlam(config().ekf)
    slam.set_snapshot(saved.ekf)
    reference = slam.map_reference()
    before = slam.get_snapshot()
    for pose, cov, message in (
        ((np.nan, 0.0, 0.0), np.eye(3), "finite"),
        ((0.0, 0.0, 0.0), np.diag([1.0, -1.0, 1.0]), "positive definite"),
        ((0.0, 0.0, 0.0), np.array([[1.0, 0.5, 0], [0.0, 1.0, 0], [0, 0, 1.0]]), "symmetric"),
    ):
        with pytest.raises(ValueError, match=message):
            slam.set_pose(pose, cov)
    slam.set_pose((1.0, 2.0, 3.0), np.diag([0.04, 0.04, 0.01]))
    P = slam.covariance
    assert np.all(P[:3, 3:] == 0.0) and np.array_equal(P[3:, 3:], before["covariance"][3:, 3:])
    assert np.array_equal(slam.state[3:], before["state"][3:]) and slam.pose.tolist() == [1.0, 2.0, 3.0]
    other = EkfSlam(config().ekf)
    with pytest.raises(ValueError, match="restore_map: the filter has 0 features, the map %d" % slam.num_features):
        other.restore_map(reference)
    slam.restore_map(reference)
    assert np.array_equal(slam.state[3:], before["state"][3:])


def continue_with_a_kidnap(bag, prefix, **map_params):
    """Continue mode on the map at prefix from the true start pose, the first 75 s of the bag; at scan 400 the
    mapping filter's pose jumps 2.9 m / 34 deg with a small covariance, behind the pipeline's back (so the filter is
    sure of a wrong pose while odometry and scans go on from the true one: a robot carried off, as the filter sees
    it). Returns (pipeline, run, kidnap stamp, feature ids at the kidnap, feature ids when the loss was reported,
    notices)."""
    from ekf_rgbd_slam import bagio

    cfg = config(
        mode="continue",
        map=dict(
            {
                "load_path": prefix,
                "initial_pose": [0.0, 0.0, 0.0],
                "initial_sigma_xy": 0.01,
                "initial_sigma_theta": 0.005,
            },
            **map_params,
        ),
    )
    notices = []
    run = offline.OfflineRun(cfg, lambda key, message: notices.append((key, message)))
    pipeline = run.frontend.pipeline
    kidnapped_at, ids_at_kidnap, ids_at_loss = None, None, None
    with bagio.open_bag(
        bag, ground_truth_topic="/ground_truth", odom_frame=cfg.odom_frame, base_frame=cfg.base_frame
    ) as b:
        for ev in b.messages(end=b.start_time + 75.0):
            run.feed(ev)
            if ids_at_loss is None and pipeline.lost_count:
                ids_at_loss = set(pipeline.slam.features().ids.tolist())
            if kidnapped_at is None and pipeline.processed_count == 400:
                kidnapped_at = pipeline.last_stamp
                ids_at_kidnap = set(pipeline.slam.features().ids.tolist())
                x, y, theta = pipeline.pose
                assert not pipeline.localizing  # mapping
                pipeline.slam.set_pose((x + 2.3, y + 1.7, theta + 0.6), np.diag([0.01**2, 0.01**2, 0.005**2]))
    return pipeline, run, kidnapped_at, ids_at_kidnap, ids_at_loss, notices


def final_errors(pipeline, run, seconds=10.0):
    truth = dict((round(t, 3), p) for t, *p in run.ground_truth)
    end = pipeline.trajectory[-1][0]
    return np.array(
        [
            math.hypot(x - truth[round(t, 3)][0], y - truth[round(t, 3)][1])
            for t, x, y, _ in pipeline.trajectory
            if t > end - seconds and round(t, 3) in truth
        ]
    )


def test_a_kidnap_while_continuing_to_map_is_detected_the_map_held_and_mapping_resumes(office_bag, whole):
    """Continue mode, mapping into the whole-route map, kidnapped at scan 400 (continue_with_a_kidnap): the scans
    then see walls where the map is free; after map/lost_scans of them the loss is reported once, the map is held
    (localizing: no landmark added), the global search finds the robot, and mapping resumes on the map (once the
    pose's sigma is below map/localized_sigma_*: 18 s later here, the walls in view first fix it across the corridor
    only). With the
    check off (map/lost_free_fraction 0) the same kidnap goes unnoticed and the filter maps on metres off."""
    prefix = os.path.join(whole["out_dir"], "map")
    pipeline, run, kidnapped_at, at_kidnap, at_loss, notices = continue_with_a_kidnap(office_bag, prefix)
    lost = [m for k, m in notices if k == "lost"]
    assert len(lost) == 1 and "lost while mapping: 30 scans in a row saw walls where the map is free" in lost[0]
    events = [(t, what) for t, what in pipeline.mode_events if t >= kidnapped_at]
    kinds = [what.split(":")[0].split(" (")[0] for _, what in events]
    assert kinds[:4] == [
        "lost while mapping",
        "found on the map by the global search",
        "pose set to",
        "on the map",
    ], kinds
    lost_at, found_at = events[0][0], events[1][0]
    errors = final_errors(pipeline, run)
    print(
        "continue, kidnapped at %.1f s: lost reported %.1f s after, found %.1f s after that; %d landmarks added "
        "before the loss was reported; last 10 s RMSE %.4f m, max %.4f m"
        % (
            kidnapped_at - run.ground_truth[0][0],
            lost_at - kidnapped_at,
            found_at - lost_at,
            len(at_loss - at_kidnap),
            math.sqrt(np.mean(errors**2)),
            errors.max(),
        )
    )
    assert lost_at - kidnapped_at <= 3.5 and found_at - lost_at <= 10.0
    assert len(at_loss - at_kidnap) <= 5  # measured 3 (the kidnap seen for 3 s: a few promoted lines)
    assert len(errors) > 50 and math.sqrt(np.mean(errors**2)) <= 0.05
    assert pipeline.lost_count == 1 and not pipeline.localizing  # mapping again
    # The check off: unnoticed.
    pipeline, run, _, _, _, notices = continue_with_a_kidnap(office_bag, prefix, lost_free_fraction=0.0)
    errors = final_errors(pipeline, run)
    print("the check off: last 10 s RMSE %.3f m" % math.sqrt(np.mean(errors**2)))
    assert pipeline.lost_count == 0 and not [m for k, m in notices if k == "lost"]
    assert errors.min() > 1.0


OLD_BOX = [2.1, 2.4, 2.9, 3.4]  # room S1's big box ...
NEW_BOX = [[2.5, 2.3], [3.1, 2.9], [2.5, 3.5], [1.9, 2.9]]  # ... turned by 45 deg (a polygon about its centre)


@pytest.fixture(scope="module")
def moved_furniture_bag(tmp_path_factory):
    """The office world with room S1's box turned by 45 deg (OLD_BOX -> NEW_BOX), the route's first 60 s (room S1,
    around the box)."""
    import dataclasses

    import yaml

    from ekf_rgbd_slam.sim.world import world_path

    folder = tmp_path_factory.mktemp("moved_furniture")
    with open(world_path("office")) as f:
        data = yaml.safe_load(f)
    data["boxes"].remove(OLD_BOX)
    data["polygons"].append(NEW_BOX)
    world = folder / "office_moved.yaml"
    world.write_text(yaml.safe_dump(data))
    bag = str(folder / "office_moved.bag")
    record_bag(dataclasses.replace(load_sim_config("kinect"), duration=60.0, world=str(world)), bag)
    return bag


def test_short_term_landmarks_absorb_moved_furniture_and_never_enter_the_map(moved_furniture_bag, whole, tmp_path):
    """Localization on the whole-route map (the box as it was) in the world with the box turned: with
    map/short_term_features the moved box's faces enter the filter as short-term landmarks, are tracked, expire
    (map/short_term_seconds, _distance), and the saved map is the loaded one (checksum); tracking stays at
    centimetres, as with the window off."""
    prefix = os.path.join(whole["out_dir"], "map")
    results = {}
    for n in (0, 20):
        results[n] = run(
            moved_furniture_bag,
            tmp_path / ("short_term_%d" % n),
            params={"mode": "localization", "map": {"load_path": prefix, "short_term_features": n}},
        )
    rmse = {}
    for n, result in results.items():
        t, xy, _ = pose_errors(result)
        rmse[n] = float(np.sqrt(np.mean(xy[t > 5.0] ** 2)))
    m = results[20]["metrics"]
    print(
        "moved furniture: RMSE %.4f m with short-term landmarks (%d entered, %d scan lines matched to them, %d "
        "dropped, %d at the end), %.4f m without"
        % (
            rmse[20],
            m["short_term_entered"],
            m["short_term_matches"],
            m["short_term_dropped"],
            m["short_term_landmarks"],
            rmse[0],
        )
    )
    # measured: 2 entered (the turned box's two faces in view), 86 matches to them, both dropped by the end
    assert m["short_term_entered"] >= 1 and m["short_term_dropped"] >= 1 and m["short_term_matches"] >= 40
    assert results[0]["metrics"]["short_term_matches"] == 0
    assert rmse[20] <= 0.05 and rmse[20] <= rmse[0] + 0.01
    before = loaded_arrays(prefix)
    after = loaded_arrays(os.path.join(results[20]["out_dir"], "map"))
    assert mapfile.checksum(before) == mapfile.checksum(after)
    assert after["ekf/feature_ids"].size == before["ekf/feature_ids"].size


def test_the_global_search_on_its_worker_answers_a_scan_later_carried_by_the_odometry(office_bag, whole):
    """background=True (the node's pipeline): the search runs on its worker with a copy of the window; here each
    search is let finish before the next scan (the worker waited for), so its answer is taken one scan after the
    scan it searched for and carried to it by the odometry: the robot is found, map -> odom stays identity while
    it searches (no dead-reckoned pose passed off as one on the map), and the error after is centimetres."""
    from ekf_rgbd_slam import bagio

    cfg = config(
        mode="localization", map={"load_path": os.path.join(whole["out_dir"], "map"), "global_localization": True}
    )
    run = offline.OfflineRun(cfg, lambda key, message: None, background=True)
    pipeline = run.frontend.pipeline
    started, map_to_odom_while_searching = [], []
    with bagio.open_bag(
        office_bag, ground_truth_topic="/ground_truth", odom_frame=cfg.odom_frame, base_frame=cfg.base_frame
    ) as bag:
        for ev in bag.messages(end=bag.start_time + 20.0):
            count = pipeline.processed_count
            run.feed(ev)
            if pipeline.processed_count > count:
                if pipeline.searching:
                    map_to_odom_while_searching.append(pipeline.map_to_odom.copy())
                if pipeline.search_worker.busy:
                    started.append(pipeline.last_stamp)
                    pipeline.search_worker.wait()
    found = [t for t, what in pipeline.mode_events if what.startswith("found on the map by the global search")]
    assert len(found) == 1 and not pipeline.searching
    assert found[0] > started[pipeline.searches - 1]  # taken at a later scan than the one it searched for
    # map -> odom held (identity: never found before) while it searched
    assert len(map_to_odom_while_searching) >= 10 and np.all(np.array(map_to_odom_while_searching) == 0.0)
    truth = dict((round(t, 3), p) for t, *p in run.ground_truth)
    errors = [
        math.hypot(x - truth[round(t, 3)][0], y - truth[round(t, 3)][1])
        for t, x, y, _ in pipeline.trajectory
        if t > found[0] + 2.0 and round(t, 3) in truth
    ]
    print(
        "search on the worker: found %.1f s after the first scan (%d searches), then RMSE %.4f m"
        % (found[0] - pipeline.trajectory[0][0], pipeline.searches, math.sqrt(np.mean(np.square(errors))))
    )
    assert len(errors) > 100 and math.sqrt(np.mean(np.square(errors))) <= 0.05
