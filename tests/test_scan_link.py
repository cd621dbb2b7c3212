"""Scan links of the keyframe back end (slam_core._core.match_scans): correlative scan matching of a keyframe's raw
scan against the previous keyframe's, with the covariance of the response distribution. A corridor seen with only
its two long walls does not show the motion along it: the link must leave that direction free (the old behaviour of
clipping it to the search window would claim ~9 cm where the truth is unknown); a door gap or a cross wall bounds
it, and the match then recovers the true motion where odometry is off by a carpet-like 10 %."""

import math

import numpy as np
import pytest
from ekf_rgbd_slam.sim.sensors import cast_rays
from slam_core import _core
from slam_core.backend import BackendConfig

ANGLE_MIN, N_BEAMS, RANGE_MAX = 0.0, 360, 3.5
INCREMENT = 2 * math.pi / N_BEAMS


def scan_at(pose, segments, rng, sigma=0.01):
    """A 360-beam LDS-like scan (0.12-3.5 m) from pose = (x, y, theta) with Gaussian range noise."""
    angles = pose[2] + ANGLE_MIN + INCREMENT * np.arange(N_BEAMS)
    r = cast_rays(pose[:2], angles, segments, RANGE_MAX)
    r = r + rng.normal(0.0, sigma, r.shape)
    r[~(r <= RANGE_MAX)] = np.inf
    return [float(v) for v in r]


def between(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    d = np.asarray(b[:2]) - np.asarray(a[:2])
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], b[2] - a[2]])


def link(segments, a, b, guess, seed=0):
    rng = np.random.default_rng(seed)
    return _core.match_scans(
        scan_at(a, segments, rng),
        scan_at(b, segments, rng),
        ANGLE_MIN,
        INCREMENT,
        0.12,
        RANGE_MAX,
        np.asarray(guess, dtype=float),
        BackendConfig().to_cpp(),
    )


CORRIDOR = np.array([[-50.0, -1.0, 50.0, -1.0], [-50.0, 1.0, 50.0, 1.0]])  # 2 m wide, featureless
# The same corridor with door gaps (1 m) on both sides, as the loop world has.
DOORS = np.array([[-50.0, -1.0, -0.5, -1.0], [0.5, -1.0, 50.0, -1.0], [-50.0, 1.0, 1.5, 1.0], [2.5, 1.0, 50.0, 1.0]])


def test_featureless_corridor_leaves_the_motion_along_it_free():
    a, b = (0.0, 0.0, 0.0), (0.25, 0.02, 0.01)
    truth = between(a, b)
    guess = truth + [0.03, 0.0, 0.0]  # odometry over-reads the travel
    ok, rel, cov, overlap = link(CORRIDOR, a, b, guess)
    assert ok and overlap > 0.9
    # Across the corridor and in heading the walls bound the match: accurate and confident.
    assert abs(rel[1] - truth[1]) < 0.01 and cov[1, 1] < 0.02**2
    assert abs(rel[2] - truth[2]) < 0.005 and cov[2, 2] < 0.01**2
    # Along it nothing is observed: no information (not the window's 0.15 m passed off as a measurement).
    assert cov[0, 0] > 100.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_door_gaps_bound_the_motion_along_the_corridor(seed):
    a, b = (0.0, 0.0, 0.0), (0.25, -0.03, -0.02)
    truth = between(a, b)
    guess = truth + [0.025, 0.02, 0.01]  # a 10 % over-read of the travel, and some drift
    ok, rel, cov, _ = link(DOORS, a, b, guess, seed)
    assert ok
    assert cov[0, 0] < 0.04**2  # bounded along the corridor by the door jambs
    err = rel - truth
    # Measured (seeds 0-2): |err_x| 0.0003-0.0036 m with sigma_x 0.028-0.031 m (odometry: 0.025 m off).
    assert abs(err[0]) < 0.015 and abs(err[0]) < 2.5 * math.sqrt(cov[0, 0]) + 0.005
    assert abs(err[1]) < 0.01 and abs(err[2]) < 0.005


def test_no_overlap_gives_no_link():
    a, b = (0.0, 0.0, 0.0), (0.25, 0.0, 0.0)
    rng = np.random.default_rng(0)
    other = np.array([[10.0, 10.0, 10.5, 10.0]])
    ok, *_ = _core.match_scans(
        scan_at(a, CORRIDOR, rng),
        scan_at(b, other, rng),
        ANGLE_MIN,
        INCREMENT,
        0.12,
        RANGE_MAX,
        between(a, b),
        BackendConfig().to_cpp(),
    )
    assert not ok


def test_config_is_validated():
    from slam_core.backend import KeyframeBackend
    from slam_core.ekf import EkfConfig

    import dataclasses

    with pytest.raises(ValueError, match="scan_link_sigma"):
        KeyframeBackend(dataclasses.replace(BackendConfig(), scan_link_sigma=0.0), EkfConfig())
