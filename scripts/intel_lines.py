#!/usr/bin/env python3
"""Print the lines extracted from one real Intel-lab scan (CARMEN ROBOTLASER1 record), both methods.

Usage: scripts/intel_lines.py [record number, default 0] (reads ../shared/data/carmen/intel-lab.openloop.log).
SICK LMS: 180 beams from start_angle in angular_res steps; ranges beyond max_range (the ~81 m no-returns) dropped.
"""

import math
import pathlib
import sys

from ekf_rgbd_slam.carmen import read_log
from slam_core.lines import LineExtractor, LineExtractorConfig

LOG = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "carmen" / "intel-lab.openloop.log"


def read_record(wanted):
    lasers = read_log(str(LOG)).lasers
    if wanted >= len(lasers):
        raise SystemExit("the log has only %d ROBOTLASER1 records" % len(lasers))
    rec = lasers[wanted]
    return list(rec.ranges), rec.start_angle, rec.angular_res, rec.max_range


def main():
    wanted = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    ranges, start, res, max_range = read_record(wanted)
    print(
        "Intel record %d: %d beams from %.1f deg in %.2f deg steps, max_range %.0f m"
        % (wanted, len(ranges), math.degrees(start), math.degrees(res), max_range)
    )
    for method in ("split_and_merge", "ransac"):
        lines = LineExtractor(LineExtractorConfig(method=method)).extract(ranges, start, res, 0.01, max_range)
        print("%s: %d lines (robot frame)" % (method, len(lines)))
        print("   rho [m]  alpha [deg]  sd_rho [cm]  sd_alpha [deg]  points  rms [cm]  beams    length [m]")
        for i in range(len(lines)):
            print(
                "  %7.3f  %10.2f  %11.2f  %14.3f  %6d  %8.2f  %3d-%-3d  %9.2f"
                % (
                    lines.rho[i],
                    math.degrees(lines.alpha[i]),
                    100 * math.sqrt(lines.covariance[i, 0, 0]),
                    math.degrees(math.sqrt(lines.covariance[i, 1, 1])),
                    lines.num_points[i],
                    100 * lines.residual_rms[i],
                    lines.index_span[i, 0],
                    lines.index_span[i, 1],
                    lines.lengths[i],
                )
            )


if __name__ == "__main__":
    main()
