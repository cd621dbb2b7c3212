#!/usr/bin/env python3
"""Benchmark of the simulator's depth camera: one rendered frame (office, poses along the route) at 640x480 and
320x240, and its DepthToScan conversion (the node's depth path; the camera moves every frame, so every call
rebuilds the per-pixel ray cache). Prints medians next to the 10 Hz budget; writes bench_results/sim_depth.json.
Run from the repo root after `source scripts/env.sh`."""

import dataclasses
import json
import os
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "ekf_rgbd_slam" / "src"))
from slam_core.depth import DepthToScan  # noqa: E402

from ekf_rgbd_slam.config import config_dir, load_config  # noqa: E402
from ekf_rgbd_slam.sim import DepthCamera, Simulator, load_sim_config, load_world  # noqa: E402

BUDGET_MS = 100.0  # [ms] one frame at 10 Hz, real time


def main():
    world = load_world("office")
    config = load_sim_config("kinect_depth")
    sim = Simulator(
        dataclasses.replace(config, duration=60.0, depth_camera=dataclasses.replace(config.depth_camera, enabled=False))
    )
    poses = [f.true_pose for f in sim.run()][::25]  # every 0.5 s of the first minute (corridor and room S1)
    slam, _ = load_config(yaml_path=os.path.join(config_dir(), "kinect_depth.yaml"))
    results = {"cpu_count": os.cpu_count(), "poses": len(poses), "budget_ms": BUDGET_MS, "sizes": {}}
    for width, height in ((640, 480), (320, 240)):
        cam_cfg = dataclasses.replace(config.depth_camera, width=width, height=height, focal_length=0.0)
        cam = DepthCamera(cam_cfg, config.robot.base_link_z, np.random.default_rng(0))
        T = cam_cfg.optical_pose(config.robot.base_link_z)
        converter = DepthToScan(slam.depth)
        render, convert = [], []
        for k, pose in enumerate(poses):
            t0 = time.perf_counter()
            image = cam.measure(pose, world)
            render.append(time.perf_counter() - t0)
            T_moving = T.copy()
            T_moving[0, 3] += 1e-6 * (k % 2)  # a new pose every call, as on a moving robot
            t0 = time.perf_counter()
            converter.from_depth_image(image.depth, image.fx, image.fy, image.cx, image.cy, T_moving)
            convert.append(time.perf_counter() - t0)
        results["sizes"]["%dx%d" % (width, height)] = {
            "render_ms_median": 1e3 * float(np.median(render)),
            "render_ms_p95": 1e3 * float(np.percentile(render, 95)),
            "convert_ms_median": 1e3 * float(np.median(convert)),
            "convert_ms_p95": 1e3 * float(np.percentile(convert, 95)),
        }
    out = REPO / "bench_results" / "sim_depth.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print("depth camera, office, %d poses (budget %.0f ms per frame at 10 Hz)" % (len(poses), BUDGET_MS))
    print("%-9s %14s %14s %16s %16s" % ("size", "render median", "render p95", "convert median", "convert p95"))
    for size, r in results["sizes"].items():
        print(
            "%-9s %11.2f ms %11.2f ms %13.2f ms %13.2f ms   render = %.2f x budget"
            % (
                size,
                r["render_ms_median"],
                r["render_ms_p95"],
                r["convert_ms_median"],
                r["convert_ms_p95"],
                r["render_ms_median"] / BUDGET_MS,
            )
        )
    print("wrote %s" % out.relative_to(REPO))


if __name__ == "__main__":
    main()
