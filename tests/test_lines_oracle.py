"""The C++ split-and-merge against the NumPy oracle (tests/line_oracle.py) on hundreds of random scans.

Both run the same steps with the same float64 formulas, so they agree to rounding: same number of lines, same
supporting beams, rho/alpha within 1e-9. A threshold decision that lands within rounding of its threshold could
legitimately differ (a tie); random noisy scenes make that improbable, and none is tolerated here.
"""

import math

import numpy as np

import line_oracle
from slam_core.lines import LineExtractor, LineExtractorConfig

DEG = math.pi / 180.0
GEOMETRIES = [  # (angle_min, angle_increment, num, range_max): Kinect-like, LDS-like (full circle), lidar, Intel
    (-29 * DEG, 58 * DEG / 639, 640, 4.5),
    (0.0, 1.0 * DEG, 360, 12.0),
    (-135 * DEG, 0.25 * DEG, 1081, 30.0),
    (-90 * DEG, 1.0 * DEG, 180, 50.0),
]


def random_scene(rng):
    """Walls of a random room with random boxes, a random sensor pose inside and a random scan of it."""
    w, h = rng.uniform(2.0, 10.0, 2)
    walls = [[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]]
    for _ in range(rng.integers(0, 5)):
        x, y = rng.uniform(0.5, w - 0.5), rng.uniform(0.5, h - 0.5)
        a, b, t = rng.uniform(0.1, 1.0), rng.uniform(0.1, 1.0), rng.uniform(-math.pi, math.pi)
        c = np.array([[0, 0], [a, 0], [a, b], [0, b], [0, 0]]) @ [
            [math.cos(t), math.sin(t)],
            [-math.sin(t), math.cos(t)],
        ]
        walls += [[x + c[i, 0], y + c[i, 1], x + c[i + 1, 0], y + c[i + 1, 1]] for i in range(4)]
    pose = (rng.uniform(0.3, w - 0.3), rng.uniform(0.3, h - 0.3), rng.uniform(-math.pi, math.pi))
    angle_min, increment, num, range_max = GEOMETRIES[rng.integers(len(GEOMETRIES))]
    if rng.random() < 0.3:  # clockwise scanner
        angle_min, increment = angle_min + (num - 1) * increment, -increment
    ranges = line_oracle.simulate_scan(walls, angle_min + np.arange(num) * increment, pose)
    ranges = ranges + rng.normal(0.0, rng.choice([0.0, 0.005, 0.02]), num)
    ranges[rng.random(num) < rng.choice([0.0, 0.05, 0.3])] = np.nan
    return ranges, angle_min, increment, range_max


def test_cpp_matches_numpy_oracle_on_random_scans():
    rng = np.random.default_rng(2024)
    total_lines = 0
    for trial in range(300):
        ranges, angle_min, increment, range_max = random_scene(rng)
        config = LineExtractorConfig()
        if trial % 3 == 1:
            config = LineExtractorConfig(
                split_thres=rng.uniform(0.03, 0.2),
                inter_thres=rng.uniform(0.1, 0.5),
                min_points=int(rng.integers(2, 12)),
                dist_thres=rng.uniform(0.0, 0.3),
                ang_thres=rng.uniform(0.0, 0.5),
                min_length=rng.uniform(0.0, 0.5),
            )
        sensor_pose = tuple(rng.uniform(-0.3, 0.3, 3)) if trial % 2 else (0.0, 0.0, 0.0)
        upside_down = trial % 5 == 4
        lines = LineExtractor(config).extract(
            ranges, angle_min, increment, 0.05, range_max, sensor_pose=sensor_pose, upside_down=upside_down
        )
        expected = line_oracle.extract(
            ranges,
            angle_min,
            increment,
            0.05,
            range_max,
            sensor_pose=sensor_pose,
            upside_down=upside_down,
            split_thres=config.split_thres,
            inter_thres=config.inter_thres,
            min_points=config.min_points,
            dist_thres=config.dist_thres,
            ang_thres=config.ang_thres,
            range_sigma=config.range_sigma,
            min_length=config.min_length,
        )
        assert len(lines) == len(expected), trial
        total_lines += len(lines)
        for i, line in enumerate(expected):
            assert list(lines.index_span[i]) == [line["first"], line["last"]], trial
            assert lines.num_points[i] == line["num_points"]
            assert abs(lines.rho[i] - line["rho"]) < 1e-9
            assert abs(math.remainder(lines.alpha[i] - line["alpha"], 2 * math.pi)) < 1e-9
            assert np.allclose(lines.covariance[i], line["covariance"], rtol=1e-6, atol=1e-18)
            assert np.allclose(lines.endpoints[i], [line["start"], line["end"]], atol=1e-9)
            assert abs(lines.residual_rms[i] - line["residual_rms"]) < 1e-9
    assert total_lines > 1000  # the scenes are not trivially empty
