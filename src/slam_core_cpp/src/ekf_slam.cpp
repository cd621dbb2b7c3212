// EKF line-map SLAM: models, prediction, sparse update, augmentation, state bookkeeping (see
// ekf_slam.hpp).
#include "slam_core/ekf_slam.hpp"

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace slam_core {

namespace {

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

bool finite_probability(double p) { return std::isfinite(p) && p > 0.0 && p < 1.0; }

// Bounds that keep the filter far from overflow and from covariances too ill-conditioned to stay
// PSD.
constexpr double kMaxIncrementXy = 1e6;     // [m] one odometry increment
constexpr double kMaxIncrementTheta = 1e3;  // [rad]
constexpr double kMaxPosition = 1e8;  // [m] |x|, |y| of the robot (the grid refuses beyond 1e9)
constexpr double kMaxCovariance =
    1e20;                               // |P| entries ([m^2] at most (1e10 m)^2): far from overflow
constexpr double kPsdTolerance = 1e-9;  // eigenvalues of P down to -this * max|P| count as rounding
// An update shrinks the variance P_ii to P_ii - |W_i|^2, and P' carries rounding errors of about
// eps * max|P|. From a prior far wider than the measurement (1e12 m^2 of position after absurd
// odometry, against R of 1e-4 m^2) those errors are larger than P' itself: negative variances, P'
// not PSD. An update that would shrink any variance below kMinShrink of itself is redone with a
// noise floor on S's diagonal (kMinNoiseFraction of its largest entry, a hundred times more on
// each retry): R plus a diagonal is still a noise, and P' stays PSD to rounding. The real logs
// never come near it (bit-identical).
constexpr double kMinShrink = 1e-6;
constexpr double kMinNoiseFraction = 1e-6;
constexpr int kNoiseFloorTries = 4;
constexpr std::int64_t kMaxId = std::int64_t{1} << 62;

bool is_psd(const Eigen::MatrixXd& P) {
  const double scale = std::max(1e-300, P.cwiseAbs().maxCoeff());
  const Eigen::MatrixXd shifted =
      P + Eigen::MatrixXd::Identity(P.rows(), P.cols()) * (kPsdTolerance * scale);
  return Eigen::LLT<Eigen::MatrixXd>(shifted).info() == Eigen::Success;
}

}  // namespace

Pose2 motion_model(const Pose2& x_r, const Eigen::Vector3d& u, Eigen::Matrix3d* J_f_x,
                   Eigen::Matrix3d* J_f_u) {
  const double c = std::cos(x_r(2)), s = std::sin(x_r(2));
  if (J_f_x) {
    *J_f_x << 1.0, 0.0, -s * u(0) - c * u(1), 0.0, 1.0, c * u(0) - s * u(1), 0.0, 0.0, 1.0;
  }
  if (J_f_u) {
    *J_f_u << c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0;
  }
  return compose(x_r, u);
}

Eigen::Vector2d measurement_model(const Pose2& x_r, const Eigen::Vector2d& m,
                                  Eigen::Matrix<double, 2, 3>* J_h_xr, Eigen::Matrix2d* J_h_mj) {
  const double c = std::cos(m(1)), s = std::sin(m(1));
  Eigen::Vector2d z(m(0) - x_r(0) * c - x_r(1) * s, wrap_angle(m(1) - x_r(2)));
  Eigen::Matrix<double, 2, 3> Jxr;
  Eigen::Matrix2d Jm;
  Jxr << -c, -s, 0.0, 0.0, 0.0, -1.0;
  Jm << 1.0, x_r(0) * s - x_r(1) * c, 0.0, 1.0;
  if (make_rho_non_negative(&z)) {  // the robot is on the other side of the line
    Jxr.row(0) *= -1.0;
    Jm.row(0) *= -1.0;
  }
  if (J_h_xr) *J_h_xr = Jxr;
  if (J_h_mj) *J_h_mj = Jm;
  return z;
}

Eigen::Vector2d augmentation_model(const Pose2& x_r, const Eigen::Vector2d& z,
                                   Eigen::Matrix<double, 2, 3>* J_g_xr, Eigen::Matrix2d* J_g_z) {
  const double alpha = wrap_angle(z(1) + x_r(2));
  const double c = std::cos(alpha), s = std::sin(alpha);
  Eigen::Vector2d m(z(0) + x_r(0) * c + x_r(1) * s, alpha);
  const double drho_dalpha = x_r(1) * c - x_r(0) * s;
  Eigen::Matrix<double, 2, 3> Jxr;
  Eigen::Matrix2d Jz;
  Jxr << c, s, drho_dalpha, 0.0, 0.0, 1.0;
  Jz << 1.0, drho_dalpha, 0.0, 1.0;
  if (make_rho_non_negative(&m)) {
    Jxr.row(0) *= -1.0;
    Jz.row(0) *= -1.0;
  }
  if (J_g_xr) *J_g_xr = Jxr;
  if (J_g_z) *J_g_z = Jz;
  return m;
}

Eigen::Matrix3d motion_noise(const EkfConfig& config, const Eigen::Vector3d& u) {
  const double d = std::hypot(u(0), u(1));
  const double var_xy = config.motion_k_d * d;
  const double var_theta = config.motion_k_theta * std::abs(u(2)) + config.motion_k_d_theta * d;
  return Eigen::Vector3d(var_xy, var_xy, var_theta).asDiagonal();
}

double chi2_quantile_even(int dof, double p) {
  require(dof > 0 && dof % 2 == 0, "chi2_quantile_even: dof must be a positive even number");
  require(finite_probability(p), "chi2_quantile_even: p must be in (0, 1)");
  if (dof == 2) return -2.0 * std::log1p(-p);
  const int k = dof / 2;
  // CDF(x) = 1 - exp(-x/2) sum_{i<k} (x/2)^i / i!
  auto cdf = [k](double x) {
    const double h = 0.5 * x;
    double term = 1.0, sum = 1.0;
    for (int i = 1; i < k; ++i) {
      term *= h / i;
      sum += term;
    }
    return 1.0 - std::exp(-h) * sum;
  };
  double lo = 0.0, hi = static_cast<double>(dof);
  while (cdf(hi) < p) hi *= 2.0;
  for (int it = 0; it < 200 && hi - lo > 1e-12 * hi; ++it) {
    const double mid = 0.5 * (lo + hi);
    (cdf(mid) < p ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

EkfSlam::EkfSlam(const EkfConfig& c, const Pose2& initial_pose) : config_(c) {
  auto nonneg = [](double v) { return std::isfinite(v) && v >= 0.0; };
  require(nonneg(c.motion_k_d), "motion_k_d must be finite and >= 0");
  require(nonneg(c.motion_k_theta), "motion_k_theta must be finite and >= 0");
  require(nonneg(c.motion_k_d_theta), "motion_k_d_theta must be finite and >= 0");
  require(nonneg(c.initial_sigma_xy), "initial_sigma_xy must be finite and >= 0");
  require(nonneg(c.initial_sigma_theta), "initial_sigma_theta must be finite and >= 0");
  require(finite_probability(c.gate_confidence), "gate_confidence must be in (0, 1)");
  require(
      finite_probability(c.new_feature_confidence) && c.new_feature_confidence >= c.gate_confidence,
      "new_feature_confidence must be in [gate_confidence, 1)");
  require(c.association == Association::kNearestNeighbour || c.association == Association::kJcbb,
          "association must be nearest_neighbour or jcbb");
  require(c.jcbb_max_nodes >= 1, "jcbb_max_nodes must be >= 1");
  require(c.min_observations >= 1, "min_observations must be >= 1");
  require(c.tentative_timeout >= 1, "tentative_timeout must be >= 1");
  require(c.max_tentative >= 0, "max_tentative must be >= 0");
  require(c.prune_miss_limit >= 0, "prune_miss_limit must be >= 0");
  require(nonneg(c.prune_range_margin), "prune_range_margin must be finite and >= 0");
  require(nonneg(c.extent_margin), "extent_margin must be finite and >= 0");
  require(finite_probability(c.merge_confidence), "merge_confidence must be in (0, 1)");
  require(nonneg(c.merge_max_gap), "merge_max_gap must be finite and >= 0");
  require(c.measurement_noise == MeasurementNoise::kLine ||
              c.measurement_noise == MeasurementNoise::kConstant,
          "measurement_noise must be line or constant");
  require(std::isfinite(c.constant_var_rho) && c.constant_var_rho > 0.0,
          "constant_var_rho must be > 0 (a variance)");
  require(std::isfinite(c.constant_var_alpha) && c.constant_var_alpha > 0.0,
          "constant_var_alpha must be > 0 (a variance)");
  require(std::isfinite(c.noise_inflation) && c.noise_inflation > 0.0 && c.noise_inflation <= 1e6,
          "noise_inflation must be in (0, 1e6]");
  require(nonneg(c.var_floor_rho), "var_floor_rho must be finite and >= 0");
  require(nonneg(c.var_floor_alpha), "var_floor_alpha must be finite and >= 0");
  require(c.max_features >= 0, "max_features must be >= 0");
  require(nonneg(c.window_radius), "window_radius must be finite and >= 0");
  require(c.window_keep_scans >= 0, "window_keep_scans must be >= 0");
  require(std::isfinite(c.window_reentry_inflation) && c.window_reentry_inflation >= 1.0 &&
              c.window_reentry_inflation <= 1e6,
          "window_reentry_inflation must be in [1, 1e6]");
  require(nonneg(c.window_reentry_min_separation),
          "window_reentry_min_separation must be finite and >= 0");
  require(nonneg(c.window_reentry_growth) && c.window_reentry_growth <= 10.0,
          "window_reentry_growth must be in [0, 10]");
  require(std::isfinite(c.motion_outlier_scale) && c.motion_outlier_scale >= 1.0 &&
              c.motion_outlier_scale <= 1e3,
          "motion_outlier_scale must be in [1, 1000]");
  require(std::isfinite(c.motion_adapt_min_turn) && c.motion_adapt_min_turn > 0.0,
          "motion_adapt_min_turn must be > 0");
  require(c.motion_adapt_min_samples >= 1, "motion_adapt_min_samples must be >= 1");
  require(c.motion_adapt_samples >= c.motion_adapt_min_samples,
          "motion_adapt_samples must be >= motion_adapt_min_samples");
  require(c.motion_check_min_gain >= 1, "motion_check_min_gain must be >= 1");
  require(finite_probability(c.motion_check_confidence),
          "motion_check_confidence must be in (0, 1)");
  require(std::isfinite(c.motion_match_resolution) && c.motion_match_resolution >= 0.005,
          "motion_match_resolution must be >= 0.005 m");
  require(std::isfinite(c.motion_match_sigma) && c.motion_match_sigma > 0.0,
          "motion_match_sigma must be > 0");
  require(std::isfinite(c.motion_match_window_xy) && c.motion_match_window_xy > 0.0 &&
              c.motion_match_window_xy <= 5.0,
          "motion_match_window_xy must be in (0, 5] m");
  require(std::isfinite(c.motion_match_window_theta) && c.motion_match_window_theta > 0.0 &&
              c.motion_match_window_theta <= kPi,
          "motion_match_window_theta must be in (0, pi] rad");
  require(std::isfinite(c.motion_match_max_range) && c.motion_match_max_range > 0.0,
          "motion_match_max_range must be > 0");
  require(std::isfinite(c.motion_match_min_overlap) && c.motion_match_min_overlap >= 0.0 &&
              c.motion_match_min_overlap <= 1.0,
          "motion_match_min_overlap must be in [0, 1]");
  gate_ = chi2_quantile_even(2, c.gate_confidence);
  new_gate_ = chi2_quantile_even(2, c.new_feature_confidence);
  merge_gate_ = chi2_quantile_even(2, c.merge_confidence);
  reset(initial_pose);
}

void EkfSlam::reset(const Pose2& pose) {
  require(
      pose.allFinite() && std::abs(pose(0)) <= kMaxPosition && std::abs(pose(1)) <= kMaxPosition,
      "reset: pose must be finite, |x|, |y| <= 1e8 m");
  x_ = Eigen::VectorXd(3);
  x_ << pose(0), pose(1), wrap_angle(pose(2));
  const double vxy = config_.initial_sigma_xy * config_.initial_sigma_xy;
  P_ = Eigen::Vector3d(vxy, vxy, config_.initial_sigma_theta * config_.initial_sigma_theta)
           .asDiagonal();
  features_.clear();
  tentative_.clear();
  dormant_.clear();
  dormant_cells_.clear();
  next_id_ = 0;
  scan_count_ = 0;
  num_matched_last_ = 0;
  pending_ = PendingObserve();
  last_predict_ = LastPredict();
  last_ranges_.clear();
  num_motion_checks_ = 0;
  num_motion_outliers_ = 0;
  num_noise_floor_updates_ = 0;
  num_reentries_held_ = 0;
  path_length_ = 0.0;
  heading_samples_.clear();
  motion_k_theta_ = config_.motion_k_theta;
}

void EkfSlam::require_not_pending(const char* what) const {
  if (pending_.active)
    throw std::logic_error(std::string(what) +
                           ": call observe_end() first (an observe is pending)");
}

const Eigen::MatrixXd& EkfSlam::covariance() const {
  require_not_pending("covariance");
  return P_;
}

Eigen::Matrix3d EkfSlam::pose_covariance() const {
  return pending_.active ? pending_.P_rr : Eigen::Matrix3d(P_.topLeftCorner<3, 3>());
}

void EkfSlam::predict(const Eigen::Vector3d& u) {
  require_not_pending("predict");
  require(u.allFinite(), "predict: odometry increment contains NaN or inf");
  require(std::abs(u(0)) <= kMaxIncrementXy && std::abs(u(1)) <= kMaxIncrementXy &&
              std::abs(u(2)) <= kMaxIncrementTheta,
          "predict: odometry increment (" + std::to_string(u(0)) + ", " + std::to_string(u(1)) +
              ", " + std::to_string(u(2)) + ") is beyond 1e6 m / 1e3 rad");
  Eigen::Matrix3d J_f_x, J_f_u;
  const Pose2 x_new = motion_model(x_.head<3>(), u, &J_f_x, &J_f_u);
  require(std::abs(x_new(0)) <= kMaxPosition && std::abs(x_new(1)) <= kMaxPosition,
          "predict: the increment takes the robot beyond 1e8 m from the map origin");
  const Eigen::Matrix3d Q = motion_noise_now(u);
  const Eigen::Matrix3d P_rr = P_.topLeftCorner<3, 3>();
  const Eigen::Matrix3d P_rr_new = J_f_x * P_rr * J_f_x.transpose() + J_f_u * Q * J_f_u.transpose();
  const int nm = n_state() - 3;
  const Eigen::MatrixXd P_rm = J_f_x * P_.topRightCorner(3, nm);
  require(P_rr_new.allFinite() && P_rm.allFinite() &&
              P_rr_new.cwiseAbs().maxCoeff() <= kMaxCovariance &&
              (nm == 0 || P_rm.cwiseAbs().maxCoeff() <= kMaxCovariance),
          "predict: the covariance would exceed 1e20");
  path_length_ += std::hypot(u(0), u(1));
  last_predict_.count += 1;
  last_predict_.x_before = x_.head<3>();
  last_predict_.P_rr_before = P_rr;
  last_predict_.J_f_x = J_f_x;
  last_predict_.u = u;
  last_predict_.Q = Q;
  P_.topLeftCorner<3, 3>() = 0.5 * (P_rr_new + P_rr_new.transpose());
  if (nm > 0) {
    P_.topRightCorner(3, nm) = P_rm;
    P_.bottomLeftCorner(nm, 3) = P_rm.transpose();
  }
  x_.head<3>() = x_new;
  last_predict_.x_after = x_new;
  last_predict_.P_rr_after = P_.topLeftCorner<3, 3>();
}

double EkfSlam::entropy() const {
  const double det = pose_covariance().determinant();
  if (!(det > 0.0)) return -std::numeric_limits<double>::infinity();
  return 0.5 * (3.0 * std::log(2.0 * kPi * std::exp(1.0)) + std::log(det));
}

EkfSlam::CovarianceUpdate EkfSlam::update_mean(const std::vector<SparseBlock>& blocks,
                                               const Eigen::VectorXd& v, const Eigen::MatrixXd& R) {
  const int N = n_state();
  const int m = static_cast<int>(v.size());
  // P H^T from the few non-zero columns of each block: O(N m).
  Eigen::MatrixXd PHt = Eigen::MatrixXd::Zero(N, m);
  for (std::size_t b = 0; b < blocks.size(); ++b) {
    const SparseBlock& blk = blocks[b];
    for (std::size_t k = 0; k < blk.cols.size(); ++k) {
      PHt.middleCols(2 * b, 2).noalias() +=
          P_.col(blk.cols[k]) * blk.coeffs.col(static_cast<Eigen::Index>(k)).transpose();
    }
  }
  // S = H P H^T + R: O(m^2).
  Eigen::MatrixXd S = R;
  for (std::size_t b = 0; b < blocks.size(); ++b) {
    const SparseBlock& blk = blocks[b];
    for (std::size_t k = 0; k < blk.cols.size(); ++k) {
      S.middleRows(2 * b, 2).noalias() +=
          blk.coeffs.col(static_cast<Eigen::Index>(k)) * PHt.row(blk.cols[k]);
    }
  }
  S = 0.5 * (S + S.transpose()).eval();
  if (!S.allFinite()) {
    throw std::invalid_argument(
        "update: innovation covariance S is not positive definite (singular S)");
  }
  double floor_fraction = kMinNoiseFraction;
  const double S_max = S.diagonal().maxCoeff();
  int tries = 0;
  auto add_noise_floor = [&]() {
    if (tries++ == 0) ++num_noise_floor_updates_;
    S.diagonal().array() += floor_fraction * S_max;
    floor_fraction *= 100.0;
  };
  Eigen::LLT<Eigen::MatrixXd> llt(S);
  // With R positive definite, S = H P H^T + R is too: a failed factorization is rounding (a prior
  // beyond double precision), not a singular measurement.
  if (llt.info() != Eigen::Success && Eigen::LLT<Eigen::MatrixXd>(R).info() == Eigen::Success) {
    while (llt.info() != Eigen::Success && tries < kNoiseFloorTries) {
      add_noise_floor();
      llt.compute(S);
    }
  }
  if (llt.info() != Eigen::Success) {
    throw std::invalid_argument(
        "update: innovation covariance S is not positive definite (singular S)");
  }
  // K v = PHt S^-1 v = W y with W = PHt L^-T, y = L^-1 v.
  CovarianceUpdate u;
  u.Wt = llt.matrixL().solve(PHt.transpose());  // m x N
  Eigen::ArrayXd shrunk = P_.diagonal().array() - u.Wt.colwise().squaredNorm().transpose().array();
  while (tries < kNoiseFloorTries && (shrunk < kMinShrink * P_.diagonal().array()).any()) {
    add_noise_floor();
    llt.compute(S);
    u.Wt = llt.matrixL().solve(PHt.transpose());
    shrunk = P_.diagonal().array() - u.Wt.colwise().squaredNorm().transpose().array();
  }
  const Eigen::VectorXd y = llt.matrixL().solve(v);
  x_.noalias() += u.Wt.transpose() * y;
  x_(2) = wrap_angle(x_(2));
  for (int j = 0; j < num_features(); ++j)
    if (normalise_feature_mean(j)) u.flipped.push_back(j);
  return u;
}

void EkfSlam::update_covariance(const CovarianceUpdate& u) {
  // P <- P - PHt S^-1 PHt^T = P - W W^T: the symmetric form of Joseph's for the optimal gain.
  if (u.Wt.rows() == 0) return;  // nothing matched
  P_.selfadjointView<Eigen::Lower>().rankUpdate(u.Wt.transpose(), -1.0);
  P_.triangularView<Eigen::StrictlyUpper>() = P_.transpose();
  for (int j : u.flipped) flip_covariance(j);
}

void EkfSlam::sparse_update(const std::vector<SparseBlock>& blocks, const Eigen::VectorXd& v,
                            const Eigen::MatrixXd& R) {
  update_covariance(update_mean(blocks, v, R));
}

bool EkfSlam::normalise_feature_mean(int j) {
  const int r = 3 + 2 * j;
  x_(r + 1) = wrap_angle(x_(r + 1));
  Eigen::Vector2d m = x_.segment<2>(r);
  if (!make_rho_non_negative(&m)) return false;
  x_.segment<2>(r) = m;
  return true;
}

void EkfSlam::flip_covariance(int j) {
  const int r = 3 + 2 * j;
  P_.row(r) *= -1.0;
  P_.col(r) *= -1.0;
}

void EkfSlam::normalise_feature(int j) {
  if (normalise_feature_mean(j)) flip_covariance(j);
}

void EkfSlam::grow_extent(Eigen::Vector2d* e0, Eigen::Vector2d* e1, const Eigen::Vector2d& m,
                          const Eigen::Vector2d& a, const Eigen::Vector2d& b) const {
  const Eigen::Vector2d n(std::cos(m(1)), std::sin(m(1)));
  const Eigen::Vector2d t(-n(1), n(0));
  const double s[4] = {t.dot(*e0), t.dot(*e1), t.dot(a), t.dot(b)};
  const double lo = *std::min_element(s, s + 4), hi = *std::max_element(s, s + 4);
  *e0 = m(0) * n + lo * t;
  *e1 = m(0) * n + hi * t;
}

void EkfSlam::augment(const std::vector<NewFeature>& news) {
  if (news.empty()) return;
  const int N0 = n_state();
  const int k = static_cast<int>(news.size());
  const int N1 = N0 + 2 * k;
  const Pose2 pose = x_.head<3>();
  std::vector<Eigen::Matrix<double, 2, 3>> J_g_xr(news.size());
  std::vector<Eigen::Vector2d> m(news.size());
  std::vector<Eigen::Matrix2d> P_new(news.size());
  for (int a = 0; a < k; ++a) {
    Eigen::Matrix2d J_g_z;
    m[a] = augmentation_model(pose, news[a].z, &J_g_xr[a], &J_g_z);
    // Each new line brings its own R: the new blocks are correlated only through the pose.
    P_new[a] = J_g_xr[a] * P_.topLeftCorner<3, 3>() * J_g_xr[a].transpose() +
               J_g_z * news[a].R * J_g_z.transpose();
  }
  x_.conservativeResize(N1);
  P_.conservativeResize(N1, N1);
  const Eigen::MatrixXd P_r_old = P_.topLeftCorner(3, N0);
  for (int a = 0; a < k; ++a) {
    const int ra = N0 + 2 * a;
    x_.segment<2>(ra) = m[a];
    const Eigen::MatrixXd P_new_old = J_g_xr[a] * P_r_old;
    P_.block(ra, 0, 2, N0) = P_new_old;
    P_.block(0, ra, N0, 2) = P_new_old.transpose();
    for (int b = 0; b < a; ++b) {
      const int rb = N0 + 2 * b;
      const Eigen::Matrix2d P_ab = J_g_xr[a] * P_.topLeftCorner<3, 3>() * J_g_xr[b].transpose();
      P_.block<2, 2>(ra, rb) = P_ab;
      P_.block<2, 2>(rb, ra) = P_ab.transpose();
    }
    P_.block<2, 2>(ra, ra) = 0.5 * (P_new[a] + P_new[a].transpose());
    Feature f;
    f.id = news[a].id;
    f.end0 = news[a].end0;
    f.end1 = news[a].end1;
    grow_extent(&f.end0, &f.end1, m[a], f.end0, f.end1);
    f.hits = news[a].hits;
    f.misses = 0;
    f.last_seen = scan_count_;
    f.seen_path = path_length_;
    f.facing = news[a].facing;
    features_.push_back(f);
  }
}

void EkfSlam::remove_features(std::vector<int> indices) {
  if (indices.empty()) return;
  std::sort(indices.begin(), indices.end());
  indices.erase(std::unique(indices.begin(), indices.end()), indices.end());
  const int N = n_state();
  std::vector<char> drop(static_cast<std::size_t>(N), 0);
  for (int j : indices) drop[3 + 2 * j] = drop[4 + 2 * j] = 1;
  std::vector<int> keep;
  for (int i = 0; i < N; ++i)
    if (!drop[i]) keep.push_back(i);
  const int K = static_cast<int>(keep.size());
  // In-place compaction: targets never lie after their sources in column-major order.
  for (int cn = 0; cn < K; ++cn) {
    const int co = keep[cn];
    for (int rn = 0; rn < K; ++rn) P_(rn, cn) = P_(keep[rn], co);
    x_(cn) = x_(co);
  }
  P_.conservativeResize(K, K);
  x_.conservativeResize(K);
  std::vector<Feature> kept;
  std::size_t next = 0;
  for (int j = 0; j < num_features(); ++j) {
    if (next < indices.size() && indices[next] == j) {
      ++next;
      continue;
    }
    kept.push_back(features_[j]);
  }
  features_.swap(kept);
}

EkfSnapshot EkfSlam::snapshot() const {
  require_not_pending("snapshot");
  EkfSnapshot s;
  const int n = num_features();
  s.state = x_;
  s.covariance = P_;
  s.feature_extents.resize(n, 4);
  s.feature_facings.resize(n, 2);
  for (int j = 0; j < n; ++j) {
    const Feature& f = features_[j];
    s.feature_ids.push_back(f.id);
    s.feature_extents.row(j) << f.end0(0), f.end0(1), f.end1(0), f.end1(1);
    s.feature_facings.row(j) = f.facing.transpose();
    s.feature_hits.push_back(f.hits);
    s.feature_misses.push_back(f.misses);
  }
  const int d_count = num_dormant();
  s.dormant_lines.resize(d_count, 2);
  s.dormant_covariance.resize(d_count, 4);
  s.dormant_extents.resize(d_count, 4);
  s.dormant_facings.resize(d_count, 2);
  int j = 0;
  for (const auto& kv : dormant_) {
    const Dormant& d = kv.second;
    s.dormant_ids.push_back(kv.first);
    s.dormant_lines.row(j) << d.m(0), d.m(1);
    s.dormant_covariance.row(j) << d.C(0, 0), d.C(0, 1), d.C(1, 0), d.C(1, 1);
    s.dormant_extents.row(j) << d.end0(0), d.end0(1), d.end1(0), d.end1(1);
    s.dormant_hits.push_back(d.hits);
    s.dormant_facings.row(j) = d.facing.transpose();
    ++j;
  }
  const int t = num_tentative();
  s.tentative_lines.resize(t, 5);
  s.tentative_extents.resize(t, 4);
  for (int i = 0; i < t; ++i) {
    const Tentative& c = tentative_[i];
    s.tentative_ids.push_back(c.id);
    s.tentative_lines.row(i) << c.m(0), c.m(1), c.C(0, 0), c.C(0, 1), c.C(1, 1);
    s.tentative_extents.row(i) << c.end0(0), c.end0(1), c.end1(0), c.end1(1);
    s.tentative_counts.push_back(c.count);
    s.tentative_last_seen.push_back(c.last_seen);
  }
  s.next_id = next_id_;
  s.scan_count = scan_count_;
  s.num_matched_last = num_matched_last_;
  return s;
}

void EkfSlam::restore(const EkfSnapshot& snapshot) {
  const std::size_t dn = snapshot.dormant_ids.size();
  require(snapshot.dormant_lines.rows() == static_cast<Eigen::Index>(dn) &&
              (dn == 0 || snapshot.dormant_lines.cols() == 2) &&
              snapshot.dormant_covariance.rows() == static_cast<Eigen::Index>(dn) &&
              (dn == 0 || snapshot.dormant_covariance.cols() == 4) &&
              snapshot.dormant_extents.rows() == static_cast<Eigen::Index>(dn) &&
              (dn == 0 || snapshot.dormant_extents.cols() == 4) &&
              snapshot.dormant_hits.size() == dn,
          "restore: dormant arrays must have d rows (lines (d, 2), covariance and extents (d, 4))");
  require(
      dn == 0 || (snapshot.dormant_lines.allFinite() && snapshot.dormant_covariance.allFinite() &&
                  snapshot.dormant_extents.allFinite()),
      "restore: dormant features not finite");
  const bool dormant_facings = snapshot.dormant_facings.rows() > 0;
  require(!dormant_facings ||
              (snapshot.dormant_facings.rows() == static_cast<Eigen::Index>(dn) &&
               snapshot.dormant_facings.cols() == 2 && snapshot.dormant_facings.allFinite()),
          "restore: dormant_facings must be finite, (d, 2) or empty");
  std::vector<Eigen::Matrix2d> dormant_C(dn);
  for (std::size_t i = 0; i < dn; ++i) {
    const auto row = snapshot.dormant_covariance.row(static_cast<Eigen::Index>(i));
    Eigen::Matrix2d C;
    C << row(0), row(1), row(2), row(3);
    const double scale = std::max(1.0, C.cwiseAbs().maxCoeff());
    require(std::abs(C(0, 1) - C(1, 0)) <= 1e-9 * scale && C(0, 0) > 0.0 && C.determinant() > 0.0 &&
                C.cwiseAbs().maxCoeff() <= kMaxCovariance,
            "restore: dormant feature " + std::to_string(i) +
                " covariance is not symmetric positive definite");
    dormant_C[i] = 0.5 * (C + C.transpose());
  }
  require(std::all_of(snapshot.dormant_hits.begin(), snapshot.dormant_hits.end(),
                      [](int h) { return h >= 0; }),
          "restore: counters must be >= 0");
  // Window off: the dormant features join the state after the active ones (zero cross-covariance).
  const bool into_state = dn > 0 && config_.window_radius <= 0.0;
  EkfSnapshot joined;
  if (into_state) {
    joined = snapshot;
    const Eigen::Index N0 = snapshot.state.size(), N1 = N0 + 2 * static_cast<Eigen::Index>(dn);
    require(snapshot.covariance.rows() == N0 && snapshot.covariance.cols() == N0,
            "restore: covariance must be (3+2n, 3+2n)");
    joined.state.conservativeResize(N1);
    joined.covariance = Eigen::MatrixXd::Zero(N1, N1);
    joined.covariance.topLeftCorner(N0, N0) = snapshot.covariance;
    const Eigen::Index n0 = snapshot.feature_extents.rows();
    joined.feature_extents.conservativeResize(n0 + static_cast<Eigen::Index>(dn), 4);
    // Facings: those given (a zero row where the active or the dormant ones are not).
    joined.feature_facings = Eigen::MatrixXd::Zero(n0 + static_cast<Eigen::Index>(dn), 2);
    if (snapshot.feature_facings.rows() == n0 && snapshot.feature_facings.cols() == 2)
      joined.feature_facings.topRows(n0) = snapshot.feature_facings;
    if (dormant_facings)
      joined.feature_facings.bottomRows(static_cast<Eigen::Index>(dn)) = snapshot.dormant_facings;
    for (std::size_t i = 0; i < dn; ++i) {
      const Eigen::Index r = N0 + 2 * static_cast<Eigen::Index>(i);
      joined.state.segment<2>(r) = snapshot.dormant_lines.row(static_cast<Eigen::Index>(i));
      joined.covariance.block<2, 2>(r, r) = dormant_C[i];
      joined.feature_ids.push_back(snapshot.dormant_ids[i]);
      joined.feature_extents.row(n0 + static_cast<Eigen::Index>(i)) =
          snapshot.dormant_extents.row(static_cast<Eigen::Index>(i));
      joined.feature_hits.push_back(snapshot.dormant_hits[i]);
      joined.feature_misses.push_back(0);
    }
    joined.dormant_ids.clear();
  }
  const EkfSnapshot& s = into_state ? joined : snapshot;
  const Eigen::Index N = s.state.size();
  require(N >= 3 && (N - 3) % 2 == 0, "restore: state must have 3 + 2n entries");
  const int n = static_cast<int>((N - 3) / 2);
  require(s.covariance.rows() == N && s.covariance.cols() == N,
          "restore: covariance must be (3+2n, 3+2n)");
  require(s.state.allFinite() && s.covariance.allFinite(),
          "restore: state or covariance not finite");
  require(N == 0 || s.covariance.cwiseAbs().maxCoeff() <= kMaxCovariance,
          "restore: covariance entries beyond 1e20");
  const double scale = std::max(1.0, s.covariance.cwiseAbs().maxCoeff());
  require((s.covariance - s.covariance.transpose()).cwiseAbs().maxCoeff() <= 1e-9 * scale,
          "restore: covariance is not symmetric");
  require((s.covariance.diagonal().array() >= 0.0).all(),
          "restore: covariance has a negative variance");
  require(is_psd(0.5 * (s.covariance + s.covariance.transpose())),
          "restore: covariance is not positive semi-definite");
  require(std::abs(s.state(0)) <= kMaxPosition && std::abs(s.state(1)) <= kMaxPosition,
          "restore: robot position beyond 1e8 m");
  require(static_cast<int>(s.feature_ids.size()) == n && s.feature_extents.rows() == n &&
              s.feature_extents.cols() == 4 && static_cast<int>(s.feature_hits.size()) == n &&
              static_cast<int>(s.feature_misses.size()) == n,
          "restore: per-feature arrays must have n rows (extents (n, 4))");
  require(s.feature_extents.allFinite(), "restore: feature extents not finite");
  const bool facings = s.feature_facings.rows() > 0;
  require(!facings || (s.feature_facings.rows() == n && s.feature_facings.cols() == 2 &&
                       s.feature_facings.allFinite()),
          "restore: feature_facings must be finite, (n, 2) or empty");
  const std::size_t t = s.tentative_ids.size();
  require(s.tentative_lines.rows() == static_cast<Eigen::Index>(t) &&
              s.tentative_lines.cols() == 5 &&
              s.tentative_extents.rows() == static_cast<Eigen::Index>(t) &&
              s.tentative_extents.cols() == 4 && s.tentative_counts.size() == t &&
              s.tentative_last_seen.size() == t,
          "restore: tentative arrays must have t rows (lines (t, 5), extents (t, 4))");
  require(s.tentative_lines.allFinite() && s.tentative_extents.allFinite(),
          "restore: tentative lines not finite");
  for (std::size_t i = 0; i < t; ++i) {
    const auto row = s.tentative_lines.row(static_cast<Eigen::Index>(i));
    require(
        row(2) > 0.0 && row(2) * row(4) - row(3) * row(3) > 0.0,
        "restore: tentative line " + std::to_string(i) + " covariance is not positive definite");
  }
  const auto non_negative = [](const auto& v) {
    return std::all_of(v.begin(), v.end(), [](std::int64_t c) { return c >= 0; });
  };
  require(non_negative(s.feature_hits) && non_negative(s.feature_misses) &&
              non_negative(s.tentative_counts) && non_negative(s.tentative_last_seen) &&
              s.scan_count >= 0 && s.num_matched_last >= 0,
          "restore: counters must be >= 0");
  std::vector<std::int64_t> ids(s.feature_ids.begin(), s.feature_ids.end());
  ids.insert(ids.end(), s.tentative_ids.begin(), s.tentative_ids.end());
  ids.insert(ids.end(), s.dormant_ids.begin(), s.dormant_ids.end());
  std::sort(ids.begin(), ids.end());
  require(std::adjacent_find(ids.begin(), ids.end()) == ids.end(),
          "restore: duplicate feature ids");
  require(ids.empty() || ids.front() >= 0, "restore: feature ids must be >= 0");
  const std::int64_t max_id = ids.empty() ? -1 : ids.back();
  require(s.next_id > max_id, "restore: next_id must exceed every stored id");
  require(s.next_id <= kMaxId, "restore: next_id beyond 2^62");

  pending_ = PendingObserve();
  x_ = s.state;
  P_ = 0.5 * (s.covariance + s.covariance.transpose());
  features_.clear();
  for (int j = 0; j < n; ++j) {
    Feature f;
    f.id = s.feature_ids[j];
    f.end0 = s.feature_extents.row(j).head<2>().transpose();
    f.end1 = s.feature_extents.row(j).tail<2>().transpose();
    f.hits = s.feature_hits[j];
    f.misses = s.feature_misses[j];
    f.last_seen = s.scan_count;
    f.seen_path = path_length_;
    if (facings) f.facing = s.feature_facings.row(j).transpose();
    features_.push_back(f);
  }
  dormant_.clear();
  dormant_cells_.clear();
  for (std::size_t i = 0; i < s.dormant_ids.size(); ++i) {
    Dormant d;
    d.m = s.dormant_lines.row(static_cast<Eigen::Index>(i)).transpose();
    d.m(1) = wrap_angle(d.m(1));
    d.C = dormant_C[i];
    if (make_rho_non_negative(&d.m)) {
      d.C(0, 1) = -d.C(0, 1);
      d.C(1, 0) = -d.C(1, 0);
    }
    d.end0 = s.dormant_extents.row(static_cast<Eigen::Index>(i)).head<2>().transpose();
    d.end1 = s.dormant_extents.row(static_cast<Eigen::Index>(i)).tail<2>().transpose();
    d.hits = s.dormant_hits[i];
    d.seen_path = path_length_;
    if (dormant_facings) d.facing = s.dormant_facings.row(static_cast<Eigen::Index>(i)).transpose();
    dormant_[s.dormant_ids[i]] = d;
  }
  rebuild_dormant_index();
  x_(2) = wrap_angle(x_(2));
  for (int j = 0; j < n; ++j) normalise_feature(j);
  tentative_.clear();
  for (std::size_t i = 0; i < t; ++i) {
    Tentative c;
    const auto row = s.tentative_lines.row(static_cast<Eigen::Index>(i));
    c.id = s.tentative_ids[i];
    c.m << row(0), wrap_angle(row(1));
    c.C << row(2), row(3), row(3), row(4);
    c.end0 = s.tentative_extents.row(static_cast<Eigen::Index>(i)).head<2>().transpose();
    c.end1 = s.tentative_extents.row(static_cast<Eigen::Index>(i)).tail<2>().transpose();
    c.count = s.tentative_counts[i];
    c.last_seen = s.tentative_last_seen[i];
    tentative_.push_back(c);
  }
  next_id_ = s.next_id;
  scan_count_ = s.scan_count;
  num_matched_last_ = s.num_matched_last;
  last_predict_ = LastPredict();
  last_ranges_.clear();
}

}  // namespace slam_core
