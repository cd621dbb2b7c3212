"""NumPy oracle of the C++ split-and-merge line extractor, and a ray caster for synthetic scans.

Used only by tests and benchmarks (the one algorithm written twice, on purpose): it restates
src/slam_core_cpp/src/line_extraction.cpp step by step (clusters at gaps > inter_thres, split into [first, k] and
[k + 1, last] at the farthest point k from the chord, merge consecutive pieces, TLS refit with the first-order
(rho, alpha) covariance) so that the C++ output can be cross-checked. Not imported by any node.
"""

import math

import numpy as np


def scan_to_points(
    ranges, angle_min, angle_increment, range_min, range_max, sensor_pose=(0.0, 0.0, 0.0), upside_down=False
):
    """Valid beams as (n, 2) robot-frame points and their beam indices (ranges are read as float32, like C++)."""
    r = np.asarray(ranges, dtype=np.float32).astype(np.float64)
    index = np.arange(r.size)
    valid = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    r, index = r[valid], index[valid]
    phi = (-1.0 if upside_down else 1.0) * (angle_min + index * angle_increment)
    xs, ys = r * np.cos(phi), r * np.sin(phi)
    x, y, theta = sensor_pose
    c, s = math.cos(theta), math.sin(theta)
    return np.column_stack([x + c * xs - s * ys, y + s * xs + c * ys]), index


def fit_line_tls(pts, origin, range_sigma):
    """(rho, alpha, 2x2 covariance, start, end, residual_rms) of the TLS line through (n >= 2, 2) points."""
    n = pts.shape[0]
    centroid = pts.mean(axis=0)
    d = pts - centroid
    sxx, syy, sxy = np.dot(d[:, 0], d[:, 0]), np.dot(d[:, 1], d[:, 1]), np.dot(d[:, 0], d[:, 1])
    alpha = 0.5 * math.atan2(-2.0 * sxy, syy - sxx)
    rho = centroid[0] * math.cos(alpha) + centroid[1] * math.sin(alpha)
    if rho < 0.0:
        rho, alpha = -rho, alpha + math.pi
    alpha = wrap_angle(alpha)
    normal = np.array([math.cos(alpha), math.sin(alpha)])
    direction = np.array([-normal[1], normal[0]])
    residual = pts @ normal - rho
    t = d @ direction
    beam = pts - np.asarray(origin, dtype=float)
    beam_len = np.linalg.norm(beam, axis=1)
    cos_incidence = np.where(beam_len > 1e-12, (beam @ normal) / np.maximum(beam_len, 1e-300), 1.0)
    var = range_sigma**2 * cos_incidence**2
    sum_sq_along = float(np.dot(t, t))
    var_residual = float(np.dot(residual, residual)) / (n - 2) if n > 2 else 0.0
    scale = max(1.0, var_residual / max(var.sum() / n, 1e-300))
    k = float(direction @ centroid)  # d(rho)/d(alpha)
    if sum_sq_along > 1e-18:
        var_alpha = scale * float(np.dot(var, t * t)) / sum_sq_along**2
        cov_e_alpha = -scale * float(np.dot(var, t)) / (n * sum_sq_along)
    else:
        var_alpha, cov_e_alpha = math.pi**2 / 3.0, 0.0
    var_e = max(scale * var.sum() / n**2, 1e-24)
    cov = np.array(
        [
            [var_e + 2 * k * cov_e_alpha + k * k * var_alpha, cov_e_alpha + k * var_alpha],
            [cov_e_alpha + k * var_alpha, var_alpha],
        ]
    )
    start = pts[0] - residual[0] * normal
    end = pts[-1] - residual[-1] * normal
    return rho, alpha, cov, start, end, math.sqrt(float(np.dot(residual, residual)) / n)


def wrap_angle(a):
    """(-pi, pi], restated from the core's geometry.hpp on purpose: the oracle shares no code with what it checks."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0.0:
        a += 2 * math.pi
    return a - math.pi


def _orientation_difference(a, b):
    d = math.fmod(abs(wrap_angle(a - b)), math.pi)
    return min(d, math.pi - d)


def _chord_distance(p, a, b):
    ab = b - a
    length = math.sqrt(ab[0] * ab[0] + ab[1] * ab[1])
    if length < 1e-12:
        return float(np.linalg.norm(p - a))
    return abs(ab[0] * (p[1] - a[1]) - ab[1] * (p[0] - a[0])) / length


def split_and_merge(
    points,
    origin=(0.0, 0.0),
    split_thres=0.1,
    inter_thres=0.3,
    min_points=6,
    dist_thres=0.12,
    ang_thres=math.radians(10.0),
    range_sigma=0.01,
    min_length=0.0,
    closed=False,
):
    """Lines from (n, 2) ordered points (closed: a full circle): list of dicts rho, alpha, covariance, start, end,
    num_points, residual_rms, first, last (point indices; first > last across the seam of a closed scan)."""
    n = points.shape[0]
    if n < min_points:
        return []
    gaps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    breaks = np.flatnonzero(gaps > inter_thres) + 1
    bounds = np.concatenate([[0], breaks, [n]])
    pieces = []
    for first, stop in zip(bounds[:-1], bounds[1:]):
        stack = [(int(first), int(stop) - 1)]
        while stack:
            a, b = stack.pop()
            if b - a >= 2:
                ab = points[b] - points[a]
                length = math.sqrt(ab[0] * ab[0] + ab[1] * ab[1])
                inner = points[a + 1 : b]
                if length < 1e-12:
                    dist = np.linalg.norm(inner - points[a], axis=1)
                else:
                    dist = np.abs(ab[0] * (inner[:, 1] - points[a][1]) - ab[1] * (inner[:, 0] - points[a][0])) / length
                k = int(np.argmax(dist))
                if dist[k] > split_thres:
                    k += a + 1
                    left = _chord_distance(points[k], points[a], points[k - 1])
                    right = _chord_distance(points[k], points[k + 1], points[b])
                    split = k if left <= right else k - 1
                    stack.append((split + 1, b))
                    stack.append((a, split))
                    continue
            pieces.append((a, b))

    def fit(a, b):
        if b - a + 1 < 2:
            return None
        return fit_line_tls(points[a : b + 1], origin, range_sigma)

    merged = []  # [(a, b), fit or None]
    for a, b in pieces:
        line = fit(a, b)
        if merged and line is not None and merged[-1][1] is not None:
            (pa, pb), previous = merged[-1]
            gap = np.linalg.norm(points[a] - points[pb])
            if gap < dist_thres and _orientation_difference(previous[1], line[1]) < ang_thres:
                joined = fit(pa, b)
                normal = np.array([math.cos(joined[1]), math.sin(joined[1])])
                if np.max(np.abs(points[pa : b + 1] @ normal - joined[0])) <= split_thres:
                    merged[-1] = ((pa, b), joined)
                    continue
        merged.append(((a, b), line))
    if closed and len(merged) >= 2:
        ((ha, hb), head), ((ta, tb), tail) = merged[0], merged[-1]
        if (
            head is not None
            and tail is not None
            and np.linalg.norm(points[0] - points[n - 1]) < dist_thres
            and _orientation_difference(head[1], tail[1]) < ang_thres
        ):
            pts = np.concatenate([points[ta:], points[: hb + 1]])
            joined = fit_line_tls(pts, origin, range_sigma)
            normal = np.array([math.cos(joined[1]), math.sin(joined[1])])
            if np.max(np.abs(pts @ normal - joined[0])) <= split_thres:
                merged = [((ta, hb), joined)] + merged[1:-1]

    lines = []
    for (a, b), line in merged:
        count = b - a + 1 if a <= b else n - a + b + 1
        if line is None or count < min_points:
            continue
        rho, alpha, cov, start, end, rms = line
        if np.linalg.norm(end - start) < min_length:
            continue
        lines.append(
            dict(
                rho=rho,
                alpha=alpha,
                covariance=cov,
                start=start,
                end=end,
                num_points=count,
                residual_rms=rms,
                first=a,
                last=b,
            )
        )
    return lines


def extract(
    ranges, angle_min, angle_increment, range_min, range_max, sensor_pose=(0.0, 0.0, 0.0), upside_down=False, **config
):
    """Oracle of LineExtractor.extract with the split-and-merge method; first/last are beam indices."""
    points, index = scan_to_points(ranges, angle_min, angle_increment, range_min, range_max, sensor_pose, upside_down)
    closed = abs(angle_increment) * (np.size(ranges) + 0.5) >= 2 * math.pi
    lines = split_and_merge(points, sensor_pose[:2], closed=closed, **config)
    for line in lines:
        line["first"], line["last"] = int(index[line["first"]]), int(index[line["last"]])
    return lines


def simulate_scan(walls, angles, sensor_pose=(0.0, 0.0, 0.0), max_range=np.inf):
    """Ranges [m] of beams at `angles` [rad] (sensor frame) from a sensor at sensor_pose (world frame) to the
    nearest of `walls`, a (m, 4) array of segments [x0, y0, x1, y1]; inf where no wall is hit within max_range."""
    walls = np.asarray(walls, dtype=float).reshape(-1, 4)
    x, y, theta = sensor_pose
    world = np.asarray(angles, dtype=float) + theta
    dx, dy = np.cos(world)[:, None], np.sin(world)[:, None]
    p0, seg = walls[None, :, :2], walls[None, :, 2:] - walls[None, :, :2]
    ox, oy = p0[..., 0] - x, p0[..., 1] - y
    # Ray o + r d meets segment p0 + u seg: solve [d, -seg] [r, u] = p0 - o.
    det = dx * (-seg[..., 1]) - dy * (-seg[..., 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (ox * (-seg[..., 1]) - oy * (-seg[..., 0])) / det
        u = (dx * oy - dy * ox) / det
    hit = (np.abs(det) > 1e-12) & (r > 0) & (u >= 0) & (u <= 1)
    r = np.where(hit, r, np.inf).min(axis=1)
    return np.where(r <= max_range, r, np.inf)
