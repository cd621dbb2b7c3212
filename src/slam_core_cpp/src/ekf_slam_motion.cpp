// The motion check (EkfConfig::motion_check): odometry as a two-component mixture, nominal (Q) or
// an outlier (Q scaled by motion_outlier_scale^2), decided by an independent measurement of the
// increment, the scan matched against the previous one (match_scans, Olson 2009).
//
// A scan's lines are first associated at the nominal prior. The match runs only when the outlier
// component would pair motion_check_min_gain more lines: more pairings alone do not tell a slipped
// wheel from clutter that a wider gate happens to catch, the match does. With the match's
// (u_s, C_s) and the odometry's (u, Q), H0 "odometry nominal" predicts u_s - u ~ N(0, Q + C_s);
// rejected at motion_check_confidence (chi^2, 3 dof), the increment is taken as an outlier and the
// predict is redone with the product of N(u_s, C_s) and N(u, s^2 Q). A direction the match leaves
// free (a corridor) has a huge C_s: the odometry keeps it.
#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <deque>
#include <limits>

#include "slam_core/ekf_slam.hpp"
#include "slam_core/keyframe_backend.hpp"

namespace slam_core {

namespace {

/// chi^2 quantile for 3 degrees of freedom (CDF erf(sqrt(x/2)) - sqrt(2x/pi) exp(-x/2); bisection).
double chi2_quantile_3(double p) {
  double lo = 0.0, hi = 200.0;
  for (int i = 0; i < 100; ++i) {
    const double x = 0.5 * (lo + hi);
    const double cdf = std::erf(std::sqrt(0.5 * x)) - std::sqrt(2.0 * x / kPi) * std::exp(-0.5 * x);
    (cdf < p ? lo : hi) = x;
  }
  return 0.5 * (lo + hi);
}

/// The filter's ranges compacted as keyframe scans are (range_min 0: only a positive range counts).
CompactScan compact(const std::vector<float>& ranges, ScanGeometry g, const SensorMount& mount) {
  g.range_min = std::max(g.range_min, static_cast<double>(std::numeric_limits<float>::min()));
  return CompactScan::from_ranges(ranges.data(), ranges.size(), g, mount);
}

/// The reference scan with kUpsample beams per beam, ranges interpolated between neighbours on
/// one surface (range jump within max(0.1 m, 5 %)): the matcher's likelihood field is built from
/// the reference's endpoints, and 1-degree beams leave gaps wider than its Gaussian at a few
/// metres, into which the other scan's endpoints (at other angles on the same walls) do not fit
/// (the match then snaps by a cell or a heading step).
constexpr int kUpsample = 4;
CompactScan dense_reference(const std::vector<float>& ranges, const ScanGeometry& g,
                            const SensorMount& mount) {
  std::vector<float> dense;
  dense.reserve(ranges.size() * kUpsample);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (std::size_t i = 0; i < ranges.size(); ++i) {
    const float a = ranges[i];
    const float b = i + 1 < ranges.size() ? ranges[i + 1] : nan;
    dense.push_back(a);
    if (i + 1 == ranges.size()) break;
    const bool same_surface = std::isfinite(a) && std::isfinite(b) && a > 0.0f && b > 0.0f &&
                              std::abs(a - b) <= std::max(0.1f, 0.05f * std::min(a, b));
    for (int k = 1; k < kUpsample; ++k) {
      const float t = static_cast<float>(k) / kUpsample;
      dense.push_back(same_surface ? (1.0f - t) * a + t * b : nan);
    }
  }
  ScanGeometry dg = g;
  dg.angle_increment = g.angle_increment / kUpsample;
  return compact(dense, dg, mount);
}

}  // namespace

ScanLink EkfSlam::match_increment(const ViewCone& view, const Eigen::Vector3d& u, double window_xy,
                                  double window_theta) {
  BackendConfig mc;
  mc.scan_link_sigma = config_.motion_match_sigma;
  mc.scan_link_resolution = config_.motion_match_resolution;
  mc.scan_link_max_range = config_.motion_match_max_range;
  mc.scan_link_min_overlap = config_.motion_match_min_overlap;
  mc.scan_link_refine = config_.motion_match_refine;
  mc.scan_link_window_xy = std::min(config_.motion_match_window_xy, window_xy);
  mc.scan_link_window_theta = std::min(config_.motion_match_window_theta, window_theta);
  std::vector<float> ranges;
  ranges.reserve(view.ranges.size());
  for (double r : view.ranges) ranges.push_back(static_cast<float>(r));
  const ScanGeometry geometry{view.beam_angle_min, view.beam_angle_increment, 0.0, view.max_range};
  const SensorMount mount{view.origin_x, view.origin_y, 0.0, false};
  ++num_motion_checks_;
  return match_scans(dense_reference(last_ranges_, last_geometry_, last_mount_),
                     compact(ranges, geometry, mount), u, mc);
}

bool EkfSlam::adapt_heading_noise(const ViewCone* view) {
  const LastPredict& lp = last_predict_;
  if (lp.count != 1 || last_ranges_.empty() || !view || view->ranges.empty()) return false;
  if (std::abs(lp.u(2)) < config_.motion_adapt_min_turn) return false;
  if (x_.head<3>() != lp.x_after || P_.topLeftCorner<3, 3>() != lp.P_rr_after) return false;
  const ScanLink link = match_increment(*view, lp.u, config_.motion_match_window_xy,
                                        config_.motion_match_window_theta);
  if (!link.valid || link.covariance(2, 2) > 1.0) return false;  // heading not bounded
  // One sample of the heading variance per radian turned, the match's own variance taken off.
  const double d = wrap_angle(link.relative(2) - lp.u(2));
  heading_samples_.push_back((d * d - link.covariance(2, 2)) / std::abs(lp.u(2)));
  if (static_cast<int>(heading_samples_.size()) > config_.motion_adapt_samples)
    heading_samples_.pop_front();
  if (static_cast<int>(heading_samples_.size()) < config_.motion_adapt_min_samples) return false;
  // The median of chi^2(1) is 0.4549: k = median(d^2 / |u_theta|) / 0.4549, never below the
  // configured one (the estimate only says where the odometry is worse than its model).
  std::vector<double> r(heading_samples_.begin(), heading_samples_.end());
  std::nth_element(r.begin(), r.begin() + r.size() / 2, r.end());
  const double k = std::max(config_.motion_k_theta, r[r.size() / 2] / 0.4549);
  if (k == motion_k_theta_) return false;
  motion_k_theta_ = k;
  // This scan's predict again with it.
  Eigen::Matrix3d J_f_x, J_f_u;
  motion_model(lp.x_before, lp.u, &J_f_x, &J_f_u);
  const Eigen::Matrix3d Q = motion_noise_now(lp.u);
  const Eigen::Matrix3d P_rr =
      J_f_x * lp.P_rr_before * J_f_x.transpose() + J_f_u * Q * J_f_u.transpose();
  P_.topLeftCorner<3, 3>() = 0.5 * (P_rr + P_rr.transpose());
  last_predict_.Q = Q;
  last_predict_.P_rr_after = P_.topLeftCorner<3, 3>();
  return true;
}

Eigen::Matrix3d EkfSlam::motion_noise_now(const Eigen::Vector3d& u) const {
  Eigen::Matrix3d Q = motion_noise(config_, u);
  Q(2, 2) += (motion_k_theta_ - config_.motion_k_theta) * std::abs(u(2));
  return Q;
}

void EkfSlam::remember_scan(const ViewCone* view) {
  last_ranges_.clear();
  if (!view || view->ranges.empty()) return;
  last_ranges_.reserve(view->ranges.size());
  for (double r : view->ranges) last_ranges_.push_back(static_cast<float>(r));
  last_geometry_ =
      ScanGeometry{view->beam_angle_min, view->beam_angle_increment, 0.0, view->max_range};
  last_mount_ = SensorMount{view->origin_x, view->origin_y, 0.0, false};
}

bool EkfSlam::check_motion(const std::vector<Obs>& obs, const ViewCone* view,
                           std::vector<Candidate>* pairs, std::vector<char>* near_feature) {
  const LastPredict& lp = last_predict_;
  // One predict since the previous scan, the pose and P_rr still those it left, both scans.
  if (lp.count != 1 || last_ranges_.empty() || !view || view->ranges.empty()) return false;
  if (pairs->size() >= obs.size() || features_.empty()) return false;
  if (x_.head<3>() != lp.x_after || P_.topLeftCorner<3, 3>() != lp.P_rr_after) return false;
  Eigen::Matrix3d J_f_x, J_f_u;
  motion_model(lp.x_before, lp.u, &J_f_x, &J_f_u);
  const double s2 = config_.motion_outlier_scale * config_.motion_outlier_scale;
  const Eigen::Matrix3d Q_out = s2 * lp.Q;
  // The screen: would the outlier component pair clearly more lines?
  {
    std::vector<char> near_wide;
    const Eigen::Matrix3d P_rr_wide = lp.P_rr_after + (s2 - 1.0) * J_f_u * lp.Q * J_f_u.transpose();
    const std::vector<Candidate> wide = associate(obs, P_rr_wide, &near_wide);
    if (wide.size() < pairs->size() + static_cast<std::size_t>(config_.motion_check_min_gain))
      return false;
  }
  // The independent measurement: this scan in the previous one's frame, searched within 3
  // standard deviations of the outlier component (at least a few cells, at most the configured
  // window).
  const ScanLink link =
      match_increment(*view, lp.u,
                      std::max(3.0 * std::sqrt(std::max(Q_out(0, 0), Q_out(1, 1))),
                               3.0 * config_.motion_match_resolution),
                      std::max(3.0 * std::sqrt(Q_out(2, 2)), 0.02));
  if (!link.valid || !link.bounded) return false;
  Eigen::Vector3d d = link.relative - lp.u;
  d(2) = wrap_angle(d(2));
  const Eigen::Matrix3d S = lp.Q + link.covariance;
  const Eigen::LDLT<Eigen::Matrix3d> S_ldlt(S);
  if (S_ldlt.info() != Eigen::Success) return false;
  const double d2 = d.dot(S_ldlt.solve(d));
  if (!(d2 > chi2_quantile_3(config_.motion_check_confidence))) return false;
  // The odometry is an outlier: the product of the match and the outlier component.
  const Eigen::Matrix3d K = Q_out * (Q_out + link.covariance).inverse();
  Eigen::Vector3d u_f = lp.u + K * d;
  u_f(2) = wrap_angle(u_f(2));
  Eigen::Matrix3d C_f = (Eigen::Matrix3d::Identity() - K) * Q_out;
  C_f = 0.5 * (C_f + C_f.transpose());
  if (!u_f.allFinite() || !C_f.allFinite()) return false;
  // Redo the predict: x_r = x_before (+) u_f, P_rr from the one before, P_rm = F_f F^-1 P_rm.
  Eigen::Matrix3d F_f, G_f;
  const Pose2 x_new = motion_model(lp.x_before, u_f, &F_f, &G_f);
  const Eigen::Matrix3d P_rr_new =
      F_f * lp.P_rr_before * F_f.transpose() + G_f * C_f * G_f.transpose();
  const Eigen::Matrix3d T = F_f * lp.J_f_x.inverse();
  const int nm = n_state() - 3;
  const Eigen::MatrixXd P_rm_nominal = P_.topRightCorner(3, nm);
  const auto set_prior = [&](const Pose2& x_r, const Eigen::Matrix3d& P_rr,
                             const Eigen::MatrixXd& P_rm) {
    if (nm > 0) {
      P_.topRightCorner(3, nm) = P_rm;
      P_.bottomLeftCorner(nm, 3) = P_rm.transpose();
    }
    P_.topLeftCorner<3, 3>() = P_rr;
    x_.head<3>() = x_r;
  };
  set_prior(x_new, 0.5 * (P_rr_new + P_rr_new.transpose()), T * P_rm_nominal);
  // The lines confirm it: at the new mean with the nominal prior's spread (a wider gate would find
  // clutter) they pair clearly more. A match misled by clutter or an ambiguous view does not pass
  // both tests.
  std::vector<char> near_new;
  std::vector<Candidate> pairs_new = associate(obs, lp.P_rr_after, &near_new);
  if (pairs_new.size() < pairs->size() + static_cast<std::size_t>(config_.motion_check_min_gain)) {
    set_prior(lp.x_after, lp.P_rr_after, P_rm_nominal);
    return false;
  }
  ++num_motion_outliers_;
  *pairs = std::move(pairs_new);
  *near_feature = std::move(near_new);
  return true;
}

}  // namespace slam_core
