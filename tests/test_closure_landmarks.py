"""An accepted loop closure moves the keyframes after its anchor, and the landmarks first seen after the anchor must
move with them. In the world `loop_short` (lds.yaml, scan links on) the newest observation of one north-corridor
wall does not lie on it: placed from that observation alone (backend/closure_landmark_medoid false) the wall turns
27 deg, holds its true observations as outliers, and the closure check rolls the closure back (measured: 167 new
outlying lines, optimized ATE 0.304 m, map ghosts 15.3 %); placed at the medoid of its observations the closure holds
(0 new outlying lines, 0.118 m, 0.5 %). Offline runner, the same bag for both; maps scored in the ground-truth frame."""

import pytest

from conftest import record_sim_bag
from ekf_rgbd_slam import map_scoring, offline
from ekf_rgbd_slam.config import config_dir, load_config
from ekf_rgbd_slam.sim.world import load_world
from ekf_rgbd_slam.trajectory import read_tum


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp("loop_short_offline")
    return record_sim_bag(folder / "loop_short.bag", "--world", "loop_short", "--sensor", "lds", "--seed", "0")


def run(bag, out, medoid):
    config, _ = load_config(
        {"base_frame": "base_footprint", "backend": {"closure_landmark_medoid": medoid}}, "%s/lds.yaml" % config_dir()
    )
    m = offline.run_bag(str(bag), config, str(out), ground_truth_topic="/ground_truth", progress=False)["metrics"]
    points, _ = map_scoring.map_occupied_points(str(out / "map.yaml"))
    ghosts = map_scoring.score_points(points, map_scoring.world_reference(load_world("loop_short"), 0.05).walls)
    return m, ghosts.ghost_fraction


def test_closure_landmarks_at_their_observations_medoid_keep_the_closure(bag, tmp_path):
    newest, newest_ghosts = run(bag, tmp_path / "newest", False)
    medoid, medoid_ghosts = run(bag, tmp_path / "medoid", True)
    print(
        "newest: %s, ghosts %.3f; medoid: %s, ghosts %.3f"
        % (
            {k: newest[k] for k in ("loops_closed", "loops_rolled_back", "ate_rmse_optimized")},
            newest_ghosts,
            {k: medoid[k] for k in ("loops_closed", "loops_rolled_back", "ate_rmse_optimized")},
            medoid_ghosts,
        )
    )
    assert newest["loops_rolled_back"] >= 1 and newest["loops_closed"] == 0
    assert medoid["loops_closed"] == 1 and medoid["loops_rolled_back"] == 0
    # metrics.json names the scan at which each kept closure corrected the filter (a rolled-back one none)
    assert newest["loop_closure_stamps"] == []
    stamps = read_tum(str(tmp_path / "medoid" / "trajectory_estimate.tum")).stamps
    (closure,) = medoid["loop_closure_stamps"]
    assert abs(stamps - closure).min() < 1e-6 and stamps[0] < closure < stamps[-1]
    assert medoid["ate_rmse_optimized"] < 0.2 < newest["ate_rmse_optimized"]  # measured 0.118, 0.304 m
    assert medoid_ghosts < 0.02 < 0.1 < newest_ghosts  # measured 0.5 %, 15.3 %
