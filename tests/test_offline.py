"""The offline runner (no roscore): outputs, accuracy on a simulator bag, and bad input."""

import dataclasses
import json
import os
import subprocess

import numpy as np
import pytest

from conftest import REPO
from ekf_rgbd_slam import mapio, offline
from ekf_rgbd_slam.config import config_dir, load_config
from ekf_rgbd_slam.sim.recorder import record_bag
from ekf_rgbd_slam.sim.simulator import load_sim_config
from ekf_rgbd_slam.trajectory import read_tum

KINECT = os.path.join(config_dir(), "kinect.yaml")


@pytest.fixture(scope="module")
def office_bag(tmp_path_factory):
    """The demo's office world, Kinect-like sensor, default odometry noise: the whole route (>= 100 m)."""
    path = str(tmp_path_factory.mktemp("bags") / "office_kinect.bag")
    summary = record_bag(load_sim_config("kinect"), path)
    assert summary.distance >= 100.0
    return path


@pytest.fixture(scope="module")
def office_run(office_bag, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("run"))
    config, _ = load_config({}, KINECT)
    return offline.run_bag(office_bag, config, out, ground_truth_topic="/ground_truth", progress=False)


def test_outputs_are_complete_and_consistent(office_run):
    out = office_run["out_dir"]
    for name in (
        "map.pgm",
        "map.yaml",
        "lines.yaml",
        "trajectory_estimate.tum",
        "trajectory_odometry.tum",
        "trajectory_optimized.tum",
        "trajectory_ground_truth.tum",
        "map.png",
        "metrics.json",
        "filter.ekf.npz",
    ):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    assert not [n for n in os.listdir(out) if n.startswith(".")], "staging left behind"
    data, width, height, resolution, _ = mapio.load_map_as_map_server(os.path.join(out, "map.yaml"))
    assert resolution == 0.05 and width * height == data.size
    assert (data == 100).sum() > 500 and (data == 0).sum() > 10 * (data == 100).sum() / 2
    metrics = json.load(open(os.path.join(out, "metrics.json")))
    estimate = read_tum(os.path.join(out, "trajectory_estimate.tum"))
    assert len(estimate) == metrics["scans_processed"] > 4000
    assert np.all(np.diff(estimate.stamps) > 0)
    optimized = read_tum(os.path.join(out, "trajectory_optimized.tum"))
    assert np.array_equal(optimized.stamps, estimate.stamps)
    assert metrics["keyframes"] >= 200 and metrics["bundle_solves"] >= metrics["keyframes"]
    assert metrics["features"] >= 20 and np.isfinite(metrics["final_entropy"])


def test_accuracy_on_the_office_route(office_run):
    """Issue 5's acceptance numbers on the recorded demo route: ATE <= 0.05 m and <= 0.25 x odometry's."""
    m = office_run["metrics"]
    assert m["ground_truth_length"] >= 100.0
    assert m["ate_rmse_odometry"] > 0.1  # the odometry noise is real
    assert m["ate_rmse_estimate"] <= 0.05, m
    assert m["ate_rmse_estimate"] <= 0.25 * m["ate_rmse_odometry"], m
    # Bundle-adjusted at the end, the early poses take the loop closures' corrections too.
    assert m["ate_rmse_optimized"] <= 0.6 * m["ate_rmse_estimate"], m


def test_backend_off_writes_no_optimized_trajectory(office_bag, tmp_path):
    config, _ = load_config({"backend": {"enabled": False}}, KINECT)
    result = offline.run_bag(office_bag, config, str(tmp_path), end=20.0, progress=False)
    assert "trajectory_optimized.tum" not in result["files"]
    assert not os.path.exists(str(tmp_path / "trajectory_optimized.tum"))
    assert "keyframes" not in result["metrics"]


def test_optimized_trajectory_is_complete_when_the_path_is_capped(office_bag, tmp_path):
    """output/path_max_poses bounds ~path and trajectory_estimate.tum; the back end keeps every scan's pose
    relative to its keyframe, so the optimized trajectory still covers the whole run."""
    config, _ = load_config({"output": {"path_max_poses": 50}}, KINECT)
    result = offline.run_bag(office_bag, config, str(tmp_path), end=20.0, progress=False)
    optimized = read_tum(str(tmp_path / "trajectory_optimized.tum"))
    estimate = read_tum(str(tmp_path / "trajectory_estimate.tum"))
    assert len(estimate) == 50
    assert len(optimized) == result["metrics"]["scans_processed"] > 50


def _main(args, capsys):
    code = offline.main(args + ["--no-progress"])
    return code, capsys.readouterr().err


def test_the_script_passes_its_options_to_the_runner_not_to_catkin():
    """scripts/slam_offline sources the workspace's setup (env.sh): catkin's setup.bash must not see --help."""
    done = subprocess.run(
        [str(REPO / "scripts" / "slam_offline"), "--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage:") and "--param KEY=YAML" in done.stdout and not done.stderr


def test_missing_bag(tmp_path, capsys):
    code, err = _main([str(tmp_path / "nope.bag"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "nope.bag" in err and "no such" in err
    assert not (tmp_path / "o").exists()


def test_truncated_bag(office_bag, tmp_path, capsys):
    cut = tmp_path / "cut.bag"
    raw = open(office_bag, "rb").read()
    cut.write_bytes(raw[: len(raw) // 3])
    code, err = _main([str(cut), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "cut.bag" in err and "truncated" in err
    assert not (tmp_path / "o").exists()


def test_unsupported_version(office_bag, tmp_path, capsys):
    old = tmp_path / "old.bag"
    raw = open(office_bag, "rb").read()
    old.write_bytes(raw.replace(b"#ROSBAG V2.0", b"#ROSBAG V1.2", 1))
    code, err = _main([str(old), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "old.bag" in err and "1.2" in err
    assert not (tmp_path / "o").exists()


def test_no_scan_topic(office_bag, tmp_path, capsys):
    code, err = _main([office_bag, "--scan-topic", "/front_laser", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "/front_laser" in err and "/scan" in err  # names the missing topic and those there
    assert not (tmp_path / "o").exists()


def test_real_bag_with_bad_index(shared_data, tmp_path, capsys):
    # rosbags refuses its index, ROS's rosbag reads it: its 360 scans are read, and refused for want of odometry
    code, err = _main([str(shared_data / "bags" / "laser_scan_matcher_demo.bag"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "laser_scan_matcher_demo.bag" in err and "no scan on scan could be processed" in err
    assert "360 warnings" in err and "odom" in err
    assert not (tmp_path / "o").exists()


def test_unknown_config_key(office_bag, tmp_path, capsys):
    code, err = _main([office_bag, "--param", "ekf.gate_confidance=0.9", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "ekf.gate_confidance" in err


def test_start_end_window(office_bag, tmp_path):
    config, _ = load_config({}, KINECT)
    result = offline.run_bag(office_bag, config, str(tmp_path), start=10.0, end=40.0, progress=False)
    m = result["metrics"]
    assert 250 <= m["scans_processed"] <= 310  # 30 s of 10 Hz scans


def test_a_failure_after_mapping_still_writes_the_map(office_bag, tmp_path, monkeypatch, capsys):
    """A LinAlgError after mapping (then in smoothing, now the final bundle adjustment) exited 1 and wrote nothing:
    the whole run was lost."""
    from ekf_rgbd_slam.pipeline import SlamPipeline

    def broken(self):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(SlamPipeline, "finalize", broken)
    dead = os.fork()
    if dead == 0:
        os._exit(0)
    os.waitpid(dead, 0)
    out = tmp_path / "o"
    out.mkdir()
    (out / (".staging-%d-abcd" % dead)).mkdir()  # left by a killed run
    code, err = _main([office_bag, "--config", KINECT, "--out", str(out), "--end", "20"], capsys)
    assert code == 1 and "final optimization: LinAlgError: Singular matrix" in err and "Traceback" not in err
    for name in ("map.pgm", "map.yaml", "trajectory_estimate.tum", "trajectory_odometry.tum", "filter.ekf.npz"):
        assert os.path.getsize(out / name) > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["failed"] == ["final optimization: LinAlgError: Singular matrix"]
    assert "trajectory_optimized.tum" not in os.listdir(out)
    assert sorted(n for n in os.listdir(out) if n.startswith(".")) == []  # the stale staging folder is gone


@pytest.fixture(scope="module")
def loop_bag(tmp_path_factory):
    """The simulator's loop world (160 m corridor ring, 5.2 m of along-corridor drift at closure), LDS."""
    path = str(tmp_path_factory.mktemp("loop") / "loop_lds.bag")
    record_bag(dataclasses.replace(load_sim_config("lds"), world="loop"), path)
    return path


def test_loop_closed_by_the_back_end_on_its_worker_thread(loop_bag, tmp_path):
    """The node's way of running the back end (solves, the closure check and renders on a worker thread, results
    taken at later scans) on the loop world, whose closure the filter's gate cannot see: the closure is kept, the
    grid is re-rendered, and the optimized trajectory beats the filter alone by as much as the in-thread run does.
    Measured (10 cm walls, lds.yaml): filter alone 1.67 m ATE, odometry 1.81 m, back end in-thread 0.034 m, on the
    worker 0.034 m (the closure at keyframe 608 kept in both).

    Scan links off (lds.yaml has them on): they make each keyframe's solve ~3 ms longer, and fed as fast as the
    runner reads, the worker lags the scans further (with them: 0.036 m on the worker). The worker mechanism is what
    this test is about; at the bag's own rate the node keeps up (test_ros_loop_closure)."""
    config, _ = load_config(
        {"base_frame": "base_footprint", "backend": {"scan_link": False}}, os.path.join(config_dir(), "lds.yaml")
    )
    m = offline.run_bag(
        loop_bag, config, str(tmp_path), ground_truth_topic="/ground_truth", progress=False, background=True
    )["metrics"]
    assert m["loops_closed"] >= 1 and m["grid_renders"] >= 2, m
    assert not m.get("failed"), m
    assert m["ate_rmse_optimized"] < 0.1 * m["ate_rmse_odometry"], m
    assert m["ate_rmse_optimized"] < 0.2, m


def test_an_odometry_outage_skips_the_scans_inside_it(office_bag, tmp_path):
    """tf odometry missing for 8 s (a network cut, a stalled base driver) while scans keep coming: the scans inside
    the outage are skipped with a warning naming it, instead of being placed by interpolating the odometry over 8 s
    of turns; the first scan after it takes the whole motion, which the cumulative odometry has right."""
    from conftest import rewrite_bag

    first = []
    cut = (20.0, 28.0)  # [s] after the bag's start

    def edit(topic, t_ns, msg):
        first.append(t_ns) if not first else None
        inside = cut[0] <= (t_ns - first[0]) * 1e-9 <= cut[1]
        return [] if inside and topic in ("/tf", "/odom") else [(topic, t_ns, msg)]

    bag = rewrite_bag(office_bag, tmp_path / "outage.bag", edit, duration=46.0)  # the runs end at 45 s
    runs = {}
    for name, gap in (("guarded", 0.5), ("interpolated", 1e9)):
        config, _ = load_config({"input": {"max_odometry_gap": gap}}, KINECT)
        runs[name] = offline.run_bag(
            str(bag), config, str(tmp_path / name), end=45.0, ground_truth_topic="/ground_truth", progress=False
        )["metrics"]
    guarded, interpolated = runs["guarded"], runs["interpolated"]
    skipped = guarded["warnings_by_cause"]["odom_gap"]
    assert 70 <= skipped <= 85, guarded["warnings_by_cause"]  # 8 s of a 10 Hz scan
    assert "odom_gap" not in interpolated["warnings_by_cause"]
    assert guarded["scans_processed"] == interpolated["scans_processed"] - skipped
    # Measured: ATE 0.176 m guarded (0.032 m optimized), 1.58 m when the outage is interpolated (4.5 m off at the
    # end). The guarded filter's 0.176 m is one association after the outage, made while the pose is 0.47 m
    # uncertain (130.1 s: a far wall pulls the pose 0.22 m); the back end's robust solve does not follow it.
    assert guarded["ate_rmse_estimate"] < 0.25 * interpolated["ate_rmse_estimate"], (guarded, interpolated)
    assert guarded["ate_rmse_optimized"] <= 0.05, guarded


def test_the_map_covers_the_data_not_the_odometry_origin(office_bag, tmp_path):
    """A run whose first pose is 570 m from the odometry origin: the map starts at the data (it used to span the
    570 m from the origin, almost all unknown). Its area is at most 1.2 x the bounding box of what was seen."""
    from conftest import rewrite_bag
    import dataclasses as dc

    def shifted(t):
        return dc.replace(
            t,
            transform=dc.replace(
                t.transform, translation=dc.replace(t.transform.translation, x=t.transform.translation.x + 570.0)
            ),
        )

    def edit(topic, t_ns, msg):
        if topic == "/tf":
            msg = dc.replace(msg, transforms=[shifted(t) if t.header.frame_id == "odom" else t for t in msg.transforms])
        return [(topic, t_ns, msg)]

    bag = rewrite_bag(office_bag, tmp_path / "far.bag", edit, duration=61.0)  # the run ends at 60 s
    config, _ = load_config({}, KINECT)
    out = offline.run_bag(str(bag), config, str(tmp_path / "run"), end=60.0, progress=False)["out_dir"]
    data, width, height, resolution, origin = mapio.load_map_as_map_server(os.path.join(out, "map.yaml"))
    img = np.asarray(data).reshape(height, width)
    rows, cols = np.nonzero(img != -1)
    seen = (rows.max() - rows.min() + 1) * (cols.max() - cols.min() + 1)
    assert origin[0] > 540.0, origin
    assert width * height <= 1.2 * seen, (width, height, seen)


def test_scan_links_let_the_back_end_place_the_loop_error_where_it_was_made(loop_bag, tmp_path):
    """The loop world's drift is a 10 % odometry over-read on the carpet of one corridor. With odometry factors alone
    the back end closes the loop but spreads the 5.1 m correction over every corridor driven along the same axis
    (0.94 m ATE in bench_results/backend.md); scan links (backend/scan_link) see the door jambs and pillars that bound
    the motion along a corridor and replace the biased odometry there, so the correction lands on the carpet.
    Measured: optimized 0.144 m, filter 1.99 m, odometry 1.81 m (same run)."""
    config, _ = load_config(
        {"base_frame": "base_footprint", "backend": {"scan_link": True}}, os.path.join(config_dir(), "lds.yaml")
    )
    m = offline.run_bag(loop_bag, config, str(tmp_path), ground_truth_topic="/ground_truth", progress=False)["metrics"]
    assert m["loops_closed"] >= 1 and not m.get("failed"), m
    assert m["ate_rmse_optimized"] < 0.15 * m["ate_rmse_odometry"], m
    assert m["ate_rmse_optimized"] < 0.15 * m["ate_rmse_estimate"], m
    assert m["ate_rmse_optimized"] < 0.25, m
