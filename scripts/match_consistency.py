#!/usr/bin/env python3
"""Reference-free scan-matcher consistency: match(i, i+2) against match(i, i+1) composed with match(i+1, i+2), on
~200 scan triples of a CARMEN log, correlative alone and refined; median discrepancy and its NEES (3 dof; the three
matches share scans, so this is optimistic about common biases).

usage: scripts/match_consistency.py LOG.log link|motion
"""

import dataclasses
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src/ekf_rgbd_slam/src"))
import match_accuracy as M  # noqa: E402
from ekf_rgbd_slam.carmen import read_log, scan_ranges
from slam_core import _core
from slam_core.backend import BackendConfig

log, mode = sys.argv[1], sys.argv[2]
lasers = read_log(log).lasers
cfg = BackendConfig()
if mode == "motion":
    cfg = dataclasses.replace(cfg, scan_link_resolution=0.05, scan_link_window_xy=0.3, scan_link_window_theta=0.15)
step = max(1, (len(lasers) - 3) // 200)
for refine in (False, True):
    c = dataclasses.replace(cfg, scan_link_refine=refine).to_cpp()

    def match(r0, r1):
        g = M.between(np.array(tuple(r0.laser_pose)), np.array(tuple(r1.laser_pose)))
        return _core.match_scans(
            [float(v) for v in scan_ranges(r0)],
            [float(v) for v in scan_ranges(r1)],
            r0.start_angle,
            r0.angular_res,
            0.0,
            r0.max_range,
            g,
            c,
        )

    N, E = [], []
    for i in range(0, len(lasers) - 3, step):
        a, b, d = lasers[i], lasers[i + 1], lasers[i + 2]
        m1, m2, m3 = match(a, b), match(b, d), match(a, d)
        if not (m1[0] and m2[0] and m3[0]):
            continue
        C1, C2, C3 = (np.asarray(m[2]) for m in (m1, m2, m3))
        if max(C1.max(), C2.max(), C3.max()) > 1:
            continue
        x1, x2 = np.asarray(m1[1]), np.asarray(m2[1])
        cth, sth = math.cos(x1[2]), math.sin(x1[2])
        Ja = np.array([[1, 0, -sth * x2[0] - cth * x2[1]], [0, 1, cth * x2[0] - sth * x2[1]], [0, 0, 1]])
        Jb = np.array([[cth, -sth, 0], [sth, cth, 0], [0, 0, 1]])
        e = M.compose(x1, x2) - np.asarray(m3[1])
        e[2] = M.wrap(e[2])
        C = Ja @ C1 @ Ja.T + Jb @ C2 @ Jb.T + C3
        N.append(float(e @ np.linalg.solve(C, e)))
        E.append(e)
    E = np.abs(np.array(E))
    print(
        "%s %s refine=%s n=%d loop discrepancy med |th| %.4f trans %.4f  NEES mean %.2f median %.2f"
        % (
            log.split("/")[-1],
            mode,
            refine,
            len(N),
            np.median(E[:, 2]),
            np.median(np.hypot(E[:, 0], E[:, 1])),
            np.mean(N),
            np.median(N),
        )
    )
