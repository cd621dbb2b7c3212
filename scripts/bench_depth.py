#!/usr/bin/env python3
"""Benchmark of depth image -> virtual scan: C++ (slam_core.depth, Python call included) vs a NumPy version of the
same conversion, on a rendered 640x480 depth image (wall, floor, table) from a tilted, offset camera; plus one
640-beam OccupancyGrid.integrate_scan. The C++ converter caches per-pixel rays per camera pose: timed
with a fixed pose and with a pose that changes on every call. Prints median/min/max and ratios side by side with the targets; writes
bench_results/depth.json. Run from the repo root after `source scripts/env.sh` (or with PYTHONPATH set).

numpy_depth_to_scan below is a NumPy ORACLE used only by this benchmark (the algorithm lives in C++); the run
also reports how far it is from the C++ result.
"""

import json
import math
import pathlib
import time

import numpy as np

from slam_core.depth import DepthToScan, DepthToScanConfig
from slam_core.grid import GridConfig, OccupancyGrid

REPO = pathlib.Path(__file__).resolve().parents[1]
W, H = 640, 480
FX = FY = 525.0  # [px]
CX, CY = 319.5, 239.5  # [px]
REPEATS_CPP = 200
REPEATS_NUMPY = 20
TARGET_DEPTH_MS = 2.0
TARGET_GRID_MS = 1.0


def camera_pose(x, y, z, yaw, pitch):
    """T_robot_camera: camera at (x, y, z) [m], turned by yaw then pitch (> 0 looks down) [rad]."""
    cz, sz, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    T = np.eye(4)
    T[:3, :3] = rz @ ry @ np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = (x, y, z)
    return T


def pixel_rays():
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    return np.stack([(u - CX) / FX, (v - CY) / FY, np.ones((H, W))], axis=-1)


def render(T):
    """Depth [m] of a wall 3 m ahead (normal at 10 deg), the floor and a table top box; a few invalid pixels."""
    rays = pixel_rays() @ T[:3, :3].T
    origin = T[:3, 3]
    depth = np.full((H, W), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for n, offset in (((math.cos(0.17), math.sin(0.17), 0.0), 3.0), ((0.0, 0.0, 1.0), 0.0)):
            d = (offset - np.dot(n, origin)) / (rays @ np.asarray(n))
            depth = np.where((d > 0) & (d < depth), d, depth)
        lo, hi = np.array([1.5, -0.4, 0.68]), np.array([2.3, 0.4, 0.72])
        t1, t2 = (lo - origin) / rays, (hi - origin) / rays
        t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
        depth = np.where((t_far >= t_near) & (t_near > 0) & (t_near < depth), t_near, depth)
    depth[::37, ::41] = 0.0
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def numpy_depth_to_scan(depth, T, config, angle_min, angle_increment, num_bins):
    """NumPy oracle (benchmark only) of DepthToScan.from_depth_image without voxels: same frames, band and bins."""
    R, t = T[:3, :3], T[:3, 3]
    forward = R[:, 2]
    yaw = math.atan2(forward[1], forward[0])
    c, s = math.cos(yaw), math.sin(yaw)
    d = depth.astype(np.float64).ravel()
    valid = (d > 0) & np.isfinite(d)
    d = d[valid]
    points = (pixel_rays().reshape(-1, 3)[valid] * d[:, None]) @ R.T + t
    xs = c * (points[:, 0] - t[0]) + s * (points[:, 1] - t[1])
    ys = -s * (points[:, 0] - t[0]) + c * (points[:, 1] - t[1])
    r = np.hypot(xs, ys)
    a = np.mod(np.arctan2(ys, xs) - (angle_min - 0.5 * angle_increment), 2 * math.pi)
    b = (a / angle_increment).astype(np.int64)
    keep = (
        (points[:, 2] >= config.min_height)
        & (points[:, 2] <= config.max_height)
        & (r >= config.range_min)
        & (r <= config.range_max)
        & (b < num_bins)
    )
    nearest = np.full(num_bins, np.inf)
    np.minimum.at(nearest, b[keep], r[keep])
    return np.where(np.isfinite(nearest), nearest, np.nan).astype(np.float32), (t[0], t[1], yaw)


def timed_ms(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return {
        "median_ms": float(np.median(times)),
        "min_ms": float(np.min(times)),
        "max_ms": float(np.max(times)),
        "runs": repeats,
    }


def main():
    T = camera_pose(0.1, 0.0, 0.5, yaw=0.2, pitch=0.15)
    depth_m = render(T)
    depth_mm = np.round(depth_m * 1000.0).astype(np.uint16)
    config = DepthToScanConfig()

    cold = DepthToScan(config)
    start = time.perf_counter()
    vs = cold.from_depth_image(depth_m, FX, FY, CX, CY, T)
    first_call_ms = (time.perf_counter() - start) * 1e3  # builds the per-pixel ray cache

    conv = DepthToScan(config)
    conv.from_depth_image(depth_m, FX, FY, CX, CY, T)
    cpp_m = timed_ms(lambda: conv.from_depth_image(depth_m, FX, FY, CX, CY, T), REPEATS_CPP)
    cpp_mm = timed_ms(lambda: conv.from_depth_image(depth_mm, FX, FY, CX, CY, T), REPEATS_CPP)
    # A camera whose pose changes every frame rebuilds the per-pixel ray cache on every call.
    T_other = camera_pose(0.1, 0.0, 0.5, yaw=0.21, pitch=0.15)
    poses = [T, T_other]
    moving_calls = iter(range(10**9))
    cpp_moving = timed_ms(
        lambda: conv.from_depth_image(depth_m, FX, FY, CX, CY, poses[next(moving_calls) % 2]), REPEATS_CPP
    )
    num_bins = len(vs.ranges)
    oracle = lambda: numpy_depth_to_scan(depth_m, T, config, vs.angle_min, vs.angle_increment, num_bins)  # noqa
    numpy_m = timed_ms(oracle, REPEATS_NUMPY)
    ranges_np, mount_np = oracle()
    both = np.isfinite(ranges_np) & np.isfinite(vs.ranges)
    agreement = {
        "bins": num_bins,
        "finite_bins_cpp": int(np.isfinite(vs.ranges).sum()),
        "finite_bins_numpy": int(np.isfinite(ranges_np).sum()),
        "max_abs_range_difference_m": float(np.abs(ranges_np[both] - vs.ranges[both]).max()),
        "max_abs_mount_difference": float(np.abs(np.subtract(mount_np, vs.mount)).max()),
    }

    grid = OccupancyGrid(GridConfig())
    beams = 640
    scan = np.full(beams, 5.0, np.float32)
    scan[::7] = np.nan
    grid_cpp = timed_ms(
        lambda: grid.integrate_scan((0.3, -0.2, 0.1), scan, -math.pi, 2 * math.pi / beams, 0.1, 10.0), REPEATS_CPP
    )

    results = {
        "image": "%dx%d" % (W, H),
        "depth_to_scan_cpp_32fc1": cpp_m,
        "depth_to_scan_cpp_16uc1": cpp_mm,
        "depth_to_scan_cpp_first_call_ms": first_call_ms,
        "depth_to_scan_cpp_32fc1_moving_camera": cpp_moving,
        "depth_to_scan_numpy_32fc1": numpy_m,
        "ratio_numpy_over_cpp_median": numpy_m["median_ms"] / cpp_m["median_ms"],
        "target_cpp_median_ms": TARGET_DEPTH_MS,
        "cpp_meets_target": cpp_m["median_ms"] <= TARGET_DEPTH_MS,
        "agreement_cpp_vs_numpy": agreement,
        "grid_integrate_640_beams": grid_cpp,
        "grid_target_median_ms": TARGET_GRID_MS,
    }
    print("%-34s %9s %9s %9s" % ("depth 640x480 -> scan", "median", "min", "max"))
    for name, r in (
        ("C++ 32FC1 (Python call incl.)", cpp_m),
        ("C++ 16UC1 (Python call incl.)", cpp_mm),
        ("C++ 32FC1, pose changes per call", cpp_moving),
        ("NumPy oracle 32FC1", numpy_m),
        ("grid integrate 640 beams", grid_cpp),
    ):
        print("%-34s %7.3fms %7.3fms %7.3fms" % (name, r["median_ms"], r["min_ms"], r["max_ms"]))
    print(
        "C++ first call (ray cache) %.2f ms; NumPy / C++ median = %.1fx; target C++ <= %.1f ms: %s"
        % (
            first_call_ms,
            results["ratio_numpy_over_cpp_median"],
            TARGET_DEPTH_MS,
            "met" if results["cpp_meets_target"] else "MISSED",
        )
    )
    print(
        "C++ vs NumPy: %(finite_bins_cpp)d / %(finite_bins_numpy)d finite bins of %(bins)d, max range difference "
        "%(max_abs_range_difference_m).2e m" % agreement
    )
    out = REPO / "bench_results" / "depth.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print("wrote", out.relative_to(REPO))


if __name__ == "__main__":
    main()
