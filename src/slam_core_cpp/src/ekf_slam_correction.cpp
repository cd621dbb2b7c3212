// EKF: continuing from a back end's solution (see EkfSlam::apply_correction).
#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <unordered_map>

#include "slam_core/ekf_slam.hpp"

namespace slam_core {
namespace {

/// Line m (map frame) moved rigidly by delta: alpha' = alpha + delta_theta, rho' = rho + t .
/// n(alpha'); rho' may come out negative (the caller normalises, flipping the covariance with it).
Eigen::Vector2d move_line(const Pose2& delta, const Eigen::Vector2d& m) {
  const double alpha = wrap_angle(m(1) + delta(2));
  return Eigen::Vector2d(m(0) + delta(0) * std::cos(alpha) + delta(1) * std::sin(alpha), alpha);
}

/// m in the representation nearest `like` ((rho, alpha) or (-rho, alpha + pi)), so that P stays
/// valid.
Eigen::Vector2d same_representation(const Eigen::Vector2d& m, const Eigen::Vector2d& like) {
  if (std::abs(wrap_angle(m(1) - like(1))) <= 0.5 * kPi) return m;
  return opposite_normal(m);
}

}  // namespace

void EkfSlam::apply_correction(const Pose2& delta,
                               const std::vector<std::pair<std::int64_t, std::int64_t>>& merges,
                               const std::vector<FeatureCorrection>& corrections) {
  require_not_pending("apply_correction");
  if (!delta.allFinite()) throw std::invalid_argument("apply_correction: delta must be finite");
  for (const auto& c : corrections) {
    if (!c.m.allFinite() || !c.end0.allFinite() || !c.end1.allFinite()) {
      throw std::invalid_argument("apply_correction: feature " + std::to_string(c.id) +
                                  " is not finite");
    }
  }
  for (const auto& mg : merges) {
    const int removed = index_of(mg.first);
    const auto removed_dormant = dormant_.find(mg.first);
    const int kept = index_of(mg.second);
    const auto kept_dormant = dormant_.find(mg.second);
    if (removed >= 0) {
      if (kept >= 0) {
        features_[kept].hits += features_[removed].hits;
        features_[kept].seen_path =
            std::max(features_[kept].seen_path, features_[removed].seen_path);
        remove_features({removed});
        continue;
      }
      // The kept landmark waits outside the window: the active feature (in view) carries its id on.
      if (kept_dormant != dormant_.end()) {
        features_[removed].hits += kept_dormant->second.hits;
        features_[removed].seen_path =
            std::max(features_[removed].seen_path, kept_dormant->second.seen_path);
        unindex_dormant(mg.second, kept_dormant->second);
        dormant_.erase(kept_dormant);
      }
      features_[removed].id = mg.second;
    } else if (removed_dormant != dormant_.end()) {
      Dormant d = removed_dormant->second;
      unindex_dormant(mg.first, d);
      dormant_.erase(removed_dormant);
      if (kept >= 0) {
        features_[kept].hits += d.hits;
        features_[kept].seen_path = std::max(features_[kept].seen_path, d.seen_path);
      } else if (kept_dormant != dormant_.end()) {
        kept_dormant->second.hits += d.hits;
        kept_dormant->second.seen_path = std::max(kept_dormant->second.seen_path, d.seen_path);
      } else {
        Dormant& renamed = dormant_[mg.second] = d;
        if (cell_size_ > 0.0) index_dormant(mg.second, &renamed);
      }
    }
  }
  // Pose and P: x_r <- delta (+) x_r is a rotation of (x, y) by delta_theta plus a shift.
  const double c = std::cos(delta(2)), s = std::sin(delta(2));
  Eigen::Matrix3d J = Eigen::Matrix3d::Identity();
  J.topLeftCorner<2, 2>() << c, -s, s, c;
  x_.head<3>() = compose(delta, Pose2(x_.head<3>()));
  const int nm = n_state() - 3;
  const Eigen::Matrix3d P_rr = J * P_.topLeftCorner<3, 3>() * J.transpose();
  P_.topLeftCorner<3, 3>() = 0.5 * (P_rr + P_rr.transpose());
  if (nm > 0) {
    const Eigen::MatrixXd P_rm = J * P_.topRightCorner(3, nm);
    P_.topRightCorner(3, nm) = P_rm;
    P_.bottomLeftCorner(nm, 3) = P_rm.transpose();
  }
  std::unordered_map<std::int64_t, const FeatureCorrection*> by_id;
  for (const auto& fc : corrections) by_id[fc.id] = &fc;
  for (int j = 0; j < num_features(); ++j) {
    const int r = 3 + 2 * j;
    Feature& f = features_[j];
    const auto it = by_id.find(f.id);
    if (it != by_id.end()) {
      // The filter's extent (grown at every scan, the back end's only at keyframes) moves with the
      // line: its endpoints projected on the corrected line, grown to cover the back end's extent.
      const Eigen::Vector2d old_m = x_.segment<2>(r);
      Eigen::Vector2d e0 = transform_point(delta, f.end0), e1 = transform_point(delta, f.end1);
      x_.segment<2>(r) = same_representation(it->second->m, old_m);
      const Eigen::Vector2d m = x_.segment<2>(r);
      grow_extent(&e0, &e1, m, it->second->end0, it->second->end1);
      f.end0 = e0;
      f.end1 = e1;
    } else {
      x_.segment<2>(r) = move_line(delta, x_.segment<2>(r));
      f.end0 = transform_point(delta, f.end0);
      f.end1 = transform_point(delta, f.end1);
    }
    f.facing = J.topLeftCorner<2, 2>() * f.facing;
    normalise_feature(j);
  }
  for (auto& kv : dormant_) {
    Dormant& d = kv.second;
    const auto it = by_id.find(kv.first);
    Eigen::Vector2d e0 = transform_point(delta, d.end0), e1 = transform_point(delta, d.end1);
    const Eigen::Vector2d old_m = d.m;
    d.m = it != by_id.end() ? same_representation(it->second->m, old_m) : move_line(delta, d.m);
    if (it != by_id.end()) grow_extent(&e0, &e1, d.m, it->second->end0, it->second->end1);
    if (d.m(0) < 0.0) {
      d.m << -d.m(0), wrap_angle(d.m(1) + kPi);
      d.C(0, 1) = d.C(1, 0) = -d.C(0, 1);
    }
    d.end0 = e0;
    d.end1 = e1;
    d.facing = J.topLeftCorner<2, 2>() * d.facing;
  }
  rebuild_dormant_index();
  for (Tentative& t : tentative_) {
    t.m = move_line(delta, t.m);
    if (make_rho_non_negative(&t.m)) t.C(0, 1) = t.C(1, 0) = -t.C(0, 1);
    t.end0 = transform_point(delta, t.end0);
    t.end1 = transform_point(delta, t.end1);
    t.facing = J.topLeftCorner<2, 2>() * t.facing;
  }
}

}  // namespace slam_core

namespace slam_core {

void EkfSlam::replace_covariance(const std::vector<int>& features, const Eigen::MatrixXd& C) {
  require_not_pending("replace_covariance");
  const int n = 3 + 2 * static_cast<int>(features.size());
  if (C.rows() != n || C.cols() != n) {
    throw std::invalid_argument("replace_covariance: C must be " + std::to_string(n) + " square");
  }
  const int N = n_state();
  std::vector<char> covered(static_cast<std::size_t>(N), 0);
  std::vector<int> rows = {0, 1, 2};
  for (int j : features) {
    if (j < 0 || j >= num_features() || covered[static_cast<std::size_t>(3 + 2 * j)]) {
      throw std::invalid_argument("replace_covariance: feature index " + std::to_string(j) +
                                  " is out of range or repeated");
    }
    rows.push_back(3 + 2 * j);
    rows.push_back(4 + 2 * j);
    covered[static_cast<std::size_t>(3 + 2 * j)] = 1;
  }
  const Eigen::LLT<Eigen::MatrixXd> llt(C);
  if (!C.allFinite() ||
      (C - C.transpose()).cwiseAbs().maxCoeff() > 1e-9 * (1.0 + C.cwiseAbs().maxCoeff()) ||
      llt.info() != Eigen::Success) {
    throw std::invalid_argument("replace_covariance: C must be symmetric positive definite");
  }
  for (int r : rows) covered[static_cast<std::size_t>(r)] = 1;
  for (int r : rows) {
    for (int k = 0; k < N; ++k) {
      if (!covered[static_cast<std::size_t>(k)]) P_(r, k) = P_(k, r) = 0.0;
    }
  }
  for (int a = 0; a < n; ++a) {
    for (int b = 0; b < n; ++b) P_(rows[a], rows[b]) = 0.5 * (C(a, b) + C(b, a));
  }
}

void EkfSlam::set_pose(const Pose2& pose, const Eigen::Matrix3d& pose_covariance) {
  require_not_pending("set_pose");
  if (!pose.allFinite() || std::abs(pose(0)) > 1e8 || std::abs(pose(1)) > 1e8) {
    throw std::invalid_argument("set_pose: pose must be finite, |x|, |y| <= 1e8 m");
  }
  const Eigen::LLT<Eigen::Matrix3d> llt(pose_covariance);
  if (!pose_covariance.allFinite() ||
      (pose_covariance - pose_covariance.transpose()).cwiseAbs().maxCoeff() > 1e-12 ||
      llt.info() != Eigen::Success) {
    throw std::invalid_argument("set_pose: covariance must be symmetric positive definite");
  }
  x_.head<2>() = pose.head<2>();
  x_(2) = wrap_angle(pose(2));
  P_.topLeftCorner<3, 3>() = pose_covariance;
  const Eigen::Index n = P_.rows() - 3;
  P_.topRightCorner(3, n).setZero();
  P_.bottomLeftCorner(n, 3).setZero();
}

void EkfSlam::check_map_prefix(const EkfSnapshot& map, const char* what, bool exact) const {
  const std::size_t m = map.feature_ids.size();
  const Eigen::Index M = 3 + 2 * static_cast<Eigen::Index>(m);
  const bool sizes = exact ? features_.size() == m : features_.size() >= m;
  if (!sizes || map.state.size() != M || map.covariance.rows() != M || map.covariance.cols() != M ||
      map.feature_extents.rows() != static_cast<Eigen::Index>(m) || map.feature_hits.size() != m ||
      map.feature_misses.size() != m) {
    throw std::invalid_argument(std::string(what) + ": the filter has " +
                                std::to_string(features_.size()) + " features, " +
                                (exact ? "the map " : "fewer than the map's ") + std::to_string(m));
  }
  for (std::size_t j = 0; j < m; ++j) {
    if (features_[j].id != map.feature_ids[j]) {
      throw std::invalid_argument(std::string(what) + ": feature " + std::to_string(j) + " is " +
                                  std::to_string(features_[j].id) + ", the map's " +
                                  std::to_string(map.feature_ids[j]));
    }
  }
}

void EkfSlam::copy_map_prefix(const EkfSnapshot& map) {
  const std::size_t m = map.feature_ids.size();
  const Eigen::Index n = 2 * static_cast<Eigen::Index>(m), M = 3 + n;
  const Eigen::Index extra = x_.size() - M;  // features after the map's (short-term)
  x_.segment(3, n) = map.state.tail(n);
  P_.block(3, 3, n, n) = map.covariance.bottomRightCorner(n, n);
  P_.block(0, 3, 3, n).setZero();
  P_.block(3, 0, n, 3).setZero();
  P_.block(3, M, n, extra).setZero();
  P_.block(M, 3, extra, n).setZero();
  for (std::size_t j = 0; j < m; ++j) {
    Feature& f = features_[j];
    const Eigen::Index r = static_cast<Eigen::Index>(j);
    f.end0 << map.feature_extents(r, 0), map.feature_extents(r, 1);
    f.end1 << map.feature_extents(r, 2), map.feature_extents(r, 3);
    f.hits = map.feature_hits[j];
    f.misses = map.feature_misses[j];
    if (map.feature_facings.rows() == static_cast<Eigen::Index>(m) &&
        map.feature_facings.cols() == 2)
      f.facing = map.feature_facings.row(r).transpose();
  }
}

void EkfSlam::restore_map(const EkfSnapshot& map) {
  require_not_pending("restore_map");
  check_map_prefix(map, "restore_map", true);
  copy_map_prefix(map);
  tentative_.clear();
}

void EkfSlam::restore_map_keep_short_term(const EkfSnapshot& map,
                                          const std::vector<std::int64_t>& drop_ids) {
  require_not_pending("restore_map_keep_short_term");
  check_map_prefix(map, "restore_map_keep_short_term", false);
  std::vector<int> drop;
  for (std::size_t j = map.feature_ids.size(); j < features_.size(); ++j) {
    if (std::find(drop_ids.begin(), drop_ids.end(), features_[j].id) != drop_ids.end())
      drop.push_back(static_cast<int>(j));
  }
  remove_features(drop);
  copy_map_prefix(map);
}

}  // namespace slam_core
