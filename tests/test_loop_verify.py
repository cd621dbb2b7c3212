"""Loop-closure verification (slam_core._core.loop_verify_score, what detect_loop computes): the fraction of the
keyframe's beam endpoints at the hypothesis within loop_verify_tolerance of the old keyframes' endpoints, counted over
the endpoints near an old endpoint. A corridor shifted by one width fools that count: one wall lands on the old opposite
wall and the other wall falls where the old scans saw nothing near, so it is not counted. With
backend/loop_verify_free_space the endpoints an old scan saw through (its beams at that bearing returned well beyond
them) count too, unexplained: here the old scans saw through the corridor's doors into the rooms, across where the
shifted hypothesis puts the current scan's other wall."""

import dataclasses
import math

import numpy as np
import pytest
from ekf_rgbd_slam.sim.sensors import cast_rays
from slam_core import _core
from slam_core.backend import BackendConfig

ANGLE_MIN, N_BEAMS, RANGE_MIN, RANGE_MAX = 0.0, 360, 0.12, 30.0
INCREMENT = 2 * math.pi / N_BEAMS
WIDTH = 3.0


def _wall(y, doors, x0=-10.0, x1=10.0):
    out, a = [], x0
    for d0, d1 in doors:
        out.append([a, y, d0, y])
        a = d1
    return out + [[a, y, x1, y]]


# A 3 m corridor (walls y = -1.5 and y = +1.5) with four 1.5 m doors on each side into rooms to y = -6 and +6.
DOORS = [(-6.0, -4.5), (-3.0, -1.5), (1.5, 3.0), (4.5, 6.0)]
WORLD = np.array(
    _wall(-1.5, DOORS)
    + _wall(1.5, DOORS)
    + [[-10.0, 6.0, 10.0, 6.0], [-10.0, -6.0, 10.0, -6.0], [10.0, -6.0, 10.0, 6.0], [-10.0, -6.0, -10.0, 6.0]]
)
MIN_SCORE = BackendConfig().loop_min_score


def scan_at(pose, rng, sigma=0.01):
    angles = pose[2] + ANGLE_MIN + INCREMENT * np.arange(N_BEAMS)
    r = cast_rays(np.asarray(pose[:2], dtype=float), angles, WORLD, RANGE_MAX)
    r = r + rng.normal(0.0, sigma, r.shape)
    r[~(r <= RANGE_MAX)] = np.inf
    return [float(v) for v in r]


def score(pose, free_space, seed=0):
    rng = np.random.default_rng(seed)
    old_poses = [(-0.5, 0.1, 0.0), (0.0, 0.0, 0.05)]
    old = [scan_at(p, rng) for p in old_poses]
    current = scan_at((0.4, -0.1, 0.02), rng)  # where the robot really is
    config = dataclasses.replace(BackendConfig(), loop_verify_free_space=free_space).to_cpp()
    return _core.loop_verify_score(
        current,
        np.asarray(pose, dtype=float),
        old,
        [np.asarray(p, dtype=float) for p in old_poses],
        ANGLE_MIN,
        INCREMENT,
        RANGE_MIN,
        RANGE_MAX,
        config,
    )


@pytest.mark.parametrize("shift", [WIDTH, -WIDTH])
def test_a_corridor_shifted_by_one_width_fails_only_with_the_free_space_check(shift):
    hypothesis = (0.4, -0.1 + shift, 0.02)
    # Without the check the shifted corridor passes loop_min_score: one wall lands on the old opposite wall, the
    # other wall is not counted. The old scans saw through the doors across where the other wall now lies.
    assert score(hypothesis, free_space=False) > MIN_SCORE + 0.02
    assert score(hypothesis, free_space=True) < MIN_SCORE - 0.02


@pytest.mark.parametrize("free_space", [False, True])
def test_the_true_pose_stays_verified(free_space):
    assert score((0.4, -0.1, 0.02), free_space) > 0.95
    # A few centimetres off (a hypothesis is never exact) still passes.
    assert score((0.45, -0.07, 0.03), free_space) > MIN_SCORE + 0.1
