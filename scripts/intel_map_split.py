#!/usr/bin/env python3
"""Where the Intel map's coverage of the reference walls goes: the same scans rendered at the reference poses and at
ours, with our grid (sick_lms.yaml) and variants, each scored like the bench's Intel map (ekf_rgbd_slam.map_scoring).

  python3 scripts/intel_map_split.py RUN_DIR --bag INTEL.bag

RUN_DIR: an offline run of the Intel log (scripts/slam_offline INTEL.bag --config .../sick_lms.yaml --out RUN_DIR;
its map.slam.npz holds the keyframes, trajectory_optimized.tum our poses); INTEL.bag: the carmen_to_bag bag it ran
on (its stamps map ours back to the log's). Rows: the reference grid (every scan at the reference poses); the
keyframes' scans at the reference poses (the renderer with perfect poses); at our keyframe poses (the map); with
our positions or our headings only; with the keyframes whose position error exceeds a bound moved to the reference
pose; with the grid's hit_ratio model; and the coverage against the tolerance (cells).
"""

import argparse
import dataclasses
import math
import pathlib
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def main(argv=None):
    from ekf_rgbd_slam import map_scoring as ms
    from ekf_rgbd_slam import scoring
    from ekf_rgbd_slam.carmen import read_log, restamped_to_original
    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.trajectory import Trajectory2D, read_tum
    from slam_core.grid import OccupancyGrid

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="offline run folder of the Intel log")
    ap.add_argument("--bag", required=True, help="the carmen_to_bag bag the run used")
    ap.add_argument("--log", default=str(DATA / "carmen" / "intel-lab.openloop.log"))
    ap.add_argument("--reference", default=str(DATA / "reference" / "intel-lab.tum"))
    a = ap.parse_args(argv)
    run = pathlib.Path(a.run)

    config, _ = load_config({}, str(REPO / "src" / "ekf_rgbd_slam" / "config" / "sick_lms.yaml"))
    grid_config = config.grid_config(50.0)  # as scripts/bench_backend.py
    ref = read_tum(a.reference)
    log = read_log(a.log)
    reference = ms.carmen_reference(log, ref, grid_config, progress=False)
    lasers = [r for r in log.lasers if r.kind != "RLASER"]
    stamps = np.array([r.ipc_stamp_ns * 1e-9 for r in lasers])
    npz = np.load(str(run / "map.slam.npz"))
    kf = restamped_to_original(Trajectory2D(npz["kf/kf_stamp"], npz["kf/kf_pose"]), a.bag)
    ours = restamped_to_original(read_tum(str(run / "trajectory_optimized.tum")), a.bag)
    al = ms.align_trajectories(ours, ref)
    ki = scoring.nearest_indices(kf.stamps, stamps, ms.STAMP_MATCH_DT)
    ri = scoring.nearest_indices(ref.stamps, stamps, ms.STAMP_MATCH_DT)
    scans = [(rec, kf.poses[k], ref.poses[j]) for rec, k, j in zip(lasers, ki, ri) if k >= 0 and j >= 0]
    c, s = math.cos(al.theta), math.sin(al.theta)

    def in_our_frame(p):  # a reference pose through the inverse of the alignment
        dx, dy = p[0] - al.x, p[1] - al.y
        return np.array([c * dx + s * dy, -s * dx + c * dy, p[2] - al.theta])

    def render(poses, gc=grid_config):
        grid = OccupancyGrid(gc)
        for (rec, _, _), pose in zip(scans, poses):
            mount = rec.robot_pose.inverse_compose(rec.laser_pose)
            ranges = np.asarray(rec.ranges, dtype=np.float32)
            grid.integrate_scan(
                tuple(pose),
                ranges,
                rec.start_angle,
                rec.angular_res,
                0.0,
                rec.max_range,
                (mount.x, mount.y, mount.theta),
            )
        info = grid.info
        occupied = (grid.to_ros_data() == 100).reshape(info.height, info.width)
        return ms.Raster(occupied, info.resolution, info.origin_x, info.origin_y).centers()

    ref_ours = [in_our_frame(p) for _, _, p in scans]
    err = np.array([np.hypot(*(o[:2] - r[:2])) for (_, o, _), r in zip(scans, ref_ours)])
    ours_pts = render([o for _, o, _ in scans])
    rows = [
        ("reference grid (all scans)", ms.score_reference_grid(reference)),
        ("keyframes at reference poses", ms.score_points(render([p for _, _, p in scans]), reference.walls)),
        ("keyframes at our poses (map)", ms.score_points(al.apply(ours_pts), reference.walls, alignment=al)),
        ("our positions, ref headings", None, [np.r_[o[:2], r[2]] for (_, o, _), r in zip(scans, ref_ours)]),
        ("ref positions, our headings", None, [np.r_[r[:2], o[2]] for (_, o, _), r in zip(scans, ref_ours)]),
    ]
    for bound in (0.2, 0.15, 0.1, 0.05):
        poses = [r if e > bound else o for (_, o, _), r, e in zip(scans, ref_ours, err)]
        rows.append(("error > %.2f m (%.0f %%) at ref" % (bound, 100 * np.mean(err > bound)), None, poses))
    ratio = dataclasses.replace(grid_config, hit_ratio=True)
    rows.append(
        ("hit_ratio, reference poses", ms.score_points(render([p for _, _, p in scans], ratio), reference.walls))
    )
    rows.append(("hit_ratio, our poses", None, [o for _, o, _ in scans], ratio))
    scored = []
    for row in rows:
        if row[1] is None:
            gc = row[3] if len(row) > 3 else grid_config
            scored.append((row[0], ms.score_points(al.apply(render(row[2], gc)), reference.walls, alignment=al)))
        else:
            scored.append(row[:2])
    print(
        "%d keyframe scans of %d; keyframe position error after the alignment: mean %.3f m, median %.3f m"
        % (len(scans), len(lasers), err.mean(), np.median(err))
    )
    print(ms.format_table(scored))
    print("coverage against the tolerance [cells]: ours / reference grid")
    for tol in (1, 2, 3, 4):
        cov = ms.score_points(al.apply(ours_pts), reference.walls, coverage_tolerance=tol).coverage
        cov_ref = ms.score_reference_grid(reference, coverage_tolerance=tol).coverage
        print("  %d: %.1f %% / %.1f %%" % (tol, 100 * cov, 100 * cov_ref))
    return 0


if __name__ == "__main__":
    sys.exit(main())
