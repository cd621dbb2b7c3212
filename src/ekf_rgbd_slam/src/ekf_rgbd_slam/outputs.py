"""The result folder of a SLAM run (demo and offline runner): written whole or not at all.

Files: map.pgm + map.yaml (map_saver format), lines.yaml (the line map), trajectory_estimate.tum (the filtered
poses, as the node publishes them), trajectory_optimized.tum (offline runs with the back end: every scan through its
keyframe's bundle-adjusted pose), trajectory_odometry.tum, trajectory_ground_truth.tum (when known), map.png (map, line features,
trajectories), metrics.json, and filter.ekf.npz (the whole filter state, loadable with slam_core.ekf.EkfSlam.load).
Offline runs also write the saved map (mapfile.py): map.pgm, map.yaml, map.slam.npz and map.manifest.json as one
save set, loadable with mode continue / localization (map/load_path = OUT/map).
"""

import json
import os
import shutil
import tempfile

import numpy as np
import yaml

from ekf_rgbd_slam import mapfile, mapio, scoring
from ekf_rgbd_slam.trajectory import Trajectory2D, write_tum


def trajectory_of(rows):
    """Trajectory2D from (stamp, x, y, theta) rows."""
    rows = np.asarray(list(rows), dtype=np.float64).reshape(-1, 4)
    return Trajectory2D(rows[:, 0], rows[:, 1:])


def line_map_dict(features):
    return {
        "frame": "map",
        "features": [
            {"id": int(i), "rho": float(r), "alpha": float(a), "covariance": c.tolist(), "extent": e.tolist()}
            for i, r, a, c, e in zip(features.ids, features.rho, features.alpha, features.covariance, features.extents)
        ],
    }


def accuracy_metrics(estimate, odometry, ground_truth, optimized=None):
    """ATE RMSE [m] of the estimate, of odometry and of the optimized trajectory (when given) against ground truth
    (SE(2)-aligned, evo)."""
    out = {}
    named = [("estimate", estimate), ("odometry", odometry)]
    if optimized is not None:
        named.append(("optimized", optimized))
    for name, traj in named:
        score = scoring.ate(ground_truth, traj, align="se2", max_dt=0.02)
        out["ate_rmse_%s" % name] = score.rmse
        out["ate_max_%s" % name] = score.max
        out["ate_matched_%s" % name] = score.matched
    out["ate_ratio"] = out["ate_rmse_estimate"] / max(out["ate_rmse_odometry"], 1e-12)
    steps = np.diff(ground_truth.poses[:, :2], axis=0)
    out["ground_truth_length"] = float(np.sum(np.hypot(steps[:, 0], steps[:, 1])))
    return out


PLOT_MAX_CELLS = 2048  # [cells] per side of the plotted grid image (the figure is ~1100 pixels wide)


def plot_image(cells, max_cells=PLOT_MAX_CELLS):
    """The occupancy (rows of int8 -1/0/100) as a float32 gray image for the plot (occupied 0, free 1, unknown
    0.8), reduced by an integer factor to at most max_cells per side: a block is occupied when any of its cells is,
    else free when any is. A campus-size grid (15 M cells) as a float64 image cost ~300 MB in matplotlib."""
    f = max(1, -(-max(cells.shape) // max_cells))
    h, w = -(-cells.shape[0] // f), -(-cells.shape[1] // f)
    occupied = np.zeros((h, w), dtype=bool)
    free = np.zeros((h, w), dtype=bool)
    for dy in range(f):  # one block offset at a time: no (h, f, w, f) temporaries
        for dx in range(f):
            block = cells[dy::f, dx::f]
            occupied[: block.shape[0], : block.shape[1]] |= block == 100
            free[: block.shape[0], : block.shape[1]] |= block == 0
    image = np.full((h, w), 0.8, dtype=np.float32)
    image[free] = 1.0
    image[occupied] = 0.0
    return image


def plot_run(path, occupancy, features, estimate, odometry, ground_truth, title, optimized=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 8), dpi=110)
    if occupancy is not None:
        data, info = occupancy
        image = plot_image(np.asarray(data).reshape(info.height, info.width))
        ax.imshow(
            image,
            cmap="gray",
            vmin=0,
            vmax=1,
            origin="lower",
            interpolation="nearest",
            extent=(
                info.origin_x,
                info.origin_x + info.width * info.resolution,
                info.origin_y,
                info.origin_y + info.height * info.resolution,
            ),
        )
    for k, ends in enumerate(features.extents):
        ax.plot(ends[:, 0], ends[:, 1], color="tab:blue", lw=1.5, alpha=0.8, label="line features" if k == 0 else None)
    if ground_truth is not None:
        ax.plot(ground_truth.poses[:, 0], ground_truth.poses[:, 1], color="tab:green", lw=1.2, label="ground truth")
    ax.plot(odometry.poses[:, 0], odometry.poses[:, 1], color="tab:orange", lw=1.0, ls="--", label="odometry")
    ax.plot(estimate.poses[:, 0], estimate.poses[:, 1], color="tab:red", lw=1.2, label="EKF estimate")
    if optimized is not None:
        ax.plot(
            optimized.poses[:, 0],
            optimized.poses[:, 1],
            color="tab:purple",
            lw=0.8,
            label="optimized (keyframe bundle adjustment)",
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def attempt(failed, what, action):
    """Run an optional step of writing results; a failure is recorded in `failed` (metrics.json's "failed") instead
    of losing the rest. Returns whether it worked."""
    try:
        action()
        return True
    except Exception as err:  # noqa: B902 (any failure of an optional product must not cost the map)
        failed.append("%s: %s: %s" % (what, type(err).__name__, err))
        return False


def write_run(out_dir, pipeline, metrics, ground_truth=None, title="ekf_rgbd_slam", optimized=None):
    """The result folder of an in-process SlamPipeline run (offline runner); optimized: what
    pipeline.optimized_trajectory() returned, or None."""
    metrics = dict(metrics, scans_processed=pipeline.processed_count, mean_step_ms=1e3 * pipeline.mean_step_seconds())
    metrics.update(pipeline.backend_metrics())
    metrics.update(pipeline.cap_metrics())
    failed = list(metrics.get("failed", []))
    map_arrays = []
    attempt(failed, "saved map", lambda: map_arrays.append(pipeline.map_arrays()))
    if failed:
        metrics["failed"] = failed
    return write_results(
        out_dir,
        pipeline.occupancy(),
        pipeline.slam,
        trajectory_of(pipeline.trajectory),
        trajectory_of(pipeline.odometry),
        ground_truth,
        metrics,
        title,
        None if optimized is None else trajectory_of(optimized),
        map_arrays[0] if map_arrays else None,
    )


def write_results(
    out_dir, occupancy, slam, estimate, odometry, ground_truth, metrics, title, optimized=None, map_arrays=None
):
    """Write the result folder: everything is produced in a temporary folder first, then moved in file by file
    (os.replace), so a failure leaves out_dir as it was. slam: an EkfSlam (its features and state are saved);
    optimized: the bundle-adjusted trajectory (offline runs with the back end), written next to the estimate;
    map_arrays: the saved map's arrays (SlamPipeline.map_arrays), written with the grid as the set map.*."""
    features = slam.map_features()
    metrics = dict(metrics)
    failed = list(metrics.get("failed", []))
    metrics.update(
        {"features": len(features), "tentative_features": int(slam.num_tentative), "final_entropy": float(slam.entropy)}
    )
    if ground_truth is not None and len(ground_truth) >= 3 and len(estimate) >= 3:
        attempt(
            failed,
            "accuracy metrics",
            lambda: metrics.update(accuracy_metrics(estimate, odometry, ground_truth, optimized)),
        )

    os.makedirs(out_dir, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=".staging-%d-" % os.getpid(), dir=out_dir)
    try:
        names = []
        if occupancy is not None and map_arrays is not None:
            names += [os.path.basename(p) for p in mapfile.save(os.path.join(staging, "map"), map_arrays, occupancy)]
        elif occupancy is not None:
            data, info = occupancy
            mapio.save_map(
                os.path.join(staging, "map"),
                data,
                info.width,
                info.height,
                info.resolution,
                info.origin_x,
                info.origin_y,
            )
            names += ["map.pgm", "map.yaml"]
        with open(os.path.join(staging, "lines.yaml"), "w") as f:
            yaml.safe_dump(line_map_dict(features), f, sort_keys=False)
        write_tum(os.path.join(staging, "trajectory_estimate.tum"), estimate)
        write_tum(os.path.join(staging, "trajectory_odometry.tum"), odometry)
        names += ["lines.yaml", "trajectory_estimate.tum", "trajectory_odometry.tum"]
        if optimized is not None:
            write_tum(os.path.join(staging, "trajectory_optimized.tum"), optimized)
            names.append("trajectory_optimized.tum")
        if ground_truth is not None:
            write_tum(os.path.join(staging, "trajectory_ground_truth.tum"), ground_truth)
            names.append("trajectory_ground_truth.tum")
        slam.save(os.path.join(staging, "filter.ekf.npz"))
        names.append("filter.ekf.npz")
        if attempt(
            failed,
            "plot",
            lambda: plot_run(
                os.path.join(staging, "map.png"),
                occupancy,
                features,
                estimate,
                odometry,
                ground_truth,
                title,
                optimized,
            ),
        ):
            names.append("map.png")
        if failed:
            metrics["failed"] = failed
        with open(os.path.join(staging, "metrics.json"), "w") as f:
            json.dump(metrics, f, indent=2, sort_keys=True)
        names.append("metrics.json")
        for name in names:
            os.replace(os.path.join(staging, name), os.path.join(out_dir, name))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {"out_dir": out_dir, "files": names, "metrics": metrics}
