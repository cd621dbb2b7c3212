"""Property tests: random and hostile inputs to the Python line-extraction API never crash, and every returned
line satisfies its invariants (rho >= 0, alpha in (-pi, pi], symmetric PSD covariance, num_points >= min_points,
endpoints on the line, index span inside the scan).

A test that accepts a ValueError would pass without checking anything if every input raised (the first version of
these did: 3-12 % of the hostile scans were accepted and none gave a line). So the inputs are valid scans or point
sets of a room, with a drawn number of their fields replaced by hostile values, and each test counts its examples:
enough must be accepted, and enough must give lines whose invariants were checked (Tally.check).
"""

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from line_oracle import simulate_scan
from slam_core.lines import LineExtractor, LineExtractorConfig

EXTRACTORS = {
    method: LineExtractor(LineExtractorConfig(method=method, max_beams=5000))
    for method in ("split_and_merge", "ransac")
}
# derandomize: the same examples every run (per Hypothesis version), so the outcome fractions below are
# reproducible; tests/fuzz_hostile.py explores at random.
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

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


class Tally:
    """Outcomes of one property test's examples."""

    def __init__(self):
        self.examples = self.rejected = self.with_lines = 0

    def add(self, lines):
        """lines: the extractor's result, or None for a ValueError."""
        self.examples += 1
        if lines is None:
            self.rejected += 1
        elif len(lines):
            self.with_lines += 1

    def check(self, min_accepted, min_with_lines, min_rejected=0.0):
        """Fractions of the examples: accepted (no ValueError), giving >= 1 line, rejected."""
        n = max(self.examples, 1)
        summary = "%d examples: %d rejected, %d with lines" % (self.examples, self.rejected, self.with_lines)
        print(summary)
        assert self.examples >= 50, summary
        assert (self.examples - self.rejected) / n >= min_accepted, summary
        assert self.with_lines / n >= min_with_lines, summary
        assert self.rejected / n >= min_rejected, summary


def extract_or_value_error(method, *args, **kwargs):
    try:
        return EXTRACTORS[method].extract(*args, **kwargs)
    except ValueError:
        return None


def room_scan(seed, num, fov):
    """Ranges of `num` beams over `fov` [rad] from inside a random room of 1-7 walls (inf where none is hit)."""
    rng = np.random.default_rng(seed)
    walls = rng.uniform(-8, 8, (rng.integers(1, 8), 4))
    increment = fov / max(num, 1)
    return simulate_scan(walls, increment * np.arange(num), tuple(rng.uniform(-1, 1, 3))), increment


SCAN_FIELDS = ("ranges", "angle_min", "angle_increment", "range_min", "range_max")
# How many of the scan's fields are hostile: 0 most often, so that lines come out and their invariants are checked.
num_hostile = st.sampled_from([0, 0, 0, 1, 1, 2, len(SCAN_FIELDS)])


def test_hostile_scans_raise_value_error_or_give_valid_lines():
    # Measured (150 derandomized examples; Hypothesis 6.173 on Python 3.11 / 6.113 on 3.8): rejected 21 / 38 %,
    # with lines 43 / 43 % (random seeds before: accepted 56-87 %, with lines 30-53 %, rejected 13-44 %).
    tally = Tally()

    @SETTINGS
    @given(
        method=st.sampled_from(sorted(EXTRACTORS)),
        seed=st.integers(0, 2**32 - 1),
        num=st.integers(0, 400),
        fov=st.floats(0.5, 2 * math.pi),
        hostile=st.permutations(SCAN_FIELDS),
        n_hostile=num_hostile,
        ranges=st.lists(hostile_range, max_size=400),
        angle_min=hostile_float,
        angle_increment=st.one_of(hostile_float, st.floats(-0.05, 0.05)),
        range_min=hostile_float,
        range_max=hostile_float,
        pose=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-10, 10)),
        upside_down=st.booleans(),
    )
    def check(
        method,
        seed,
        num,
        fov,
        hostile,
        n_hostile,
        ranges,
        angle_min,
        angle_increment,
        range_min,
        range_max,
        pose,
        upside_down,
    ):
        valid_ranges, valid_increment = room_scan(seed, num, fov)
        drawn = dict(
            ranges=ranges,
            angle_min=angle_min,
            angle_increment=angle_increment,
            range_min=range_min,
            range_max=range_max,
        )
        scan = dict(ranges=valid_ranges, angle_min=0.0, angle_increment=valid_increment, range_min=0.05, range_max=30.0)
        scan.update({name: drawn[name] for name in hostile[:n_hostile]})
        lines = extract_or_value_error(
            method,
            scan["ranges"],
            scan["angle_min"],
            scan["angle_increment"],
            scan["range_min"],
            scan["range_max"],
            sensor_pose=pose,
            upside_down=upside_down,
        )
        tally.add(lines)
        if lines is not None:
            check_invariants(lines, EXTRACTORS[method].config, len(scan["ranges"]))

    check()
    tally.check(min_accepted=0.4, min_with_lines=0.2, min_rejected=0.05)


def test_corrupted_room_scans_give_valid_lines():
    # Measured (150 derandomized examples, Python 3.11 / 3.8): never rejected (valid arguments), with lines 43 / 55 %.
    tally = Tally()

    @SETTINGS
    @given(
        method=st.sampled_from(sorted(EXTRACTORS)),
        seed=st.integers(0, 2**32 - 1),
        num=st.integers(0, 2000),
        fov=st.floats(0.1, 2 * math.pi),
        clockwise=st.booleans(),
        noise=st.sampled_from([0.0, 0.001, 0.02, 0.5]),
        dropout=st.floats(0.0, 1.0),
        corrupt=st.sampled_from([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e30]),
        pose=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-4, 4)),
        upside_down=st.booleans(),
    )
    def check(method, seed, num, fov, clockwise, noise, dropout, corrupt, pose, upside_down):
        rng = np.random.default_rng(seed)
        ranges, increment = room_scan(seed, num, fov)
        increment *= -1 if clockwise else 1
        ranges = ranges + rng.normal(0.0, noise, num)
        ranges[rng.random(num) < dropout] = corrupt
        lines = EXTRACTORS[method].extract(
            ranges, 0.0, increment, 0.05, 30.0, sensor_pose=pose, upside_down=upside_down
        )
        tally.add(lines)
        check_invariants(lines, EXTRACTORS[method].config, num)

    check()
    tally.check(min_accepted=1.0, min_with_lines=0.25)


POINT_CORRUPTIONS = ("none", "none", "some points", "all points")


def test_hostile_points_raise_value_error_or_give_valid_lines():
    # Measured (150 derandomized examples, Python 3.11 / 3.8): rejected 33 / 26 %, with lines 63 / 58 %
    # (random seeds before: one Python 3.8 run rejected 2 of 150, below the 5 % asked).
    tally = Tally()

    @SETTINGS
    @given(
        method=st.sampled_from(sorted(EXTRACTORS)),
        seed=st.integers(0, 2**32 - 1),
        corruption=st.sampled_from(POINT_CORRUPTIONS),
        points=st.lists(
            st.tuples(st.one_of(hostile_float, st.floats(-10, 10)), st.one_of(hostile_float, st.floats(-10, 10))),
            min_size=1,
            max_size=300,
        ),
        origin=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    )
    def check(method, seed, corruption, points, origin):
        rng = np.random.default_rng(seed)
        ranges, increment = room_scan(seed, int(rng.integers(0, 400)), float(rng.uniform(0.5, 2 * math.pi)))
        bearings = increment * np.arange(len(ranges))
        hit = np.isfinite(ranges)
        pts = np.c_[ranges[hit] * np.cos(bearings[hit]), ranges[hit] * np.sin(bearings[hit])] + origin
        hostile = np.array(points, dtype=float).reshape(-1, 2)
        if corruption == "all points":
            pts = hostile
        elif corruption == "some points" and len(pts):
            rows = rng.choice(len(pts), min(len(hostile), len(pts)), replace=False)
            pts[rows] = hostile[: len(rows)]
        try:
            lines = EXTRACTORS[method].extract_from_points(pts, origin)
        except ValueError:
            lines = None
        tally.add(lines)
        if lines is not None:
            check_invariants(lines, EXTRACTORS[method].config, pts.shape[0])

    check()
    tally.check(min_accepted=0.4, min_with_lines=0.25, min_rejected=0.05)
