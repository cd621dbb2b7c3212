// Keyframe store, bookkeeping and filter feedback (see keyframe_backend.hpp); the solve is in
// keyframe_bundle.cpp, loop detection in keyframe_loop.cpp.
#include "slam_core/keyframe_backend.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <set>
#include <stdexcept>
#include <string>
#include <unordered_set>

namespace slam_core {
namespace {

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("BackendConfig: " + what);
}

Eigen::Vector2d on_line(const Eigen::Vector2d& m, double s) {
  const Eigen::Vector2d n(std::cos(m(1)), std::sin(m(1)));
  return m(0) * n + s * Eigen::Vector2d(-n(1), n(0));
}

// [m], [rad] the odometry link between two sessions' keyframes (start_session).
constexpr double kSessionLinkSigmaXy = 10.0;
constexpr double kSessionLinkSigmaTheta = 3.0;

Eigen::Vector2d normalised_line(Eigen::Vector2d m) {
  m(1) = wrap_angle(m(1));
  make_rho_non_negative(&m);
  return m;
}

/// The line of `lines` (non-empty) with the least summed distance to the others (at most
/// kMedoidLines of them, evenly spaced, are compared): a robust representative of one landmark's
/// observations. Distances are capped so that a far outlier counts as one.
Eigen::Vector2d medoid_line(const std::vector<Eigen::Vector2d>& lines) {
  constexpr std::size_t kMedoidLines = 25;
  constexpr double kRhoScale = 0.05, kAlphaScale = 0.02, kCap = 9.0;  // [m], [rad], [-]
  std::vector<Eigen::Vector2d> s;
  const double step = std::max(1.0, static_cast<double>(lines.size()) / kMedoidLines);
  for (double i = 0.0; i < static_cast<double>(lines.size()); i += step)
    s.push_back(lines[static_cast<std::size_t>(i)]);
  double best = std::numeric_limits<double>::infinity();
  Eigen::Vector2d out = s.front();
  for (const auto& a : s) {
    double sum = 0.0;
    for (const auto& b : s) {
      const Eigen::Vector2d d = line_difference(a, b);
      sum += std::min(kCap, std::pow(d(0) / kRhoScale, 2) + std::pow(d(1) / kAlphaScale, 2));
    }
    if (sum < best) {
      best = sum;
      out = a;
    }
  }
  return out;
}

}  // namespace

std::vector<float> CompactScan::ranges() const {
  std::vector<float> r(ranges_mm.size());
  for (std::size_t i = 0; i < r.size(); ++i) {
    r[i] =
        ranges_mm[i] == kNoReturn ? std::numeric_limits<float>::quiet_NaN() : 1e-3f * ranges_mm[i];
  }
  return r;
}

CompactScan CompactScan::from_ranges(const float* ranges, std::size_t num_ranges,
                                     const ScanGeometry& geometry, const SensorMount& mount) {
  CompactScan c;
  c.geometry = geometry;
  c.mount = mount;
  c.ranges_mm.resize(num_ranges);
  for (std::size_t i = 0; i < num_ranges; ++i) {
    const double r = ranges[i];
    const bool valid =
        std::isfinite(r) && r >= geometry.range_min && r <= geometry.range_max && r < 65.5345;
    c.ranges_mm[i] = valid ? static_cast<std::uint16_t>(std::lround(r * 1000.0)) : kNoReturn;
  }
  return c;
}

Eigen::Vector3d odometry_residual(const Pose2& a, const Pose2& b, const Eigen::Vector3d& u,
                                  Eigen::Matrix3d* J_r_a, Eigen::Matrix3d* J_r_b) {
  const double c = std::cos(a(2)), s = std::sin(a(2));
  const Eigen::Vector2d dp = b.head<2>() - a.head<2>();
  const Eigen::Vector2d d(c * dp(0) + s * dp(1), -s * dp(0) + c * dp(1));  // R(a)^T (p_b - p_a)
  const Eigen::Vector3d r(d(0) - u(0), d(1) - u(1), wrap_angle(b(2) - a(2) - u(2)));
  if (J_r_a) {
    *J_r_a << -c, -s, -s * dp(0) + c * dp(1), s, -c, -c * dp(0) - s * dp(1), 0.0, 0.0, -1.0;
  }
  if (J_r_b) {
    *J_r_b << c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0;
  }
  return r;
}

Eigen::Vector2d line_residual(const Pose2& x, const Eigen::Vector2d& m, const Eigen::Vector2d& z,
                              Eigen::Matrix<double, 2, 3>* J_r_x, Eigen::Matrix2d* J_r_m) {
  Eigen::Matrix<double, 2, 3> J_h_xr;
  Eigen::Matrix2d J_h_mj;
  const Eigen::Vector2d zh = measurement_model(x, m, &J_h_xr, &J_h_mj);
  if (J_r_x) *J_r_x = -J_h_xr;
  if (J_r_m) *J_r_m = -J_h_mj;
  return Eigen::Vector2d(z(0) - zh(0), wrap_angle(z(1) - zh(1)));
}

Eigen::MatrixXd whitening(const Eigen::MatrixXd& C) {
  const Eigen::LLT<Eigen::MatrixXd> llt(0.5 * (C + C.transpose()));
  if (llt.info() != Eigen::Success)
    throw std::invalid_argument("whitening: covariance is not positive definite");
  // C = L L^T -> C^-1 = L^-T L^-1: the whitening matrix is L^-1 (lower triangular).
  return llt.matrixL().solve(Eigen::MatrixXd::Identity(C.rows(), C.cols()));
}

OccupancyGrid render_keyframes(const GridConfig& config, const std::vector<Pose2>& poses,
                               const std::vector<std::shared_ptr<const CompactScan>>& scans) {
  if (poses.size() != scans.size())
    throw std::invalid_argument("render_keyframes: one scan per pose");
  OccupancyGrid grid(config);
  for (std::size_t k = 0; k < poses.size(); ++k) {
    if (!scans[k]) continue;
    const std::vector<float> r = scans[k]->ranges();
    grid.integrate_scan(poses[k], r.data(), r.size(), scans[k]->geometry, scans[k]->mount);
  }
  return grid;
}

KeyframeBackend::KeyframeBackend(const BackendConfig& c, const EkfConfig& ekf_config)
    : config_(c), ekf_config_(ekf_config) {
  auto pos = [](double v) { return std::isfinite(v) && v > 0.0; };
  auto nonneg = [](double v) { return std::isfinite(v) && v >= 0.0; };
  require(pos(c.keyframe_distance), "keyframe_distance must be > 0");
  require(pos(c.keyframe_angle), "keyframe_angle must be > 0");
  require(c.keyframe_landmark_change > 0.0 && c.keyframe_landmark_change <= 1.0,
          "keyframe_landmark_change must be in (0, 1]");
  require(nonneg(c.keyframe_cover_distance), "keyframe_cover_distance must be >= 0");
  require(pos(c.odometry_var_floor_xy) && pos(c.odometry_var_floor_theta),
          "odometry variance floors must be > 0");
  require(pos(c.huber_delta), "huber_delta must be > 0");
  require(c.local_window >= 0, "local_window must be >= 0");
  require(c.max_iterations > 0, "max_iterations must be > 0");
  require(c.global_every >= 0, "global_every must be >= 0");
  require(c.global_min_gap >= 0, "global_min_gap must be >= 0");
  require(nonneg(c.loop_min_travel), "loop_min_travel must be >= 0");
  require(
      pos(c.loop_search_radius) && nonneg(c.loop_search_growth) && pos(c.loop_search_radius_max),
      "loop search radius, growth and maximum must be > 0 (growth >= 0)");
  require(pos(c.loop_search_angle), "loop_search_angle must be > 0");
  require(nonneg(c.loop_search_angle_sigmas), "loop_search_angle_sigmas must be >= 0");
  require(pos(c.loop_search_angle_max) && c.loop_search_angle_max <= kPi,
          "loop_search_angle_max must be in (0, pi]");
  require(c.loop_verify_hypotheses >= 1, "loop_verify_hypotheses must be >= 1");
  require(c.loop_verify_margin >= 0.0 && c.loop_verify_margin <= 1.0,
          "loop_verify_margin must be in [0, 1]");
  require(c.loop_min_lines >= 2, "loop_min_lines must be >= 2");
  require(c.loop_gate_confidence > 0.0 && c.loop_gate_confidence < 1.0,
          "loop_gate_confidence must be in (0, 1)");
  require(nonneg(c.loop_pose_sigma_xy) && nonneg(c.loop_pose_sigma_theta),
          "loop pose sigmas must be >= 0");
  require(nonneg(c.loop_extent_margin), "loop_extent_margin must be >= 0");
  require(pos(c.loop_verify_tolerance), "loop_verify_tolerance must be > 0");
  require(c.loop_min_score > 0.0 && c.loop_min_score <= 1.0, "loop_min_score must be in (0, 1]");
  require(c.loop_min_gain >= 0.0 && c.loop_min_gain <= 1.0, "loop_min_gain must be in [0, 1]");
  require(pos(c.loop_confirm_xy) && pos(c.loop_confirm_theta), "loop_confirm_xy/theta must be > 0");
  require(c.loop_confirmations >= 0, "loop_confirmations must be >= 0");
  require(c.closure_max_new_outlier_fraction >= 0.0 && c.closure_max_new_outlier_fraction <= 1.0,
          "closure_max_new_outlier_fraction must be in [0, 1]");
  require(std::isfinite(c.closure_max_cost_ratio) && c.closure_max_cost_ratio >= 1.0,
          "closure_max_cost_ratio must be >= 1");
  require(std::isfinite(c.closure_keep_cost_ratio) && c.closure_keep_cost_ratio >= 0.0 &&
              c.closure_keep_cost_ratio <= 1.0,
          "closure_keep_cost_ratio must be in [0, 1]");
  require(nonneg(c.rerender_xy) && nonneg(c.rerender_theta), "rerender thresholds must be >= 0");
  require(c.max_keyframes > 0, "max_keyframes must be > 0");
  require(nonneg(c.loop_detect_spacing), "loop_detect_spacing must be >= 0");
  require(pos(c.scan_link_sigma) && pos(c.scan_link_resolution),
          "scan_link_sigma and scan_link_resolution must be > 0");
  require(pos(c.scan_link_window_xy) && pos(c.scan_link_window_theta),
          "scan_link_window_xy/theta must be > 0");
  require(pos(c.scan_link_max_range), "scan_link_max_range must be > 0");
  require(c.scan_link_min_overlap >= 0.0 && c.scan_link_min_overlap <= 1.0,
          "scan_link_min_overlap must be in [0, 1]");
  require(
      pos(c.odometry_bias_walk) && pos(c.odometry_bias_prior) && pos(c.odometry_bias_noise_scale),
      "odometry_bias_walk, _prior and _noise_scale must be > 0");
}

void KeyframeBackend::reset() {
  keyframes_.clear();
  landmarks_.clear();
  alias_.clear();
  scans_.clear();
  since_.setZero();
  since_cov_.setZero();
  since_distance_ = 0.0;
  started_ = false;
  session_break_ = false;
  global_due_ = false;
  last_global_ = 0;
  last_detection_path_ = -1e300;
  pending_confirmations_ = 0;
  pending_correction_.setZero();
  snapshot_.reset();
  closure_merges_.clear();
  counters_ = BackendCounters();
  extent_poses_.clear();
  extent_m_.clear();
  extents_all_dirty_ = true;
  observations_.clear();
  observed_keyframes_ = 0;
  last_closure_splits_.clear();
  split_pairs_.clear();
}

std::int64_t KeyframeBackend::resolve(std::int64_t id) const {
  for (int hops = 0; hops < 1000000; ++hops) {
    const auto it = alias_.find(id);
    if (it == alias_.end()) return id;
    id = it->second;
  }
  return id;
}

bool KeyframeBackend::keyframe_due(const Eigen::Vector3d& since,
                                   const ObserveResult& observed) const {
  if (std::hypot(since(0), since(1)) >= config_.keyframe_distance ||
      std::abs(since(2)) >= config_.keyframe_angle) {
    return true;
  }
  const Keyframe& last = keyframes_.back();
  std::unordered_set<std::int64_t> seen;
  for (std::int64_t id : observed.matched_feature_ids) seen.insert(resolve(id));
  int had = 0, lost = 0;
  for (const KeyframeLine& l : last.lines) {
    if (l.landmark_id < 0) continue;
    ++had;
    if (!seen.count(resolve(l.landmark_id))) ++lost;
  }
  return had > 0 && lost >= config_.keyframe_landmark_change * had;
}

Pose2 KeyframeBackend::store_pose(const Pose2& filter_pose) const {
  const Keyframe& last = keyframes_.back();
  return compose(last.pose, between(last.filter_pose, filter_pose));
}

int KeyframeBackend::covering_keyframe(const Pose2& pose, const ObserveResult& observed) const {
  if (config_.keyframe_cover_distance <= 0.0 || keyframes_.empty()) return -1;
  if (!observed.promoted_ids.empty()) return -1;  // the scan adds to the map
  std::unordered_set<std::int64_t> seen;
  for (std::int64_t id : observed.matched_feature_ids) seen.insert(resolve(id));
  if (seen.empty()) return -1;
  int best = -1;
  double best_d = config_.keyframe_cover_distance;
  for (std::size_t k = 0; k < keyframes_.size(); ++k) {
    const Keyframe& kf = keyframes_[k];
    const double d = std::hypot(kf.pose(0) - pose(0), kf.pose(1) - pose(1));
    if (d > best_d || std::abs(wrap_angle(kf.pose(2) - pose(2))) > config_.keyframe_angle) continue;
    std::size_t missing = seen.size();
    for (const KeyframeLine& l : kf.lines) {
      if (l.landmark_id >= 0 && seen.count(resolve(l.landmark_id))) --missing;
    }
    // (a landmark seen by two of the keyframe's lines counts twice: at worst a kept keyframe)
    if (static_cast<double>(missing) >= config_.keyframe_landmark_change * seen.size()) continue;
    best = static_cast<int>(k);
    best_d = d;
  }
  return best;
}

namespace {

/// Bitwise equality (no tolerance; a NaN equals itself, -0 differs from +0).
template <typename Vector>
bool same_bits(const Vector& a, const Vector& b) {
  return std::memcmp(a.data(), b.data(), sizeof(double) * static_cast<std::size_t>(a.size())) == 0;
}

}  // namespace

void KeyframeBackend::update_extent(std::int64_t id, const Pose2& pose, const KeyframeLine& line) {
  Landmark& lm = landmarks_[id];
  const double a = along_line(lm.m, transform_point(pose, line.end0)),
               b = along_line(lm.m, transform_point(pose, line.end1));
  double lo = std::min(a, b), hi = std::max(a, b);
  if (lm.end0 != lm.end1) {
    const double e0 = along_line(lm.m, lm.end0), e1 = along_line(lm.m, lm.end1);
    lo = std::min({lo, e0, e1});
    hi = std::max({hi, e0, e1});
  }
  lm.end0 = on_line(lm.m, lo);
  lm.end1 = on_line(lm.m, hi);
  lm.facing = observer_side(pose, line.z);
}

void KeyframeBackend::recompute_extents() {
  // A landmark whose mean, observers and observers' poses are as at the last call keeps its extent:
  // the same update_extent sequence would give the same bits (a keyframe added since then makes its
  // landmarks dirty, as add_scan changed their means and extended them incrementally).
  const bool all = extents_all_dirty_ || observed_keyframes_ > keyframes_.size();
  std::unordered_set<std::int64_t> dirty;
  if (!all) {
    for (std::size_t k = 0; k < keyframes_.size(); ++k) {
      const Keyframe& kf = keyframes_[k];
      if (k < extent_poses_.size() && same_bits(kf.pose, extent_poses_[k])) continue;
      for (const KeyframeLine& l : kf.lines) {
        if (l.landmark_id >= 0) dirty.insert(l.landmark_id);
      }
    }
    for (const auto& kv : landmarks_) {
      const auto it = extent_m_.find(kv.first);
      if (it == extent_m_.end() || !same_bits(it->second, kv.second.m)) dirty.insert(kv.first);
    }
  }
  // (keyframe, line) of every landmark's observations in keyframe order: the lines of the keyframes
  // added since the last call appended (a relabelling rebuilds it).
  if (all) {
    observations_.clear();
    observed_keyframes_ = 0;
  }
  for (std::size_t k = observed_keyframes_; k < keyframes_.size(); ++k) {
    const std::vector<KeyframeLine>& lines = keyframes_[k].lines;
    for (std::size_t i = 0; i < lines.size(); ++i) {
      if (lines[i].landmark_id >= 0)
        observations_[lines[i].landmark_id].emplace_back(static_cast<int>(k), static_cast<int>(i));
    }
  }
  observed_keyframes_ = keyframes_.size();
  if (all) {
    for (auto& kv : landmarks_) kv.second.end0 = kv.second.end1 = Eigen::Vector2d::Zero();
    for (const Keyframe& kf : keyframes_) {
      for (const KeyframeLine& l : kf.lines) {
        if (l.landmark_id >= 0 && landmarks_.count(l.landmark_id))
          update_extent(l.landmark_id, kf.pose, l);
      }
    }
  } else {
    // The same update_extent sequence per landmark as the pass over all keyframes above.
    for (std::int64_t id : dirty) {
      const auto lt = landmarks_.find(id);
      if (lt == landmarks_.end()) continue;
      lt->second.end0 = lt->second.end1 = Eigen::Vector2d::Zero();
      const auto ot = observations_.find(id);
      if (ot == observations_.end()) continue;
      for (const auto& kl : ot->second) {
        const Keyframe& kf = keyframes_[static_cast<std::size_t>(kl.first)];
        update_extent(id, kf.pose, kf.lines[static_cast<std::size_t>(kl.second)]);
      }
    }
  }
  extent_poses_.resize(keyframes_.size());
  for (std::size_t k = 0; k < keyframes_.size(); ++k) extent_poses_[k] = keyframes_[k].pose;
  if (all) extent_m_.clear();
  for (const auto& kv : landmarks_) {
    if (all || dirty.count(kv.first)) extent_m_[kv.first] = kv.second.m;
  }
  extents_all_dirty_ = false;
}

bool KeyframeBackend::add_scan(double stamp, const Eigen::Vector3d& u, const EkfSlam& ekf,
                               const std::vector<LineSegment>& lines, const ObserveResult& observed,
                               const float* ranges, std::size_t num_ranges,
                               const ScanGeometry& geometry, const SensorMount& mount) {
  if (!u.allFinite()) throw std::invalid_argument("add_scan: odometry increment is not finite");
  if (!std::isfinite(stamp)) throw std::invalid_argument("add_scan: stamp is not finite");
  const Pose2 filter_pose = ekf.state().head<3>();
  // The filter's merges: the removed feature's observations belong to the kept one from now on.
  for (std::size_t k = 0; k + 1 < observed.merged_ids.size(); k += 2) {
    const std::int64_t removed = resolve(observed.merged_ids[k]),
                       kept = resolve(observed.merged_ids[k + 1]);
    if (removed == kept) continue;
    alias_[removed] = kept;
    extents_all_dirty_ = true;  // lines change landmark
    const auto it = landmarks_.find(removed);
    if (it != landmarks_.end()) {
      Landmark moved = it->second;
      landmarks_.erase(it);
      auto kt = landmarks_.find(kept);
      if (kt == landmarks_.end()) {
        landmarks_[kept] = moved;
      } else {
        kt->second.first_keyframe = std::min(kt->second.first_keyframe, moved.first_keyframe);
        kt->second.last_keyframe = std::max(kt->second.last_keyframe, moved.last_keyframe);
      }
    }
    for (Keyframe& kf : keyframes_) {
      for (KeyframeLine& l : kf.lines) {
        if (l.landmark_id == removed) l.landmark_id = kept;
      }
    }
  }
  if (started_) {
    Eigen::Matrix3d J_f_x, J_f_u;
    // The filter's motion noise, with its heading noise as estimated online (motion_adapt): one
    // model of the odometry for both.
    const Eigen::Matrix3d Q = ekf.motion_noise_now(u);
    since_ = motion_model(since_, u, &J_f_x, &J_f_u);
    since_cov_ = J_f_x * since_cov_ * J_f_x.transpose() + J_f_u * Q * J_f_u.transpose();
    since_distance_ += std::hypot(u(0), u(1));
  }
  auto record_scan = [&]() {
    const Keyframe& kf = keyframes_.back();
    scans_.push_back(ScanRecord{stamp, static_cast<int>(keyframes_.size()) - 1,
                                between(kf.filter_pose, filter_pose)});
  };
  if (started_ && !session_break_ && !keyframe_due(since_, observed)) {
    record_scan();
    return false;
  }
  if (started_ && !session_break_) {
    // Relative to the covering keyframe's estimate (its filter pose is in the frame of its own
    // time): the scan's pose as the store has it now, through the newest keyframe. (So
    // ScanRecord::relative is between(covering keyframe's pose, scan pose) for these.)
    const Pose2 pose = keyframes_.empty() ? filter_pose : store_pose(filter_pose);
    const int cover = covering_keyframe(pose, observed);
    if (cover >= 0) {
      ++counters_.keyframes_culled;
      const Keyframe& kf = keyframes_[static_cast<std::size_t>(cover)];
      scans_.push_back(ScanRecord{stamp, cover, between(kf.pose, pose)});
      return false;
    }
  }
  if (started_ && static_cast<int>(keyframes_.size()) >= config_.max_keyframes) {
    ++counters_.keyframes_dropped;
    record_scan();
    return false;
  }
  Keyframe kf;
  kf.stamp = stamp;
  kf.filter_pose = filter_pose;
  if (started_) {
    const Keyframe& prev = keyframes_.back();
    kf.pose = store_pose(filter_pose);
    kf.odometry = since_;
    kf.odometry_covariance = since_cov_;
    kf.odometry_covariance(0, 0) += config_.odometry_var_floor_xy;
    kf.odometry_covariance(1, 1) += config_.odometry_var_floor_xy;
    kf.odometry_covariance(2, 2) += config_.odometry_var_floor_theta;
    kf.path_length = prev.path_length + since_distance_;
    if (session_break_) {
      // The robot was carried between the sessions: a loose link at the filter's estimate (it keeps
      // the problem determined; the landmarks place the keyframe).
      kf.odometry = between(prev.pose, kf.pose);
      kf.odometry_covariance = Eigen::Vector3d(kSessionLinkSigmaXy * kSessionLinkSigmaXy,
                                               kSessionLinkSigmaXy * kSessionLinkSigmaXy,
                                               kSessionLinkSigmaTheta * kSessionLinkSigmaTheta)
                                   .asDiagonal();
    }
  } else {
    kf.pose = filter_pose;
  }
  const int index = static_cast<int>(keyframes_.size());
  std::unordered_map<std::int64_t, int> state_index;
  for (int j = 0; j < ekf.num_features(); ++j) state_index[ekf.features()[j].id] = j;
  kf.lines.resize(lines.size());
  for (std::size_t i = 0; i < lines.size(); ++i) {
    KeyframeLine& l = kf.lines[i];
    effective_measurement(ekf_config_, lines[i], "add_scan: line " + std::to_string(i) + ": ", &l.z,
                          &l.R);
    l.end0 = lines[i].start;
    l.end1 = lines[i].end;
  }
  for (std::size_t k = 0; k < observed.matched_lines.size(); ++k) {
    const int i = observed.matched_lines[k];
    if (i < 0 || i >= static_cast<int>(lines.size())) continue;
    const std::int64_t id = resolve(observed.matched_feature_ids[k]);
    KeyframeLine& l = kf.lines[static_cast<std::size_t>(i)];
    l.landmark_id = id;
    const auto si = state_index.find(id);
    auto lt = landmarks_.find(id);
    if (lt == landmarks_.end()) {
      Landmark lm;
      lm.m = si != state_index.end() ? Eigen::Vector2d(ekf.state().segment<2>(3 + 2 * si->second))
                                     : augmentation_model(kf.pose, l.z, nullptr, nullptr);
      lm.first_keyframe = index;
      lt = landmarks_.emplace(id, lm).first;
    } else {
      if (si != state_index.end()) lt->second.m = ekf.state().segment<2>(3 + 2 * si->second);
      // An EKF-closed loop: an old landmark seen again far along the path; the keyframes between
      // want a global BA.
      const int last = lt->second.last_keyframe;
      if (config_.global_on_reobservation && last >= 0 &&
          kf.path_length - keyframes_[static_cast<std::size_t>(last)].path_length >=
              config_.loop_min_travel &&
          index - last_global_ >= config_.global_min_gap) {
        global_due_ = true;
      }
    }
    lt->second.last_keyframe = index;
  }
  // Features this scan promoted came from its unmatched lines: attach each to the line it matches
  // in the map.
  for (std::int64_t pid : observed.promoted_ids) {
    const auto si = state_index.find(pid);
    if (si == state_index.end()) continue;
    const Eigen::Vector2d m = ekf.state().segment<2>(3 + 2 * si->second);
    int best = -1;
    double best_d = 1.0;
    for (std::size_t i = 0; i < kf.lines.size(); ++i) {
      if (kf.lines[i].landmark_id >= 0) continue;
      const Eigen::Vector2d g = augmentation_model(filter_pose, kf.lines[i].z, nullptr, nullptr);
      const double d = std::abs(g(0) - m(0)) / 0.05 + std::abs(wrap_angle(g(1) - m(1))) / 0.02;
      if (d < best_d) {
        best_d = d;
        best = static_cast<int>(i);
      }
    }
    if (best < 0) continue;
    kf.lines[static_cast<std::size_t>(best)].landmark_id = pid;
    Landmark& lm = landmarks_[pid];
    lm.m = m;
    if (lm.first_keyframe < 0) lm.first_keyframe = index;
    lm.last_keyframe = index;
  }
  kf.scan =
      std::make_shared<CompactScan>(CompactScan::from_ranges(ranges, num_ranges, geometry, mount));
  keyframes_.push_back(std::move(kf));
  for (const KeyframeLine& l : keyframes_.back().lines) {
    if (l.landmark_id >= 0) update_extent(l.landmark_id, keyframes_.back().pose, l);
  }
  if (config_.global_every > 0 && index > 0 && index % config_.global_every == 0)
    global_due_ = true;
  started_ = true;
  session_break_ = false;
  since_.setZero();
  since_cov_.setZero();
  since_distance_ = 0.0;
  scans_.push_back(ScanRecord{stamp, index, Pose2::Zero()});
  return true;
}

BundleJob KeyframeBackend::make_job(bool global, bool detect, int max_iterations, bool marginals,
                                    const std::vector<std::int64_t>& marginal_landmarks,
                                    const std::vector<int>& marginal_keyframes) const {
  BundleJob job;
  job.config = config_;
  job.marginals = marginals;
  if (marginals) {
    std::unordered_set<std::int64_t> seen;
    for (std::int64_t id : marginal_landmarks) {
      const std::int64_t r = resolve(id);
      if (landmarks_.count(r) && seen.insert(r).second) job.marginal_landmarks.push_back(r);
    }
    job.marginal_keyframes = marginal_keyframes;
  }
  if (max_iterations > 0) job.config.max_iterations = max_iterations;
  const int K = static_cast<int>(keyframes_.size());
  job.num_keyframes = K;
  job.global = global;
  // Detection every loop_detect_spacing of travel, and at each keyframe while a hypothesis awaits
  // confirmation.
  job.detect_loop =
      detect && config_.loop_closure && K > 1 &&
      (pending_confirmations_ > 0 ||
       keyframes_.back().path_length - last_detection_path_ >= config_.loop_detect_spacing);
  job.pending_confirmations = pending_confirmations_;
  job.pending_correction = pending_correction_;
  job.landmarks = landmarks_;
  job.all_poses.reserve(K);
  job.all_path_lengths.reserve(K);
  job.all_scans.reserve(K);
  job.all_heading_variance.reserve(K);
  double heading_variance = 0.0;
  for (const Keyframe& kf : keyframes_) {
    job.all_poses.push_back(kf.pose);
    job.all_path_lengths.push_back(kf.path_length);
    job.all_scans.push_back(kf.scan);
    if (!job.all_heading_variance.empty()) heading_variance += kf.odometry_covariance(2, 2);
    job.all_heading_variance.push_back(heading_variance);
  }
  if (K == 0) return job;
  // Scan links still to compute (the newest keyframes only: a store imported without them stays
  // so).
  if (config_.scan_link) {
    for (int k = K - 1; k >= std::max(1, K - 20); --k) {
      const Keyframe& kf = keyframes_[static_cast<std::size_t>(k)];
      const Keyframe& prev = keyframes_[static_cast<std::size_t>(k - 1)];
      if (kf.linked || !kf.scan || !prev.scan) continue;
      if (kf.odometry_covariance(0, 0) >= kSessionLinkSigmaXy * kSessionLinkSigmaXy)
        continue;  // carried between two sessions: the scans need not overlap
      job.link_needed.push_back(k);
      job.link_guess.push_back(between(prev.filter_pose, kf.filter_pose));
    }
  }
  // Gauge: every keyframe up to the first one that observes two landmarks is held (before it the
  // keyframes are tied to the map by odometry alone, and the whole solution could turn about them).
  int gauge = 0;
  while (gauge + 1 < K) {
    int observed = 0;
    for (const KeyframeLine& l : keyframes_[gauge].lines) observed += l.landmark_id >= 0 ? 1 : 0;
    if (observed >= 2) break;
    ++gauge;
  }
  const int first_free = std::max(gauge + 1, global ? 1 : std::max(1, K - config_.local_window));
  std::vector<char> in_job(static_cast<std::size_t>(K), 0),
      constant(static_cast<std::size_t>(K), 1);
  if (global) {
    std::fill(in_job.begin(), in_job.end(), 1);
  } else if (config_.local_window > 0) {
    std::unordered_set<std::int64_t> window_landmarks;
    for (int k = first_free; k < K; ++k) {
      for (const KeyframeLine& l : keyframes_[k].lines) {
        if (l.landmark_id >= 0) window_landmarks.insert(l.landmark_id);
      }
    }
    for (int k = 0; k < K; ++k) {
      if (k >= first_free - 1) {
        in_job[k] = 1;
        continue;
      }
      for (const KeyframeLine& l : keyframes_[k].lines) {
        if (l.landmark_id >= 0 && window_landmarks.count(l.landmark_id)) {
          in_job[k] = 1;
          break;
        }
      }
    }
  }
  in_job[K - 1] = 1;  // loop detection works on the newest keyframe
  for (int k = std::max(first_free, 1); k < K; ++k) constant[k] = 0;
  for (int k = 0; k < K; ++k) {
    if (!in_job[k]) continue;
    job.keyframes.push_back(keyframes_[k]);
    job.indices.push_back(k);
    job.constant.push_back(constant[k]);
  }
  return job;
}

BackendCorrection KeyframeBackend::apply(const BundleResult& r) {
  BackendCorrection c;
  const int K = r.num_keyframes;
  if (K <= 0 || K > static_cast<int>(keyframes_.size())) return c;
  if (r.loop_detection_ran) last_detection_path_ = keyframes_[K - 1].path_length;
  ++counters_.solves;
  for (const auto& kl : r.links) {
    if (kl.first <= 0 || kl.first >= K) continue;
    keyframes_[static_cast<std::size_t>(kl.first)].link = kl.second;
    keyframes_[static_cast<std::size_t>(kl.first)].linked = true;
  }
  const Pose2 before = keyframes_[K - 1].pose;
  c.last_keyframe_before = before;
  std::vector<Pose2> old(static_cast<std::size_t>(K));
  for (int k = 0; k < K; ++k) old[k] = keyframes_[k].pose;
  if (r.loop.proposed) ++counters_.loops_proposed;
  pending_confirmations_ = r.loop.proposed && !r.loop.accepted ? r.loop.confirmations : 0;
  pending_correction_ = r.loop.correction;
  if (r.loop.accepted) {
    ++counters_.loops_accepted;
    snapshot_ = std::make_unique<Snapshot>(Snapshot{keyframes_, landmarks_, alias_, split_pairs_});
    extents_all_dirty_ = true;  // lines change landmark
    const int kc = r.loop.keyframe, ko = r.loop.anchor_keyframe;
    Keyframe& kf = keyframes_[static_cast<std::size_t>(kc)];
    for (const auto& a : r.loop.associations) {
      KeyframeLine& l = kf.lines[static_cast<std::size_t>(a.first)];
      const std::int64_t kept = resolve(a.second);
      const std::int64_t removed = l.landmark_id >= 0 ? resolve(l.landmark_id) : -1;
      if (removed >= 0 && split_pairs_.count({std::min(removed, kept), std::max(removed, kept)}))
        continue;  // a split separated them: the line stays with its own landmark
      l.loop = true;
      l.landmark_id = kept;
      if (removed >= 0 && removed != kept) {
        alias_[removed] = kept;
        c.merges.emplace_back(removed, kept);
        const auto it = landmarks_.find(removed);
        if (it != landmarks_.end()) {
          landmarks_[kept].last_keyframe =
              std::max(landmarks_[kept].last_keyframe, it->second.last_keyframe);
          landmarks_.erase(it);
        }
        for (Keyframe& other : keyframes_) {
          for (KeyframeLine& ol : other.lines) {
            if (ol.landmark_id == removed) ol.landmark_id = kept;
          }
        }
      }
      landmarks_[kept].last_keyframe = std::max(landmarks_[kept].last_keyframe, kc);
    }
    // Initial guess for the global BA: the correction spread along the path from the anchor to the
    // keyframe, rotating about the anchor (so that the loop's residuals start small and robust
    // kernels do not reject it).
    const Pose2 delta = r.loop.correction;
    const Eigen::Vector2d q = keyframes_[static_cast<std::size_t>(ko)].pose.head<2>();
    const double cd = std::cos(delta(2)), sd = std::sin(delta(2));
    const Eigen::Vector2d t_about =
        Eigen::Vector2d(cd * q(0) - sd * q(1), sd * q(0) + cd * q(1)) + delta.head<2>() - q;
    const double span = std::max(1e-9, keyframes_[kc].path_length - keyframes_[ko].path_length);
    for (int k = ko + 1; k < K; ++k) {
      const double f =
          k >= kc ? 1.0 : (keyframes_[k].path_length - keyframes_[ko].path_length) / span;
      const double cf = std::cos(f * delta(2)), sf = std::sin(f * delta(2));
      Pose2& x = keyframes_[k].pose;
      const Eigen::Vector2d p = x.head<2>() - q;
      x.head<2>() = q + Eigen::Vector2d(cf * p(0) - sf * p(1), sf * p(0) + cf * p(1)) + f * t_about;
      x(2) = wrap_angle(x(2) + f * delta(2));
    }
    // Landmarks first seen after the anchor move with the moved keyframes: placed again from their
    // newest observation, or (closure_landmark_medoid) from the medoid of all their observations
    // there (the newest alone may be a segment the filter matched to the wrong landmark, and one
    // misplaced landmark then holds its true observations as outliers against the closure).
    if (config_.closure_landmark_medoid) {
      std::unordered_map<std::int64_t, std::vector<Eigen::Vector2d>> placed;
      for (int k = std::max(ko + 1, 0); k < K; ++k) {
        const Keyframe& kf = keyframes_[static_cast<std::size_t>(k)];
        for (const KeyframeLine& l : kf.lines) {
          if (l.landmark_id < 0) continue;
          const auto it = landmarks_.find(l.landmark_id);
          if (it == landmarks_.end() || it->second.first_keyframe <= ko) continue;
          placed[l.landmark_id].push_back(augmentation_model(kf.pose, l.z, nullptr, nullptr));
        }
      }
      for (auto& kv : placed) landmarks_[kv.first].m = medoid_line(kv.second);
    } else {
      for (auto& kv : landmarks_) {
        Landmark& lm = kv.second;
        if (lm.first_keyframe <= ko || lm.last_keyframe < 0) continue;
        for (const KeyframeLine& l : keyframes_[static_cast<std::size_t>(lm.last_keyframe)].lines) {
          if (l.landmark_id == kv.first) {
            lm.m = augmentation_model(keyframes_[static_cast<std::size_t>(lm.last_keyframe)].pose,
                                      l.z, nullptr, nullptr);
            break;
          }
        }
      }
    }
    global_due_ = true;
    closure_merges_ = c.merges;
    c.merges.clear();  // handed to the filter by finish_closure, once the closure has held
  } else {
    for (std::size_t i = 0; i < r.indices.size(); ++i) keyframes_[r.indices[i]].pose = r.poses[i];
    c.marginal = r.marginal;
    if (r.marginal_failed) ++counters_.marginals_failed;
    for (const auto& kv : r.landmarks) {
      const auto it = landmarks_.find(resolve(kv.first));
      if (it != landmarks_.end()) it->second.m = normalised_line(kv.second);
    }
    if (r.global) {
      global_due_ = false;
      last_global_ = K;
    }
  }
  if (r.loop.proposed && !r.loop.accepted) ++counters_.loops_rejected;
  const Pose2 after = keyframes_[K - 1].pose;
  const Pose2 delta = compose(after, inverse(before));
  for (std::size_t k = K; k < keyframes_.size(); ++k)
    keyframes_[k].pose = compose(delta, keyframes_[k].pose);
  for (int k = 0; k < K; ++k) {
    c.max_shift_xy =
        std::max(c.max_shift_xy, (keyframes_[k].pose.head<2>() - old[k].head<2>()).norm());
    c.max_shift_theta =
        std::max(c.max_shift_theta, std::abs(wrap_angle(keyframes_[k].pose(2) - old[k](2))));
  }
  c.rerender = c.max_shift_xy > config_.rerender_xy || c.max_shift_theta > config_.rerender_theta;
  recompute_extents();
  c.applied = true;
  c.last_keyframe_after = after;
  return c;
}

bool closure_holds(int new_outliers, int num_observations, double cost_per_obs_before,
                   double cost_per_obs_after, const BackendConfig& config) {
  const double max_new = std::max(10.0, config.closure_max_new_outlier_fraction * num_observations);
  return (new_outliers <= max_new &&
          cost_per_obs_after <= config.closure_max_cost_ratio * cost_per_obs_before) ||
         cost_per_obs_after <= config.closure_keep_cost_ratio * cost_per_obs_before;
}

BackendCorrection KeyframeBackend::finish_closure(const BundleResult& before,
                                                  const BundleResult& after) {
  if (!snapshot_) return apply(after);
  // A closure that holds costs about what its new constraints are worth; a wrong one strains the
  // whole map: its solve leaves many more line residuals beyond the Huber radius, or a much larger
  // cost.
  const int new_outliers = after.num_outliers - before.num_outliers;
  const double cost_per_obs_before = before.final_cost / std::max(1, before.num_observations);
  const double cost_per_obs_after = after.final_cost / std::max(1, after.num_observations);
  const bool holds = closure_holds(new_outliers, after.num_observations, cost_per_obs_before,
                                   cost_per_obs_after, config_);
  last_closure_check_ = {static_cast<double>(new_outliers), cost_per_obs_before,
                         cost_per_obs_after};
  if (!holds) {
    keyframes_ = std::move(snapshot_->keyframes);
    landmarks_ = std::move(snapshot_->landmarks);
    alias_ = std::move(snapshot_->alias);
    split_pairs_ = std::move(snapshot_->split_pairs);
    snapshot_.reset();
    extents_all_dirty_ = true;  // the extents as they were before the closure's apply
    closure_merges_.clear();
    global_due_ = false;
    ++counters_.loops_rolled_back;
    return BackendCorrection();
  }
  // Each merge's lines as they were labelled before the closure (for undo_outlying_merges).
  std::vector<std::vector<std::pair<int, int>>> merged_lines(closure_merges_.size());
  if (config_.closure_undo_outlying_merges && !closure_merges_.empty()) {
    std::unordered_map<std::int64_t, std::size_t> merge_of;
    for (std::size_t m = 0; m < closure_merges_.size(); ++m) merge_of[closure_merges_[m].first] = m;
    const auto& kfs = snapshot_->keyframes;
    for (std::size_t k = 0; k < kfs.size(); ++k) {
      for (std::size_t i = 0; i < kfs[k].lines.size(); ++i) {
        const auto it = merge_of.find(kfs[k].lines[i].landmark_id);
        if (it != merge_of.end())
          merged_lines[it->second].emplace_back(static_cast<int>(k), static_cast<int>(i));
      }
    }
  }
  snapshot_.reset();
  BackendCorrection c = apply(after);
  if (config_.closure_undo_outlying_merges) undo_outlying_merges(after, merged_lines);
  c.merges = std::move(closure_merges_);
  closure_merges_.clear();
  c.rerender = true;
  return c;
}

void KeyframeBackend::undo_outlying_merges(
    const BundleResult& after, const std::vector<std::vector<std::pair<int, int>>>& merged_lines) {
  // A kept closure's merge whose lines (the filter's landmark, relabelled to the old one) the solve
  // with the closure left mostly outlying joined two walls: undone, the filter's landmark restored
  // at the medoid of its observations; the closure's other merges and its pose correction stay.
  const std::set<std::pair<int, int>> outlying(after.outlier_lines.begin(),
                                               after.outlier_lines.end());
  std::vector<std::pair<std::int64_t, std::int64_t>> kept_merges;
  for (std::size_t m = 0; m < closure_merges_.size(); ++m) {
    const std::int64_t removed = closure_merges_[m].first, kept = closure_merges_[m].second;
    const auto& lines = merged_lines[m];
    std::size_t out = 0;
    for (const auto& kl : lines) out += outlying.count(kl) ? 1 : 0;
    if (lines.empty() || 2 * out <= lines.size() || landmarks_.count(removed)) {
      kept_merges.push_back(closure_merges_[m]);
      continue;
    }
    std::vector<std::pair<int, int>> restored;
    for (const auto& kl : lines) {
      KeyframeLine& l =
          keyframes_[static_cast<std::size_t>(kl.first)].lines[static_cast<std::size_t>(kl.second)];
      if (l.landmark_id != kept) continue;  // (relabelled since: left alone)
      l.landmark_id = removed;
      l.loop = false;
      restored.push_back(kl);
    }
    if (restored.empty()) {
      kept_merges.push_back(closure_merges_[m]);
      continue;
    }
    Landmark lm;
    lm.m = medoid_at_store(restored);
    lm.first_keyframe = restored.front().first;
    lm.last_keyframe = restored.back().first;
    landmarks_[removed] = lm;
    alias_.erase(removed);
    ++counters_.closure_merges_undone;
    // The old landmark's own span again.
    auto it = landmarks_.find(kept);
    if (it != landmarks_.end()) {
      int first = std::numeric_limits<int>::max(), last = -1;
      for (std::size_t k = 0; k < keyframes_.size(); ++k) {
        for (const KeyframeLine& l : keyframes_[k].lines) {
          if (l.landmark_id != kept) continue;
          first = std::min(first, static_cast<int>(k));
          last = std::max(last, static_cast<int>(k));
        }
      }
      if (last >= 0) {
        it->second.first_keyframe = first;
        it->second.last_keyframe = last;
      }
    }
  }
  if (kept_merges.size() != closure_merges_.size()) {
    closure_merges_ = kept_merges;
    extents_all_dirty_ = true;
    recompute_extents();
  }
}

Eigen::Vector2d KeyframeBackend::medoid_at_store(
    const std::vector<std::pair<int, int>>& obs) const {
  std::vector<Eigen::Vector2d> lines;
  for (const auto& kl : obs) {
    const Keyframe& kf = keyframes_[static_cast<std::size_t>(kl.first)];
    lines.push_back(augmentation_model(kf.pose, kf.lines[static_cast<std::size_t>(kl.second)].z,
                                       nullptr, nullptr));
  }
  return medoid_line(lines);
}

bool KeyframeBackend::split_for_closure(const BundleResult& after) {
  last_closure_splits_.clear();
  if (!snapshot_ || !config_.closure_split) return false;
  last_closure_splits_ = split_landmarks(after, true);  // (finding nothing, it changes nothing)
  return !last_closure_splits_.empty();
}

std::vector<std::array<std::int64_t, 3>> KeyframeBackend::split_landmarks(
    const BundleResult& solved, bool split) {
  std::vector<std::array<std::int64_t, 3>> out;
  if (solved.outlier_lines.empty()) return out;
  const int K = static_cast<int>(keyframes_.size());
  std::vector<Pose2> poses(static_cast<std::size_t>(K));
  for (int k = 0; k < K; ++k) poses[k] = keyframes_[k].pose;
  for (std::size_t i = 0; i < solved.indices.size(); ++i) {
    if (solved.indices[i] < K) poses[solved.indices[i]] = solved.poses[i];
  }
  auto mean = [&](std::int64_t id) -> Eigen::Vector2d {
    const auto it = solved.landmarks.find(id);
    if (it != solved.landmarks.end()) return normalised_line(it->second);
    return landmarks_.at(id).m;
  };
  std::set<std::pair<int, int>> outlying;
  std::unordered_map<std::int64_t, int> count;
  for (const auto& kl : solved.outlier_lines) {
    if (kl.first < 0 || kl.first >= K) continue;
    const auto& lines = keyframes_[static_cast<std::size_t>(kl.first)].lines;
    if (kl.second < 0 || kl.second >= static_cast<int>(lines.size())) continue;
    const std::int64_t id = lines[static_cast<std::size_t>(kl.second)].landmark_id;
    if (id < 0 || !landmarks_.count(id)) continue;
    outlying.insert(kl);
    ++count[id];
  }
  struct Split {
    std::int64_t id, target;
    std::vector<std::pair<int, int>> run, rest;
    Eigen::Vector2d m_run, m_rest;
  };
  std::vector<Split> found;
  const std::size_t min_run = static_cast<std::size_t>(config_.closure_split_min_run);
  const double half = 0.5 * config_.closure_split_min_offset;
  auto line_at = [&](const std::pair<int, int>& kl) {
    const Keyframe& kf = keyframes_[static_cast<std::size_t>(kl.first)];
    return augmentation_model(poses[kl.first], kf.lines[static_cast<std::size_t>(kl.second)].z,
                              nullptr, nullptr);
  };
  // Most of `obs` within half the split offset of line m (and parallel to it).
  auto one_line = [&](const std::vector<std::pair<int, int>>& obs, const Eigen::Vector2d& m) {
    std::size_t near = 0;
    for (const auto& kl : obs) {
      const Eigen::Vector2d d = line_difference(line_at(kl), m);
      near += std::abs(d(0)) < half && std::abs(d(1)) < config_.closure_split_max_angle ? 1 : 0;
    }
    return near >= 0.8 * obs.size();
  };
  std::vector<std::int64_t> ids;
  for (const auto& kv : count) {
    if (kv.second >= static_cast<int>(min_run)) ids.push_back(kv.first);
  }
  std::sort(ids.begin(), ids.end());
  for (std::int64_t id : ids) {
    std::vector<std::pair<int, int>> obs;
    for (int k = 0; k < K; ++k) {
      const auto& lines = keyframes_[static_cast<std::size_t>(k)].lines;
      for (std::size_t i = 0; i < lines.size(); ++i) {
        if (lines[i].landmark_id == id) obs.emplace_back(k, static_cast<int>(i));
      }
    }
    Split sp;
    sp.id = id;
    sp.target = -1;
    // A re-identification: the observations after a gap of at least loop_min_travel along the
    // path (to the next such gap) that are mostly outlying while the rest are mostly not (the
    // filter's implicit loop closure, unverified, against the verified one).
    std::vector<std::size_t> cuts{0};
    for (std::size_t i = 1; i < obs.size(); ++i) {
      if (keyframes_[static_cast<std::size_t>(obs[i].first)].path_length -
              keyframes_[static_cast<std::size_t>(obs[i - 1].first)].path_length >=
          config_.loop_min_travel)
        cuts.push_back(i);
    }
    cuts.push_back(obs.size());
    for (std::size_t c = 1; c < cuts.size(); ++c) {
      const std::size_t lo = cuts[c - 1], hi = cuts[c];
      std::size_t out_seg = 0;
      for (std::size_t i = lo; i < hi; ++i) out_seg += outlying.count(obs[i]) ? 1 : 0;
      const bool wrong = c > 1 && hi - lo >= min_run && 2 * out_seg > hi - lo;
      for (std::size_t i = lo; i < hi; ++i) (wrong ? sp.run : sp.rest).push_back(obs[i]);
    }
    std::size_t rest_out = 0;
    for (const auto& kl : sp.rest) rest_out += outlying.count(kl) ? 1 : 0;
    const bool at_gap =
        !sp.run.empty() && sp.rest.size() >= min_run && 2 * rest_out < sp.rest.size();
    if (at_gap) {
      std::vector<Eigen::Vector2d> run_lines, rest_lines;
      for (const auto& kl : sp.run) run_lines.push_back(line_at(kl));
      for (const auto& kl : sp.rest) rest_lines.push_back(line_at(kl));
      sp.m_run = medoid_line(run_lines);
      sp.m_rest = medoid_line(rest_lines);
    } else {
      sp.run.clear();
      sp.rest.clear();
      // Two parallel groups: the observations' lines at the solved poses, offset along the
      // landmark's normal, split in two where the within-group spread is least (1-D two-means;
      // lines not parallel to the landmark stay with it).
      const Eigen::Vector2d m = mean(id);
      std::vector<std::pair<double, std::size_t>> offsets;
      for (std::size_t i = 0; i < obs.size(); ++i) {
        const Eigen::Vector2d d = line_difference(line_at(obs[i]), m);
        if (std::abs(d(1)) < config_.closure_split_max_angle) offsets.emplace_back(d(0), i);
      }
      if (offsets.size() < 2 * min_run) continue;
      std::sort(offsets.begin(), offsets.end());
      const std::size_t n = offsets.size();
      std::vector<double> prefix(n + 1, 0.0), prefix2(n + 1, 0.0);
      for (std::size_t i = 0; i < n; ++i) {
        prefix[i + 1] = prefix[i] + offsets[i].first;
        prefix2[i + 1] = prefix2[i] + offsets[i].first * offsets[i].first;
      }
      auto sse = [&](std::size_t lo, std::size_t hi) {
        const double c = static_cast<double>(hi - lo), s1 = prefix[hi] - prefix[lo];
        return prefix2[hi] - prefix2[lo] - s1 * s1 / c;
      };
      std::size_t cut = 0;
      double best = std::numeric_limits<double>::infinity();
      for (std::size_t c = min_run; c + min_run <= n; ++c) {
        const double e = sse(0, c) + sse(c, n);
        if (e < best) {
          best = e;
          cut = c;
        }
      }
      if (cut == 0) continue;
      // The landmark keeps the group with its first observation; the other one is the run.
      std::vector<char> low(obs.size(), 2);  // 1: the lower group, 0: the upper, 2: neither
      for (std::size_t i = 0; i < n; ++i) low[offsets[i].second] = i < cut ? 1 : 0;
      std::size_t first = 0;
      while (first < obs.size() && low[first] == 2) ++first;
      const char kept = low[first];
      std::vector<Eigen::Vector2d> run_lines, rest_lines;
      for (std::size_t i = 0; i < obs.size(); ++i) {
        if (low[i] != 2 && low[i] != kept) {
          sp.run.push_back(obs[i]);
          run_lines.push_back(line_at(obs[i]));
        } else {
          sp.rest.push_back(obs[i]);
          rest_lines.push_back(line_at(obs[i]));
        }
      }
      // A run: the other group's keyframes form one stretch that holds few of the kept group's.
      const int k0 = sp.run.front().first, k1 = sp.run.back().first;
      std::size_t inside = 0;
      for (const auto& kl : sp.rest) inside += kl.first > k0 && kl.first < k1 ? 1 : 0;
      if (sp.run.size() < min_run || sp.rest.size() < min_run || inside > 0.2 * sp.run.size())
        continue;
      sp.m_run = medoid_line(run_lines);
      sp.m_rest = medoid_line(rest_lines);
      // Bimodal: two parallel lines, far apart for their spread.
      const Eigen::Vector2d d = line_difference(sp.m_run, sp.m_rest);
      if (std::abs(d(1)) > config_.closure_split_max_angle ||
          std::abs(d(0)) < config_.closure_split_min_offset) {
        continue;
      }
      if (!one_line(sp.run, sp.m_run) || !one_line(sp.rest, sp.m_rest)) continue;
    }
    // The wall the run saw may be mapped already: the landmark on the run's line whose extent
    // overlaps the run's segments.
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
    for (const auto& kl : sp.run) {
      const KeyframeLine& l =
          keyframes_[static_cast<std::size_t>(kl.first)].lines[static_cast<std::size_t>(kl.second)];
      for (const Eigen::Vector2d& e : {l.end0, l.end1}) {
        const double a = along_line(sp.m_run, transform_point(poses[kl.first], e));
        lo = std::min(lo, a);
        hi = std::max(hi, a);
      }
    }
    double best_d = half;
    for (const auto& kv : landmarks_) {
      if (kv.first == id || kv.second.end0 == kv.second.end1) continue;
      const Eigen::Vector2d e = line_difference(mean(kv.first), sp.m_run);
      if (std::abs(e(1)) > config_.closure_split_max_angle || std::abs(e(0)) >= best_d) continue;
      const double a0 = along_line(sp.m_run, kv.second.end0),
                   a1 = along_line(sp.m_run, kv.second.end1);
      if (std::max(a0, a1) < lo - config_.loop_extent_margin ||
          std::min(a0, a1) > hi + config_.loop_extent_margin) {
        continue;
      }
      best_d = std::abs(e(0));
      sp.target = kv.first;
    }
    found.push_back(std::move(sp));
  }
  if (found.empty() || static_cast<int>(found.size()) > config_.closure_split_max_landmarks)
    return out;  // many landmarks torn at once: the closure is wrong, not a re-identification
  // New ids far above the filter's (which counts up from 0).
  constexpr std::int64_t kSplitIdBase = std::int64_t(1) << 40;
  std::int64_t next = kSplitIdBase;
  for (const auto& kv : landmarks_) next = std::max(next, kv.first + 1);
  for (const auto& kv : alias_) next = std::max({next, kv.first + 1, kv.second + 1});
  for (Split& sp : found) {
    if (sp.target < 0) sp.target = next++;
    out.push_back({sp.id, sp.target, static_cast<std::int64_t>(sp.run.size())});
  }
  if (!split) return out;
  // Relabelled; the poses stay where the solve started (its result is pulled by the wrong
  // association), the pair's means placed again from their observations there.
  for (Split& sp : found) {
    sp.m_run = medoid_at_store(sp.run);
    sp.m_rest = medoid_at_store(sp.rest);
  }
  for (const Split& sp : found) {
    split_pairs_.emplace(std::min(sp.id, sp.target), std::max(sp.id, sp.target));
    for (const auto& kl : sp.run) {
      keyframes_[static_cast<std::size_t>(kl.first)]
          .lines[static_cast<std::size_t>(kl.second)]
          .landmark_id = sp.target;
    }
    Landmark& old = landmarks_[sp.id];
    old.m = sp.m_rest;
    old.first_keyframe = sp.rest.front().first;
    old.last_keyframe = sp.rest.back().first;
    auto it = landmarks_.find(sp.target);
    if (it == landmarks_.end()) {
      Landmark lm;
      lm.m = sp.m_run;
      lm.first_keyframe = sp.run.front().first;
      lm.last_keyframe = sp.run.back().first;
      landmarks_.emplace(sp.target, lm);
    } else {
      it->second.first_keyframe = std::min(it->second.first_keyframe, sp.run.front().first);
      it->second.last_keyframe = std::max(it->second.last_keyframe, sp.run.back().first);
    }
  }
  extents_all_dirty_ = true;  // lines changed landmark
  recompute_extents();
  return out;
}

BackendCorrection KeyframeBackend::propose_closure(
    int keyframe, const Pose2& pose,
    const std::vector<std::pair<int, std::int64_t>>& associations) {
  const int K = static_cast<int>(keyframes_.size());
  if (snapshot_)
    throw std::invalid_argument("propose_closure: a loop closure is already being checked");
  if (keyframe < 0 || keyframe >= K) {
    throw std::invalid_argument("propose_closure: keyframe " + std::to_string(keyframe) +
                                " does not exist (" + std::to_string(K) + " keyframes)");
  }
  if (!pose.allFinite()) throw std::invalid_argument("propose_closure: pose is not finite");
  if (associations.empty()) throw std::invalid_argument("propose_closure: no associations");
  const Keyframe& kf = keyframes_[static_cast<std::size_t>(keyframe)];
  BundleResult r;
  r.num_keyframes = K;
  LoopClosure& loop = r.loop;
  for (const auto& a : associations) {
    if (a.first < 0 || a.first >= static_cast<int>(kf.lines.size())) {
      throw std::invalid_argument("propose_closure: keyframe " + std::to_string(keyframe) +
                                  " has no line " + std::to_string(a.first));
    }
    const auto it = landmarks_.find(resolve(a.second));
    if (it == landmarks_.end()) {
      throw std::invalid_argument("propose_closure: no landmark " + std::to_string(a.second));
    }
    // The anchor: the newest keyframe before this one that saw an associated landmark (as the
    // detector takes it).
    const int last =
        it->second.last_keyframe < keyframe ? it->second.last_keyframe : it->second.first_keyframe;
    loop.anchor_keyframe = std::max(loop.anchor_keyframe, std::min(last, keyframe - 1));
  }
  if (loop.anchor_keyframe < 0)
    throw std::invalid_argument("propose_closure: no keyframe before the closure");
  loop.accepted = loop.proposed = true;
  loop.keyframe = keyframe;
  loop.pose = pose;
  loop.correction = compose(pose, inverse(kf.pose));
  loop.num_lines = static_cast<int>(associations.size());
  loop.confirmations = 1;
  loop.associations = associations;
  return apply(r);
}

void KeyframeBackend::correct_filter(EkfSlam* ekf, const BackendCorrection& c) {
  if (!c.applied || keyframes_.empty()) return;
  Keyframe& newest = keyframes_.back();
  const Pose2 filter_now = ekf->state().head<3>();
  const Pose2 corrected = compose(newest.pose, between(newest.filter_pose, filter_now));
  const Pose2 delta = compose(corrected, inverse(filter_now));
  const int km = c.marginal.keyframes.empty() ? -1 : c.marginal.keyframes.front();
  const bool marginals = km >= 0 && km < static_cast<int>(keyframes_.size());
  const int lm_row = 3 * static_cast<int>(c.marginal.keyframes.size());  // the landmarks' first
  std::vector<EkfSlam::FeatureCorrection> corrections;
  corrections.reserve(landmarks_.size());
  auto correct = [&](std::int64_t id) {
    const auto it = landmarks_.find(resolve(id));
    if (it == landmarks_.end() || it->second.end0 == it->second.end1) return;
    corrections.push_back(
        EkfSlam::FeatureCorrection{it->first, it->second.m, it->second.end0, it->second.end1});
  };
  for (const auto& f : ekf->features()) correct(f.id);
  // Outside the filter's window, in the back end's map.
  for (const auto& d : ekf->dormant()) correct(d.first);
  ekf->apply_correction(delta, c.merges, corrections);
  // The filter's frame is the back end's again: scans after this are recorded relative to the
  // corrected pose.
  for (Keyframe& kf : keyframes_) kf.filter_pose = compose(delta, kf.filter_pose);
  if (!marginals) return;
  // The pose now = keyframe km (+) the motion since it, its covariance from the keyframe's
  // marginal and the odometry's since (the filter's relative motion is better than odometry: this
  // errs on the safe side).
  Pose2 rel = Pose2::Zero();
  Eigen::Matrix3d rel_cov = Eigen::Matrix3d::Zero(), J_a, J_b;
  for (std::size_t k = static_cast<std::size_t>(km) + 1; k < keyframes_.size(); ++k) {
    rel = motion_model(rel, keyframes_[k].odometry, &J_a, &J_b);
    rel_cov =
        J_a * rel_cov * J_a.transpose() + J_b * keyframes_[k].odometry_covariance * J_b.transpose();
  }
  rel = motion_model(rel, since_, &J_a, &J_b);
  rel_cov = J_a * rel_cov * J_a.transpose() + J_b * since_cov_ * J_b.transpose();
  motion_model(keyframes_[static_cast<std::size_t>(km)].pose, rel, &J_a, &J_b);
  // The filter's features among the marginal's landmarks (in the representation the filter keeps).
  std::unordered_map<std::int64_t, int> feature_of;
  const std::vector<EkfSlam::Feature>& features = ekf->features();
  for (std::size_t j = 0; j < features.size(); ++j)
    feature_of.emplace(resolve(features[j].id), static_cast<int>(j));
  std::vector<int> rows = {0, 1, 2}, feature_indices;
  std::vector<double> sign = {1.0, 1.0, 1.0};
  for (std::size_t i = 0; i < c.marginal.landmark_ids.size(); ++i) {
    const auto it = feature_of.find(c.marginal.landmark_ids[i]);
    if (it == feature_of.end()) continue;
    const double alpha = ekf->state()(3 + 2 * it->second + 1);
    const bool flipped = std::abs(wrap_angle(alpha - c.marginal.means[i](1))) > 0.5 * kPi;
    feature_indices.push_back(it->second);
    feature_of.erase(it);  // one feature per landmark
    rows.push_back(lm_row + 2 * static_cast<int>(i));
    rows.push_back(lm_row + 1 + 2 * static_cast<int>(i));
    sign.push_back(flipped ? -1.0 : 1.0);  // (rho, alpha) -> (-rho, alpha + pi)
    sign.push_back(1.0);
  }
  const int n = static_cast<int>(rows.size());
  Eigen::MatrixXd C(n, n);
  for (int a = 0; a < n; ++a) {
    for (int b = 0; b < n; ++b)
      C(a, b) = sign[a] * sign[b] * c.marginal.covariance(rows[a], rows[b]);
  }
  C.topLeftCorner<3, 3>() =
      J_a * C.topLeftCorner<3, 3>() * J_a.transpose() + J_b * rel_cov * J_b.transpose();
  if (n > 3) {
    C.topRightCorner(3, n - 3) = J_a * C.topRightCorner(3, n - 3);
    C.bottomLeftCorner(n - 3, 3) = C.topRightCorner(3, n - 3).transpose();
  }
  try {
    ekf->replace_covariance(feature_indices, C);
    ++counters_.marginal_feedbacks;
  } catch (const std::invalid_argument&) {
    ++counters_.marginals_failed;  // not positive definite: the filter keeps its own
  }
}

Eigen::MatrixXd KeyframeBackend::trajectory() const {
  Eigen::MatrixXd t(static_cast<Eigen::Index>(scans_.size()), 4);
  for (std::size_t i = 0; i < scans_.size(); ++i) {
    const ScanRecord& s = scans_[i];
    const Pose2 p = compose(keyframes_[static_cast<std::size_t>(s.keyframe)].pose, s.relative);
    t.row(static_cast<Eigen::Index>(i)) << s.stamp, p(0), p(1), p(2);
  }
  return t;
}

std::size_t KeyframeBackend::scan_bytes() const {
  std::size_t b = 0;
  for (const Keyframe& kf : keyframes_) b += kf.scan ? kf.scan->bytes() : 0;
  return b;
}

}  // namespace slam_core

namespace slam_core {

void KeyframeBackend::start_session() {
  session_break_ = started_;
  since_.setZero();
  since_cov_.setZero();
  since_distance_ = 0.0;
}

}  // namespace slam_core
