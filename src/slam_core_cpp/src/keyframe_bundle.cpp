// The keyframe bundle adjustment (Ceres) and its loop-closure detection (see keyframe_backend.hpp).
// Written against the Ceres API shared by 1.14 (Ubuntu 20.04 / Noetic) and 2.x.
#include <ceres/ceres.h>

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <unordered_map>
#include <unordered_set>

#include "slam_core/keyframe_backend.hpp"

namespace slam_core {
namespace {

constexpr double kBiasStepFloor = 1e-3;  // [m + rad] added to an increment's length (a bias step's)

using RowMatrix3d = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using RowMatrix23d = Eigen::Matrix<double, 2, 3, Eigen::RowMajor>;
using RowMatrix2d = Eigen::Matrix<double, 2, 2, Eigen::RowMajor>;

/// L r and its Jacobians in a and b (Ceres' row-major blocks), r = odometry_residual(a, b, u).
void whitened_odometry(const double* pa, const double* pb, const Eigen::Vector3d& u,
                       const Eigen::Matrix3d& L, double* residuals, double** jacobians) {
  const Pose2 a(pa[0], pa[1], pa[2]), b(pb[0], pb[1], pb[2]);
  Eigen::Matrix3d J_r_a, J_r_b;
  const Eigen::Vector3d r = odometry_residual(a, b, u, &J_r_a, &J_r_b);
  Eigen::Map<Eigen::Vector3d> out(residuals);
  out = L * r;
  for (int k = 0; k < 2; ++k) {
    if (jacobians && jacobians[k]) {
      Eigen::Map<RowMatrix3d> J(jacobians[k]);
      J = L * (k ? J_r_b : J_r_a);
    }
  }
}

/// Odometry between two keyframes, whitened by L (L^T L = Sigma^-1).
class OdometryFactor : public ceres::SizedCostFunction<3, 3, 3> {
 public:
  OdometryFactor(const Eigen::Vector3d& u, const Eigen::Matrix3d& L) : u_(u), L_(L) {}
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    whitened_odometry(p[0], p[1], u_, L_, residuals, jacobians);
    return true;
  }

 private:
  Eigen::Vector3d u_;
  Eigen::Matrix3d L_;
};

/// Odometry read with biases b = (b_d, b_theta, b_drift) (BackendConfig::odometry_bias): the
/// increment ((1 + b_d) u_x, (1 + b_d) u_y, (1 + b_theta) u_theta + b_drift u_x) between two
/// keyframes, whitened by L: a differential drive's three calibration errors (the mean wheel scale,
/// the track width, the wheels' scale difference: heading drift per metre driven), linearized.
class BiasedOdometryFactor : public ceres::SizedCostFunction<3, 3, 3, 3> {
 public:
  BiasedOdometryFactor(const Eigen::Vector3d& u, const Eigen::Matrix3d& L) : u_(u), L_(L) {}
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    const Eigen::Vector3d u(u_(0) * (1.0 + p[2][0]), u_(1) * (1.0 + p[2][0]),
                            u_(2) * (1.0 + p[2][1]) + p[2][2] * u_(0));
    whitened_odometry(p[0], p[1], u, L_, residuals, jacobians);
    if (jacobians && jacobians[2]) {
      // r is linear in u with dr/du = -I.
      Eigen::Matrix3d J_r_bias;
      J_r_bias << -u_(0), 0.0, 0.0, -u_(1), 0.0, 0.0, 0.0, -u_(2), -u_(0);
      Eigen::Map<RowMatrix3d> J(jacobians[2]);
      J = L_ * J_r_bias;
    }
    return true;
  }

 private:
  Eigen::Vector3d u_;
  Eigen::Matrix3d L_;
};

/// (b - b_previous) / sigma: a step of the odometry biases' random walk.
class BiasStepFactor : public ceres::SizedCostFunction<3, 3, 3> {
 public:
  explicit BiasStepFactor(double sigma) : w_(1.0 / sigma) {}
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    for (int i = 0; i < 3; ++i) residuals[i] = w_ * (p[1][i] - p[0][i]);
    for (int k = 0; k < 2; ++k) {
      if (jacobians && jacobians[k]) {
        Eigen::Map<RowMatrix3d> J(jacobians[k]);
        J = (k ? w_ : -w_) * Eigen::Matrix3d::Identity();
      }
    }
    return true;
  }

 private:
  double w_;
};

/// b / sigma: the prior (about 0) of a chain's first odometry bias.
class BiasPriorFactor : public ceres::SizedCostFunction<3, 3> {
 public:
  explicit BiasPriorFactor(double sigma) : w_(1.0 / sigma) {}
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    for (int i = 0; i < 3; ++i) residuals[i] = w_ * p[0][i];
    if (jacobians && jacobians[0]) {
      Eigen::Map<RowMatrix3d> J(jacobians[0]);
      J = w_ * Eigen::Matrix3d::Identity();
    }
    return true;
  }

 private:
  double w_;
};

/// A keyframe's line against its landmark through the EKF's h(x, m), whitened by L (L^T L = R^-1).
class LineFactor : public ceres::SizedCostFunction<2, 3, 2> {
 public:
  LineFactor(const Eigen::Vector2d& z, const Eigen::Matrix2d& L) : z_(z), L_(L) {}
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    const Pose2 x(p[0][0], p[0][1], p[0][2]);
    const Eigen::Vector2d m(p[1][0], p[1][1]);
    Eigen::Matrix<double, 2, 3> J_r_x;
    Eigen::Matrix2d J_r_m;
    const Eigen::Vector2d r = line_residual(x, m, z_, &J_r_x, &J_r_m);
    Eigen::Map<Eigen::Vector2d> out(residuals);
    out = L_ * r;
    if (jacobians && jacobians[0]) {
      Eigen::Map<RowMatrix23d> J(jacobians[0]);
      J = L_ * J_r_x;
    }
    if (jacobians && jacobians[1]) {
      Eigen::Map<RowMatrix2d> J(jacobians[1]);
      J = L_ * J_r_m;
    }
    return true;
  }

 private:
  Eigen::Vector2d z_;
  Eigen::Matrix2d L_;
};

double point_segment_distance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                              const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double t = len2 > 0.0 ? std::min(1.0, std::max(0.0, (p - a).dot(ab) / len2)) : 0.0;
  return (a + t * ab - p).norm();
}

// -- loop detection
// ------------------------------------------------------------------------------------------------

struct Candidate {
  std::int64_t id;
  const Landmark* lm;
  double travel;                // [m] along the path since it was last seen
  double cos_alpha, sin_alpha;  // of lm->m(1), for score_pose's rho pre-check
  int only_line =
      -1;  // >= 0: an anchor (loop_seen_anchors), the landmark the filter matched this line to
};

struct Hypothesis {
  Pose2 pose = Pose2::Zero();
  std::vector<std::pair<int, int>> pairs;  // (line index, candidate index)
  int old_pairs = 0;                       // of them with old landmarks (not anchors)
  double cost = 0.0;                       // sum of D^2
};

constexpr double kMaxAlphaResidual =
    0.3;  // [rad] a line and a candidate further apart are not compared
constexpr double kMaxRhoResidual = 1.0;  // [m]
constexpr double kMargin = 1e-9;         // [rad]
constexpr double kRhoMargin = 1e-9;      // [m]

/// a wrapped to (-pi, pi] by whole turns (no fmod for an a within a few turns).
inline double wrap_near(double a) {
  if (!(std::abs(a) < 16.0 * kPi)) return wrap_angle(a);  // far out, inf or NaN: the general one
  while (a > kPi) a -= 2.0 * kPi;
  while (a <= -kPi) a += 2.0 * kPi;
  return a;
}

/// Lines of the keyframe compatible with candidates at pose x (greedy by D^2, one candidate per
/// line and vice versa).
Hypothesis score_pose(const Pose2& x, const std::vector<KeyframeLine>& lines,
                      const std::vector<Candidate>& cands, const BackendConfig& cfg, double gate) {
  struct Pair {
    double d2;
    int line, cand;
  };
  std::vector<Pair> ok;
  const Eigen::Matrix3d P = Eigen::Vector3d(cfg.loop_pose_sigma_xy * cfg.loop_pose_sigma_xy,
                                            cfg.loop_pose_sigma_xy * cfg.loop_pose_sigma_xy,
                                            cfg.loop_pose_sigma_theta * cfg.loop_pose_sigma_theta)
                                .asDiagonal();
  for (int i = 0; i < static_cast<int>(lines.size()); ++i) {
    const KeyframeLine& l = lines[static_cast<std::size_t>(i)];
    Eigen::Vector2d a = Eigen::Vector2d::Zero(),
                    b = a;  // the segment [map], once a candidate passes
    bool placed = false;
    // (zero with loop_line_sides off: every side agrees, and no trigonometry on this hot path)
    const Eigen::Vector2d side =
        cfg.loop_line_sides ? observer_side(x, l.z) : Eigen::Vector2d::Zero().eval();
    for (int c = 0; c < static_cast<int>(cands.size()); ++c) {
      const int only_line = cands[static_cast<std::size_t>(c)].only_line;
      if (only_line >= 0 && only_line != i) continue;
      const Landmark& lm = *cands[static_cast<std::size_t>(c)].lm;
      if (!same_side(lm.facing, side)) continue;
      // A necessary condition first, without trigonometry: |r_alpha| <= kMaxAlphaResidual needs the
      // normals that close in the same or in the opposite-normal form (the margin covers the
      // rounding of the exact residual below, so this skips only pairs the exact test rejects).
      const double e = std::abs(wrap_near(l.z(1) - lm.m(1) + x(2)));
      if (e > kMaxAlphaResidual + kMargin && e < kPi - kMaxAlphaResidual - kMargin) continue;
      // And for rho: |r_rho| as line_residual computes it (the same h, rho >= 0), with a margin.
      const Candidate& cand = cands[static_cast<std::size_t>(c)];
      const double rho_h = std::abs(lm.m(0) - x(0) * cand.cos_alpha - x(1) * cand.sin_alpha);
      if (std::abs(l.z(0) - rho_h) > kMaxRhoResidual + kRhoMargin) continue;
      Eigen::Matrix<double, 2, 3> J_r_x;
      const Eigen::Vector2d r = line_residual(x, lm.m, l.z, &J_r_x, nullptr);
      if (std::abs(r(1)) > kMaxAlphaResidual || std::abs(r(0)) > kMaxRhoResidual) continue;
      const Eigen::Matrix2d S = l.R + J_r_x * P * J_r_x.transpose();
      const double d2 = r.dot(S.ldlt().solve(r));
      if (!(d2 < gate)) continue;
      // Overlap along the line, with a margin.
      if (!placed) {
        a = transform_point(x, l.end0);
        b = transform_point(x, l.end1);
        placed = true;
      }
      const double s0 = along_line(lm.m, lm.end0), s1 = along_line(lm.m, lm.end1);
      const double t0 = along_line(lm.m, a), t1 = along_line(lm.m, b);
      const double lo = std::min(s0, s1) - cfg.loop_extent_margin,
                   hi = std::max(s0, s1) + cfg.loop_extent_margin;
      if (std::max(t0, t1) < lo || std::min(t0, t1) > hi) continue;
      ok.push_back(Pair{d2, i, c});
    }
  }
  std::sort(ok.begin(), ok.end(), [](const Pair& p, const Pair& q) { return p.d2 < q.d2; });
  Hypothesis h;
  h.pose = x;
  std::unordered_set<int> used_line, used_cand;
  for (const Pair& p : ok) {
    if (used_line.count(p.line) || used_cand.count(p.cand)) continue;
    used_line.insert(p.line);
    used_cand.insert(p.cand);
    h.pairs.emplace_back(p.line, p.cand);
    h.old_pairs += cands[static_cast<std::size_t>(p.cand)].only_line < 0 ? 1 : 0;
    h.cost += p.d2;
  }
  return h;
}

/// Gauss-Newton on the pose alone from the hypothesis' line pairs.
Pose2 refine_pose(Pose2 x, const Hypothesis& h, const std::vector<KeyframeLine>& lines,
                  const std::vector<Candidate>& cands) {
  for (int it = 0; it < 5; ++it) {
    Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    for (const auto& pc : h.pairs) {
      const KeyframeLine& l = lines[static_cast<std::size_t>(pc.first)];
      Eigen::Matrix<double, 2, 3> J;
      const Eigen::Vector2d r =
          line_residual(x, cands[static_cast<std::size_t>(pc.second)].lm->m, l.z, &J, nullptr);
      const Eigen::Matrix2d W = l.R.inverse();
      H += J.transpose() * W * J;
      g += J.transpose() * W * r;
    }
    const Eigen::FullPivLU<Eigen::Matrix3d> lu(H);
    if (lu.rank() < 3) break;
    const Eigen::Vector3d dx = -lu.solve(g);
    x += dx;
    x(2) = wrap_angle(x(2));
    if (dx.norm() < 1e-9) break;
  }
  return x;
}

/// Beam endpoints of a keyframe in the map frame.
std::vector<Eigen::Vector2d> endpoints(const Pose2& x, const CompactScan& scan) {
  const std::vector<float> r = scan.ranges();
  std::vector<Eigen::Vector2d> out;
  std::vector<Eigen::Vector2d> pts;
  try {
    pts = scan_to_points(r.data(), r.size(), scan.geometry, scan.mount, 1 << 30);
  } catch (const std::invalid_argument&) {
    return out;
  }
  out.reserve(pts.size());
  for (const auto& p : pts) out.push_back(transform_point(x, p));
  return out;
}

struct CellHash {
  std::size_t operator()(const std::pair<std::int64_t, std::int64_t>& c) const {
    return std::hash<std::int64_t>()(c.first * 73856093LL ^ c.second * 19349663LL);
  }
};

struct OldScan {
  Pose2 sensor;  // the old keyframe's sensor pose [map] (mount composed)
  double mirror;
  const CompactScan* scan;
};

struct OldEndpoints {
  double tol;
  std::unordered_set<std::pair<std::int64_t, std::int64_t>, CellHash> fine_cells, coarse_cells;
  bool free_space = false;
  std::vector<OldScan> scans;  // for the free-space check
};

/// The old keyframes' endpoints in cells of loop_verify_tolerance and of 1 m, for verify().
OldEndpoints old_endpoints(const std::vector<Pose2>& poses,
                           const std::vector<const CompactScan*>& scans,
                           const BackendConfig& config) {
  OldEndpoints o;
  o.tol = config.loop_verify_tolerance;
  o.free_space = config.loop_verify_free_space;
  const double coarse = 1.0;
  for (std::size_t k = 0; k < poses.size(); ++k) {
    if (!scans[k]) continue;
    for (const auto& p : endpoints(poses[k], *scans[k])) {
      o.fine_cells.emplace(static_cast<std::int64_t>(std::floor(p(0) / o.tol)),
                           static_cast<std::int64_t>(std::floor(p(1) / o.tol)));
      o.coarse_cells.emplace(static_cast<std::int64_t>(std::floor(p(0) / coarse)),
                             static_cast<std::int64_t>(std::floor(p(1) / coarse)));
    }
    const SensorMount& m = scans[k]->mount;
    o.scans.push_back(
        OldScan{compose(poses[k], Pose2(m.x, m.y, m.theta)), m.upside_down ? -1.0 : 1.0, scans[k]});
  }
  return o;
}

OldEndpoints old_endpoints(const std::vector<int>& old, const BundleJob& job) {
  std::vector<Pose2> poses;
  std::vector<const CompactScan*> scans;
  for (int k : old) {
    poses.push_back(job.all_poses[static_cast<std::size_t>(k)]);
    scans.push_back(job.all_scans[static_cast<std::size_t>(k)].get());
  }
  return old_endpoints(poses, scans, job.config);
}

/// Whether an old scan saw through the map point p: p lies inside its field of view and the beam
/// nearest in bearing and both its neighbours returned (valid ranges below range_max only: a
/// no-return is not taken as free space) more than `margin` beyond p.
bool seen_through(const OldScan& o, const Eigen::Vector2d& p, double margin) {
  const CompactScan& s = *o.scan;
  const Eigen::Vector2d q = transform_point(inverse(o.sensor), p);
  const double dist = q.norm();
  const ScanGeometry& g = s.geometry;
  if (!(dist >= g.range_min) || !(dist + margin < g.range_max)) return false;
  const double bearing = o.mirror * std::atan2(q(1), q(0));
  const std::size_t n = s.ranges_mm.size();
  double k = wrap_angle(bearing - g.angle_min) / g.angle_increment;
  if (k < -0.5) k += 2.0 * kPi / std::abs(g.angle_increment);
  const long i = std::lround(k);
  if (i < 0 || i >= static_cast<long>(n)) return false;  // outside the field of view
  for (long j = std::max(0L, i - 1); j <= std::min(static_cast<long>(n) - 1, i + 1); ++j) {
    const std::uint16_t r = s.ranges_mm[static_cast<std::size_t>(j)];
    // A reading at range_max (within 1 cm) is a driver's no-return, not free space either.
    if (r == CompactScan::kNoReturn || !(1e-3 * r > dist + margin) ||
        !(1e-3 * r < g.range_max - 0.01))
      return false;
  }
  return true;
}

/// Fraction of the keyframe's endpoints (at pose x) within tolerance of the old keyframes'
/// endpoints, counted over the endpoints that lie where the old keyframes saw anything (within 1 m
/// of an old endpoint). With free_space, the endpoints elsewhere that an old scan saw through
/// (seen_through, margin 3 tolerances) count too, unexplained: explained / (considered +
/// contradicted).
double verify(const Pose2& x, const CompactScan& scan, const OldEndpoints& old) {
  const double tol = old.tol;
  const double coarse = 1.0;
  const double margin = 3.0 * tol;
  const auto& fine_cells = old.fine_cells;
  const auto& coarse_cells = old.coarse_cells;
  int considered = 0, explained = 0;
  for (const auto& p : endpoints(x, scan)) {
    const std::int64_t cx = static_cast<std::int64_t>(std::floor(p(0) / coarse));
    const std::int64_t cy = static_cast<std::int64_t>(std::floor(p(1) / coarse));
    if (!coarse_cells.count({cx, cy})) {
      if (old.free_space) {
        for (const OldScan& o : old.scans) {
          if (seen_through(o, p, margin)) {
            ++considered;
            break;
          }
        }
      }
      continue;
    }
    ++considered;
    const std::int64_t fx = static_cast<std::int64_t>(std::floor(p(0) / tol));
    const std::int64_t fy = static_cast<std::int64_t>(std::floor(p(1) / tol));
    bool hit = false;
    for (int dx = -1; dx <= 1 && !hit; ++dx) {
      for (int dy = -1; dy <= 1 && !hit; ++dy) hit = fine_cells.count({fx + dx, fy + dy}) > 0;
    }
    explained += hit ? 1 : 0;
  }
  return considered >= 20 ? static_cast<double>(explained) / considered : 0.0;
}

LoopClosure detect_loop(const BundleJob& job) {
  LoopClosure out;
  const BackendConfig& cfg = job.config;
  const int c = job.num_keyframes - 1;
  const Keyframe* kf = nullptr;
  for (std::size_t i = 0; i < job.indices.size(); ++i) {
    if (job.indices[i] == c) kf = &job.keyframes[i];
  }
  if (!kf || !kf->scan || static_cast<int>(kf->lines.size()) < cfg.loop_min_lines) return out;
  const Pose2 est = kf->pose;
  const double path_c = job.all_path_lengths[static_cast<std::size_t>(c)];
  double reach = 0.0;
  std::unordered_set<std::int64_t> seen_now;
  for (const KeyframeLine& l : kf->lines) {
    reach = std::max({reach, l.end0.norm(), l.end1.norm()});
    if (l.landmark_id >= 0) seen_now.insert(l.landmark_id);
  }
  std::vector<Candidate> cands;
  for (const auto& kv : job.landmarks) {
    const Landmark& lm = kv.second;
    if (lm.last_keyframe < 0 || lm.last_keyframe >= c || seen_now.count(kv.first)) continue;
    const double travel = path_c - job.all_path_lengths[static_cast<std::size_t>(lm.last_keyframe)];
    if (travel < cfg.loop_min_travel) continue;
    const double radius = std::min(cfg.loop_search_radius_max,
                                   cfg.loop_search_radius + cfg.loop_search_growth * travel);
    if (point_segment_distance(est.head<2>(), lm.end0, lm.end1) > reach + radius) continue;
    cands.push_back(Candidate{kv.first, &lm, travel, std::cos(lm.m(1)), std::sin(lm.m(1))});
  }
  if (static_cast<int>(cands.size()) < cfg.loop_min_lines) return out;
  std::sort(cands.begin(), cands.end(), [&](const Candidate& a, const Candidate& b) {
    return point_segment_distance(est.head<2>(), a.lm->end0, a.lm->end1) <
           point_segment_distance(est.head<2>(), b.lm->end0, b.lm->end1);
  });
  if (cands.size() > 40) cands.resize(40);
  // Anchors: each line the filter matched to a mapped landmark pairs with that landmark only. They
  // fix what the old candidates leave open (along a corridor whose crossing lines were seen on the
  // way here); a hypothesis still needs loop_min_lines pairs with old landmarks.
  if (cfg.loop_seen_anchors) {
    for (std::size_t i = 0; i < kf->lines.size(); ++i) {
      const auto it = job.landmarks.find(kf->lines[i].landmark_id);
      if (it == job.landmarks.end()) continue;
      const Landmark& lm = it->second;
      cands.push_back(Candidate{it->first, &lm, 0.0, std::cos(lm.m(1)), std::sin(lm.m(1)),
                                static_cast<int>(i)});
    }
  }
  // The longest lines make the hypotheses.
  std::vector<int> order(kf->lines.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int>(i);
  std::sort(order.begin(), order.end(), [&](int a, int b) {
    return (kf->lines[a].end1 - kf->lines[a].end0).norm() >
           (kf->lines[b].end1 - kf->lines[b].end0).norm();
  });
  if (order.size() > 6) order.resize(6);
  const double gate = chi2_quantile_even(2, cfg.loop_gate_confidence);
  const double min_sin = std::sin(20.0 * kPi / 180.0);
  // Candidate pairs far enough from parallel to fix a pose (the same for every pair of lines).
  const std::size_t num_cands = cands.size();
  std::vector<char> crossing(num_cands * num_cands, 0);
  for (std::size_t a = 0; a < num_cands; ++a) {
    for (std::size_t b = 0; b < num_cands; ++b) {
      crossing[a * num_cands + b] =
          a != b && !(std::abs(std::sin(cands[a].lm->m(1) - cands[b].lm->m(1))) < min_sin);
    }
  }
  const bool use_heading_variance =
      cfg.loop_search_angle_sigmas > 0.0 && job.all_heading_variance.size() == job.all_poses.size();
  const bool keep_all = cfg.loop_verify_hypotheses > 1;
  std::vector<Hypothesis> hyps;  // every hypothesis with enough lines (keep_all)
  Hypothesis best;
  for (std::size_t oi = 0; oi < order.size(); ++oi) {
    for (std::size_t oj = oi + 1; oj < order.size(); ++oj) {
      const KeyframeLine& li = kf->lines[order[oi]];
      const KeyframeLine& lj = kf->lines[order[oj]];
      if (std::abs(std::sin(li.z(1) - lj.z(1))) < min_sin) continue;
      for (std::size_t a = 0; a < cands.size(); ++a) {
        if (cands[a].only_line >= 0 && cands[a].only_line != order[oi]) continue;
        const Eigen::Vector2d& ma = cands[a].lm->m;
        for (std::size_t b = 0; b < cands.size(); ++b) {
          if (!crossing[a * num_cands + b]) continue;
          // An anchor only with its own line, and never two anchors (that pose is the estimate's).
          if (cands[b].only_line >= 0 &&
              (cands[b].only_line != order[oj] || cands[a].only_line >= 0))
            continue;
          const Eigen::Vector2d& mb = cands[b].lm->m;
          // The angle between the two lines must match (up to the normals' sides) before any pose
          // is solved.
          if (std::abs(std::sin(mb(1) - ma(1) - lj.z(1) + li.z(1))) > 0.1) continue;
          const double travel = std::max(cands[a].travel, cands[b].travel);
          const double radius = std::min(cfg.loop_search_radius_max,
                                         cfg.loop_search_radius + cfg.loop_search_growth * travel);
          double angle = cfg.loop_search_angle + cfg.loop_search_growth * travel;
          if (use_heading_variance) {
            const int since = std::min(cands[a].lm->last_keyframe, cands[b].lm->last_keyframe);
            const double var = std::max(
                0.0, job.all_heading_variance[static_cast<std::size_t>(c)] -
                         job.all_heading_variance[static_cast<std::size_t>(std::max(since, 0))]);
            angle = cfg.loop_search_angle + cfg.loop_search_angle_sigmas * std::sqrt(var);
          }
          angle = std::min(angle, cfg.loop_search_angle_max);
          for (int flip_a = 0; flip_a < 2; ++flip_a) {
            // h: alpha_z = alpha_m - theta (+ pi when the robot sees the line from its far side).
            const double theta = wrap_angle(ma(1) + flip_a * kPi - li.z(1));
            if (std::abs(wrap_angle(theta - est(2))) > angle) continue;
            const double e = wrap_angle(mb(1) - theta - lj.z(1));
            int flip_b;
            if (std::abs(e) < 0.1) {
              flip_b = 0;
            } else if (std::abs(wrap_angle(e - kPi)) < 0.1) {
              flip_b = 1;
            } else {
              continue;
            }
            // p . n_m = rho_m -/+ rho_z for both lines.
            Eigen::Matrix2d A;
            A << std::cos(ma(1)), std::sin(ma(1)), std::cos(mb(1)), std::sin(mb(1));
            const Eigen::Vector2d rhs(ma(0) + (flip_a ? li.z(0) : -li.z(0)),
                                      mb(0) + (flip_b ? lj.z(0) : -lj.z(0)));
            const Eigen::Vector2d p = A.partialPivLu().solve(rhs);
            if ((p - est.head<2>()).norm() > radius) continue;
            const Hypothesis h = score_pose(Pose2(p(0), p(1), theta), kf->lines, cands, cfg, gate);
            if (h.old_pairs < cfg.loop_min_lines) continue;
            if (keep_all) hyps.push_back(h);
            if (h.pairs.size() > best.pairs.size() ||
                (h.pairs.size() == best.pairs.size() && !h.pairs.empty() && h.cost < best.cost)) {
              best = h;
            }
          }
        }
      }
    }
  }
  if (best.old_pairs < cfg.loop_min_lines) return out;
  // A hypothesis refined, scored again and verified against the raw scans of old keyframes near it.
  // False when it loses its lines in the refinement or no old keyframe is near.
  auto evaluate = [&](const Hypothesis& h, LoopClosure& lc) {
    const Pose2 refined = refine_pose(h.pose, h, kf->lines, cands);
    const Hypothesis final_h = score_pose(refined, kf->lines, cands, cfg, gate);
    if (final_h.old_pairs < cfg.loop_min_lines) return false;
    std::vector<std::pair<double, int>> near;
    int anchor = -1;
    for (const auto& pc : final_h.pairs) {
      const Candidate& cand = cands[static_cast<std::size_t>(pc.second)];
      if (cand.only_line < 0) anchor = std::max(anchor, cand.lm->last_keyframe);
    }
    for (int k = 0; k < c; ++k) {
      if (path_c - job.all_path_lengths[static_cast<std::size_t>(k)] < cfg.loop_min_travel)
        continue;
      const double d =
          (job.all_poses[static_cast<std::size_t>(k)].head<2>() - refined.head<2>()).norm();
      if (d < std::max(2.0, reach)) near.emplace_back(d, k);
    }
    std::sort(near.begin(), near.end());
    if (near.size() > 10) near.resize(10);
    std::vector<int> old;
    for (const auto& dk : near) old.push_back(dk.second);
    if (old.empty() || anchor < 0) return false;
    const OldEndpoints old_cells = old_endpoints(old, job);
    lc.score = verify(refined, *kf->scan, old_cells);
    // The hypothesis must explain the scan better than the estimate does: where the estimate
    // already agrees with the old keyframes there is nothing to close (and self-similar corridors
    // offer shifted look-alikes).
    lc.score_at_estimate = verify(est, *kf->scan, old_cells);
    lc.keyframe = c;
    lc.pose = refined;
    lc.correction = compose(refined, inverse(est));
    lc.num_lines = final_h.old_pairs;  // the anchors' pairs are identities already
    lc.anchor_keyframe = anchor;
    lc.associations.clear();
    for (const auto& pc : final_h.pairs) {
      const Candidate& cand = cands[static_cast<std::size_t>(pc.second)];
      if (cand.only_line < 0) lc.associations.emplace_back(pc.first, cand.id);
    }
    return true;
  };
  if (!keep_all) {
    if (!evaluate(best, out)) return out;
  } else {
    // The best distinct hypotheses by lines (then cost); distinct: farther apart than a
    // confirmation would accept. The one whose scan explains the old scans best is taken.
    std::sort(hyps.begin(), hyps.end(), [](const Hypothesis& a, const Hypothesis& b) {
      return a.pairs.size() > b.pairs.size() ||
             (a.pairs.size() == b.pairs.size() && a.cost < b.cost);
    });
    std::vector<const Hypothesis*> distinct;
    for (const Hypothesis& h : hyps) {
      if (static_cast<int>(distinct.size()) >= cfg.loop_verify_hypotheses) break;
      bool same = false;
      for (const Hypothesis* d : distinct) {
        const Pose2 diff = between(d->pose, h.pose);
        same = same || (std::hypot(diff(0), diff(1)) <= cfg.loop_confirm_xy &&
                        std::abs(diff(2)) <= cfg.loop_confirm_theta);
      }
      if (!same) distinct.push_back(&h);
    }
    bool any = false;
    double runner_up = 0.0;  // the best score among the other distinct hypotheses
    for (const Hypothesis* h : distinct) {
      LoopClosure lc;
      if (!evaluate(*h, lc)) continue;
      if (!any || lc.score > out.score || (lc.score == out.score && lc.num_lines > out.num_lines)) {
        if (any) runner_up = std::max(runner_up, out.score);
        out = lc;
        any = true;
      } else {
        runner_up = std::max(runner_up, lc.score);
      }
    }
    if (!any) return out;
    // Ambiguous (another place explains the scan about as well): nothing is proposed.
    if (out.score - runner_up < cfg.loop_verify_margin) return out;
  }
  if (out.score < cfg.loop_min_score || out.score - out.score_at_estimate < cfg.loop_min_gain) {
    return out;  // proposed stays false: rejected by verification
  }
  out.proposed = true;
  // Agreement: the earlier correction applied to this keyframe's estimate lands where this
  // hypothesis does (a difference of corrections in the map frame would grow with the distance from
  // the map origin).
  const Pose2 diff = between(compose(job.pending_correction, est), out.pose);
  const bool agrees = job.pending_confirmations > 0 &&
                      std::hypot(diff(0), diff(1)) <= cfg.loop_confirm_xy &&
                      std::abs(diff(2)) <= cfg.loop_confirm_theta;
  out.confirmations = agrees ? job.pending_confirmations + 1 : 1;
  out.accepted = out.confirmations > cfg.loop_confirmations;
  return out;
}

}  // namespace

double loop_verify_score(const Pose2& x, const CompactScan& scan,
                         const std::vector<Pose2>& old_poses,
                         const std::vector<std::shared_ptr<const CompactScan>>& old_scans,
                         const BackendConfig& config) {
  std::vector<const CompactScan*> scans;
  for (const auto& s : old_scans) scans.push_back(s.get());
  if (old_poses.size() != scans.size())
    throw std::invalid_argument("loop_verify_score: one pose per old scan");
  return verify(x, scan, old_endpoints(old_poses, scans, config));
}

namespace {

/// The joint marginal covariance of the newest keyframe's pose, the job's marginal_keyframes and
/// its marginal_landmarks (those free in the problem) at the solve's optimum, from Ceres (the
/// Jacobian with the robust losses' weights; sparse QR). A held keyframe (gauge) has zero rows.
void marginal_covariance(const BundleJob& job, const std::vector<Pose2>& poses,
                         const std::unordered_map<std::int64_t, Eigen::Vector2d>& lms,
                         const std::unordered_set<std::int64_t>& free_landmarks,
                         ceres::Problem* problem, BundleResult* res) {
  std::vector<const double*> blocks = {poses.back().data()};
  std::vector<int> sizes = {3};
  std::vector<char> held = {0};
  MarginalCovariance out;
  const int n = static_cast<int>(poses.size());
  out.keyframes.push_back(job.indices.back());
  out.poses.push_back(poses.back());
  for (int k : job.marginal_keyframes) {
    const auto at = std::lower_bound(job.indices.begin(), job.indices.end(), k);
    const int i = static_cast<int>(at - job.indices.begin());
    if (at == job.indices.end() || *at != k || i == n - 1 ||
        std::find(out.keyframes.begin(), out.keyframes.end(), k) != out.keyframes.end())
      continue;
    blocks.push_back(poses[i].data());
    sizes.push_back(3);
    held.push_back(job.constant[i] ? 1 : 0);  // every pose is a parameter block of the problem
    out.keyframes.push_back(k);
    out.poses.push_back(poses[i]);
  }
  for (std::int64_t id : job.marginal_landmarks) {
    const auto it = lms.find(id);
    if (it == lms.end() || !free_landmarks.count(id) ||
        !problem->HasParameterBlock(it->second.data()))
      continue;
    blocks.push_back(it->second.data());
    sizes.push_back(2);
    held.push_back(0);
    out.landmark_ids.push_back(id);
    out.means.push_back(it->second);
  }
  std::vector<std::pair<const double*, const double*>> pairs;
  std::vector<int> offset(blocks.size(), 0);
  for (std::size_t a = 0; a < blocks.size(); ++a) {
    if (a > 0) offset[a] = offset[a - 1] + sizes[a - 1];
    for (std::size_t b = a; b < blocks.size(); ++b) {
      if (!held[a] && !held[b]) pairs.emplace_back(blocks[a], blocks[b]);
    }
  }
  ceres::Covariance::Options options;
  options.num_threads = 1;
  if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE)) {
    options.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
  } else if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::EIGEN_SPARSE)) {
    options.sparse_linear_algebra_library_type = ceres::EIGEN_SPARSE;
  } else {
    options.algorithm_type = ceres::DENSE_SVD;
  }
  ceres::Covariance covariance(options);
  if (!covariance.Compute(pairs, problem)) {
    res->marginal_failed = true;  // rank deficient: the filter keeps its own
    return;
  }
  const int dim = offset.back() + sizes.back();
  out.covariance = Eigen::MatrixXd::Zero(dim, dim);
  Eigen::Matrix<double, 3, 3, Eigen::RowMajor> block;
  for (std::size_t a = 0; a < blocks.size(); ++a) {
    for (std::size_t b = a; b < blocks.size(); ++b) {
      if (held[a] || held[b]) continue;
      covariance.GetCovarianceBlock(blocks[a], blocks[b], block.data());
      const Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>
          ab(block.data(), sizes[a], sizes[b]);
      out.covariance.block(offset[a], offset[b], sizes[a], sizes[b]) = ab;
      out.covariance.block(offset[b], offset[a], sizes[b], sizes[a]) = ab.transpose();
    }
  }
  for (Pose2& p : out.poses) p(2) = wrap_angle(p(2));
  res->marginal = std::move(out);
}

}  // namespace

BundleResult solve_bundle(const BundleJob& job) {
  BundleResult res;
  res.num_keyframes = job.num_keyframes;
  res.global = job.global;
  if (job.keyframes.empty()) return res;
  // Scan links of the keyframes that have none yet (stored by apply()).
  std::unordered_map<int, const ScanLink*> new_links;
  res.links.reserve(job.link_needed.size());
  for (std::size_t i = 0; i < job.link_needed.size(); ++i) {
    const int k = job.link_needed[i];
    const auto& a = job.all_scans[static_cast<std::size_t>(k - 1)];
    const auto& b = job.all_scans[static_cast<std::size_t>(k)];
    res.links.emplace_back(
        k, a && b ? match_scans(*a, *b, job.link_guess[i], job.config) : ScanLink());
  }
  for (const auto& kl : res.links) new_links[kl.first] = &kl.second;
  if (job.detect_loop) {
    res.loop_detection_ran = true;
    res.loop = detect_loop(job);
    if (res.loop.accepted)
      return res;  // apply() merges, spreads the correction and asks for a global BA
  }
  const int n = static_cast<int>(job.keyframes.size());
  std::vector<Pose2> poses(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) poses[i] = job.keyframes[i].pose;
  std::unordered_map<std::int64_t, Eigen::Vector2d> lms;
  std::unordered_set<std::int64_t> free_landmarks;
  for (int i = 0; i < n; ++i) {
    for (const KeyframeLine& l : job.keyframes[i].lines) {
      if (l.landmark_id < 0) continue;
      const auto it = job.landmarks.find(l.landmark_id);
      if (it == job.landmarks.end()) continue;
      lms.emplace(l.landmark_id, it->second.m);
      if (!job.constant[i]) free_landmarks.insert(l.landmark_id);
    }
  }
  ceres::Problem problem;
  for (int i = 0; i < n; ++i) {
    problem.AddParameterBlock(poses[i].data(), 3);
    if (job.constant[i]) problem.SetParameterBlockConstant(poses[i].data());
  }
  // Odometry biases (config.odometry_bias): one per keyframe whose odometry factor is in the solve.
  std::vector<Eigen::Vector3d> biases(static_cast<std::size_t>(n), Eigen::Vector3d::Zero());
  std::vector<char> has_bias(static_cast<std::size_t>(n), 0);
  for (int i = 1; i < n; ++i) {
    if (job.indices[i] != job.indices[i - 1] + 1) continue;
    if (job.constant[i] && job.constant[i - 1]) continue;
    const Keyframe& kf = job.keyframes[i];
    const auto nl = new_links.find(job.indices[i]);
    const ScanLink* link = kf.linked ? &kf.link : nl != new_links.end() ? nl->second : nullptr;
    if (link && link->valid) {
      // The scan match is a relative pose like odometry; Huber (3 dof, 95 %) against a wrong match.
      problem.AddResidualBlock(new OdometryFactor(link->relative, whitening(link->covariance)),
                               new ceres::HuberLoss(std::sqrt(7.814727903251178)),
                               poses[i - 1].data(), poses[i].data());
    }
    if (job.config.odometry_bias) {
      // The biases carry the systematic part of the odometry's error (a wheel's scale, a floor), so
      // the odometry stays, with its white part alone, beside a scan link.
      double* b = biases[static_cast<std::size_t>(i)].data();
      problem.AddResidualBlock(
          new BiasedOdometryFactor(kf.odometry, whitening(kf.odometry_covariance *
                                                          job.config.odometry_bias_noise_scale)),
          nullptr, poses[i - 1].data(), poses[i].data(), b);
      if (has_bias[static_cast<std::size_t>(i - 1)]) {
        const double length =
            std::hypot(kf.odometry(0), kf.odometry(1)) + std::abs(kf.odometry(2)) + kBiasStepFloor;
        problem.AddResidualBlock(
            new BiasStepFactor(job.config.odometry_bias_walk * std::sqrt(length)),
            new ceres::CauchyLoss(1.0), biases[static_cast<std::size_t>(i - 1)].data(), b);
      } else {
        problem.AddResidualBlock(new BiasPriorFactor(job.config.odometry_bias_prior), nullptr, b);
      }
      has_bias[static_cast<std::size_t>(i)] = 1;
      continue;
    }
    // Wheel odometry errors are systematic (a wheel's scale, a floor): over many keyframes they do
    // not average out as its white noise model says, so where the scans bound the motion they
    // replace odometry (as Karto's scan-matched chain does); odometry fills what the scans leave
    // free.
    if (link && link->valid && link->bounded) continue;
    problem.AddResidualBlock(new OdometryFactor(kf.odometry, whitening(kf.odometry_covariance)),
                             nullptr, poses[i - 1].data(), poses[i].data());
  }
  int observations = 0;
  struct LineTerm {
    int keyframe;
    const KeyframeLine* line;
    Eigen::Matrix2d L;
    const Eigen::Vector2d* m;
  };
  std::vector<LineTerm> line_terms;
  for (int i = 0; i < n; ++i) {
    for (const KeyframeLine& l : job.keyframes[i].lines) {
      if (l.landmark_id < 0 || !free_landmarks.count(l.landmark_id)) continue;
      auto it = lms.find(l.landmark_id);
      if (it == lms.end()) continue;
      ceres::LossFunction* loss =
          l.loop ? static_cast<ceres::LossFunction*>(new ceres::CauchyLoss(job.config.huber_delta))
                 : new ceres::HuberLoss(job.config.huber_delta);
      const Eigen::Matrix2d L = whitening(l.R);
      problem.AddResidualBlock(new LineFactor(l.z, L), loss, poses[i].data(), it->second.data());
      line_terms.push_back(LineTerm{i, &l, L, &it->second});
      ++observations;
    }
  }
  for (auto& kv : lms) {
    if (!free_landmarks.count(kv.first) && problem.HasParameterBlock(kv.second.data())) {
      problem.SetParameterBlockConstant(kv.second.data());
    }
  }
  res.num_observations = observations;
  bool any_free = false;
  for (int i = 0; i < n; ++i) any_free = any_free || !job.constant[i];
  if (any_free && observations + n > 1) {
    ceres::Solver::Options options;
    options.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    if (!ceres::IsSparseLinearAlgebraLibraryTypeAvailable(
            options.sparse_linear_algebra_library_type)) {
      options.linear_solver_type = ceres::DENSE_QR;
    }
    options.max_num_iterations = job.config.max_iterations;
    options.num_threads = 1;
    options.logging_type = ceres::SILENT;
    options.minimizer_progress_to_stdout = false;
    ceres::Solver::Summary summary;
    ceres::Solve(options, &problem, &summary);
    res.converged = summary.termination_type == ceres::CONVERGENCE;
    res.iterations = static_cast<int>(summary.iterations.size());
    res.initial_cost = summary.initial_cost;
    res.final_cost = summary.final_cost;
    const double radius2 = job.config.huber_delta * job.config.huber_delta;
    if (job.marginals && !job.constant[n - 1])
      marginal_covariance(job, poses, lms, free_landmarks, &problem, &res);
    for (const LineTerm& t : line_terms) {
      const Eigen::Vector2d r =
          t.L * line_residual(poses[t.keyframe], *t.m, t.line->z, nullptr, nullptr);
      if (r.squaredNorm() > radius2) {
        ++res.num_outliers;
        const std::vector<KeyframeLine>& lines = job.keyframes[t.keyframe].lines;
        res.outlier_lines.emplace_back(job.indices[t.keyframe],
                                       static_cast<int>(t.line - lines.data()));
        res.outlier_landmarks.push_back(t.line->landmark_id);
      }
    }
  }
  res.indices = job.indices;
  res.poses.resize(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    res.poses[i] = poses[i];
    res.poses[i](2) = wrap_angle(poses[i](2));
  }
  for (const auto& kv : lms) {
    if (free_landmarks.count(kv.first)) res.landmarks.emplace(kv.first, kv.second);
  }
  return res;
}

}  // namespace slam_core
