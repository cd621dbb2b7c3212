"""Line extraction on real scans: the six laser_scan_*.json lidar scans and Intel lab (CARMEN) SICK scans.

No ground truth here: every line must be supported by the scan's own points (residual RMS of a few cm, recomputed
from the supporting beams), and no line may run across a gap wider than inter_thres. Measured: split-and-merge residual RMS median ~1.3 cm, max
4.6 cm (pieces are held within split_thres = 10 cm of their chord); RANSAC max 2 cm (3 cm inlier band).
"""

import json
import math

import numpy as np
import pytest

from slam_core.lines import LineExtractor, LineExtractorConfig

INTEL_RECORDS = (0, 400, 800, 1200, 1600, 2000, 2400)  # record numbers (ROBOTLASER1 lines) to test


def load_json_scan(path):
    """(ranges, angle_min, angle_increment): 541 beams, -135..135 deg in 0.5 deg steps."""
    data = json.loads(path.read_text())
    ranges, bearings = np.asarray(data["ranges"], dtype=float), np.asarray(data["bearings"], dtype=float)
    increment = math.radians(0.5)
    # bearing i is angle_min + i * increment (checked, not assumed)
    assert np.abs(bearings - (bearings[0] + increment * np.arange(bearings.size))).max() < 1e-6
    return ranges, float(bearings[0]), increment


def real_scans(shared_data, intel_log):
    scans = []
    for k in range(1, 7):
        ranges, angle_min, increment = load_json_scan(shared_data / "scans" / ("laser_scan_%d.json" % k))
        scans.append(("laser_scan_%d" % k, ranges, angle_min, increment, 0.05, 30.0))
    lasers = intel_log.lasers
    for record in INTEL_RECORDS:
        rec = lasers[record]
        ranges, start, res, max_range = np.array(rec.ranges), rec.start_angle, rec.angular_res, rec.max_range
        assert ranges.size == 180 and start == pytest.approx(-math.pi / 2, abs=1e-5)
        assert res == pytest.approx(math.radians(1.0), abs=1e-5)
        # no-returns are >= ~81 m, beyond the 50 m max_range: they are dropped as r > range_max
        scans.append(("intel_%d" % record, ranges, start, res, 0.01, max_range))
    return scans


def supporting_points(ranges, angle_min, increment, range_min, range_max, first, last):
    index = np.arange(first, last + 1)
    r = ranges[index]
    valid = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    phi = angle_min + index[valid] * increment
    return np.c_[r[valid] * np.cos(phi), r[valid] * np.sin(phi)]


@pytest.mark.parametrize("method", ["split_and_merge", "ransac"])
def test_real_scans_lines_are_supported_by_their_points(shared_data, intel_carmen_log, method):
    config = LineExtractorConfig(method=method)
    extractor = LineExtractor(config)
    counts = {}
    for name, ranges, angle_min, increment, range_min, range_max in real_scans(shared_data, intel_carmen_log):
        lines = extractor.extract(ranges, angle_min, increment, range_min, range_max)
        counts[name] = len(lines)
        assert len(lines) >= 3, name
        assert np.all(lines.rho >= 0) and np.all(np.abs(lines.alpha) <= math.pi)
        assert np.all(lines.residual_rms < 0.05), (name, lines.residual_rms.max())
        assert np.median(lines.residual_rms) < 0.02, name
        assert np.all(lines.num_points >= config.min_points)
        for i in range(len(lines)):
            first, last = lines.index_span[i]
            pts = supporting_points(ranges, angle_min, increment, range_min, range_max, first, last)
            normal = np.array([math.cos(lines.alpha[i]), math.sin(lines.alpha[i])])
            residual = pts @ normal - lines.rho[i]
            if method == "split_and_merge":
                # every valid beam of the span supports the line
                assert pts.shape[0] == lines.num_points[i]
                assert math.sqrt(np.mean(residual**2)) == pytest.approx(lines.residual_rms[i], abs=1e-6)
                gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
                assert gaps.max() <= config.inter_thres, (name, i, gaps.max())
            else:
                # most of the RANSAC model's inliers (which are not exposed) lie within its band of the refit line;
                # the gap rule for RANSAC is checked exactly on the synthetic door and gap scenes
                near = np.count_nonzero(np.abs(residual) <= config.ransac_dist_thres)
                assert near >= 0.8 * lines.num_points[i], (name, i, near, lines.num_points[i])
            # endpoints are on the line at the first and last supporting points
            assert np.abs(lines.endpoints[i] @ normal - lines.rho[i]).max() < 1e-9
    assert sum(counts.values()) >= 60, counts


def test_python_api_from_system_python_after_sourcing_devel(shared_data):
    """Issue 2: after `source devel/setup.bash`, /usr/bin/python3 (no venv) imports the API and extracts a real
    Intel scan. Run in a clean environment so nothing of this test process leaks in."""
    import subprocess
    from conftest import REPO

    out = subprocess.run(
        [
            "env",
            "-i",
            "PATH=/usr/bin:/bin",
            "HOME=/tmp",
            "bash",
            "-c",
            "source devel/setup.bash && /usr/bin/python3 scripts/intel_lines.py 0",
        ],
        cwd=str(REPO),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "split_and_merge: 12 lines" in out.stdout and "ransac:" in out.stdout
