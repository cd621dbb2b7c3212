"""Loop-closure proposal (the back end's detect_loop): which hypothesis a revisit proposes.

A store built directly (import_state): three old keyframes in an 8 m x 4 m room with a short box on one side; the
newest keyframe, 60 m of travel later, stands where the first pass did but its estimate has drifted by 0.7 m, and it
sees the walls and a box that now stands on the opposite side of the room (moved). The room is symmetric under a half
turn: turned by pi about the room's centre the walls fall on the walls and the moved box on the old box, five lines
against the true pose's four. Ranked by compatible lines (the default) the half-turn wins; with
backend/loop_search_angle_sigmas the heading window is the odometry's own heading uncertainty since the old keyframes
(here 0.05 rad per keyframe step), which a half turn is far outside, and the true pose is proposed. On Örebro the
first revisit's wrong proposals were of this kind (headings pi/2 and pi away from the estimate; the unbounded window
of loop_search_growth rad per metre let them compete).

backend/loop_verify_hypotheses verifies the best distinct hypotheses and takes the best verified one if its score beats
every other's by loop_verify_margin (else the place is ambiguous and nothing is proposed): on Örebro a hypothesis
shifted along a corridor had more lines than the true one (5 against 4) and a worse score (0.89 against 1.00)."""

import dataclasses
import math

import numpy as np
import pytest
from ekf_rgbd_slam.sim.sensors import cast_rays
from slam_core import backend as kf
from slam_core.ekf import EkfConfig

N_BEAMS, RANGE_MIN, RANGE_MAX = 360, 0.1, 20.0
ANGLE_MIN, INCREMENT = -math.pi, 2 * math.pi / N_BEAMS
WALLS = [[-4.0, -2.0, 4.0, -2.0], [4.0, -2.0, 4.0, 2.0], [4.0, 2.0, -4.0, 2.0], [-4.0, 2.0, -4.0, -2.0]]
BOX = [2.0, -1.2, 2.8, -0.4]  # first pass (diagonal: no shift along a wall maps it onto a wall)
MOVED_BOX = [-2.0, 1.2, -2.8, 0.4]  # the box turned by pi about the room's centre (the newest keyframe's world)
SIGMA_Z = 0.01


def line_of(seg):
    """(rho >= 0, alpha) of the segment's infinite line [map]."""
    p, q = np.array(seg[:2]), np.array(seg[2:])
    d = q - p
    n = np.array([-d[1], d[0]]) / np.hypot(*d)
    rho = float(n @ p)
    if rho < 0:
        n, rho = -n, -rho
    return rho, math.atan2(n[1], n[0])


def to_robot(pose, p):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = np.asarray(p) - np.asarray(pose[:2])
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def observe(pose, seg):
    """The filter's normalised observation (rho >= 0, alpha) of a segment and its robot-frame endpoints."""
    e0, e1 = to_robot(pose, seg[:2]), to_robot(pose, seg[2:])
    return line_of(list(e0) + list(e1)), np.stack([e0, e1])


def ranges_at(pose, segments):
    angles = pose[2] + ANGLE_MIN + INCREMENT * np.arange(N_BEAMS)
    r = cast_rays(np.asarray(pose[:2], dtype=float), angles, np.asarray(segments, dtype=float), RANGE_MAX)
    mm = np.where(np.isfinite(r), np.round(r * 1000.0), 65535)
    return mm.astype(np.uint16)


def build_store(
    estimate, truth, heading_sigma=0.05, old_world=WALLS + [BOX], new_world=WALLS + [MOVED_BOX], new_matches=()
):
    """Old keyframes 0-2 (landmarks 0-3 the walls, 4 the box) and keyframe 3 at `truth`, estimated at `estimate`,
    its lines unmatched (the filter did not recognise the place) but for new_matches: (index in new_world, landmark)
    pairs the filter matched (the landmark then seen by keyframe 3 too)."""
    old_poses = [(-0.8, 0.1, 0.0), (0.0, 0.0, 0.05), (0.8, -0.1, 0.1)]
    kfs = []
    for k, pose in enumerate(old_poses):
        kfs.append((pose, pose, 0.8 * k, [(j, seg) for j, seg in enumerate(old_world)], ranges_at(pose, old_world)))
    matched = dict(new_matches)
    new_lines = [(matched.get(i, -1), seg) for i, seg in enumerate(new_world)]
    kfs.append((estimate, truth, 60.0, new_lines, ranges_at(truth, new_world)))
    a = {name: [] for name in kf.STATE_FIELDS}
    for k, (est, true_pose, path, lines, ranges) in enumerate(kfs):
        a["kf_stamp"].append(float(k))
        a["kf_pose"].append(est)
        a["kf_filter_pose"].append(est)
        a["kf_odometry"].append((0.8, 0.0, 0.0) if k else (0.0, 0.0, 0.0))
        a["kf_odometry_covariance"].append(np.diag([0.01, 0.01, heading_sigma**2 if k else 0.0]))
        a["kf_path_length"].append(path)
        a["kf_num_lines"].append(len(lines))
        a["kf_num_ranges"].append(len(ranges))
        a["kf_scan_geometry"].append((ANGLE_MIN, INCREMENT, RANGE_MIN, RANGE_MAX))
        a["kf_scan_mount"].append((0.0, 0.0, 0.0, 0.0))
        for lm, seg in lines:
            z, ends = observe(true_pose, seg)
            a["line_landmark"].append(lm)
            a["line_z"].append(z)
            a["line_R"].append(np.diag([SIGMA_Z**2, SIGMA_Z**2]))
            a["line_ends"].append(ends)
            a["line_loop"].append(0)
        a["scan_ranges_mm"].extend(ranges.tolist())
        a["record_stamp"].append(float(k))
        a["record_keyframe"].append(k)
        a["record_relative"].append((0.0, 0.0, 0.0))
    for j, seg in enumerate(old_world):
        a["landmark_id"].append(j)
        a["landmark_m"].append(line_of(seg))
        a["landmark_ends"].append(np.array(seg).reshape(2, 2))
        a["landmark_keyframes"].append((0, 3 if j in matched.values() else 2))
    out = {
        name: np.array(a[name], dtype=dtype).reshape((-1,) + shape) for name, (dtype, shape) in kf.STATE_FIELDS.items()
    }
    out["alias"] = np.zeros((0, 2), dtype=np.int64)
    out["since"] = np.zeros(3)
    out["since_covariance"] = np.zeros(9)
    out["scalars"] = np.array([0.0, -1e300, 0.0, 0.0, 0.0])
    out["flags"] = np.array([1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.int64)
    return out


TRUTH = (0.1, 0.05, 0.02)
ESTIMATE = (0.7, 0.4, 0.06)  # drifted by 0.7 m and 0.04 rad


# A search radius that covers the drift (0.7 m) but not the room's wall-to-wall shifts (4 m: half the scan then falls
# where the old scans saw nothing and is not counted, which verification alone does not tell from the truth).
BASE = kf.BackendConfig(loop_search_radius_max=2.0)


def propose(config, estimate=ESTIMATE, truth=TRUTH, **store_args):
    backend = kf.KeyframeBackend(config, EkfConfig())
    backend.import_state(build_store(estimate, truth, **store_args))
    job = backend.make_job(False)
    assert job.detect_loop
    return kf.solve(job).loop


def pose_error(loop, pose):
    return math.hypot(loop.pose[0] - pose[0], loop.pose[1] - pose[1]), abs(
        math.remainder(loop.pose[2] - pose[2], 2 * math.pi)
    )


# The half turn about the room's centre of the true pose.
HALF_TURN = (-TRUTH[0], -TRUTH[1], math.remainder(TRUTH[2] + math.pi, 2 * math.pi))


def test_the_half_turn_with_more_lines_wins_the_default_ranking():
    loop = propose(BASE)
    # Measured: 5 lines at the half turn (score 1.00: the symmetric walls and the box explain every endpoint).
    assert loop.proposed and loop.num_lines == 5
    xy, th = pose_error(loop, HALF_TURN)
    assert xy < 0.05 and th < 0.02, loop.pose


@pytest.mark.parametrize("hypotheses", [1, 5])
def test_the_odometry_heading_window_proposes_the_true_pose(hypotheses):
    config = dataclasses.replace(BASE, loop_search_angle_sigmas=3.0, loop_verify_hypotheses=hypotheses)
    loop = propose(config)
    assert loop.proposed and loop.num_lines == 4
    xy, th = pose_error(loop, TRUTH)
    assert xy < 0.05 and th < 0.02, loop.pose
    assert loop.score > 0.9 and loop.score - loop.score_at_estimate > 0.2


def test_a_bounded_heading_window_proposes_the_true_pose():
    """backend/loop_search_angle_max: however far the robot has travelled, a hypothesis turned further than this from
    the estimate is not a candidate (the half turn is pi away; the true pose 0.02 rad)."""
    loop = propose(dataclasses.replace(BASE, loop_search_angle_max=0.5))
    assert loop.proposed and loop.num_lines == 4
    xy, th = pose_error(loop, TRUTH)
    assert xy < 0.05 and th < 0.02, loop.pose
    # the bound applies to the sigma window too
    loop = propose(
        dataclasses.replace(BASE, loop_search_angle_sigmas=3.0, loop_search_angle_max=0.5), heading_sigma=1.2
    )
    assert loop.proposed and pose_error(loop, TRUTH)[1] < 0.02


def test_a_large_heading_uncertainty_opens_the_window_again():
    # 1.2 rad of heading sigma since the old keyframes: the half turn is inside 3 sigmas again and wins on lines.
    config = dataclasses.replace(BASE, loop_search_angle_sigmas=3.0)
    loop = propose(config, heading_sigma=1.2)
    assert loop.proposed and loop.num_lines == 5
    assert pose_error(loop, HALF_TURN)[1] < 0.02


def test_two_places_that_explain_the_scan_alike_are_ambiguous():
    # Without the heading window the half turn (score 1.00) and the true pose (0.94: the moved box's endpoints are
    # unexplained) both verify: with loop_verify_hypotheses the best must beat the runner-up by loop_verify_margin,
    # so nothing is proposed; with no margin the higher score (the half turn) is.
    config = dataclasses.replace(BASE, loop_verify_hypotheses=5)
    loop = propose(config)
    assert not loop.proposed
    assert loop.score > 0.95 and pose_error(loop, HALF_TURN)[1] < 0.02
    loop = propose(dataclasses.replace(config, loop_verify_margin=0.0))
    assert loop.proposed and pose_error(loop, HALF_TURN)[1] < 0.02


def test_the_proposal_options_are_checked():
    for bad in (
        {"loop_search_angle_sigmas": -1.0},
        {"loop_search_angle_max": 0.0},
        {"loop_search_angle_max": 3.5},
        {"loop_verify_hypotheses": 0},
        {"loop_verify_margin": 1.5},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            kf.KeyframeBackend(dataclasses.replace(kf.BackendConfig(), **bad), EkfConfig())


def test_a_wall_s_other_face_is_not_paired_with_it():
    """backend/loop_line_sides. The newest keyframe stands east of the room, in a corridor that continues its north
    and south walls, and sees the room's east wall from outside: its outer face, 0.2 m east of the inner face the old
    keyframes mapped. Without sides the outer face pairs with the inner face's landmark (the same line but for the
    0.2 m) and the proposal is the truth shifted by the wall's thickness; with them it pairs with nothing and the two
    parallel walls left cannot fix a pose: nothing is proposed (the heading window bounded to keep out the half turn,
    which sees the outer face as the inner one from inside the room)."""
    corridor = [[4.2, -2.0, 9.0, -2.0], [9.0, 2.0, 4.2, 2.0], [4.2, -2.0, 4.2, 2.0]]
    truth, estimate = (4.7, 0.0, math.pi - 0.02), (5.3, -0.2, math.pi + 0.03)
    args = dict(estimate=estimate, truth=truth, old_world=WALLS, new_world=corridor)
    config = dataclasses.replace(BASE, loop_search_angle_max=0.5)
    loop = propose(config, **args)
    assert loop.proposed and loop.num_lines == 3 and (2, 1) in list(loop.associations)  # outer face -> inner face
    xy, th = pose_error(loop, (truth[0] - 0.2, truth[1], truth[2]))
    assert xy < 0.02 and th < 0.01, loop.pose
    assert not propose(dataclasses.replace(config, loop_line_sides=True), **args).proposed


def test_a_line_the_filter_matched_anchors_a_corridor_revisit():
    """backend/loop_seen_anchors. The newest keyframe is back in a mapped corridor, its estimate 0.5 m across it
    (the drift of a loop), and sees the two walls and a cabinet's front (old landmarks, all parallel: they fix the
    position across the corridor and the heading, not along it) and the corridor's end wall, which the filter
    re-identified (its gate allows the error, which is along the wall). Seen now, the end wall is no candidate: no
    crossing pair of old lines exists and nothing is proposed. As an anchor it pairs with its own line only, fixes the
    position along the corridor, and the truth is proposed, closing on the three old lines (the anchor's pair is an
    identity already, not an association). As on the simulator's campus and loop_short revisits."""
    corridor = [[-10.0, -1.0, 10.0, -1.0], [10.0, 1.0, -10.0, 1.0], [1.0, -0.7, 2.5, -0.7], [10.0, -1.0, 10.0, 1.0]]
    truth, estimate = (0.1, 0.05, 0.02), (0.1, 0.55, 0.04)
    args = dict(estimate=estimate, truth=truth, old_world=corridor, new_world=corridor, new_matches=[(3, 3)])
    config = dataclasses.replace(BASE, loop_search_angle_max=0.5)
    assert not propose(config, **args).proposed
    loop = propose(dataclasses.replace(config, loop_seen_anchors=True), **args)
    assert loop.proposed and loop.num_lines == 3
    assert sorted(lm for _, lm in loop.associations) == [0, 1, 2]
    xy, th = pose_error(loop, truth)
    assert xy < 0.02 and th < 0.01, loop.pose
    # The anchors alone fix no closure: the same revisit with only the two walls old proposes nothing.
    args["old_world"], args["new_world"] = corridor[:2] + corridor[3:], corridor[:2] + corridor[3:]
    args["new_matches"] = [(2, 2)]
    assert not propose(dataclasses.replace(config, loop_seen_anchors=True), **args).proposed
