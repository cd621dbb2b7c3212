"""Wheel odometry's systematic heading error, measured from a bag's scans (scripts/calibrate_odometry).

Odometry that over- or under-reads turns (a wheel base off by a few per cent) or drifts in heading as it drives (one
wheel's radius) bends the filter's path between loop closures in one direction, which no white motion noise models.
This measures both from the bag itself: scans `gap` apart are matched (the back end's correlative scan matcher,
`slam_core` match_scans, from the odometry's relative pose), and the scan-matched heading change is regressed on the
odometry's,

    dtheta_scans = turn_gain * dtheta_odometry + heading_drift * distance_odometry,

with a Huber weight (IRLS, scale from the MAD of the residuals) against wrong matches. Only matches that bound every
direction (a corridor's free direction is no heading measurement either) and explain enough of the scan enter. The
result goes into `input/odometry_turn_gain` and `input/odometry_heading_drift`, which correct every odometry increment
before the filter's predict and the back end's odometry factors.
"""

import argparse
import collections
import dataclasses
import json
import math
import os
import sys

import numpy as np

HUBER_K = 1.345  # 95 % efficiency at Gaussian residuals

HeadingPair = collections.namedtuple("HeadingPair", "dtheta_odometry distance_odometry dtheta_scans")


@dataclasses.dataclass(frozen=True)
class HeadingFit:
    turn_gain: float  # dtheta_scans / dtheta_odometry (1: turns read right)
    heading_drift: float  # [rad/m] heading gained per metre driven (0: none)
    sigma_turn_gain: float  # standard errors of the two
    sigma_heading_drift: float
    residual_sigma: float  # [rad] robust (MAD) scale of the heading residuals after the fit
    pairs_used: int  # pairs with full weight (inside the Huber radius) ...
    pairs: int  # ... of all pairs fitted
    total_rotation: float  # [rad] sum of |dtheta_odometry|: what the turn gain was measured over ...
    total_distance: float  # [m] ... and the drift

    def as_config(self):
        """The `input` parameters that apply the fit."""
        return {"odometry_turn_gain": round(self.turn_gain, 5), "odometry_heading_drift": round(self.heading_drift, 6)}


def wrap(a):
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def fit_heading_model(pairs, iterations=20):
    """Huber IRLS fit of dtheta_scans - dtheta_odometry = (turn_gain - 1) dtheta_odometry + heading_drift distance.
    pairs: HeadingPair rows (or an (n, 3) array). Raises ValueError when the pairs cannot tell the two apart (no
    turns, no travel, fewer than 3 pairs)."""
    a = np.asarray(pairs, dtype=np.float64).reshape(-1, 3)
    a = a[np.all(np.isfinite(a), axis=1)]
    if len(a) < 3:
        raise ValueError("calibrate_odometry: %d usable scan pairs, at least 3 needed" % len(a))
    A = np.column_stack([a[:, 0], np.abs(a[:, 1])])
    e = wrap(a[:, 2] - a[:, 0])
    if np.linalg.matrix_rank(A.T @ A, tol=1e-9 * max(1.0, float(np.abs(A).max()) ** 2)) < 2:
        raise ValueError(
            "calibrate_odometry: the pairs do not both turn and drive (no turn gain and drift to tell apart)"
        )
    w = np.ones(len(e))
    scale = 1.0
    for _ in range(iterations):
        sw = np.sqrt(w)
        x, *_ = np.linalg.lstsq(A * sw[:, None], e * sw, rcond=None)
        r = e - A @ x
        scale = max(1.4826 * float(np.median(np.abs(r))), 1e-6)
        w_new = np.minimum(1.0, HUBER_K * scale / np.maximum(np.abs(r), 1e-12))
        if np.allclose(w_new, w, atol=1e-6):
            w = w_new
            break
        w = w_new
    cov = scale**2 * np.linalg.inv((A * w[:, None]).T @ A)
    return HeadingFit(
        turn_gain=1.0 + float(x[0]),
        heading_drift=float(x[1]),
        sigma_turn_gain=math.sqrt(cov[0, 0]),
        sigma_heading_drift=math.sqrt(cov[1, 1]),
        residual_sigma=scale,
        pairs_used=int(np.sum(w >= 1.0)),
        pairs=len(e),
        total_rotation=float(np.sum(np.abs(A[:, 0]))),
        total_distance=float(np.sum(A[:, 1])),
    )


def corrected_increment(increment, turn_gain, heading_drift):
    """u = (dx, dy, dtheta) with its heading corrected: turn_gain * dtheta + heading_drift * |(dx, dy)|."""
    u = np.array(increment, dtype=np.float64)
    u[2] = turn_gain * u[2] + heading_drift * math.hypot(u[0], u[1])
    return u


def match_config(backend_config):
    """The scan matcher's settings for pairs `gap` scans apart: the back end's, with a window wide enough for the
    odometry's error over a few scans."""
    return dataclasses.replace(
        backend_config, scan_link_window_xy=0.3, scan_link_window_theta=0.15, scan_link_refine=False
    ).to_cpp()


def heading_pairs(scans, config, gap=3, max_heading_sigma=0.1, progress=False):
    """Scan-matched heading changes of scans `gap` apart, one pair per `gap` scans (independent pairs). scans: (odom_pose, mount, scan) in bag order (a mount as
    (x, y, theta), a scan as ScanInput). Pairs whose scans differ in beam geometry, whose match failed or left a
    direction free, or whose heading sigma exceeds max_heading_sigma are left out."""
    from slam_core import _core
    from slam_core.geometry import between, compose
    from tqdm import tqdm

    cfg = match_config(config.backend)
    out = []
    for i in tqdm(range(0, len(scans) - gap, gap), disable=not progress, unit="pair", desc="matching"):
        (o0, m0, s0), (o1, m1, s1) = scans[i], scans[i + gap]
        if (s0.angle_min, s0.angle_increment, len(s0.ranges)) != (s1.angle_min, s1.angle_increment, len(s1.ranges)):
            continue
        odometry = between(np.asarray(o0, dtype=float), np.asarray(o1, dtype=float))
        guess = between(compose(np.asarray(o0, dtype=float), m0), compose(np.asarray(o1, dtype=float), m1))
        ok, rel, cov, _overlap = _core.match_scans(
            [float(r) for r in s0.ranges],
            [float(r) for r in s1.ranges],
            s0.angle_min,
            s0.angle_increment,
            s0.range_min,
            min(s0.range_max, s1.range_max),
            guess,
            cfg,
        )
        cov = np.asarray(cov)
        if not ok or not np.all(np.linalg.eigvalsh(cov) < 1.0) or cov[2, 2] > max_heading_sigma**2:
            continue
        # The sensor turns with the robot: the match's heading change is the robot's.
        out.append(HeadingPair(float(odometry[2]), math.hypot(odometry[0], odometry[1]), float(rel[2])))
    return out


def record_scans(bag_path, config, scan_topic=None, odom_topic=None, progress=False):
    """Every scan the pipeline accepts, with its odometry pose and mount: the bag run through the offline runner's
    front end (tf, odometry, mount and bad input handled as there), the filter alone."""
    from tqdm import tqdm

    from ekf_rgbd_slam import bagio, offline
    from ekf_rgbd_slam.pipeline import IDENTITY_MOUNT
    from ekf_rgbd_slam.ratelimit import RateLimitedLog

    config = dataclasses.replace(config, backend=dataclasses.replace(config.backend, enabled=False))
    if odom_topic and config.input.odometry != "topic":
        config = dataclasses.replace(config, input=dataclasses.replace(config.input, odometry="topic"))
    warnings = RateLimitedLog(lambda message: tqdm.write("warning: " + message, file=sys.stderr))
    recorded = []
    with bagio.open_bag(
        bag_path,
        scan_topic=scan_topic or offline.DEFAULT_SCAN_TOPICS[config.input.source],
        odom_topic=odom_topic,
        odom_frame=config.odom_frame,
        base_frame=config.base_frame,
    ) as bag:
        run = offline.OfflineRun(config, warnings)
        pipeline = run.frontend.pipeline
        process_scan = pipeline.process_scan

        def recording(scan, odom_pose, mount=IDENTITY_MOUNT, defer=False):
            step = process_scan(scan, odom_pose, mount, defer)  # (a scan it refuses raises: not recorded)
            recorded.append((np.asarray(odom_pose, dtype=float), np.array([mount.x, mount.y, mount.theta]), scan))
            return step

        pipeline.process_scan = recording
        bar = tqdm(total=bag.scan_count, unit="scan", desc=os.path.basename(bag_path), disable=not progress)
        for ev in bag.messages():
            run.feed(ev)
            if isinstance(ev, bagio.ScanEvent):
                bar.update(1)
        run.finish()
        bar.close()
    warnings.flush()
    return recorded


def main(argv=None):
    from ekf_rgbd_slam import bagio
    from ekf_rgbd_slam.config import config_dir, load_config, set_dotted
    from ekf_rgbd_slam.offline import parse_params
    from ekf_rgbd_slam.typed_config import ConfigError

    ap = argparse.ArgumentParser(
        prog="calibrate_odometry",
        description="Measure wheel odometry's systematic heading error (turn gain, heading drift per metre) from a "
        "bag's scans; prints the input/ parameters that correct it.",
    )
    ap.add_argument("bag")
    ap.add_argument("--config", help="YAML of the node's parameters (default: config/kinect.yaml)")
    ap.add_argument("--param", action="append", default=[], metavar="KEY=YAML", help="override one parameter")
    ap.add_argument("--scan-topic", help="sensor_msgs/LaserScan topic (default: scan)")
    ap.add_argument("--odom-topic", help="nav_msgs/Odometry topic (default: odometry from /tf)")
    ap.add_argument("--base-frame")
    ap.add_argument("--odom-frame")
    ap.add_argument("--gap", type=int, default=3, help="match each scan with the one this many scans later")
    ap.add_argument("--json", help="write the fit here (JSON)")
    ap.add_argument("--png", help="plot the heading residuals against the turn and the distance")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.gap < 1:
        ap.error("--gap must be >= 1")
    try:
        params = parse_params(a.param)
        for key, value in (("base_frame", a.base_frame), ("odom_frame", a.odom_frame)):
            if value:
                set_dotted(params, key, value)
        config, _ = load_config(params, a.config or os.path.join(config_dir(), "kinect.yaml"))
    except (ConfigError, OSError) as err:
        print("error: %s" % err, file=sys.stderr)
        return 2
    if config.input.source != "scan":
        print(
            "error: calibrate_odometry matches LaserScans (input/source is %s)" % config.input.source, file=sys.stderr
        )
        return 2
    if config.input.odometry_turn_gain != 1.0 or config.input.odometry_heading_drift != 0.0:
        print(
            "note: the config corrects odometry (turn gain %g, drift %g rad/m); this measures the bag's raw odometry"
            % (config.input.odometry_turn_gain, config.input.odometry_heading_drift),
            file=sys.stderr,
        )
    try:
        scans = record_scans(a.bag, config, a.scan_topic, a.odom_topic, progress=not a.no_progress)
    except (bagio.BagError, OSError) as err:
        print("error: %s" % err, file=sys.stderr)
        return 2
    pairs = heading_pairs(scans, config, gap=a.gap, progress=not a.no_progress)
    try:
        fit = fit_heading_model(pairs)
    except ValueError as err:
        print("error: %s: %s (%d scans, %d matched pairs)" % (a.bag, err, len(scans), len(pairs)), file=sys.stderr)
        return 1
    for line in report(a.bag, len(scans), fit):
        print(line)
    if a.json:
        from ekf_rgbd_slam.mapio import atomic_write

        atomic_write(a.json, json.dumps(dataclasses.asdict(fit), indent=2) + "\n", mode="w")
    if a.png:
        plot_fit(pairs, fit, a.png)
    return 0


def report(bag, num_scans, fit):
    """The fit as text lines, ending with the YAML that applies it."""
    return [
        "%s: %d scans, %d matched pairs (%d at full weight), %.1f rad turned, %.1f m driven"
        % (bag, num_scans, fit.pairs, fit.pairs_used, fit.total_rotation, fit.total_distance),
        "  turn gain      %.4f +- %.4f (the scans turned %.2f %% %s than the odometry)"
        % (fit.turn_gain, fit.sigma_turn_gain, abs(fit.turn_gain - 1.0) * 100, "less" if fit.turn_gain < 1 else "more"),
        "  heading drift  %.5f +- %.5f rad/m (%.2f deg per 10 m)"
        % (fit.heading_drift, fit.sigma_heading_drift, math.degrees(10.0 * fit.heading_drift)),
        "  residual sigma %.4f rad" % fit.residual_sigma,
        "input:",
        "  odometry_turn_gain: %(odometry_turn_gain)s" % fit.as_config(),
        "  odometry_heading_drift: %(odometry_heading_drift)s" % fit.as_config(),
    ]


def plot_fit(pairs, fit, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = np.asarray(pairs, dtype=float)
    e = wrap(p[:, 2] - p[:, 0])
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].scatter(p[:, 0], e - fit.heading_drift * p[:, 1], s=4)
    t = np.linspace(p[:, 0].min(), p[:, 0].max(), 2)
    ax[0].plot(t, (fit.turn_gain - 1.0) * t, "r")
    ax[0].set(
        xlabel="odometry heading change [rad]",
        ylabel="scans - odometry, drift removed [rad]",
        title="turn gain %.4f" % fit.turn_gain,
    )
    ax[1].scatter(p[:, 1], e - (fit.turn_gain - 1.0) * p[:, 0], s=4)
    d = np.linspace(0.0, p[:, 1].max(), 2)
    ax[1].plot(d, fit.heading_drift * d, "r")
    ax[1].set(
        xlabel="odometry distance [m]",
        ylabel="scans - odometry, turn removed [rad]",
        title="heading drift %.5f rad/m" % fit.heading_drift,
    )
    for a in ax:
        a.set_ylim(-5 * fit.residual_sigma - 0.01, 5 * fit.residual_sigma + 0.01)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)
