"""Sub-cell refinement of the scan matcher (backend/scan_link_refine, ekf/motion_match_refine): the correlative
match (Olson 2009) is refined by point-to-line ICP (Censi 2008) on the directions the response bounds. In a room
with a true motion that is no multiple of the search grid, the refined pose is a fraction of a cell off the truth
and better than the correlative one; its covariance is never more confident than the errors it makes (NEES over
noisy scans), and a corridor's free direction stays free."""

import dataclasses

import numpy as np
import pytest
from slam_core import _core
from slam_core.backend import BackendConfig

import test_scan_link as T

# A 7 x 5 m room with two boxes: every direction bounded.
ROOM = np.array(
    [
        [-3.0, -2.0, 4.0, -2.0],
        [4.0, -2.0, 4.0, 3.0],
        [4.0, 3.0, -3.0, 3.0],
        [-3.0, 3.0, -3.0, -2.0],
        [0.5, 0.5, 1.0, 1.2],
        [-1.0, 1.5, -2.0, 1.0],
    ]
)
# The front end's motion-check settings: 5 cm cells.
MOTION = dataclasses.replace(
    BackendConfig(), scan_link_resolution=0.05, scan_link_window_xy=0.3, scan_link_window_theta=0.15
)


def matches(seed, refine, config=MOTION, sigma=0.01):
    rng = np.random.default_rng(seed)
    a = (0.0, 0.0, 0.0)
    # sub-cell motion: 0.2 m +- 3 cm, heading +- 0.05 rad
    b = (0.213 + 0.03 * rng.standard_normal(), 0.017 + 0.03 * rng.standard_normal(), 0.05 * rng.standard_normal())
    truth = T.between(a, b)
    guess = truth + [0.04, -0.03, 0.02]
    c = dataclasses.replace(config, scan_link_refine=refine).to_cpp()
    ok, rel, cov, _ = _core.match_scans(
        T.scan_at(a, ROOM, rng, sigma),
        T.scan_at(b, ROOM, rng, sigma),
        T.ANGLE_MIN,
        T.INCREMENT,
        0.12,
        T.RANGE_MAX,
        guess,
        c,
    )
    assert ok
    e = np.asarray(rel) - truth
    return e, np.asarray(cov)


def test_refinement_recovers_a_sub_cell_offset():
    seeds = range(12)
    refined = np.array([matches(s, True, sigma=0.003)[0] for s in seeds])
    correlative = np.array([matches(s, False, sigma=0.003)[0] for s in seeds])
    rms_r, rms_c = np.sqrt((refined**2).mean(0)), np.sqrt((correlative**2).mean(0))
    # Measured (seeds 0-11): refined rms (x, y, theta) 0.8 mm, 0.3 mm, 0.25 mrad; correlative 22 mm, 20 mm, 4.8 mrad
    # (its peak snaps to the 5 cm grid around the guess).
    assert np.hypot(rms_r[0], rms_r[1]) < 0.1 * MOTION.scan_link_resolution
    assert rms_r[2] < 0.001
    assert np.hypot(rms_r[0], rms_r[1]) < 0.5 * np.hypot(rms_c[0], rms_c[1])
    assert rms_r[2] < 0.5 * rms_c[2]


@pytest.mark.parametrize("config", [MOTION, BackendConfig()], ids=["motion", "link"])
def test_refined_covariance_is_not_overconfident(config):
    nees = []
    for s in range(20):
        e, cov = matches(s, True, config)
        assert np.all(np.linalg.eigvalsh(cov) > 0.0)
        nees.append(float(e @ np.linalg.solve(cov, e)))
    # 3 dof: a mean of 3 is consistent. The Gauss-Newton covariance alone (without the floor at the correlative
    # response) measured a mean of ~5 in this room (link settings): overconfident.
    assert np.mean(nees) < 3.0


def test_corridor_free_direction_stays_free_when_refined():
    a, b = (0.0, 0.0, 0.0), (0.25, 0.02, 0.01)
    truth = T.between(a, b)
    guess = truth + [0.03, 0.0, 0.0]
    rng = np.random.default_rng(0)
    sa, sb = T.scan_at(a, T.CORRIDOR, rng), T.scan_at(b, T.CORRIDOR, rng)

    def match(refine):
        c = dataclasses.replace(BackendConfig(), scan_link_refine=refine).to_cpp()
        return _core.match_scans(sa, sb, T.ANGLE_MIN, T.INCREMENT, 0.12, T.RANGE_MAX, guess, c)

    ok, rel, cov, _ = match(True)
    assert ok
    assert cov[0, 0] > 100.0
    assert abs(rel[1] - truth[1]) < 0.005 and abs(rel[2] - truth[2]) < 0.003
    # the free direction is not moved by the refinement: it stays where the correlative match put it
    _, rel_c, _, _ = match(False)
    assert abs(rel[0] - rel_c[0]) < 1e-9
