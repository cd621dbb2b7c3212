"""Accuracy of an estimated planar trajectory: Kuemmerle et al. (2009) relations, ATE and RPE (via evo).

Relation metric (../shared/data/README.md): for each relation `t_i t_j dx dy dtheta` (pose j in the frame of pose i),
take the estimate's poses nearest in time to t_i and t_j (within max_dt, else the relation is missing), d = pose_j in
the frame of pose_i (slam_core.geometry.between); translational error = ||d_xy - z_xy|| [m], rotational error =
|wrap(d_theta - z_theta)| [rad] (wrapped to (-pi, pi] by slam_core.geometry); mean and (population) std per section (`local`, `loop`) and the coverage = used / total.
ATE: each estimated pose matched to the reference pose nearest in time (within max_dt), the estimate aligned to the
reference without scale (se2: rotation about z + xy translation, Umeyama on xy; se3: evo's Umeyama; none), then evo's
APE on the translation. RPE: evo's RPE over the matched pairs in the estimate's path order, every `delta` metres
(or frames), translation [m] and rotation [deg].
"""

import argparse
import collections
import dataclasses
import json
import math
import sys

import numpy as np
from slam_core.geometry import between, wrap_angle

from . import trajectory as tj
from .mapio import atomic_write


class RelationsFormatError(ValueError):
    """A .relations line that does not parse; names the file and line."""


@dataclasses.dataclass(frozen=True, eq=False)
class Relations:
    t_i: np.ndarray  # [s] (K,)
    t_j: np.ndarray  # [s] (K,)
    z: np.ndarray  # (K, 3) dx [m], dy [m], dtheta [rad]: pose j in the frame of pose i


def read_relations(path):
    """{section name: Relations} in file order; lines before any `# section: NAME` go to section 'all'."""
    rows = collections.OrderedDict()
    section = "all"
    with open(path, "r") as f:
        for line_no, line in enumerate(f, start=1):
            s = line.strip()
            if s.startswith("#"):
                body = s.lstrip("#").strip()
                if body.startswith("section:"):
                    section = body[len("section:") :].strip()
                    rows.setdefault(section, [])
                continue
            if not s:
                continue
            tok = s.split()
            try:
                vals = [float(v) for v in tok]
            except ValueError:
                vals = []
            if len(vals) != 5:
                raise RelationsFormatError("%s:%d: expected 't_i t_j dx dy dtheta', got %r" % (path, line_no, s))
            rows.setdefault(section, []).append(vals)
    out = collections.OrderedDict()
    for name, r in rows.items():
        a = np.array(r, dtype=np.float64).reshape(-1, 5)
        out[name] = Relations(a[:, 0], a[:, 1], a[:, 2:])
    return out


def nearest_indices(stamps, query, max_dt):
    """For each query stamp, the index into `stamps` (any order) of the nearest one, or -1 if none within max_dt."""
    stamps = np.asarray(stamps, dtype=np.float64)
    query = np.asarray(query, dtype=np.float64)
    if len(stamps) == 0:
        return np.full(len(query), -1, dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    s = stamps[order]
    k = np.clip(np.searchsorted(s, query), 1, len(s) - 1) if len(s) > 1 else np.zeros(len(query), dtype=np.int64)
    left = np.maximum(k - 1, 0)
    pick = np.where(np.abs(s[left] - query) <= np.abs(s[k] - query), left, k)
    idx = order[pick]
    idx[np.abs(stamps[idx] - query) > max_dt] = -1
    return idx


@dataclasses.dataclass(frozen=True)
class RelationScore:
    section: str
    total: int  # relations in the section
    used: int  # relations whose two poses the estimate has
    trans_mean: float  # [m]
    trans_std: float  # [m]
    rot_mean: float  # [rad]
    rot_std: float  # [rad]

    @property
    def coverage(self):
        return self.used / self.total if self.total else 0.0


def relation_errors(est, rel, max_dt=0.05):
    """(translational [m], rotational [rad], used mask) errors of Trajectory2D `est` on Relations `rel`."""
    i = nearest_indices(est.stamps, rel.t_i, max_dt)
    j = nearest_indices(est.stamps, rel.t_j, max_dt)
    used = (i >= 0) & (j >= 0)
    d = between(est.poses[i[used]], est.poses[j[used]])  # pose j in the frame of pose i
    z = rel.z[used]
    trans = np.hypot(d[:, 0] - z[:, 0], d[:, 1] - z[:, 1])
    rot = np.abs(wrap_angle(d[:, 2] - z[:, 2]))
    return trans, rot, used


def straddles(rel, stamps):
    """Mask over Relations `rel`: True where some stamp of `stamps` [s] lies in [t_i, t_j) (earlier to later). For the
    stamps of the scans at which a loop closure corrected the filter (whose own published pose is still the one before
    the correction), a causal estimate's error on such a pair compares a pose published before the correction with one
    after it."""
    lo, hi = np.minimum(rel.t_i, rel.t_j), np.maximum(rel.t_i, rel.t_j)
    s = np.sort(np.asarray(stamps, dtype=np.float64).reshape(-1))
    return np.searchsorted(s, hi, side="left") > np.searchsorted(s, lo, side="left")


def score_relations(est, relations, max_dt=0.05):
    """[RelationScore] per section of `relations` (from read_relations)."""
    out = []
    for name, rel in relations.items():
        trans, rot, used = relation_errors(est, rel, max_dt)
        stats = [float(f(v)) if len(v) else float("nan") for v in (trans, rot) for f in (np.mean, np.std)]
        out.append(RelationScore(name, len(used), int(used.sum()), *stats))
    return out


@dataclasses.dataclass(frozen=True)
class AteScore:
    align: str  # se2, se3 or none
    matched: int  # estimated poses with a reference pose within max_dt
    rmse: float  # [m]
    mean: float  # [m]
    median: float  # [m]
    max: float  # [m]


@dataclasses.dataclass(frozen=True)
class RpeScore:
    delta: float
    delta_unit: str  # m or frames
    pairs: int
    trans_rmse: float  # [m]
    trans_mean: float  # [m]
    rot_rmse: float  # [deg]
    rot_mean: float  # [deg]


def associate(ref, est, max_dt=0.01):
    """(ref, est) Trajectory2D pairs matched by nearest stamp within max_dt, in the estimate's order."""
    idx = nearest_indices(ref.stamps, est.stamps, max_dt)
    keep = idx >= 0
    return (tj.Trajectory2D(est.stamps[keep], ref.poses[idx[keep]]), tj.Trajectory2D(est.stamps[keep], est.poses[keep]))


def align_se2(ref_xy, est_xy):
    """(R 2x2, t 2) minimizing sum ||ref - (R est + t)||^2 (Umeyama without scale, via evo)."""
    from evo.core.geometry import umeyama_alignment

    r, t, _ = umeyama_alignment(
        np.asarray(est_xy, dtype=np.float64).T, np.asarray(ref_xy, dtype=np.float64).T, with_scale=False
    )
    return r, t


def _aligned_evo_pair(ref, est, max_dt, align):
    ref_m, est_m = associate(ref, est, max_dt)
    if len(ref_m) < 3:
        raise ValueError("only %d poses of the estimate are within %.3f s of a reference pose" % (len(ref_m), max_dt))
    ev_ref, ev_est = tj.to_evo(ref_m), tj.to_evo(est_m)
    if align == "se3":
        ev_est.align(ev_ref, correct_scale=False)
    elif align == "se2":
        r, t = align_se2(ref_m.poses[:, :2], est_m.poses[:, :2])
        T = np.eye(4)
        T[:2, :2], T[:2, 3] = r, t
        ev_est.transform(T)
    elif align != "none":
        raise ValueError("align must be se2, se3 or none, not %r" % align)
    return ev_ref, ev_est


def ate(ref, est, align="se2", max_dt=0.01):
    """Absolute trajectory error (translation) after alignment without scale."""
    from evo.core import metrics

    ev_ref, ev_est = _aligned_evo_pair(ref, est, max_dt, align)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ev_ref, ev_est))
    s = ape.get_all_statistics()
    return AteScore(align, ev_ref.num_poses, s["rmse"], s["mean"], s["median"], s["max"])


def rpe(ref, est, delta=1.0, delta_unit="m", max_dt=0.01):
    """Relative pose error over `delta` metres (delta_unit 'm') or frames ('frames'), translation and rotation."""
    from evo.core import metrics
    from evo.core.units import Unit

    unit = {"m": Unit.meters, "frames": Unit.frames}[delta_unit]
    ev_ref, ev_est = _aligned_evo_pair(ref, est, max_dt, "none")
    out = []
    for relation in (metrics.PoseRelation.translation_part, metrics.PoseRelation.rotation_angle_deg):
        m = metrics.RPE(relation, delta=delta, delta_unit=unit, all_pairs=False)
        m.process_data((ev_ref, ev_est))
        out.append(m)
    return RpeScore(
        delta,
        delta_unit,
        len(out[0].error),
        out[0].get_statistic(metrics.StatisticsType.rmse),
        out[0].get_statistic(metrics.StatisticsType.mean),
        out[1].get_statistic(metrics.StatisticsType.rmse),
        out[1].get_statistic(metrics.StatisticsType.mean),
    )


def format_table(relation_scores=(), ate_score=None, rpe_score=None):
    lines = []
    if relation_scores:
        lines.append("%-8s %12s %19s %19s" % ("section", "coverage", "trans [m]", "rot [deg]"))
        for r in relation_scores:
            lines.append(
                "%-8s %5d/%-5d %6.1f%%  %.4f +- %.4f  %7.3f +- %7.3f"
                % (
                    r.section,
                    r.used,
                    r.total,
                    100.0 * r.coverage,
                    r.trans_mean,
                    r.trans_std,
                    math.degrees(r.rot_mean),
                    math.degrees(r.rot_std),
                )
            )
    if ate_score is not None:
        a = ate_score
        lines.append(
            "ATE (%s align, %d poses): rmse %.4f m  mean %.4f  median %.4f  max %.4f"
            % (a.align, a.matched, a.rmse, a.mean, a.median, a.max)
        )
    if rpe_score is not None:
        p = rpe_score
        lines.append(
            "RPE (every %g %s, %d pairs): trans rmse %.4f m mean %.4f; rot rmse %.3f deg mean %.3f"
            % (p.delta, p.delta_unit, p.pairs, p.trans_rmse, p.trans_mean, p.rot_rmse, p.rot_mean)
        )
    return "\n".join(lines)


def _json_ready(obj):
    d = dataclasses.asdict(obj)
    if isinstance(obj, RelationScore):
        d["coverage"] = obj.coverage
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description="Score an estimated TUM trajectory: Kuemmerle relations, ATE, RPE.")
    ap.add_argument("estimate", help="estimated trajectory (TUM), stamped with the log's original stamps")
    ap.add_argument("--relations", help="Kuemmerle-style .relations file")
    ap.add_argument("--reference", help="reference trajectory (TUM) for ATE and RPE")
    ap.add_argument("--max-dt", type=float, default=0.05, help="stamp matching tolerance [s] (default 0.05)")
    ap.add_argument("--align", choices=("se2", "se3", "none"), default="se2", help="ATE alignment, no scale")
    ap.add_argument("--rpe-delta", type=float, default=1.0, help="RPE step (default 1)")
    ap.add_argument("--rpe-unit", choices=("m", "frames"), default="m", help="RPE step unit (default m)")
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)
    if not args.relations and not args.reference:
        ap.error("give --relations and/or --reference")
    try:
        est = tj.read_tum(args.estimate)
        rel_scores = score_relations(est, read_relations(args.relations), args.max_dt) if args.relations else []
        ate_s = rpe_s = None
        if args.reference:
            ref = tj.read_tum(args.reference)
            ate_s = ate(ref, est, args.align, args.max_dt)
            rpe_s = rpe(ref, est, args.rpe_delta, args.rpe_unit, args.max_dt)
    except (OSError, ValueError) as e:
        print("score_trajectory: error: %s" % e, file=sys.stderr)
        return 2
    print("%s (%d poses)" % (args.estimate, len(est)))
    print(format_table(rel_scores, ate_s, rpe_s))
    if args.json:
        doc = {
            "estimate": args.estimate,
            "relations": args.relations,
            "reference": args.reference,
            "max_dt": args.max_dt,
            "relation_scores": {r.section: _json_ready(r) for r in rel_scores},
            "ate": _json_ready(ate_s) if ate_s else None,
            "rpe": _json_ready(rpe_s) if rpe_s else None,
        }
        atomic_write(args.json, json.dumps(doc, indent=2), "w")
    return 0
