// EKF: the active window (see EkfConfig::window_radius). Features far from the robot leave the
// state for a dormant store (their 2x2 marginal, mean and extent; the cross-covariance with the
// pose and the other features is dropped) and re-enter with the same id when the robot comes back
// within the radius. The dormant store is indexed by a hash grid of cells of the radius' size, so a
// scan's window costs what the robot sees, not the map's size.
//
// Re-entry: mean and extent as stored (moved with every back-end correction since), covariance the
// stored marginal times window_reentry_inflation, zero cross-covariance with the pose and the
// active features — the approximation of submap-based EKF SLAM (a local map joined to a global one
// without the correlations). Without the cross terms the innovation covariance H P H^T + R
// overstates the pose-vs-landmark uncertainty when they were positively correlated (conservative
// gating), but the update takes the landmark as independent information about the pose; the
// inflation (2: the covariance-intersection weight 1/2 on the landmark's side) bounds that double
// counting.
//
// Leaving again: the inflation is not compounded over trips. With k = window_reentry_inflation, a
// feature re-entered with the stored marginal C as k C; its marginal M when it leaves again is, in
// information form, (k C)^-1 plus what the visit's observations added. The stored marginal becomes
// (M^-1 + (1 - 1/k) C^-1)^-1: the information the inflation took away is given back, so a visit
// without observations stores C again (not k C, k^2 C, ...) and one with observations stores less
// than C. The stored marginal never grows over repeated trips (an EKF update only shrinks M).
//
// Ambiguous re-entry (window_reentry_check): after a long trip the pose's uncertainty along a
// wall's normal can exceed half a corridor's width; the re-entering feature's gate then also holds
// the wall beside it, and nearest neighbour takes whichever innovation is smaller, which after
// drift is often the wrong wall. Such a feature stays dormant while its gate's half-width along its
// normal reaches half the offset to the nearest distinct parallel landmark (the two gates would
// touch): the filter maps the wall afresh and the back end's verified loop closure (scan match,
// merge) joins the two. Parallel landmarks within window_reentry_min_separation are the same wall
// (split or doubled), not a distractor, so ordinary clutter and a wall's segments never block
// re-entry. With window_reentry_growth the gate's width also grows with the distance travelled
// since the feature was last matched (a visit of the window without a match does not reset it; the
// window drops the cross-covariance, and P_rr after a long trip understates the drift relative to a
// landmark left long ago: on the campus route the filter re-identified a corridor wall with the
// wall across it after 2 m of drift at sigma ~0.4 m).
#include <Eigen/LU>
#include <algorithm>
#include <cmath>

#include "slam_core/ekf_slam.hpp"

namespace slam_core {
namespace {

constexpr double kWindowHysteresis = 1.25;  // leave beyond this times the radius, re-enter inside

/// Distance [m] from point p to segment (a, b).
double segment_distance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                        const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double t = len2 > 0.0 ? std::min(1.0, std::max(0.0, (p - a).dot(ab) / len2)) : 0.0;
  return (a + t * ab - p).norm();
}

std::int64_t cell_key(std::int64_t ix, std::int64_t iy) { return (ix << 32) ^ (iy & 0xffffffffLL); }

}  // namespace

double EkfSlam::window_radius(const ViewCone* view) const {
  if (config_.window_radius <= 0.0) return 0.0;
  if (view) return std::max(config_.window_radius, view->max_range);
  // A scan without its view (lines refused) keeps the last radius: no feature in sensor range
  // leaves.
  return cell_size_ > 0.0 ? cell_size_ : config_.window_radius;
}

std::vector<std::int64_t> EkfSlam::index_cells(const Eigen::Vector2d& a,
                                               const Eigen::Vector2d& b) const {
  // Cells along the segment, sampled at half a cell (a point within the radius of the robot is then
  // in one of the 3 x 3 cells around it).
  const double length = (b - a).norm();
  const int steps = static_cast<int>(std::min(1e5, std::ceil(2.0 * length / cell_size_))) + 1;
  std::vector<std::int64_t> keys;
  for (int k = 0; k <= steps; ++k) {
    const Eigen::Vector2d p = a + (b - a) * (static_cast<double>(k) / steps);
    keys.push_back(cell_key(static_cast<std::int64_t>(std::floor(p(0) / cell_size_)),
                            static_cast<std::int64_t>(std::floor(p(1) / cell_size_))));
  }
  std::sort(keys.begin(), keys.end());
  keys.erase(std::unique(keys.begin(), keys.end()), keys.end());
  return keys;
}

void EkfSlam::index_dormant(std::int64_t id, Dormant* d) {
  d->cells = index_cells(d->end0, d->end1);
  for (std::int64_t key : d->cells) dormant_cells_[key].push_back(id);
}

void EkfSlam::unindex_dormant(std::int64_t id, const Dormant& d) {
  for (std::int64_t key : d.cells) {
    auto it = dormant_cells_.find(key);
    if (it == dormant_cells_.end()) continue;
    std::vector<std::int64_t>& ids = it->second;
    ids.erase(std::remove(ids.begin(), ids.end(), id), ids.end());
    if (ids.empty()) dormant_cells_.erase(it);
  }
}

void EkfSlam::rebuild_dormant_index() {
  dormant_cells_.clear();
  if (cell_size_ <= 0.0) return;
  for (auto& kv : dormant_) index_dormant(kv.first, &kv.second);
}

void EkfSlam::update_window(const ViewCone* view, int* num_deactivated, int* num_reactivated) {
  const double radius = window_radius(view);
  if (radius <= 0.0) return;
  if (radius != cell_size_) {  // the first window, or a sensor of another range
    cell_size_ = radius;
    rebuild_dormant_index();
  }
  const Eigen::Vector2d p = x_.head<2>();
  std::vector<int> leaving;
  for (int j = 0; j < num_features(); ++j) {
    const Feature& f = features_[j];
    if (scan_count_ - f.last_seen <= config_.window_keep_scans) continue;
    if (segment_distance(p, f.end0, f.end1) > kWindowHysteresis * radius) leaving.push_back(j);
  }
  std::vector<std::int64_t> entering, near;
  const std::int64_t cx = static_cast<std::int64_t>(std::floor(p(0) / cell_size_));
  const std::int64_t cy = static_cast<std::int64_t>(std::floor(p(1) / cell_size_));
  for (std::int64_t dx = -1; dx <= 1; ++dx) {
    for (std::int64_t dy = -1; dy <= 1; ++dy) {
      const auto it = dormant_cells_.find(cell_key(cx + dx, cy + dy));
      if (it == dormant_cells_.end()) continue;
      for (std::int64_t id : it->second) {
        const Dormant& d = dormant_.at(id);
        near.push_back(id);
        if (segment_distance(p, d.end0, d.end1) <= radius) entering.push_back(id);
      }
    }
  }
  std::sort(entering.begin(), entering.end());  // deterministic state order
  entering.erase(std::unique(entering.begin(), entering.end()), entering.end());
  if (config_.window_reentry_check && !entering.empty()) {
    std::sort(near.begin(), near.end());
    near.erase(std::unique(near.begin(), near.end()), near.end());
    const Eigen::Matrix3d P_rr = P_.topLeftCorner<3, 3>();
    std::vector<std::int64_t> unambiguous;
    for (std::int64_t id : entering) {
      if (!reentry_ambiguous(id, dormant_.at(id), P_rr, near)) unambiguous.push_back(id);
    }
    num_reentries_held_ += static_cast<std::int64_t>(entering.size() - unambiguous.size());
    entering.swap(unambiguous);
  }
  deactivate(leaving);
  reactivate(entering);
  *num_deactivated = static_cast<int>(leaving.size());
  *num_reactivated = static_cast<int>(entering.size());
}

bool EkfSlam::reentry_ambiguous(std::int64_t id, const Dormant& d, const Eigen::Matrix3d& P_rr,
                                const std::vector<std::int64_t>& near) const {
  // The gate's half-width along the feature's normal: the chi^2 ellipse of the predicted (rho,
  // alpha) projected on rho, with the pose covariance and the marginal it would re-enter with.
  Eigen::Matrix<double, 2, 3> J_xr;
  Eigen::Matrix2d J_m;
  measurement_model(x_.head<3>(), d.m, &J_xr, &J_m);
  const Eigen::Matrix2d C = config_.window_reentry_inflation * 0.5 * (d.C + d.C.transpose());
  const double drift = config_.window_reentry_growth * std::max(0.0, path_length_ - d.seen_path);
  const double var_rho = (J_xr.row(0) * P_rr * J_xr.row(0).transpose())(0, 0) +
                         (J_m.row(0) * C * J_m.row(0).transpose())(0, 0) + drift * drift;
  const double half_width = std::sqrt(gate_ * std::max(0.0, var_rho));
  // Along its direction the pose's uncertainty widens the extent check of the match.
  const Eigen::Vector2d n(std::cos(d.m(1)), std::sin(d.m(1)));
  const Eigen::Vector2d t(-n(1), n(0));
  const double var_t = t.dot(P_rr.topLeftCorner<2, 2>() * t);
  const double margin = config_.extent_margin + std::sqrt(gate_ * std::max(0.0, var_t));
  const double a0 = std::min(t.dot(d.end0), t.dot(d.end1)) - margin;
  const double a1 = std::max(t.dot(d.end0), t.dot(d.end1)) + margin;
  // A landmark whose wall is parallel (within kParallel), overlaps along it and lies beyond
  // min_separation is a distinct wall the nearest neighbour could take for this one.
  constexpr double kParallel = 0.1;  // [rad]
  auto distractor = [&](const Eigen::Vector2d& m, const Eigen::Vector2d& e0,
                        const Eigen::Vector2d& e1) {
    if (std::abs(std::sin(m(1) - d.m(1))) > std::sin(kParallel)) return false;
    const double b0 = std::min(t.dot(e0), t.dot(e1)), b1 = std::max(t.dot(e0), t.dot(e1));
    if (b1 < a0 || b0 > a1) return false;
    const double offset = std::abs(n.dot(0.5 * (e0 + e1)) - d.m(0));
    return offset > config_.window_reentry_min_separation && offset <= 2.0 * half_width;
  };
  for (int j = 0; j < num_features(); ++j) {
    const Feature& f = features_[j];
    if (distractor(x_.segment<2>(3 + 2 * j), f.end0, f.end1)) return true;
  }
  for (std::int64_t other : near) {
    if (other == id) continue;
    const Dormant& o = dormant_.at(other);
    if (distractor(o.m, o.end0, o.end1)) return true;
  }
  return false;
}

void EkfSlam::deactivate(const std::vector<int>& indices) {
  for (int j : indices) {
    const Feature& f = features_[j];
    const int r = 3 + 2 * j;
    Dormant d;
    d.m = x_.segment<2>(r);
    const Eigen::Matrix2d M = 0.5 * (P_.block<2, 2>(r, r) + P_.block<2, 2>(r, r).transpose());
    d.C = M;
    if (!f.reentry_information.isZero(0.0)) {
      const Eigen::Matrix2d info = M.inverse() + f.reentry_information;
      const Eigen::Matrix2d C = info.inverse();
      if (C.allFinite() && C(0, 0) > 0.0 && C.determinant() > 0.0) d.C = 0.5 * (C + C.transpose());
    }
    d.end0 = f.end0;
    d.end1 = f.end1;
    d.hits = f.hits;
    d.seen_path = f.seen_path;
    d.facing = f.facing;
    Dormant& stored = dormant_[f.id] = d;
    if (cell_size_ > 0.0) index_dormant(f.id, &stored);
  }
  remove_features(indices);
}

void EkfSlam::reactivate(const std::vector<std::int64_t>& ids) {
  if (ids.empty()) return;
  const int N0 = n_state();
  const int N1 = N0 + 2 * static_cast<int>(ids.size());
  x_.conservativeResize(N1);
  P_.conservativeResize(N1, N1);
  P_.rightCols(N1 - N0).setZero();
  P_.bottomRows(N1 - N0).setZero();
  for (std::size_t a = 0; a < ids.size(); ++a) {
    const auto it = dormant_.find(ids[a]);
    const Dormant& d = it->second;
    const int r = N0 + 2 * static_cast<int>(a);
    x_.segment<2>(r) = d.m;
    const Eigen::Matrix2d C = 0.5 * (d.C + d.C.transpose());
    P_.block<2, 2>(r, r) = config_.window_reentry_inflation * C;
    Feature f;
    const Eigen::Matrix2d C_inv = C.inverse();
    if (config_.window_reentry_inflation > 1.0 && C_inv.allFinite()) {
      f.reentry_information = (1.0 - 1.0 / config_.window_reentry_inflation) * C_inv;
    }
    f.id = ids[a];
    f.end0 = d.end0;
    f.end1 = d.end1;
    f.hits = d.hits;
    f.misses = 0;
    f.last_seen = scan_count_;
    f.facing = d.facing;
    f.seen_path = d.seen_path;  // an entry is not a match: the travel since the last one goes on
    features_.push_back(f);
    unindex_dormant(ids[a], d);
    dormant_.erase(it);
  }
}

}  // namespace slam_core
