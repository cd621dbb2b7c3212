"""TUM I/O and scoring: relation metric, ATE and RPE (evo) on hand-made cases with known answers, and on the Intel
reference (itself: zero) and the Intel log's odometry (much larger on loops)."""

import json
import math
import re

import numpy as np
import pytest

from ekf_rgbd_slam import carmen, scoring
from ekf_rgbd_slam.trajectory import Trajectory2D, TumFormatError, read_tum, write_tum


def _rigid(poses, theta, tx, ty):
    c, s = math.cos(theta), math.sin(theta)
    p = np.asarray(poses, dtype=np.float64)
    return np.column_stack([c * p[:, 0] - s * p[:, 1] + tx, s * p[:, 0] + c * p[:, 1] + ty, p[:, 2] + theta])


def test_tum_round_trip_keeps_order_and_yaw(tmp_path):
    traj = Trajectory2D([5.0, 3.25, 4.0], [[1.0, -2.0, 3.1], [0.5, 0.25, -3.1], [0.0, 0.0, 0.0]])
    p = tmp_path / "t.tum"
    write_tum(str(p), traj, header="test\ntwo lines")
    back = read_tum(str(p))
    np.testing.assert_array_equal(back.stamps, [5.0, 3.25, 4.0])
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-6)
    assert p.read_text().splitlines()[:2] == ["# test", "# two lines"]


@pytest.mark.parametrize(
    "line, what",
    [
        ("1 2 3", "expected 8 fields"),
        ("1 2 3 0 x 0 0 1", "not a number"),
        ("1 2 3 0 0.5 0 0 0.866", "rotation is not about z only"),
    ],
)
def test_tum_errors_name_the_line(tmp_path, line, what):
    p = tmp_path / "bad.tum"
    p.write_text("# c\n0 0 0 0 0 0 0 1\n%s\n" % line)
    with pytest.raises(TumFormatError, match="bad.tum:3: %s" % what):
        read_tum(str(p))


def test_nearest_indices_unsorted_and_missing():
    stamps = [10.0, 9.0, 11.0, 10.5]
    idx = scoring.nearest_indices(stamps, [9.02, 10.49, 12.0, 10.2, 8.0], max_dt=0.05)
    assert idx.tolist() == [1, 3, -1, -1, -1]
    assert scoring.nearest_indices([], [1.0], 0.05).tolist() == [-1]


def test_relation_metric_hand_made(tmp_path):
    rel_path = tmp_path / "r.relations"
    rel_path.write_text(
        "# header\n# section: local\n0 1 1 0 0\n1 2 1 0 0\n0 5 1 0 0\n" "# section: loop\n0 2 2 0 6.2\n"
    )
    rels = scoring.read_relations(str(rel_path))
    assert list(rels) == ["local", "loop"] and len(rels["local"].t_i) == 3
    # pose 0 turned by 0.1 rad; pose 2 off by 0.1 m sideways; t = 5 has no pose (missing)
    est = Trajectory2D([0.0, 1.01, 2.0], [[0.0, 0.0, 0.1], [1.0, 0.0, 0.0], [2.0, 0.1, 0.0]])
    trans, rot, used = scoring.relation_errors(est, rels["local"], max_dt=0.05)
    assert used.tolist() == [True, True, False]
    np.testing.assert_allclose(trans, [2.0 * math.sin(0.05), 0.1], atol=1e-12)  # |(cos .1 - 1, -sin .1)|
    np.testing.assert_allclose(rot, [0.1, 0.0], atol=1e-12)
    local, loop = scoring.score_relations(est, rels)
    assert (local.total, local.used, local.coverage) == (3, 2, pytest.approx(2.0 / 3.0))
    assert local.trans_mean == pytest.approx((2.0 * math.sin(0.05) + 0.1) / 2)
    assert local.trans_std == pytest.approx(abs(2.0 * math.sin(0.05) - 0.1) / 2)
    assert (local.rot_mean, local.rot_std) == (pytest.approx(0.05), pytest.approx(0.05))
    # loop: d = pose 2 in pose 0's frame; z_theta 6.2 wraps to 6.2 - 2 pi
    c, s = math.cos(0.1), math.sin(0.1)
    d = (c * 2.0 + s * 0.1, -s * 2.0 + c * 0.1, -0.1)
    assert loop.trans_mean == pytest.approx(math.hypot(d[0] - 2.0, d[1]))
    assert loop.rot_mean == pytest.approx(abs(-0.1 - (6.2 - 2.0 * math.pi)))
    assert scoring.score_relations(Trajectory2D([], np.zeros((0, 3))), rels)[0].coverage == 0.0


def test_straddles_marks_pairs_with_an_event_between_their_stamps():
    rel = scoring.Relations(np.array([1.0, 1.0, 5.0, 9.0, 4.0]), np.array([3.0, 6.0, 8.0, 12.0, 2.0]), np.zeros((5, 3)))
    # events at 4 and 10: [1, 3) none, [1, 6) 4, [5, 8) none, [9, 12) 10, [2, 4) (t_j before t_i) none
    assert scoring.straddles(rel, [10.0, 4.0]).tolist() == [False, True, False, True, False]
    assert not scoring.straddles(rel, []).any()
    # the scan of the correction published its pose before it: an event at the earlier stamp straddles, at the later not
    assert scoring.straddles(rel, [5.0]).tolist() == [False, True, True, False, False]
    assert scoring.straddles(rel, [8.0]).tolist() == [False, False, False, False, False]


def test_ate_toy_known_answer():
    ref = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 0.0], [0.0, 2.0, 0.0]])
    delta = 0.1  # each corner pushed out from the centroid by delta: the best rigid fit leaves exactly delta
    out = (ref[:, :2] - 1.0) / math.sqrt(2.0)
    est = ref.copy()
    est[:, :2] += delta * out
    stamps = [0.0, 1.0, 2.0, 3.0]
    ref_t = Trajectory2D(stamps, ref)
    est_t = Trajectory2D(stamps, _rigid(est, 0.7, 5.0, -3.0))
    for align in ("se2", "se3"):
        a = scoring.ate(ref_t, est_t, align=align)
        assert (a.rmse, a.max, a.matched) == (pytest.approx(delta, abs=1e-9), pytest.approx(delta, abs=1e-9), 4)
    shifted = Trajectory2D(stamps, ref + [0.3, 0.4, 0.0])
    assert scoring.ate(ref_t, shifted, align="none").rmse == pytest.approx(0.5)
    assert scoring.ate(ref_t, shifted, align="se2").rmse == pytest.approx(0.0, abs=1e-9)


def test_ate_matches_by_stamp_not_position():
    ref = Trajectory2D([2.0, 1.0, 3.0, 4.0], [[2.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]])
    est = Trajectory2D([1.001, 2.0, 3.0, 9.0, 4.0], [[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [7.0, 0, 0], [4.0, 0, 0]])
    a = scoring.ate(ref, est, align="none", max_dt=0.01)
    assert a.matched == 4 and a.rmse == pytest.approx(0.0)


def test_rpe_toy_known_answer():
    k = np.arange(11, dtype=np.float64)
    ref = Trajectory2D(k, np.column_stack([k, np.zeros(11), np.zeros(11)]))
    scaled = Trajectory2D(k, np.column_stack([1.1 * k, np.zeros(11), np.zeros(11)]))
    r = scoring.rpe(ref, scaled, delta=1, delta_unit="frames")
    assert (r.pairs, r.trans_rmse, r.rot_rmse) == (10, pytest.approx(0.1), pytest.approx(0.0, abs=1e-6))
    turning = Trajectory2D(k, np.column_stack([k, np.zeros(11), 0.02 * k]))
    r = scoring.rpe(ref, turning, delta=2, delta_unit="frames")
    assert r.rot_rmse == pytest.approx(math.degrees(0.04)) and r.pairs == 5


@pytest.fixture(scope="module")
def intel(shared_data):
    ref_dir = shared_data / "reference"
    return (
        read_tum(str(ref_dir / "intel-lab.tum")),
        scoring.read_relations(str(ref_dir / "intel-lab.relations")),
        carmen.odometry_trajectory(carmen.read_log(str(shared_data / "carmen" / "intel-lab.openloop.log"))),
    )


def test_intel_reference_scores_zero_against_itself(intel):
    ref, rels, _ = intel
    assert len(ref) == 2672 and {k: len(v.t_i) for k, v in rels.items()} == {"local": 1935, "loop": 2000}
    for s in scoring.score_relations(ref, rels):
        assert s.coverage == 1.0 and s.trans_mean < 1e-5 and s.rot_mean < 1e-5
    assert scoring.ate(ref, ref, max_dt=0.05).rmse < 1e-9


def test_intel_odometry_scores_much_worse(intel, capsys):
    ref, rels, odom = intel
    local, loop = scoring.score_relations(odom, rels)
    a = scoring.ate(ref, odom, align="se2", max_dt=0.05)
    r = scoring.rpe(ref, odom, delta=1.0, delta_unit="m", max_dt=0.05)
    with capsys.disabled():
        print("\nIntel log odometry vs reference:\n" + scoring.format_table([local, loop], a, r))
    assert local.coverage == loop.coverage == 1.0
    assert local.trans_mean == pytest.approx(0.0190, abs=5e-4) and loop.trans_mean == pytest.approx(1.273, abs=5e-3)
    assert loop.trans_mean > 15 * 0.075  # GMapping's corrected trajectory: ~0.075 m on the loops
    assert a.rmse == pytest.approx(0.868, abs=5e-3) and a.matched == 2672


def test_cli_writes_json(shared_data, tmp_path, capsys):
    ref_dir = shared_data / "reference"
    out = tmp_path / "score.json"
    assert (
        scoring.main(
            [
                str(ref_dir / "intel-lab.tum"),
                "--relations",
                str(ref_dir / "intel-lab.relations"),
                "--reference",
                str(ref_dir / "intel-lab.tum"),
                "--json",
                str(out),
            ]
        )
        == 0
    )
    doc = json.loads(out.read_text())
    assert doc["relation_scores"]["loop"]["used"] == 2000 and doc["relation_scores"]["loop"]["coverage"] == 1.0
    assert doc["ate"]["rmse"] < 1e-9 and doc["ate"]["matched"] == 2672
    assert re.search(r"^loop +2000/2000 +100.0%  0.0000 \+- 0.0000", capsys.readouterr().out, re.M)
    assert scoring.main([str(tmp_path / "missing.tum"), "--relations", str(ref_dir / "intel-lab.relations")]) == 2
