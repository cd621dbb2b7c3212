"""The bounded keyframe store (backend/keyframe_cover_distance): a keyframe that falls due where the
store already covers the place and the view is not stored, so the store follows the explored area,
not the time; the culled scans keep their poses through the covering keyframe, and the grid
re-rendered from the keyframes is the same."""

import dataclasses

import numpy as np

from slam_core import backend as kf
from slam_core.ekf import EkfConfig
from slam_core.grid import GridConfig

from test_backend import circle_route, run_synthetic

LAPS = 4


def run_laps(config, laps=LAPS, seed=3):
    """The synthetic room route of test_backend driven `laps` times (the same poses every lap) with
    drifting odometry: (truth, keyframe count after each lap, backend)."""
    lap = circle_route()[:-1]  # the last pose is the first one again
    counts = []

    def count(k, backend):
        if (k + 1) % len(lap) == 0:
            counts.append(backend.num_keyframes)

    scan = (np.linspace(2.0, 5.0, 30), -0.5, 0.035, 0.1, 10.0)
    truth, _, backend, _ = run_synthetic(
        config, seed=seed, truth=np.concatenate([lap] * laps), scan=scan, after_scan=count
    )
    return truth, counts, backend


def test_the_store_follows_the_area_not_the_time():
    on = kf.BackendConfig(loop_closure=False)
    off = dataclasses.replace(on, keyframe_cover_distance=0.0)
    truth, counts_on, culled = run_laps(on)
    _, counts_off, kept = run_laps(off)
    # Without culling every lap adds a lap's keyframes (measured 55, 108, 162, 215 after each of 4 laps); with it
    # the second lap fills in between the first one's keyframes (keyframes 0.25 m apart, covered within 0.1 m) and
    # then the store saturates (measured 55, 99, 103, 104).
    assert counts_off[-1] >= 0.9 * LAPS * counts_off[0], counts_off
    assert counts_on[0] >= counts_off[0] - 2  # the first lap covers new ground (its end meets its start)
    assert counts_on[-1] <= 2 * counts_on[0], counts_on
    assert counts_on[-1] - counts_on[-2] <= 0.1 * counts_on[0], counts_on
    c = culled.counters
    assert c.keyframes_culled > 0 and c.keyframes_dropped == 0
    assert kept.counters.keyframes_culled == 0
    # Bytes follow: the compact scans of the kept keyframes (measured 15 392 against 31 820 bytes).
    assert culled.scan_bytes <= 0.6 * kept.scan_bytes
    # Every scan keeps its pose (through the covering keyframe for the culled ones), before and after a global BA.
    for backend in (culled, kept):
        trajectory = backend.trajectory()
        assert len(trajectory) == len(truth)
        np.testing.assert_allclose(trajectory[:, 0], 0.1 * np.arange(len(truth)))
    errors = []
    for backend in (culled, kept):
        result = kf.solve(backend.make_job(global_=True))
        backend.apply(result)
        trajectory = backend.trajectory()
        errors.append(np.hypot(*(trajectory[:, 1:3] - truth[:, :2]).T).mean())
    # Measured: 0.0128 m culled, 0.0123 m kept (mean over every scan); dead reckoning drifts to ~0.3 m per lap.
    assert errors[0] <= 1.5 * errors[1] + 0.005 and errors[0] < 0.03, errors


def test_the_grid_rendered_from_a_culled_store_covers_the_same_cells():
    on = kf.BackendConfig(loop_closure=False)
    off = dataclasses.replace(on, keyframe_cover_distance=0.0)
    grids = []
    for config in (on, off):
        _, _, backend = run_laps(config, laps=2)
        grid, n = kf.render(GridConfig(resolution=0.1), backend.render_job())
        assert n == backend.num_keyframes
        info = grid.info
        known = np.flatnonzero(np.asarray(grid.to_ros_data()).ravel() >= 0)
        # known cells as map-frame cell indices (the two grids' origins may differ)
        ox, oy = int(round(info.origin_x / info.resolution)), int(round(info.origin_y / info.resolution))
        grids.append({(int(i % info.width) + ox, int(i // info.width) + oy) for i in known})
    culled, kept = grids
    # The culled store's keyframes saw the same cells (measured: all but 0.2 %).
    assert len(culled & kept) >= 0.97 * len(kept), (len(culled & kept), len(kept))


def test_cover_distance_is_checked():
    import pytest

    with pytest.raises(ValueError, match="keyframe_cover_distance"):
        kf.KeyframeBackend(kf.BackendConfig(keyframe_cover_distance=-1.0), EkfConfig())


def test_the_pipeline_counts_culled_keyframes_and_window_moves_in_its_metrics():
    """Back and forth in one room: the keyframes of the later passes are culled (metrics keyframes_culled), and the
    filter's window moves are summed from ObserveResult (ekf_features_deactivated / _reactivated)."""
    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.pipeline import SlamPipeline
    from test_pipeline import room_scan

    config, _ = load_config({"linearUpdate": 0.0, "angularUpdate": 0.0, "backend": {"keyframe_distance": 0.05}})
    pipeline = SlamPipeline(config)
    xs = np.r_[np.linspace(0.0, 0.8, 17), np.linspace(0.8, 0.0, 17)[1:]]
    xs = np.r_[xs, xs[1:], xs[1:]]  # three passes each way
    moved = [0, 0]
    for k, x in enumerate(xs):
        result = pipeline.process_scan(room_scan(0.1 * k, x), (x, 0.0, 0.0))
        moved[0] += result.observation.num_deactivated
        moved[1] += result.observation.num_reactivated
    metrics = pipeline.backend_metrics()
    caps = pipeline.cap_metrics()
    # The first pass out stores a keyframe every 0.05 m (measured 17); the passes after it add few.
    assert metrics["keyframes_culled"] > 0.5 * len(xs), metrics
    assert metrics["keyframes"] + metrics["keyframes_culled"] <= len(xs)
    assert metrics["keyframes"] <= 25, metrics
    assert len(pipeline.backend.trajectory()) == len(xs)
    assert [caps["ekf_features_deactivated"], caps["ekf_features_reactivated"]] == moved
