"""The core's long calls release the GIL (other Python threads run meanwhile: the node's tf and services during a
scan step), and each wrapper object's own lock keeps it to one thread at a time, so sharing one is still safe."""

import math
import threading

import numpy as np

from slam_core import LineSet
from slam_core.ekf import EkfConfig, EkfSlam, ViewCone
from slam_core.grid import GridConfig, OccupancyGrid


class Ticker:
    """A thread counting how often it gets to run (every ~1 ms) until stopped."""

    def __init__(self):
        self.ticks = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.wait(0.001):
            self.ticks += 1

    def close(self):
        self.stop.set()
        self.thread.join()


def long_scan_grid(beams=10000, resolution=0.002):
    """A 2 mm grid and a full circle of 3.9 m beams: ~2000 cells per beam, one long C++ call."""
    grid = OccupancyGrid(GridConfig(resolution=resolution, xmin=-4.0, xmax=4.0, ymin=-4.0, ymax=4.0, max_urange=10.0))
    return grid, np.full(beams, 3.9, dtype=np.float32), -math.pi, 2 * math.pi / beams


def test_other_threads_run_while_a_long_scan_is_integrated():
    grid, ranges, angle_min, increment = long_scan_grid()
    ticker = Ticker()
    try:
        before = ticker.ticks
        grid.integrate_scan((0.0, 0.0, 0.0), ranges, angle_min, increment, 0.05, 10.0)
        during = ticker.ticks - before
    finally:
        ticker.close()
    # With the GIL held for the whole call the ticker could not run at all in between (0 or 1 tick).
    assert during >= 5, during


def test_one_grid_shared_by_an_integrating_and_an_exporting_thread():
    """Export and info while another thread integrates: each call sees a whole grid (the lock), and the grid ends as
    it would alone. (A first pass over the poses makes the box of the data: the sparse grid's box grows with every
    new pose, and an export racing a growth is whole but its info pair is not, so it is skipped below.)"""
    shared, ranges, angle_min, increment = long_scan_grid(beams=4000, resolution=0.01)
    alone, _, _, _ = long_scan_grid(beams=4000, resolution=0.01)
    poses = [(0.1 * k, 0.05 * k, 0.1 * k) for k in range(10)]
    for grid in (shared, alone):
        for pose in poses:
            grid.integrate_scan(pose, ranges, angle_min, increment, 0.05, 10.0)
    errors, exports = [], []
    stop = threading.Event()

    def export():
        while not stop.is_set():
            try:
                info = shared.info
                data = shared.to_ros_data()
                if shared.info != info:  # grown in between the two calls: each is whole, the pair is not
                    continue
                exports.append(data.size == info.width * info.height and set(np.unique(data)) <= {-1, 0, 100})
            except Exception as err:  # noqa: B902 (reported by the assert below)
                errors.append(err)

    reader = threading.Thread(target=export)
    reader.start()
    try:
        for pose in poses:
            shared.integrate_scan(pose, ranges, angle_min, increment, 0.05, 10.0)
    finally:
        stop.set()
        reader.join()
    for pose in poses:
        alone.integrate_scan(pose, ranges, angle_min, increment, 0.05, 10.0)
    assert not errors and exports and all(exports)
    np.testing.assert_array_equal(shared.log_odds(), alone.log_odds())


def walls(x):
    """Four walls of a 4 m square room seen from (x, 0), robot frame."""
    rows = [
        (2.0 - x, 0.0, [[2.0 - x, -1.5], [2.0 - x, 1.5]]),
        (2.0 + x, math.pi, [[-2.0 - x, 1.5], [-2.0 - x, -1.5]]),
        (2.0, math.pi / 2, [[-1.5, 2.0], [1.5, 2.0]]),
        (2.0, -math.pi / 2, [[1.5, -2.0], [-1.5, -2.0]]),
    ]
    n = len(rows)
    return LineSet(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.tile(np.diag([1e-4, 1e-4]), (n, 1, 1)),
        np.array([r[2] for r in rows], float),
        np.full(n, 50),
        np.zeros(n),
    )


def test_one_filter_shared_by_an_updating_and_a_reading_thread():
    """covariance, features, entropy and snapshots read while another thread predicts and observes: consistent
    copies (P symmetric, as large as the state), and the filter ends as it would alone."""
    config = EkfConfig(min_observations=1)
    shared, alone = EkfSlam(config), EkfSlam(config)
    view = ViewCone(0.0, 0.0, 0.0, math.pi, 5.0)
    errors, reads = [], []
    stop = threading.Event()

    def read():
        while not stop.is_set():
            try:
                if shared.observe_pending:
                    continue
                snap = shared.get_snapshot()
                reads.append(
                    snap["covariance"].shape == (snap["state"].size,) * 2
                    and np.array_equal(snap["covariance"], snap["covariance"].T)
                )
                shared.features()
                _ = shared.entropy
            except RuntimeError:  # an observe_begin came between the check and the read: documented refusal
                pass
            except Exception as err:  # noqa: B902 (reported by the assert below)
                errors.append(err)

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for k in range(30):
            shared.predict([0.01, 0.0, 0.0])
            shared.observe(walls(0.01 * (k + 1)), view)
    finally:
        stop.set()
        reader.join()
    for k in range(30):
        alone.predict([0.01, 0.0, 0.0])
        alone.observe(walls(0.01 * (k + 1)), view)
    assert not errors and reads and all(reads)
    a, b = shared.get_snapshot(), alone.get_snapshot()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
