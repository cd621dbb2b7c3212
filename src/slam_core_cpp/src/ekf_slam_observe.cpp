// EKF line-map SLAM: one scan = gating + association (nearest neighbour with mutual exclusion, or
// JCBB) + update, extents, merging, pruning, tentative lines and augmentation.
#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <algorithm>
#include <array>
#include <cmath>
#include <functional>
#include <limits>
#include <stdexcept>
#include <string>

#include "slam_core/ekf_slam.hpp"

namespace slam_core {

namespace {

constexpr double kMaxLineCoordinate =
    1e6;                               // [m] rho and endpoints of an observed line (robot frame)
constexpr double kMaxVarRho = 1e6;     // [m^2] R of an observed line
constexpr double kMaxVarAlpha = 10.0;  // [rad^2] (a uniform alpha has pi^2 / 3)

/// v^T S^-1 v for a 2x2 S; +inf when S is not positive definite.
double mahalanobis_sq(const Eigen::Vector2d& v, const Eigen::Matrix2d& S) {
  const double det = S(0, 0) * S(1, 1) - S(0, 1) * S(1, 0);
  if (!(det > 0.0) || !(S(0, 0) > 0.0)) return std::numeric_limits<double>::infinity();
  return (S(1, 1) * v(0) * v(0) - (S(0, 1) + S(1, 0)) * v(0) * v(1) + S(0, 0) * v(1) * v(1)) / det;
}

/// The interval of a segment's endpoints along the direction of line m.
void along(const Eigen::Vector2d& m, const Eigen::Vector2d& a, const Eigen::Vector2d& b, double* lo,
           double* hi) {
  const double sa = along_line(m, a), sb = along_line(m, b);
  *lo = std::min(sa, sb);
  *hi = std::max(sa, sb);
}

/// Distance between two intervals along line m (0 when they overlap).
double gap_along(const Eigen::Vector2d& m, const Eigen::Vector2d& a0, const Eigen::Vector2d& a1,
                 const Eigen::Vector2d& b0, const Eigen::Vector2d& b1) {
  double alo, ahi, blo, bhi;
  along(m, a0, a1, &alo, &ahi);
  along(m, b0, b1, &blo, &bhi);
  return std::max(0.0, std::max(blo - ahi, alo - bhi));
}

}  // namespace

void effective_measurement(const EkfConfig& config, const LineSegment& line,
                           const std::string& where, Eigen::Vector2d* z_out,
                           Eigen::Matrix2d* R_out) {
  if (!std::isfinite(line.rho) || !std::isfinite(line.alpha))
    throw std::invalid_argument(where + "rho/alpha not finite");
  if (std::abs(line.rho) > kMaxLineCoordinate)
    throw std::invalid_argument(where + "rho beyond 1e6 m");
  Eigen::Vector2d z(line.rho, wrap_angle(line.alpha));
  Eigen::Matrix2d R;
  if (config.measurement_noise == MeasurementNoise::kLine) {
    if (!line.covariance.allFinite()) throw std::invalid_argument(where + "covariance not finite");
    R = 0.5 * (line.covariance + line.covariance.transpose());
  } else {
    R = Eigen::Vector2d(config.constant_var_rho, config.constant_var_alpha).asDiagonal();
  }
  // The same line with a non-negative rho; cov(rho, alpha) changes sign with rho.
  if (make_rho_non_negative(&z)) R(0, 1) = R(1, 0) = -R(0, 1);
  R *= config.noise_inflation;
  R(0, 0) = std::max(R(0, 0), config.var_floor_rho);
  R(1, 1) = std::max(R(1, 1), config.var_floor_alpha);
  if (!(R(0, 0) > 0.0) || !(R(0, 0) * R(1, 1) - R(0, 1) * R(1, 0) > 0.0)) {
    throw std::invalid_argument(
        where + "measurement covariance R (after inflation and floor) is not positive definite");
  }
  // A feature this uncertain would, once a precise line updates it, lose P's positive definiteness
  // to rounding.
  if (R(0, 0) > kMaxVarRho || R(1, 1) > kMaxVarAlpha) {
    throw std::invalid_argument(
        where + "measurement covariance R beyond var(rho) 1e6 m^2 / var(alpha) 10 rad^2");
  }
  *z_out = z;
  *R_out = R;
}

EkfSlam::Obs EkfSlam::prepare(const LineSegment& line, int index) const {
  const std::string where = "observe: line " + std::to_string(index) + ": ";
  Obs o;
  effective_measurement(config_, line, where, &o.z, &o.R);
  if (!line.start.allFinite() || !line.end.allFinite())
    throw std::invalid_argument(where + "endpoints not finite");
  if (line.start.cwiseAbs().maxCoeff() > kMaxLineCoordinate ||
      line.end.cwiseAbs().maxCoeff() > kMaxLineCoordinate) {
    throw std::invalid_argument(where + "endpoints beyond 1e6 m");
  }
  o.end0 = line.start;
  o.end1 = line.end;
  return o;
}

EkfSlam::Predicted EkfSlam::predict_measurement(int j, const Eigen::Matrix3d& P_rr) const {
  Predicted p;
  const int r = 3 + 2 * j;
  p.zh = measurement_model(x_.head<3>(), x_.segment<2>(r), &p.J_h_xr, &p.J_h_mj);
  const Eigen::Matrix<double, 3, 2> P_rj = P_.block<3, 2>(0, r);
  const Eigen::Matrix2d cross = p.J_h_xr * P_rj * p.J_h_mj.transpose();
  p.HPHt = p.J_h_xr * P_rr * p.J_h_xr.transpose() + cross + cross.transpose() +
           p.J_h_mj * P_.block<2, 2>(r, r) * p.J_h_mj.transpose();
  return p;
}

EkfSlam::Candidate EkfSlam::linearize(const Obs& o, int obs_index, int j,
                                      const Predicted& p) const {
  Candidate c;
  c.obs = obs_index;
  c.feature = j;
  c.J_h_xr = p.J_h_xr;
  c.J_h_mj = p.J_h_mj;
  Eigen::Matrix2d HPHt = p.HPHt;
  bool flipped = false;  // a line through (near) the robot: compared with the opposite-normal form
  c.v = line_difference(o.z, p.zh, &flipped);
  if (flipped) {
    c.J_h_xr.row(0) *= -1.0;
    c.J_h_mj.row(0) *= -1.0;
    HPHt(0, 1) = HPHt(1, 0) = -HPHt(0, 1);  // H' = diag(-1, 1) H
  }
  c.d2 = mahalanobis_sq(c.v, HPHt + o.R);
  return c;
}

bool EkfSlam::overlaps(const Eigen::Vector2d& a_map, const Eigen::Vector2d& b_map,
                       const Eigen::Vector2d& m, const Eigen::Vector2d& e0,
                       const Eigen::Vector2d& e1) const {
  return gap_along(m, a_map, b_map, e0, e1) <= config_.extent_margin;
}

std::vector<EkfSlam::Candidate> EkfSlam::nearest_neighbour(std::vector<Candidate> gated,
                                                           int num_obs) const {
  // Mutual exclusion: take pairs by increasing D^2, each observation and each feature at most once.
  std::sort(gated.begin(), gated.end(),
            [](const Candidate& a, const Candidate& b) { return a.d2 < b.d2; });
  std::vector<char> obs_used(static_cast<std::size_t>(num_obs), 0), feat_used(features_.size(), 0);
  std::vector<Candidate> out;
  for (const Candidate& c : gated) {
    if (obs_used[c.obs] || feat_used[c.feature]) continue;
    obs_used[c.obs] = feat_used[c.feature] = 1;
    out.push_back(c);
  }
  return out;
}

double EkfSlam::extend_joint_d2(const std::vector<const Candidate*>& pairs,
                                const std::vector<Obs>& obs, double d2_prev, Eigen::MatrixXd* L,
                                Eigen::VectorXd* y) const {
  const int k = static_cast<int>(pairs.size()) - 1;  // the new pairing's index
  const Candidate& c = *pairs[k];
  Eigen::Matrix<double, 2, 5> Hk;
  Hk << c.J_h_xr, c.J_h_mj;
  const std::array<int, 5> ck{{0, 1, 2, 3 + 2 * c.feature, 4 + 2 * c.feature}};
  // The new block row of S: S_kb = H_k P(c_k, c_b) H_b^T for the earlier pairings b, S_kk = H_k P
  // H_k^T + R_k.
  Eigen::MatrixXd S_row(2, 2 * k);
  Eigen::Matrix<double, 2, 5> HkP;
  for (int b = 0; b <= k; ++b) {
    const Candidate& cb = *pairs[b];
    const std::array<int, 5> colb{{0, 1, 2, 3 + 2 * cb.feature, 4 + 2 * cb.feature}};
    Eigen::Matrix<double, 5, 5> Pkb;
    for (int i = 0; i < 5; ++i)
      for (int j = 0; j < 5; ++j) Pkb(i, j) = P_(ck[i], colb[j]);
    Eigen::Matrix<double, 2, 5> Hb;
    Hb << cb.J_h_xr, cb.J_h_mj;
    HkP.noalias() = Hk * Pkb;
    const Eigen::Matrix2d Skb = HkP * Hb.transpose();
    if (b < k) {
      S_row.middleCols<2>(2 * b) = Skb;
    } else {
      // L_kk L_kk^T = S_kk - L_k L_k^T, with L_k = S_row L^-T (rows of L below the earlier block).
      Eigen::MatrixXd L_kT = S_row.transpose();  // L_k^T = L^-1 S_row^T
      if (k > 0) L->topLeftCorner(2 * k, 2 * k).triangularView<Eigen::Lower>().solveInPlace(L_kT);
      const Eigen::MatrixXd L_k = L_kT.transpose();
      L->block(2 * k, 0, 2, 2 * k) = L_k;
      const Eigen::Matrix2d S_kk = 0.5 * (Skb + Skb.transpose()) + obs[c.obs].R;
      const Eigen::Matrix2d Schur = S_kk - L_k * L_k.transpose();
      const Eigen::LLT<Eigen::Matrix2d> llt(Schur);
      if (llt.info() != Eigen::Success) return std::numeric_limits<double>::infinity();
      L->block<2, 2>(2 * k, 2 * k) = llt.matrixL();
      const Eigen::Vector2d rhs = c.v - L_k * y->head(2 * k);
      y->segment<2>(2 * k) = llt.matrixL().solve(rhs);
    }
  }
  return d2_prev + y->segment<2>(2 * k).squaredNorm();
}

std::vector<EkfSlam::Candidate> EkfSlam::jcbb(const std::vector<Candidate>& gated,
                                              const std::vector<Obs>& obs) const {
  const int num_obs = static_cast<int>(obs.size());
  std::vector<std::vector<const Candidate*>> options(static_cast<std::size_t>(num_obs));
  for (const Candidate& c : gated) options[c.obs].push_back(&c);
  for (auto& o : options)
    std::sort(o.begin(), o.end(),
              [](const Candidate* a, const Candidate* b) { return a->d2 < b->d2; });
  std::vector<double> joint_gate(static_cast<std::size_t>(num_obs) + 1, 0.0);
  for (int p = 1; p <= num_obs; ++p)
    joint_gate[p] = chi2_quantile_even(2 * p, config_.gate_confidence);

  std::vector<const Candidate*> current, best;
  double best_d2 = std::numeric_limits<double>::infinity();
  // The Cholesky factor of the current path's joint innovation covariance and L^-1 v, grown one
  // pairing per level.
  Eigen::MatrixXd L = Eigen::MatrixXd::Zero(2 * num_obs, 2 * num_obs);
  Eigen::VectorXd y = Eigen::VectorXd::Zero(2 * num_obs);
  std::vector<char> feat_used(features_.size(), 0);
  int nodes = 0;
  // Depth-first over observations; branch: each compatible unused feature, then "no match".
  std::function<void(int, double)> search = [&](int i, double d2) {
    if (++nodes > config_.jcbb_max_nodes) return;
    if (i == num_obs) {
      if (current.size() > best.size() || (current.size() == best.size() && d2 < best_d2)) {
        best = current;
        best_d2 = d2;
      }
      return;
    }
    for (const Candidate* c : options[i]) {
      if (feat_used[c->feature]) continue;
      current.push_back(c);
      const double jd2 = extend_joint_d2(current, obs, d2, &L, &y);
      if (jd2 < joint_gate[current.size()]) {
        feat_used[c->feature] = 1;
        search(i + 1, jd2);
        feat_used[c->feature] = 0;
      }
      current.pop_back();
    }
    const std::size_t still_possible = current.size() + static_cast<std::size_t>(num_obs - i - 1);
    if (still_possible >= best.size()) search(i + 1, d2);
  };
  search(0, 0.0);
  std::vector<Candidate> out;
  for (const Candidate* c : best) out.push_back(*c);
  return out;
}

bool EkfSlam::predicted_visible(const Feature& f, const ViewCone& view) const {
  const double c = std::cos(x_(2)), s = std::sin(x_(2));
  {
    // Necessary for any sample below to count: the segment within range of the sensor and, for a
    // field of view of at most 180 deg, not wholly behind it (the forward component is linear along
    // the segment). Both tested with a margin, so that only features every sample would skip are
    // skipped here.
    constexpr double kMargin = 1e-6;  // [m]
    auto sensor_frame = [&](const Eigen::Vector2d& p) {
      const Eigen::Vector2d d = p - x_.head<2>();
      return Eigen::Vector2d(c * d(0) + s * d(1) - view.origin_x,
                             -s * d(0) + c * d(1) - view.origin_y);
    };
    const Eigen::Vector2d a = sensor_frame(f.end0), b = sensor_frame(f.end1);
    const Eigen::Vector2d ab = b - a;
    const double len2 = ab.squaredNorm();
    const double t = len2 > 0.0 ? std::min(1.0, std::max(0.0, -a.dot(ab) / len2)) : 0.0;
    if ((a + t * ab).norm() > view.max_range + kMargin) return false;
    if (view.half_fov <= 0.5 * kPi) {
      const Eigen::Vector2d h(std::cos(view.heading), std::sin(view.heading));
      if (a.dot(h) < -kMargin && b.dot(h) < -kMargin) return false;
    }
  }
  const bool with_scan = !view.ranges.empty() && view.beam_angle_increment != 0.0;
  const int num_beams = static_cast<int>(view.ranges.size());
  // Samples about every 10 cm along the extent (2 to 33).
  const int samples =
      std::min(33, std::max(2, static_cast<int>(std::ceil((f.end1 - f.end0).norm() / 0.1)) + 1));
  int through = 0, hit = 0;
  for (int k = 0; k < samples; ++k) {
    const Eigen::Vector2d p = f.end0 + (f.end1 - f.end0) * (static_cast<double>(k) / (samples - 1));
    const Eigen::Vector2d d = p - x_.head<2>();
    const Eigen::Vector2d rel(c * d(0) + s * d(1) - view.origin_x,
                              -s * d(0) + c * d(1) - view.origin_y);
    const double r_pred = rel.norm();
    if (r_pred > view.max_range) continue;
    const double bearing = std::atan2(rel(1), rel(0));
    if (std::abs(wrap_angle(bearing - view.heading)) > view.half_fov) continue;
    if (!with_scan) return true;
    const int i = static_cast<int>(
        std::lround(wrap_angle(bearing - view.beam_angle_min) / view.beam_angle_increment));
    if (i < 0 || i >= num_beams) continue;
    const double r_meas = view.ranges[static_cast<std::size_t>(i)];
    if (!std::isfinite(r_meas) || r_meas <= 0.0) continue;  // no return: no evidence either way
    if (r_meas > r_pred + config_.prune_range_margin) {
      ++through;  // the beam went past where the wall should be
    } else if (r_meas >= r_pred - config_.prune_range_margin) {
      ++hit;  // something is there (the line may just not have been extracted)
    }  // else occluded by something nearer
  }
  return through >= 2 && through > hit;
}

int EkfSlam::index_of(std::int64_t id) const {
  for (int j = 0; j < num_features(); ++j)
    if (features_[j].id == id) return j;
  return -1;
}

int EkfSlam::merge_features(const std::vector<std::int64_t>& touched,
                            std::vector<std::int64_t>* merged_ids) {
  int merged = 0;
  for (std::int64_t id : touched) {
    int i = index_of(id);
    for (int j = 0; i >= 0 && j < num_features(); ++j) {
      if (j == i || !sides_agree(features_[i].facing, features_[j].facing)) continue;
      const int ri = 3 + 2 * i, rj = 3 + 2 * j;
      const Eigen::Vector2d mi = x_.segment<2>(ri), mj = x_.segment<2>(rj);
      // h = m_i - f(m_j), f the identity or the opposite-normal form (-rho, alpha + pi) for lines
      // near the origin.
      bool flip = false;
      const Eigen::Vector2d d = line_difference(mi, mj, &flip);
      // Cheap necessary condition first: D^2 >= d_k^2 / S_kk for each component.
      const double sgn = flip ? 1.0 : -1.0;
      const double S00 = P_(ri, ri) + P_(rj, rj) + 2.0 * sgn * P_(ri, rj);
      const double S11 = P_(ri + 1, ri + 1) + P_(rj + 1, rj + 1) - 2.0 * P_(ri + 1, rj + 1);
      if (d(0) * d(0) > merge_gate_ * S00 + 1e-12 || d(1) * d(1) > merge_gate_ * S11 + 1e-12)
        continue;
      const Eigen::Matrix2d J_h_mj = flip ? Eigen::Matrix2d(Eigen::Vector2d(1.0, -1.0).asDiagonal())
                                          : Eigen::Matrix2d(-Eigen::Matrix2d::Identity());
      const Eigen::Matrix2d P_ij = P_.block<2, 2>(ri, rj);
      const Eigen::Matrix2d S = P_.block<2, 2>(ri, ri) +
                                J_h_mj * P_.block<2, 2>(rj, rj) * J_h_mj.transpose() +
                                P_ij * J_h_mj.transpose() + J_h_mj * P_ij.transpose();
      const double d2 = mahalanobis_sq(d, S);
      const bool near_in_state = S.norm() <= 1e-12;  // numerically the same line already
      if (!(d2 < merge_gate_) && !(near_in_state && d.norm() < 1e-6)) continue;
      if (gap_along(mi, features_[i].end0, features_[i].end1, features_[j].end0,
                    features_[j].end1) > config_.merge_max_gap) {
        continue;
      }
      // Fuse through the constraint m_i = f(m_j) (an observation with a tiny noise), then drop m_j.
      SparseBlock blk;
      blk.cols = {ri, ri + 1, rj, rj + 1};
      blk.coeffs.resize(2, 4);
      blk.coeffs << Eigen::Matrix2d::Identity(), J_h_mj;
      try {
        sparse_update({blk}, -d, 1e-10 * Eigen::Matrix2d::Identity());
      } catch (const std::invalid_argument&) {
        // S of a perfectly correlated pair: nothing left to fuse, removing m_j is exact.
      }
      Feature& fi = features_[i];
      grow_extent(&fi.end0, &fi.end1, x_.segment<2>(ri), features_[j].end0, features_[j].end1);
      fi.hits += features_[j].hits;
      merged_ids->insert(merged_ids->end(), {features_[j].id, fi.id});
      remove_features({j});
      ++merged;
      i = index_of(id);
      j = -1;  // indices shifted: rescan
    }
  }
  return merged;
}

void EkfSlam::validate_view(const ViewCone& view) {
  if (!std::isfinite(view.origin_x) || !std::isfinite(view.origin_y) ||
      !std::isfinite(view.heading) || !std::isfinite(view.half_fov) ||
      !std::isfinite(view.max_range) || view.half_fov <= 0.0 || view.max_range <= 0.0) {
    throw std::invalid_argument(
        "observe: view cone must be finite with half_fov > 0 and max_range > 0");
  }
  if (!view.ranges.empty() &&
      (!std::isfinite(view.beam_angle_min) || !std::isfinite(view.beam_angle_increment) ||
       view.beam_angle_increment == 0.0)) {
    throw std::invalid_argument(
        "observe: view ranges need a finite beam_angle_min and a non-zero increment");
  }
}

std::vector<EkfSlam::Candidate> EkfSlam::associate(const std::vector<Obs>& obs,
                                                   const Eigen::Matrix3d& P_rr,
                                                   std::vector<char>* near_feature) const {
  const int num_obs = static_cast<int>(obs.size());
  const Pose2 prior_pose = x_.head<3>();
  std::vector<Candidate> gated;
  near_feature->assign(static_cast<std::size_t>(num_obs), 0);
  std::vector<Predicted> predicted;
  predicted.reserve(static_cast<std::size_t>(num_features()));
  for (int j = 0; j < num_features(); ++j) predicted.push_back(predict_measurement(j, P_rr));
  for (int i = 0; i < num_obs; ++i) {
    const Eigen::Vector2d a = transform_point(prior_pose, obs[i].end0),
                          b = transform_point(prior_pose, obs[i].end1);
    const Eigen::Vector2d side = observer_side(prior_pose, obs[i].z);
    for (int j = 0; j < num_features(); ++j) {
      // The other face of a wall is another line (a new one, not one rejected as near a feature).
      if (!sides_agree(features_[j].facing, side)) continue;
      Candidate c = linearize(obs[i], i, j, predicted[static_cast<std::size_t>(j)]);
      if (!(c.d2 < new_gate_)) continue;
      if (!overlaps(a, b, x_.segment<2>(3 + 2 * j), features_[j].end0, features_[j].end1)) continue;
      (*near_feature)[static_cast<std::size_t>(i)] = 1;
      if (c.d2 < gate_) gated.push_back(c);
    }
  }
  return config_.association == Association::kJcbb ? jcbb(gated, obs)
                                                   : nearest_neighbour(gated, num_obs);
}

ObserveResult EkfSlam::observe(const std::vector<LineSegment>& lines, const ViewCone* view) {
  observe_begin(lines, view);
  return observe_end();
}

void EkfSlam::observe_begin(const std::vector<LineSegment>& lines, const ViewCone* view) {
  require_not_pending("observe_begin");
  if (view) validate_view(*view);
  std::vector<Obs> obs;
  obs.reserve(lines.size());
  for (std::size_t i = 0; i < lines.size(); ++i)
    obs.push_back(prepare(lines[i], static_cast<int>(i)));
  // 0. The active window at the prior pose: features that come back are in the state for this
  // scan's gating.
  int num_deactivated = 0, num_reactivated = 0;
  update_window(view, &num_deactivated, &num_reactivated);

  // 1. Gating and association at the prior; the motion check may redo the predict.
  std::vector<char> near_feature;
  std::vector<Candidate> pairs = associate(obs, P_.topLeftCorner<3, 3>(), &near_feature);
  if (config_.motion_adapt && adapt_heading_noise(view))
    pairs = associate(obs, P_.topLeftCorner<3, 3>(), &near_feature);
  if (config_.motion_check) check_motion(obs, view, &pairs, &near_feature);
  if (config_.motion_check || config_.motion_adapt) remember_scan(view);
  last_predict_.count = 0;
  const Eigen::Matrix3d P_rr = P_.topLeftCorner<3, 3>();

  // 2. Stacked mean update (throws, state untouched, if S is singular).
  CovarianceUpdate update;
  if (!pairs.empty()) {
    const int m = 2 * static_cast<int>(pairs.size());
    std::vector<SparseBlock> blocks(pairs.size());
    Eigen::VectorXd v(m);
    Eigen::MatrixXd R = Eigen::MatrixXd::Zero(m, m);
    for (std::size_t k = 0; k < pairs.size(); ++k) {
      const Candidate& c = pairs[k];
      const int r = 3 + 2 * c.feature;
      blocks[k].cols = {0, 1, 2, r, r + 1};
      blocks[k].coeffs.resize(2, 5);
      blocks[k].coeffs << c.J_h_xr, c.J_h_mj;
      v.segment<2>(2 * k) = c.v;
      R.block<2, 2>(2 * k, 2 * k) = obs[c.obs].R;
    }
    update = update_mean(blocks, v, R);
  }
  ++scan_count_;
  num_matched_last_ = static_cast<int>(pairs.size());
  // P_rr - W_r W_r^T (W_r: W's pose rows), what update_covariance will make of P_rr.
  pending_.P_rr = P_rr;
  if (!pairs.empty())
    pending_.P_rr.noalias() -= update.Wt.leftCols<3>().transpose() * update.Wt.leftCols<3>();
  pending_.obs = std::move(obs);
  pending_.pairs = std::move(pairs);
  pending_.near_feature = std::move(near_feature);
  pending_.update = std::move(update);
  pending_.num_deactivated = num_deactivated;
  pending_.num_reactivated = num_reactivated;
  pending_.has_view = view != nullptr;
  if (view) pending_.view = *view;
  pending_.active = true;
}

ObserveResult EkfSlam::observe_end() {
  if (!pending_.active) throw std::logic_error("observe_end: no observe_begin() before it");
  const PendingObserve begun = std::move(pending_);
  pending_ = PendingObserve();
  update_covariance(begun.update);
  ObserveResult res;
  res.num_deactivated = begun.num_deactivated;
  res.num_reactivated = begun.num_reactivated;
  const std::vector<std::int64_t> matched_ids = record_matches(begun, &res);
  // Merge features that became compatible, then prune those seen as missing (not on an empty scan:
  // dropout).
  if (config_.merge_enabled) res.num_merged = merge_features(matched_ids, &res.merged_ids);
  const ViewCone* view = begun.has_view ? &begun.view : nullptr;
  if (view && config_.prune_miss_limit > 0 && !begun.obs.empty()) {
    res.num_pruned = prune_missed(*view, matched_ids);
  }
  // Lines far from every feature: tentative candidates (map frame), promoted after min_observations
  // sightings.
  const std::vector<FreeLine> lines = free_lines(begun, &res);
  std::vector<char> promoted;
  augment(update_tentatives(begun, lines, associate_tentative(lines), &promoted, &res));
  expire_tentatives(promoted);
  std::sort(res.rejected_lines.begin(), res.rejected_lines.end());
  return res;
}

std::vector<std::int64_t> EkfSlam::record_matches(const PendingObserve& begun, ObserveResult* res) {
  const Pose2 pose = x_.head<3>();
  std::vector<std::int64_t> matched_ids;
  for (const Candidate& c : begun.pairs) {
    const Obs& o = begun.obs[c.obs];
    Feature& f = features_[c.feature];
    grow_extent(&f.end0, &f.end1, x_.segment<2>(3 + 2 * c.feature), transform_point(pose, o.end0),
                transform_point(pose, o.end1));
    ++f.hits;
    f.misses = 0;
    f.last_seen = scan_count_;
    f.seen_path = path_length_;
    f.facing = observer_side(pose, o.z);
    matched_ids.push_back(f.id);
    res->matched_lines.push_back(c.obs);
    res->matched_feature_ids.push_back(f.id);
    res->mahalanobis_sq.push_back(c.d2);
    res->matched_z.insert(res->matched_z.end(), {o.z(0), o.z(1)});
    res->matched_R.insert(res->matched_R.end(), {o.R(0, 0), o.R(0, 1), o.R(1, 1)});
  }
  return matched_ids;
}

int EkfSlam::prune_missed(const ViewCone& view, const std::vector<std::int64_t>& matched_ids) {
  std::vector<int> prune;
  for (int j = 0; j < num_features(); ++j) {
    Feature& f = features_[j];
    if (std::find(matched_ids.begin(), matched_ids.end(), f.id) != matched_ids.end()) continue;
    if (!predicted_visible(f, view)) continue;
    if (++f.misses >= config_.prune_miss_limit) prune.push_back(j);
  }
  remove_features(prune);
  return static_cast<int>(prune.size());
}

std::vector<EkfSlam::FreeLine> EkfSlam::free_lines(const PendingObserve& begun,
                                                   ObserveResult* res) const {
  const Pose2 pose = x_.head<3>();
  std::vector<char> matched(begun.obs.size(), 0);
  for (const Candidate& c : begun.pairs) matched[c.obs] = 1;
  std::vector<FreeLine> out;
  for (std::size_t i = 0; i < begun.obs.size(); ++i) {
    if (matched[i]) continue;
    if (begun.near_feature[i]) {
      res->rejected_lines.push_back(static_cast<int>(i));
      continue;
    }
    const Obs& o = begun.obs[i];
    FreeLine l;
    l.obs = static_cast<int>(i);
    Eigen::Matrix<double, 2, 3> J_g_xr;
    Eigen::Matrix2d J_g_z;
    l.m = augmentation_model(pose, o.z, &J_g_xr, &J_g_z);
    l.C = J_g_xr * P_.topLeftCorner<3, 3>() * J_g_xr.transpose() + J_g_z * o.R * J_g_z.transpose();
    l.a = transform_point(pose, o.end0);
    l.b = transform_point(pose, o.end1);
    l.side = observer_side(pose, o.z);
    out.push_back(l);
  }
  return out;
}

std::vector<int> EkfSlam::associate_tentative(const std::vector<FreeLine>& lines) const {
  struct TentativePair {
    int f, t;
    double d2;
  };
  std::vector<TentativePair> tpairs;
  for (std::size_t k = 0; k < lines.size(); ++k) {
    const FreeLine& l = lines[k];
    for (std::size_t t = 0; t < tentative_.size(); ++t) {
      const Tentative& c = tentative_[t];
      const Eigen::Vector2d d = line_difference(l.m, c.m);
      const double d2 = mahalanobis_sq(d, l.C + c.C);
      if (d2 < gate_ && overlaps(l.a, l.b, c.m, c.end0, c.end1) && sides_agree(c.facing, l.side)) {
        tpairs.push_back({static_cast<int>(k), static_cast<int>(t), d2});
      }
    }
  }
  std::sort(tpairs.begin(), tpairs.end(),
            [](const TentativePair& a, const TentativePair& b) { return a.d2 < b.d2; });
  std::vector<int> to_tentative(lines.size(), -1);
  std::vector<char> t_used(tentative_.size(), 0);
  for (const TentativePair& p : tpairs) {
    if (to_tentative[p.f] >= 0 || t_used[p.t]) continue;
    to_tentative[p.f] = p.t;
    t_used[p.t] = 1;
  }
  return to_tentative;
}

std::vector<EkfSlam::NewFeature> EkfSlam::update_tentatives(const PendingObserve& begun,
                                                            const std::vector<FreeLine>& lines,
                                                            const std::vector<int>& to_tentative,
                                                            std::vector<char>* promoted,
                                                            ObserveResult* res) {
  std::vector<NewFeature> news;
  promoted->assign(tentative_.size(), 0);
  for (std::size_t k = 0; k < lines.size(); ++k) {
    const FreeLine& l = lines[k];
    const Obs& o = begun.obs[l.obs];
    const int t = to_tentative[k];
    const bool room = num_features() + static_cast<int>(news.size()) < config_.max_features;
    if (t >= 0) {
      Tentative& c = tentative_[t];
      ++c.count;
      c.last_seen = scan_count_;
      grow_extent(&c.end0, &c.end1, l.m, c.end0, c.end1);
      grow_extent(&c.end0, &c.end1, l.m, l.a, l.b);
      c.m = l.m;
      c.C = l.C;
      c.facing = l.side;
      if (c.count >= config_.min_observations && room) {
        news.push_back({c.id, o.z, o.R, c.end0, c.end1, c.count, l.side});
        res->promoted_ids.push_back(c.id);
        (*promoted)[t] = 1;
      }
    } else if (config_.min_observations <= 1 && room) {
      news.push_back({next_id_, o.z, o.R, l.a, l.b, 1, l.side});
      res->promoted_ids.push_back(next_id_++);
    } else if (config_.min_observations > 1 &&
               static_cast<int>(tentative_.size()) < config_.max_tentative) {
      tentative_.push_back({next_id_++, l.m, l.C, l.a, l.b, 1, scan_count_, l.side});
      ++res->num_new_tentative;
    } else {
      res->rejected_lines.push_back(l.obs);
    }
  }
  return news;
}

void EkfSlam::expire_tentatives(const std::vector<char>& promoted) {
  std::vector<Tentative> kept;
  for (std::size_t t = 0; t < tentative_.size(); ++t) {
    if (t < promoted.size() && promoted[t]) continue;
    if (scan_count_ - tentative_[t].last_seen >= config_.tentative_timeout) continue;
    kept.push_back(tentative_[t]);
  }
  tentative_.swap(kept);
}

}  // namespace slam_core
