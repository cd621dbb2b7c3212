"""Property tests: random and hostile inputs to the Python line-extraction API never crash, and every returned
line satisfies its invariants (rho >= 0, alpha in (-pi, pi], symmetric PSD covariance, num_points >= min_points,
endpoints on the line, index span inside the scan)."""
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from line_oracle import simulate_scan
from slam_core.lines import LineExtractor, LineExtractorConfig

EXTRACTORS = {method: LineExtractor(LineExtractorConfig(method=method, max_beams=5000))
              for method in ("split_and_merge", "ransac")}
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

hostile_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
hostile_range = st.one_of(hostile_float, st.floats(0.0, 20.0), st.sampled_from([0.0, -0.0, 1e-45, 3.4e38, 1e300]))


def check_invariants(lines, config, num_inputs):
    n = len(lines)
    assert lines.rho.shape == lines.alpha.shape == lines.num_points.shape == lines.residual_rms.shape == (n,)
    assert lines.covariance.shape == lines.endpoints.shape == (n, 2, 2) and lines.index_span.shape == (n, 2)
    assert np.all(np.isfinite(lines.rho)) and np.all(np.isfinite(lines.alpha))
    assert np.all(lines.rho >= 0.0)
    assert np.all(lines.alpha > -math.pi) and np.all(lines.alpha <= math.pi)
    assert np.all(lines.num_points >= config.min_points)
    assert np.all(lines.index_span >= 0) and np.all(lines.index_span < max(num_inputs, 1))
    assert np.all(np.isfinite(lines.covariance)) and np.all(np.isfinite(lines.residual_rms))
    assert np.array_equal(lines.covariance, np.transpose(lines.covariance, (0, 2, 1)))
    for i in range(n):
        eig = np.linalg.eigvalsh(lines.covariance[i])
        assert eig.min() >= -1e-9 * max(eig.max(), 1e-300), lines.covariance[i]
        assert lines.covariance[i, 0, 0] > 0 and lines.covariance[i, 1, 1] > 0
        normal = np.array([math.cos(lines.alpha[i]), math.sin(lines.alpha[i])])
        scale = max(1.0, np.abs(lines.endpoints[i]).max(), lines.rho[i])
        assert np.abs(lines.endpoints[i] @ normal - lines.rho[i]).max() <= 1e-9 * scale


def extract_or_value_error(method, *args, **kwargs):
    try:
        return EXTRACTORS[method].extract(*args, **kwargs)
    except ValueError:
        return None


@SETTINGS
@given(method=st.sampled_from(sorted(EXTRACTORS)),
       ranges=st.lists(hostile_range, max_size=400),
       angle_min=hostile_float, angle_increment=st.one_of(hostile_float, st.floats(-0.05, 0.05)),
       range_min=hostile_float, range_max=hostile_float,
       pose=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-10, 10)), upside_down=st.booleans())
def test_hostile_scans_raise_value_error_or_give_valid_lines(method, ranges, angle_min, angle_increment, range_min,
                                                            range_max, pose, upside_down):
    lines = extract_or_value_error(method, ranges, angle_min, angle_increment, range_min, range_max,
                                   sensor_pose=pose, upside_down=upside_down)
    if lines is not None:
        check_invariants(lines, EXTRACTORS[method].config, len(ranges))


@SETTINGS
@given(method=st.sampled_from(sorted(EXTRACTORS)), seed=st.integers(0, 2 ** 32 - 1),
       num=st.integers(0, 2000), fov=st.floats(0.1, 2 * math.pi), clockwise=st.booleans(),
       noise=st.sampled_from([0.0, 0.001, 0.02, 0.5]), dropout=st.floats(0.0, 1.0),
       corrupt=st.sampled_from([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e30]),
       pose=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-4, 4)), upside_down=st.booleans())
def test_corrupted_room_scans_give_valid_lines(method, seed, num, fov, clockwise, noise, dropout, corrupt, pose,
                                               upside_down):
    rng = np.random.default_rng(seed)
    walls = rng.uniform(-8, 8, (rng.integers(1, 8), 4))
    increment = fov / max(num, 1) * (-1 if clockwise else 1)
    ranges = simulate_scan(walls, increment * np.arange(num), tuple(rng.uniform(-1, 1, 3)))
    ranges = ranges + rng.normal(0.0, noise, num)
    ranges[rng.random(num) < dropout] = corrupt
    lines = EXTRACTORS[method].extract(ranges, 0.0, increment, 0.05, 30.0, sensor_pose=pose, upside_down=upside_down)
    check_invariants(lines, EXTRACTORS[method].config, num)


@SETTINGS
@given(method=st.sampled_from(sorted(EXTRACTORS)),
       points=st.lists(st.tuples(st.one_of(hostile_float, st.floats(-10, 10)),
                                 st.one_of(hostile_float, st.floats(-10, 10))), max_size=300),
       line_like=st.booleans(), origin=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)))
def test_hostile_points_raise_value_error_or_give_valid_lines(method, points, line_like, origin):
    pts = np.array(points, dtype=float).reshape(-1, 2)
    if line_like:  # mostly on a line, so that lines do come out
        t = np.arange(pts.shape[0]) * 0.02
        pts = np.where(np.isfinite(pts) & (np.abs(pts) < 1.0), np.c_[t, 1.0 + 0.001 * pts[:, 1]], pts)
    try:
        lines = EXTRACTORS[method].extract_from_points(pts, origin)
    except ValueError:
        return
    check_invariants(lines, EXTRACTORS[method].config, pts.shape[0])
