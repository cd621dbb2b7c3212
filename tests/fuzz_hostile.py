"""Seeded property-based fuzzer (hypothesis) of the core's Python API and of the CARMEN and bag readers.

Families: ekf (predict / observe / set_snapshot / save+load on one evolving filter), grid (integrate_scan under
random configs), lines (extract, fit_line_tls), pipeline (SlamPipeline.process_scan, keyframe back end on, with
hostile scans and odometry), carmen (parse_line on mutated real records), bag (open_bag and messages() on
byte-mutated bags). Each family runs in its own subprocess, so a crash (a signal) is counted, not
fatal; the parent kills a child whose heartbeat stops (a hang) and goes on with a fresh seed.

Counted per family: inputs tried, accepted, refused (the documented exception: ValueError, or BagError for bags),
crashes (the child died by a signal or without a result), hangs (an input over PER_INPUT_LIMIT s of CPU or
WALL_HANG_FACTOR times that of wall time, or a child killed for silence; over the limit in wall time only is
`slow_wall`: the machine's load), violations (an accepted call left a state that breaks an invariant: filter P symmetric PSD and
finite, the filter loadable by set_snapshot and save/load; grid within max_cells with -1/0/100 cells; lines finite
with PSD covariances; parsed records finite; bag events well formed) and unexpected exceptions (any other type).

An input slower than SLOW_RECORD s is saved for replay under --slow-dir (default output/fuzz/slow): its child's
seed and index, its time and description (.txt) and, for the bag family, the mutated file itself (.bag);
`--replay FILE.bag` times one saved bag alone.

A seed names the same inputs on every version of the code: Hypothesis (6.1xx and later) also draws constants it
mines from the source of the local modules (ours), so that any edit of ekf_rgbd_slam would change what a seed
generates; that source is left out (_without_local_constants). Explore with other seeds (`make fuzz`).

    python3 tests/fuzz_hostile.py --inputs 10000 [--seed 0] [--family ekf ...] [--json report.json]
    python3 tests/fuzz_hostile.py --family bag --inputs 50000 --seed 1   # one family alone: all --inputs go to it
    python3 tests/fuzz_hostile.py --replay output/fuzz/slow/bag-seed1000-00123.bag
"""

import argparse
import json
import math
import os
import select
import subprocess
import sys
import tempfile
import time
import traceback

import numpy as np

# [s] an input using more CPU than this is a hang (the target). CPU time of the child, not wall time: on a
# shared 2-core machine the wall time of an input counts everybody's load (inputs of 3 s wall replayed in 0.1 s).
# Over the limit in wall time only is counted apart (slow_wall); over WALL_HANG_FACTOR times it, a hang anyway (a
# wait that uses no CPU).
PER_INPUT_LIMIT = 2.0
WALL_HANG_FACTOR = 5.0
SLOW_RECORD = 0.5  # [s] an input slower than this is saved for replay (well below a hang, to see the trend)
SILENCE_LIMIT = 20.0  # [s] a child silent this long is killed (a true hang)
BATCH = 2000  # hypothesis examples per @given run (bounds its per-run memory)
FAMILIES = ("ekf", "grid", "lines", "pipeline", "carmen", "bag")
SHARE = {"ekf": 0.35, "grid": 0.15, "lines": 0.15, "pipeline": 0.15, "carmen": 0.15, "bag": 0.05}  # of --inputs
HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_SLOW_DIR = os.path.join(os.path.dirname(HERE), "output", "fuzz", "slow")


# --- the child: one family ------------------------------------------------------------------------------------------


class Tally:
    def __init__(self, family, seed=0):
        self.family = family
        self.seed = seed
        self.slow_dir = os.environ.get("FUZZ_SLOW_DIR") or None
        self.slow = 0  # inputs saved for replay
        self.counts = dict(inputs=0, accepted=0, refused=0, hangs=0, violations=0, unexpected=0)
        self.examples = []  # first few problems, as text
        self.slowest = 0.0  # [s] wall
        self.slowest_cpu = 0.0  # [s]
        self.slow_wall = 0  # inputs over PER_INPUT_LIMIT in wall time but not in CPU time
        self.last_beat = 0.0
        # The input being tried, rewritten before each one: what the parent reports when the child hangs or dies.
        self.current_fd = (
            os.open(os.environ["FUZZ_CURRENT_INPUT"], os.O_WRONLY | os.O_CREAT)
            if os.environ.get("FUZZ_CURRENT_INPUT")
            else None
        )

    def problem(self, kind, text):
        self.counts[kind] += 1
        if len(self.examples) < 10:
            self.examples.append("%s: %s" % (kind, text[:1500]))

    def run(self, call, describe, refusals=(ValueError,), payload=None):
        """call() returns a list of invariant violations (text) for an accepted input; payload() the input's bytes
        (saved with a slow input)."""
        now = time.monotonic()
        if now - self.last_beat > 0.2:
            self.last_beat = now
            print("beat %d" % self.counts["inputs"], flush=True)
        self.counts["inputs"] += 1
        if self.current_fd is not None:
            text = describe().encode("utf-8", "replace")[:4000]
            os.pwrite(self.current_fd, text, 0)
            os.ftruncate(self.current_fd, len(text))
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            problems = call()
            self.counts["accepted"] += 1
            for p in problems:
                self.problem("violations", "%s <- %s" % (p, describe()))
        except refusals:
            self.counts["refused"] += 1
        except Exception:  # noqa: B902 (anything else is what the fuzzer is for)
            self.problem("unexpected", "%s <- %s" % (traceback.format_exc(limit=4), describe()))
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        self.slowest = max(self.slowest, seconds)
        self.slowest_cpu = max(self.slowest_cpu, cpu)
        if seconds > SLOW_RECORD:
            self.record_slow(seconds, cpu, describe, payload)
        if cpu > PER_INPUT_LIMIT or seconds > WALL_HANG_FACTOR * PER_INPUT_LIMIT:
            self.problem("hangs", "%.2f s (CPU %.2f s) <- %s" % (seconds, cpu, describe()))
        elif seconds > PER_INPUT_LIMIT:
            self.slow_wall += 1

    def record_slow(self, seconds, cpu, describe, payload):
        """family-seedS-NNNNN.txt (seed, index, seconds, description) and .bag (the bytes) under slow_dir."""
        self.slow += 1
        if self.slow_dir is None:
            return
        os.makedirs(self.slow_dir, exist_ok=True)
        stem = os.path.join(self.slow_dir, "%s-seed%d-%05d" % (self.family, self.seed, self.counts["inputs"]))
        with open(stem + ".txt", "w") as f:
            f.write(
                "family %s, child seed %d, input %d: %.3f s (CPU %.3f s)\n%s\n"
                % (self.family, self.seed, self.counts["inputs"], seconds, cpu, describe())
            )
        if payload is not None:
            with open(stem + ".bag", "wb") as f:
                f.write(payload())


def _without_local_constants():
    """Hypothesis's draws of constants mined from local modules off (the empty set it starts from): see above.
    Older Hypothesis (Noetic's 6.113) has no such mining."""
    try:
        from hypothesis.internal.conjecture import providers
    except ImportError:
        return
    if hasattr(providers, "_get_local_constants") and hasattr(providers, "_local_constants"):
        providers._get_local_constants = lambda: providers._local_constants


def _hypothesis_run(strategy, body, examples, seed):
    """body(value) for `examples` values of `strategy`, generation only (no shrinking, no database)."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hypothesis_seed

    _without_local_constants()

    done = 0
    batch = 0
    while done < examples:
        n = min(BATCH, examples - done)

        @hypothesis_seed(seed * 100003 + batch)
        @settings(
            max_examples=n,
            database=None,
            deadline=None,
            phases=[Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        @given(strategy)
        def one(value):
            body(value)

        one()
        done += n
        batch += 1


EXTREME = [0.0, -0.0, 1e-300, 1e154, 1e200, 1e300, 2e9, 5e17, -1e30, 2**63, math.nan, math.inf, -math.inf]


def _hostile(st, plausible):
    """A plausible tuple with at most two fields replaced by extreme values (half of the inputs have none)."""
    n = len(plausible)
    override = st.tuples(st.integers(0, n - 1), st.integers(0, 2), st.one_of(st.sampled_from(EXTREME), st.floats()))

    def apply(value):
        base, overrides = value
        base = list(base)
        for i, j, v in overrides:
            if isinstance(base[i], tuple):  # one float of a pose
                base[i] = base[i][: j % len(base[i])] + (v,) + base[i][j % len(base[i]) + 1 :]
            elif isinstance(base[i], float):  # ints and flags keep their type: a wrong type is a TypeError
                base[i] = v
        return tuple(base)

    return st.tuples(st.tuples(*plausible), st.one_of(st.just([]), st.lists(override, max_size=2))).map(apply)


def _floats(st, scale=1e3):
    """Mostly plausible values, some extreme: what a damaged message or a bad caller gives."""
    return st.one_of(
        st.floats(-scale, scale, allow_nan=False, allow_infinity=False),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([0.0, -0.0, 1e-300, 1e154, 1e200, 1e300, 2e9, 5e17, -1e30, math.pi, 2**63]),
    )


# -- ekf --


def psd_problems(name, P):
    out = []
    if not np.all(np.isfinite(P)):
        out.append("%s not finite" % name)
        return out
    if not np.array_equal(P, P.T):
        out.append("%s not symmetric (max %g)" % (name, np.abs(P - P.T).max()))
    if P.size and np.linalg.eigvalsh(0.5 * (P + P.T)).min() < -1e-9 * max(1.0, np.abs(P).max()):
        out.append("%s not PSD (min eigenvalue %g)" % (name, np.linalg.eigvalsh(P).min()))
    return out


def filter_problems(slam, folder, check_file=False):
    from slam_core.ekf import EkfSlam

    out = psd_problems("P", slam.covariance)
    x = slam.state
    if not np.all(np.isfinite(x)):
        out.append("state not finite")
    snapshot = slam.get_snapshot()
    try:
        EkfSlam(slam.config).set_snapshot(snapshot)
    except ValueError as err:
        out.append("snapshot not loadable: %s" % err)
    if check_file:
        path = os.path.join(folder, "f.ekf.npz")
        try:
            slam.save(path)
            EkfSlam.load(path)
        except ValueError as err:
            out.append("saved file not loadable: %s" % err)
    if not math.isnan(slam.entropy) and slam.entropy == math.inf:
        out.append("entropy +inf")
    return out


def fuzz_ekf(tally, examples, seed):
    from hypothesis import strategies as st
    from slam_core import LineSet
    from slam_core.ekf import SNAPSHOT_FIELDS, EkfConfig, EkfSlam, ViewCone, measurement_model

    folder = tempfile.mkdtemp(prefix="fuzz-ekf-")
    state = {"slam": EkfSlam(EkfConfig(min_observations=1, max_features=30)), "calls": 0}
    f = _floats(st, 10.0)
    small = st.floats(-0.3, 0.3, allow_nan=False, allow_infinity=False)
    predict = st.tuples(st.just("predict"), st.one_of(st.tuples(small, small, small), st.tuples(f, f, f)))
    line = st.tuples(
        st.one_of(st.integers(-1, 40), st.just(-1)),
        small,
        small,
        st.one_of(st.tuples(st.just(1e-4), st.just(0.0), st.just(1e-4)), st.tuples(f, f, f)),
        st.tuples(f, f, f, f),
    )
    observe = st.tuples(st.just("observe"), st.lists(line, max_size=5), st.booleans())
    fields = SNAPSHOT_FIELDS
    mutation = st.sampled_from(
        [
            "negate",
            "asymmetric",
            "nan",
            "huge",
            "duplicate",
            "negative",
            "complex",
            "float",
            "next_id_max",
            "shrink",
            "scale",
            "none",
        ]
    )
    snapshot = st.tuples(st.just("snapshot"), st.sampled_from(fields), mutation, f)
    action = st.one_of(
        predict, observe, snapshot, st.tuples(st.just("reset"), st.tuples(f, f, f)), st.tuples(st.just("save_load"))
    )

    def lines_near_features(slam, rows):
        """Lines the filter can match: the feature's predicted line plus noise (index -1: a random line)."""
        feats = slam.features()
        pose = slam.pose
        n = len(rows)
        rho, alpha = np.zeros(n), np.zeros(n)
        cov, ends = np.zeros((n, 2, 2)), np.zeros((n, 2, 2))
        for i, (j, d_rho, d_alpha, (c00, c01, c11), (ax, ay, bx, by)) in enumerate(rows):
            if j >= 0 and len(feats):
                z = measurement_model(pose, [feats.rho[j % len(feats)], feats.alpha[j % len(feats)]])[0]
                rho[i], alpha[i] = z[0] + 0.01 * d_rho, z[1] + 0.01 * d_alpha
            else:
                rho[i], alpha[i] = 2.0 + 10 * abs(d_rho), 10 * d_alpha
            cov[i] = [[c00, c01], [c01, c11]]
            normal = np.array([math.cos(alpha[i]), math.sin(alpha[i])])
            tangent = np.array([-normal[1], normal[0]])
            finite_ends = all(map(math.isfinite, (ax, ay))) and abs(ax) < 1e3 and abs(ay) < 1e3
            ends[i] = (
                [rho[i] * normal - tangent, rho[i] * normal + tangent]
                if finite_ends or not len(feats)
                else [[ax, ay], [bx, by]]
            )
        return LineSet(rho, alpha, cov, ends, np.full(n, 10), np.zeros(n))

    def mutate(snap, field, how, value):
        snap = {k: np.array(v) for k, v in snap.items()}
        a = snap[field]
        if how == "negate":
            a = -a
        elif how == "asymmetric" and a.ndim == 2 and a.size > 1:
            a = a.copy()
            a[0, -1] += 1.0
        elif how == "nan" and a.dtype.kind == "f" and a.size:
            a = a.copy()
            a.flat[0] = np.nan
        elif how == "huge":
            a = a * 1e300 if a.dtype.kind == "f" else np.full_like(a, 2**62)
        elif how == "duplicate" and a.size >= 1:
            a = np.concatenate([a.ravel(), a.ravel()[:1]]) if a.ndim == 1 else a
        elif how == "negative":
            a = a - 10
        elif how == "complex":
            a = a.astype(np.complex128) + 1j
        elif how == "float":
            a = a.astype(np.float64) + 0.5
        elif how == "next_id_max":
            snap["next_id"] = np.array(2**63 - 1)
            return snap
        elif how == "shrink" and a.size:
            a = a.ravel()[:-1]
        elif how == "scale" and a.dtype.kind == "f":
            a = a * value if math.isfinite(value) else a
        snap[field] = a
        return snap

    def body(act):
        slam = state["slam"]
        kind = act[0]
        describe = lambda: repr(act)[:1000]  # noqa: E731
        if kind == "predict":
            tally.run(lambda: (slam.predict(np.array(act[1])), filter_problems(slam, folder))[1], describe)
        elif kind == "observe":
            view = ViewCone(0.0, 0.0, 0.0, 2.0, 8.0) if act[2] else None
            tally.run(
                lambda: (slam.observe(lines_near_features(slam, act[1]), view), filter_problems(slam, folder))[1],
                describe,
            )
        elif kind == "snapshot":
            other = EkfSlam(slam.config)
            snap = mutate(slam.get_snapshot(), act[1], act[2], act[3])
            tally.run(lambda: (other.set_snapshot(snap), filter_problems(other, folder))[1], describe)
        elif kind == "reset":
            tally.run(lambda: (slam.reset(act[1]), filter_problems(slam, folder))[1], describe)
        else:
            tally.run(lambda: filter_problems(slam, folder, check_file=True), describe)
        state["calls"] += 1
        if slam.num_features >= 25 or state["calls"] % 500 == 0:
            state["slam"] = EkfSlam(slam.config)

    _hypothesis_run(action, body, examples, seed)


# -- grid --


def fuzz_grid(tally, examples, seed):
    from hypothesis import strategies as st
    from slam_core.grid import GridConfig, OccupancyGrid

    def p(lo, hi):
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False)

    ranges = st.lists(st.one_of(p(0.0, 20.0), _floats(st, 1e9)), max_size=400)
    config = _hostile(
        st,
        [
            st.sampled_from([0.05, 0.1, 0.5]),
            st.sampled_from([8.0, 50.0, 1e9, 1e30]),
            p(0.0, 10.0),
            p(0.0, 10.0),
            st.integers(1, 1 << 20),
        ],
    ).map(
        lambda c: dict(
            resolution=c[0],
            max_urange=c[1],
            no_return_clear_range=c[2],
            grow_margin=c[3],
            max_cells=c[4],
            xmin=-2.0,
            ymin=-2.0,
            xmax=2.0,
            ymax=2.0,
        )
    )
    geometry = _hostile(
        st,
        [
            st.tuples(p(-20.0, 20.0), p(-20.0, 20.0), p(-4.0, 4.0)),
            p(-3.2, 3.2),
            st.sampled_from([0.0175, -0.0087, 0.001]),
            st.sampled_from([0.0, 0.1]),
            st.sampled_from([30.0, 1e9, 1e30]),
            st.tuples(p(-1.0, 1.0), p(-1.0, 1.0), p(-3.2, 3.2)),
            st.booleans(),
        ],
    )
    scan = st.tuples(config, ranges, geometry).map(lambda v: (v[0], v[2][0], v[1]) + tuple(v[2][1:]))

    def body(value):
        cfg, pose, rr, angle_min, inc, rmin, rmax, mount, upside = value
        describe = lambda: repr(value)[:1000]  # noqa: E731

        def call():
            grid = OccupancyGrid(GridConfig(**cfg))
            grid.integrate_scan(pose, np.array(rr, dtype=np.float64), angle_min, inc, rmin, rmax, mount, upside)
            info = grid.info
            data = grid.to_ros_data()
            out = []
            if info.width * info.height > max(cfg["max_cells"], 1) or data.size != info.width * info.height:
                out.append("grid size %d x %d beyond max_cells %d" % (info.width, info.height, cfg["max_cells"]))
            if not set(np.unique(data)) <= {-1, 0, 100}:
                out.append("cell values %s" % np.unique(data))
            if not (math.isfinite(info.origin_x) and math.isfinite(info.origin_y)):
                out.append("origin not finite")
            lo = grid.log_odds()
            if not np.all(np.isfinite(lo)) or lo.min() < -4.0 or lo.max() > 4.0:
                out.append("log odds outside the clamp")
            return out

        tally.run(call, describe)

    _hypothesis_run(scan, body, examples, seed)


# -- lines --


def line_problems(lines):
    out = []
    for name in ("rho", "alpha", "covariance", "endpoints", "residual_rms"):
        if not np.all(np.isfinite(getattr(lines, name))):
            out.append("%s not finite" % name)
    if len(lines):
        if np.any(lines.rho < 0) or np.any(lines.alpha <= -math.pi) or np.any(lines.alpha > math.pi):
            out.append("rho < 0 or alpha outside (-pi, pi]")
        for c in lines.covariance:
            out += psd_problems("line covariance", c)
    return out


def fuzz_lines(tally, examples, seed):
    from hypothesis import strategies as st
    from slam_core.lines import LineExtractor, LineExtractorConfig, fit_line_tls

    extractors = [LineExtractor(LineExtractorConfig()), LineExtractor(LineExtractorConfig(method="ransac"))]
    f = _floats(st, 20.0)
    wall = st.tuples(st.floats(0.5, 10.0), st.floats(-3.0, 3.0), st.floats(0.0, 0.05))
    rest = _hostile(
        st,
        [
            st.just(-1.57),
            st.just(0.0087),
            st.just(0.05),
            st.sampled_from([30.0, 1e9]),
            st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-3, 3)),
        ],
    )
    scan = st.tuples(
        st.just("extract"),
        st.integers(0, 1),
        st.one_of(wall, st.lists(st.one_of(st.floats(0.0, 30.0), f), max_size=700)),
        rest,
    ).map(lambda v: v[:3] + v[3])
    point = _hostile(st, [st.floats(-10, 10), st.floats(-10, 10)])
    points = st.tuples(
        st.just("fit"), st.lists(point, min_size=0, max_size=50), st.tuples(f, f), st.one_of(st.just(0.01), f)
    )
    action = st.one_of(scan, points)

    def body(act):
        describe = lambda: repr(act)[:1000]  # noqa: E731
        if act[0] == "extract":
            _, which, rr, angle_min, inc, rmin, rmax, mount = act
            if isinstance(rr, tuple):  # a wall at distance d, angle a, noise s
                d, a, s = rr
                bearings = -1.57 + 0.0087 * np.arange(361)
                with np.errstate(all="ignore"):
                    rr = d / np.cos(bearings - a) + s * np.sin(37.0 * bearings)
                rr = np.where(rr > 0, rr, np.inf)
            tally.run(
                lambda: line_problems(
                    extractors[which].extract(np.array(rr, dtype=np.float64), angle_min, inc, rmin, rmax, mount)
                ),
                describe,
            )
        else:
            _, pts, origin, sigma = act
            tally.run(
                lambda: line_problems(fit_line_tls(np.array(pts, dtype=np.float64).reshape(-1, 2), origin, sigma)),
                describe,
            )

    _hypothesis_run(action, body, examples, seed)


# -- pipeline --


def fuzz_pipeline(tally, examples, seed):
    from hypothesis import strategies as st
    from ekf_rgbd_slam.config import load_config
    from ekf_rgbd_slam.pipeline import ScanInput, SensorMount, SlamPipeline

    config = load_config({"grid": {"max_cells": 1 << 20}})[0]
    state = {"pipeline": SlamPipeline(config), "stamp": 0.0, "odom": np.zeros(3), "calls": 0}
    bearings = -1.57 + 0.0087 * np.arange(361)
    with np.errstate(divide="ignore"):
        room = np.minimum(np.abs(3.0 / np.cos(bearings)), np.abs(2.0 / np.sin(bearings))).astype(np.float32)
    step = _hostile(
        st,
        [
            st.tuples(st.floats(-0.2, 0.2), st.floats(-0.05, 0.05), st.floats(-0.2, 0.2)),
            st.floats(0.0, 0.2),
            st.just(-1.57),
            st.just(0.0087),
            st.just(0.05),
            st.just(30.0),
            st.tuples(st.just(0.0), st.just(0.0), st.just(0.0)),
        ],
    )
    edit = st.tuples(st.integers(0, 360), st.integers(1, 40), st.one_of(st.sampled_from(EXTREME), st.floats()))
    scan = st.tuples(step, st.lists(edit, max_size=3), st.sampled_from(["same", "long", "short", "empty"]))

    def body(value):
        (move, dt, angle_min, inc, rmin, rmax, mount), edits, beams = value
        ranges = {"same": room, "long": np.tile(room, 30), "short": room[:3], "empty": room[:0]}[beams].copy()
        for start, n, v in edits:
            if ranges.size:
                with np.errstate(over="ignore"):
                    ranges[start % ranges.size : start % ranges.size + n] = np.float32(v)
        with np.errstate(invalid="ignore", over="ignore"):
            odom = state["odom"] + np.asarray(move, dtype=float)
        if np.all(np.isfinite(odom)) and np.all(np.abs(odom[:2]) < 1e6):  # a hostile one is tried once, not kept
            state["odom"] = odom
        state["stamp"] += dt if math.isfinite(dt) and 0.0 <= dt < 1e3 else 0.1
        pipeline = state["pipeline"]
        scan_input = ScanInput(state["stamp"], ranges, angle_min, inc, rmin, rmax)

        def call():
            pipeline.process_scan(scan_input, odom, SensorMount(*mount, False))
            out = psd_problems("P", pipeline.slam.covariance)
            try:
                type(pipeline.slam)(pipeline.slam.config).set_snapshot(pipeline.slam.get_snapshot())
            except ValueError as err:
                out.append("filter not loadable: %s" % err)
            occupancy = pipeline.occupancy()
            if occupancy is not None and occupancy[1].width * occupancy[1].height > 1 << 20:
                out.append("grid beyond max_cells")
            if not np.all(np.isfinite(pipeline.map_to_odom)):
                out.append("map -> odom not finite")
            return out

        tally.run(call, lambda: repr(value)[:1000])
        state["calls"] += 1
        if state["calls"] % 300 == 0:

            def finalize():  # the end of an offline run: global bundle adjustment and the grid re-rendered
                pipeline.finalize()
                trajectory = pipeline.optimized_trajectory()
                if trajectory and not np.all(np.isfinite(np.asarray(trajectory, dtype=float))):
                    return ["optimized trajectory not finite"]
                return psd_problems("P after finalize", pipeline.slam.covariance)

            tally.run(finalize, lambda: "finalize after %d scans" % state["calls"])
            state["pipeline"] = SlamPipeline(config)
            state["stamp"], state["odom"] = 0.0, np.zeros(3)

    _hypothesis_run(scan, body, examples, seed)


# -- carmen --

REAL_LINES = [
    "ROBOTLASER1 0 -1.5707963 3.1415927 0.0174533 50.0 0.01 0 5 1.0 2.0 3.0 81.9 4.5 0 0.1 0.2 0.0 0.1 0.2 0.0 0.0 "
    "0.0 0.55 0.375 1000000.0 976053557.767 nohost 1.0",
    "FLASER 5 1.0 2.0 3.0 32.767 4.5 0.1 0.2 0.3 0.1 0.2 0.3 1.5 pippo 1.5",
    "ODOM 0.1 0.2 0.3 0.0 0.0 0.0 1.5 host 1.5",
]


def fuzz_carmen(tally, examples, seed):
    from hypothesis import strategies as st
    from ekf_rgbd_slam import carmen

    token = st.one_of(
        st.sampled_from(
            [
                "nan",
                "inf",
                "-inf",
                "1e30",
                "-1",
                "0",
                "1e400",
                "0x10",
                "",
                "#",
                "9" * 400,
                "ROBOTLASER1",
                "FLASER",
                "ODOM",
                "2147483648",
                "1e-400",
            ]
        ),
        st.text(max_size=8),
        st.floats().map(repr),
        st.integers(-(2**70), 2**70).map(str),
    )
    edit = st.tuples(st.sampled_from(["replace", "insert", "delete"]), st.integers(0, 40), token)
    line = st.tuples(st.sampled_from(REAL_LINES), st.lists(edit, max_size=4))

    def body(value):
        base, edits = value
        tokens = base.split()
        for how, i, tok in edits:
            i = i % (len(tokens) + 1)
            if how == "replace" and i < len(tokens):
                tokens[i] = tok
            elif how == "insert":
                tokens.insert(i, tok)
            elif how == "delete" and i < len(tokens):
                del tokens[i]
        text = " ".join(tokens)

        def call():
            rec = carmen.parse_line(text, 1, "fuzz.log", 80.0)
            out = []
            if rec is None or isinstance(rec, str):
                return out
            if not 0 <= rec.ipc_stamp_ns < 2**32 * 10**9:
                out.append("ipc stamp %d outside ROS time" % rec.ipc_stamp_ns)
            numbers = [v for v in vars(rec).values() if isinstance(v, float)]
            for v in vars(rec).values():
                if isinstance(v, carmen.Pose2D):
                    numbers += [v.x, v.y, v.theta]
                if isinstance(v, tuple):
                    numbers += [x for x in v if isinstance(x, float)]
            if not all(math.isfinite(v) for v in numbers):
                out.append("non-finite field in %r" % (rec,))
            return out

        tally.run(call, lambda: repr(text)[:1000])

    _hypothesis_run(line, body, examples, seed)


# -- bag --


def _small_bag(folder):
    """A small real-format bag: 40 CARMEN records of the kind carmen_to_bag writes (scan, odom, tf, tf_static)."""
    from ekf_rgbd_slam import carmen

    path = os.path.join(folder, "small.log")
    with open(path, "w") as f:
        for k in range(40):
            ranges = " ".join("%.2f" % (2.0 + 0.01 * ((k * 7 + i) % 13)) for i in range(30))
            f.write("FLASER 30 %s 0 0 0 %.2f 0 0 %.3f host %.3f\n" % (ranges, 0.05 * k, 1.0 + 0.1 * k, 1.0 + 0.1 * k))
    bag = os.path.join(folder, "small.bag")
    carmen.write_bag(carmen.read_log(path), bag)
    with open(bag, "rb") as f:
        return f.read()


def read_bag(path):
    """Every event of a bag, as the offline runner reads it; the ill-formed events found (text)."""
    from ekf_rgbd_slam import bagio

    out = []
    with bagio.open_bag(path, scan_topic="scan", base_frame="base_link") as bag:
        for ev in bag.messages():
            if isinstance(ev, bagio.ScanEvent) and ev.ranges.dtype != np.float32:
                out.append("scan ranges dtype %s" % ev.ranges.dtype)
    return out


def replay(path, repeats=3):
    """Time one saved bag alone (after a warm-up import): the slowest of `repeats` reads and how it ended."""
    from ekf_rgbd_slam import bagio

    times, outcome = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        try:
            problems = read_bag(path)
            outcome = "accepted" + (" with violations %s" % problems if problems else "")
        except bagio.BagError as err:
            outcome = "refused: %s" % err
        except Exception as err:  # noqa: B902 (reported, as the fuzzer would)
            outcome = "unexpected %s: %s" % (type(err).__name__, err)
        times.append(time.perf_counter() - t0)
    print("%s: %s; %s" % (path, ", ".join("%.3f s" % t for t in times), outcome[:300]))
    return max(times)


def declared_length_bags(raw):
    """(name, bytes) of the small bag with one declared size set to 10^8, 2^31 or 2^32 - 1: every record's header
    and data length, the header's and index records' counts, the chunk's size, and (to 2^31 and 2^32 - 1) each 4-byte
    word of the first 200 bytes of each of the first 6 messages (array and string lengths among them)."""
    import struct

    def with_u32(offset, value):
        data = bytearray(raw)
        struct.pack_into("<I", data, offset, value)
        return bytes(data)

    values = (10**8, 2**31, 2**32 - 1)
    pos, messages = 13, []  # after "#ROSBAG V2.0\n"
    while pos + 4 <= len(raw):
        header_len = struct.unpack_from("<I", raw, pos)[0]
        header, data_at = raw[pos + 4 : pos + 4 + header_len], pos + 4 + header_len
        data_len = struct.unpack_from("<I", raw, data_at)[0]
        i, fields = 0, {}
        while i + 4 <= len(header):
            n = struct.unpack_from("<I", header, i)[0]
            name = header[i + 4 : i + 4 + n].partition(b"=")[0]
            fields[name] = pos + 4 + i + 4 + len(name) + 1  # where the value starts
            i += 4 + n
        for value in values:
            yield "record at %d: header length %d" % (pos, value), with_u32(pos, value)
            yield "record at %d: data length %d" % (pos, value), with_u32(data_at, value)
            for name in (b"count", b"conn_count", b"chunk_count", b"size"):
                if name in fields:
                    yield "record at %d: %s %d" % (pos, name.decode(), value), with_u32(fields[name], value)
        if header[header.find(b"op=") + 3 : header.find(b"op=") + 4] == b"\x05":  # a chunk (uncompressed): its messages
            inner = data_at + 4
            while inner < data_at + 4 + data_len:
                hl = struct.unpack_from("<I", raw, inner)[0]
                h = raw[inner + 4 : inner + 4 + hl]
                dl = struct.unpack_from("<I", raw, inner + 4 + hl)[0]
                if h[h.find(b"op=") + 3 : h.find(b"op=") + 4] == b"\x02":
                    messages.append((inner + 4 + hl + 4, dl))
                inner += 4 + hl + 4 + dl
        pos = data_at + 4 + data_len
    for k, (start, length) in enumerate(messages[:6]):
        for word in range(0, min(length - 3, 200), 4):
            for value in values[1:]:
                yield "message %d, word %d: %d" % (k, word, value), with_u32(start + word, value)


def probe_declared_lengths(folder):
    """Read every declared_length_bags() case; (cases, slowest CPU [s], slowest wall [s], problems)."""
    from ekf_rgbd_slam import bagio

    path = os.path.join(folder, "lengths.bag")
    raw = _small_bag(folder)
    read_bag(_write(path, raw))  # warm-up: the imports
    cases, cpu_max, wall_max, problems = 0, 0.0, 0.0, []
    for name, data in declared_length_bags(raw):
        _write(path, data)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            problems += ["%s: %s" % (name, p) for p in read_bag(path)]
        except bagio.BagError:
            pass
        except Exception as err:  # noqa: B902 (an unexpected exception type is a problem)
            problems.append("%s: %s: %s" % (name, type(err).__name__, err))
        cases += 1
        cpu_max = max(cpu_max, time.process_time() - c0)
        wall_max = max(wall_max, time.perf_counter() - t0)
    return cases, cpu_max, wall_max, problems


def _write(path, data):
    with open(path, "wb") as f:
        f.write(data)
    return path


def fuzz_bag(tally, examples, seed):
    from hypothesis import strategies as st
    from ekf_rgbd_slam import bagio

    folder = tempfile.mkdtemp(prefix="fuzz-bag-")
    raw = _small_bag(folder)
    edit = st.tuples(
        st.sampled_from(["flip", "set", "truncate", "insert", "delete"]),
        st.integers(0, len(raw) - 1),
        st.integers(0, 255),
    )
    mutation = st.lists(edit, min_size=1, max_size=3)
    path = os.path.join(folder, "mutated.bag")

    def body(edits):
        data = bytearray(raw)
        for how, pos, byte in edits:
            if not data:
                break
            pos %= len(data)
            if how == "flip":
                data[pos] ^= 1 << (byte % 8)
            elif how == "set":
                data[pos] = byte
            elif how == "truncate":
                del data[pos:]
            elif how == "insert":
                data[pos:pos] = bytes([byte])
            elif how == "delete":
                del data[pos : pos + 1 + byte % 8]
        with open(path, "wb") as f:
            f.write(bytes(data))

        tally.run(lambda: read_bag(path), lambda: repr(edits), refusals=(bagio.BagError,), payload=lambda: bytes(data))

    _hypothesis_run(mutation, body, examples, seed)


def child(family, examples, seed):
    tally = Tally(family, seed)
    globals()["fuzz_" + family](tally, examples, seed)
    print(
        "RESULT "
        + json.dumps(
            dict(
                tally.counts,
                examples=tally.examples,
                slowest_s=tally.slowest,
                slowest_cpu_s=tally.slowest_cpu,
                slow=tally.slow,
                slow_wall=tally.slow_wall,
            )
        ),
        flush=True,
    )


# --- the parent: one subprocess per family, restarted after a crash or hang --------------------------------------


def run_family(family, examples, seed, python=sys.executable, slow_dir=None):
    """Totals of one family over as many children as crashes and hangs need."""
    total = dict(inputs=0, accepted=0, refused=0, crashes=0, hangs=0, violations=0, unexpected=0)
    report = {"examples": [], "slowest_s": 0.0, "slowest_cpu_s": 0.0, "children": 0, "slow_recorded": 0, "slow_wall": 0}
    remaining, k = examples, 0
    current = tempfile.NamedTemporaryFile(prefix="fuzz-current-%s-" % family, delete=False)
    current.close()
    env = dict(os.environ, FUZZ_CURRENT_INPUT=current.name, FUZZ_SLOW_DIR=slow_dir or "")
    while remaining > 0:
        proc = subprocess.Popen(
            [
                python,
                os.path.abspath(__file__),
                "--child",
                family,
                "--inputs",
                str(remaining),
                "--seed",
                str(seed * 1000 + k),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        report["children"] += 1
        beat, result, killed = 0, None, False
        while True:
            ready, _, _ = select.select([proc.stdout], [], [], SILENCE_LIMIT)
            if not ready:
                proc.kill()
                killed = True
                break
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("beat "):
                beat = int(line.split()[1])
            elif line.startswith("RESULT "):
                result = json.loads(line[len("RESULT ") :])
        proc.wait()
        stderr = proc.stderr.read()
        if result is not None and proc.returncode == 0:
            for key in ("inputs", "accepted", "refused", "hangs", "violations", "unexpected"):
                total[key] += result[key]
            report["examples"] += result["examples"]
            report["slowest_s"] = max(report["slowest_s"], result["slowest_s"])
            report["slowest_cpu_s"] = max(report["slowest_cpu_s"], result.get("slowest_cpu_s", 0.0))
            report["slow_recorded"] += result["slow"]
            report["slow_wall"] += result.get("slow_wall", 0)
            remaining -= result["inputs"]
            if result["inputs"] == 0:
                break  # hypothesis had nothing more to generate
            continue
        kind = "hangs" if killed else "crashes"
        total[kind] += 1
        total["inputs"] += beat + 1
        with open(current.name, errors="replace") as f:
            last_input = f.read()
        report["examples"].append(
            "%s: child for %s (seed %d) %s after about %d inputs, at input %s; stderr: %s"
            % (
                kind,
                family,
                seed * 1000 + k,
                "went silent" if killed else "exited %s" % proc.returncode,
                beat,
                last_input,
                stderr[-1500:],
            )
        )
        remaining -= beat + 1
        k += 1
    os.unlink(current.name)
    return dict(total, **report)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--inputs", type=int, default=10000, help="inputs over all families (shared as in SHARE)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--family", action="append", choices=FAMILIES)
    ap.add_argument("--json", help="write the report here")
    ap.add_argument(
        "--slow-dir",
        default=DEFAULT_SLOW_DIR,
        help="inputs slower than %g s are saved here for replay ('' = not saved)" % SLOW_RECORD,
    )
    ap.add_argument("--replay", nargs="+", metavar="BAG", help="time saved bag inputs alone, then exit")
    ap.add_argument(
        "--probe-lengths",
        action="store_true",
        help="read the small bag with each declared size set huge (declared_length_bags), then exit",
    )
    ap.add_argument("--child", choices=FAMILIES, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child, args.inputs, args.seed)
        return 0
    if args.probe_lengths:
        cases, cpu, wall, problems = probe_declared_lengths(tempfile.mkdtemp(prefix="fuzz-lengths-"))
        print(
            "%d bags with a huge declared size: slowest %.3f s CPU, %.3f s wall; %d problems"
            % (cases, cpu, wall, len(problems))
        )
        for p in problems[:10]:
            print("    " + p)
        return 1 if problems or cpu > PER_INPUT_LIMIT else 0
    if args.replay:
        slowest = max(replay(path) for path in args.replay)
        print("slowest %.3f s over %d bags" % (slowest, len(args.replay)))
        return 1 if slowest > PER_INPUT_LIMIT else 0
    families = args.family or list(FAMILIES)
    share = sum(SHARE[f] for f in families)
    report = {"seed": args.seed, "families": {}}
    t0 = time.monotonic()
    for family in families:
        n = max(1, int(round(args.inputs * SHARE[family] / share)))
        t = time.monotonic()
        r = run_family(family, n, args.seed, slow_dir=args.slow_dir)
        r["seconds"] = time.monotonic() - t
        report["families"][family] = r
        print(
            "%-7s inputs %8d  accepted %8d  refused %8d  crashes %d  hangs %d  violations %d  unexpected %d  "
            "(slowest %.3f s, CPU %.3f s; %d over %g s wall only; %d over %g s saved; %.0f s)"
            % (
                family,
                r["inputs"],
                r["accepted"],
                r["refused"],
                r["crashes"],
                r["hangs"],
                r["violations"],
                r["unexpected"],
                r["slowest_s"],
                r["slowest_cpu_s"],
                r["slow_wall"],
                PER_INPUT_LIMIT,
                r["slow_recorded"],
                SLOW_RECORD,
                r["seconds"],
            ),
            flush=True,
        )
        for example in r["examples"][:5]:
            print("    " + example.replace("\n", "\n    "))
    keys = ("inputs", "crashes", "hangs", "violations", "unexpected")
    report["total"] = {k: sum(r[k] for r in report["families"].values()) for k in keys}
    report["seconds"] = time.monotonic() - t0
    print("total: %s in %.0f s" % (", ".join("%s %d" % (k, report["total"][k]) for k in keys), report["seconds"]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    bad = sum(report["total"][k] for k in keys[1:])
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
