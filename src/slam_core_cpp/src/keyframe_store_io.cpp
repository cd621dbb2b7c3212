// The keyframe store as flat arrays and back (KeyframeBackend::export_state / import_state, for
// saved maps).
#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <map>
#include <stdexcept>
#include <string>

#include "slam_core/keyframe_backend.hpp"

namespace slam_core {
namespace {

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("import_state: " + what);
}

template <typename M>
void require_shape(const M& m, Eigen::Index rows, Eigen::Index cols, const char* name) {
  require(m.rows() == rows && m.cols() == cols,
          std::string(name) + " must be (" + std::to_string(rows) + ", " + std::to_string(cols) +
              "), is (" + std::to_string(m.rows()) + ", " + std::to_string(m.cols()) + ")");
}

template <typename M>
void require_finite(const M& m, const char* name) {
  require(m.allFinite(), std::string(name) + " is not finite");
}

/// A real array: its shape, and finite.
template <typename M>
void require_real(const M& m, Eigen::Index rows, Eigen::Index cols, const char* name) {
  require_shape(m, rows, cols, name);
  require_finite(m, name);
}

}  // namespace

BackendState KeyframeBackend::export_state() const {
  if (snapshot_)
    throw std::logic_error("export_state: a loop closure is being checked; finish it first");
  BackendState s;
  const Eigen::Index K = static_cast<Eigen::Index>(keyframes_.size());
  Eigen::Index L = 0, R = 0;
  for (const Keyframe& kf : keyframes_) {
    L += static_cast<Eigen::Index>(kf.lines.size());
    R += kf.scan ? static_cast<Eigen::Index>(kf.scan->ranges_mm.size()) : 0;
  }
  s.kf_stamp.resize(K);
  s.kf_pose.resize(K, 3);
  s.kf_filter_pose.resize(K, 3);
  s.kf_odometry.resize(K, 3);
  s.kf_odometry_covariance.resize(K, 9);
  s.kf_path_length.resize(K);
  s.kf_num_lines.resize(K);
  s.kf_num_ranges.resize(K);
  s.kf_scan_geometry.resize(K, 4);
  s.kf_scan_mount.resize(K, 4);
  s.line_landmark.resize(L);
  s.line_z.resize(L, 2);
  s.line_R.resize(L, 4);
  s.line_ends.resize(L, 4);
  s.line_loop.resize(L);
  s.scan_ranges_mm.resize(R);
  Eigen::Index li = 0, ri = 0;
  for (Eigen::Index k = 0; k < K; ++k) {
    const Keyframe& kf = keyframes_[static_cast<std::size_t>(k)];
    s.kf_stamp(k) = kf.stamp;
    s.kf_pose.row(k) = kf.pose.transpose();
    s.kf_filter_pose.row(k) = kf.filter_pose.transpose();
    s.kf_odometry.row(k) = kf.odometry.transpose();
    for (int i = 0; i < 9; ++i)
      s.kf_odometry_covariance(k, i) = kf.odometry_covariance(i / 3, i % 3);
    s.kf_path_length(k) = kf.path_length;
    s.kf_num_lines(k) = static_cast<std::int64_t>(kf.lines.size());
    for (const KeyframeLine& l : kf.lines) {
      s.line_landmark(li) = l.landmark_id;
      s.line_z.row(li) = l.z.transpose();
      s.line_R.row(li) << l.R(0, 0), l.R(0, 1), l.R(1, 0), l.R(1, 1);
      s.line_ends.row(li) << l.end0(0), l.end0(1), l.end1(0), l.end1(1);
      s.line_loop(li) = l.loop ? 1 : 0;
      ++li;
    }
    if (kf.scan) {
      const CompactScan& sc = *kf.scan;
      s.kf_num_ranges(k) = static_cast<std::int64_t>(sc.ranges_mm.size());
      s.kf_scan_geometry.row(k) << sc.geometry.angle_min, sc.geometry.angle_increment,
          sc.geometry.range_min, sc.geometry.range_max;
      s.kf_scan_mount.row(k) << sc.mount.x, sc.mount.y, sc.mount.theta,
          sc.mount.upside_down ? 1.0 : 0.0;
      for (std::uint16_t r : sc.ranges_mm) s.scan_ranges_mm(ri++) = r;
    } else {
      s.kf_num_ranges(k) = -1;
      s.kf_scan_geometry.row(k).setZero();
      s.kf_scan_mount.row(k).setZero();
    }
  }
  const std::map<std::int64_t, Landmark> sorted(landmarks_.begin(), landmarks_.end());
  const Eigen::Index N = static_cast<Eigen::Index>(sorted.size());
  s.landmark_id.resize(N);
  s.landmark_m.resize(N, 2);
  s.landmark_ends.resize(N, 4);
  s.landmark_keyframes.resize(N, 2);
  Eigen::Index j = 0;
  for (const auto& kv : sorted) {
    s.landmark_id(j) = kv.first;
    s.landmark_m.row(j) = kv.second.m.transpose();
    s.landmark_ends.row(j) << kv.second.end0(0), kv.second.end0(1), kv.second.end1(0),
        kv.second.end1(1);
    s.landmark_keyframes.row(j) << kv.second.first_keyframe, kv.second.last_keyframe;
    ++j;
  }
  const std::map<std::int64_t, std::int64_t> aliases(alias_.begin(), alias_.end());
  s.alias.resize(static_cast<Eigen::Index>(aliases.size()), 2);
  j = 0;
  for (const auto& kv : aliases) {
    s.alias.row(j) << kv.first, kv.second;
    ++j;
  }
  const Eigen::Index S = static_cast<Eigen::Index>(scans_.size());
  s.record_stamp.resize(S);
  s.record_keyframe.resize(S);
  s.record_relative.resize(S, 3);
  for (Eigen::Index i = 0; i < S; ++i) {
    const ScanRecord& r = scans_[static_cast<std::size_t>(i)];
    s.record_stamp(i) = r.stamp;
    s.record_keyframe(i) = r.keyframe;
    s.record_relative.row(i) = r.relative.transpose();
  }
  s.since = since_;
  for (int i = 0; i < 9; ++i) s.since_covariance(i) = since_cov_(i / 3, i % 3);
  s.scalars << since_distance_, last_detection_path_, pending_correction_(0),
      pending_correction_(1), pending_correction_(2);
  s.flags << (started_ ? 1 : 0), (global_due_ ? 1 : 0), last_global_, pending_confirmations_,
      (session_break_ ? 1 : 0), counters_.keyframes_dropped, counters_.loops_proposed,
      counters_.loops_accepted, counters_.loops_rejected, counters_.loops_rolled_back,
      counters_.solves;
  return s;
}

void KeyframeBackend::import_state(const BackendState& s) {
  const Eigen::Index K = s.kf_stamp.size();
  require(K <= config_.max_keyframes, std::to_string(K) + " keyframes, more than max_keyframes = " +
                                          std::to_string(config_.max_keyframes));
  require_finite(s.kf_stamp, "kf_stamp");
  require_real(s.kf_pose, K, 3, "kf_pose");
  require_real(s.kf_filter_pose, K, 3, "kf_filter_pose");
  require_real(s.kf_odometry, K, 3, "kf_odometry");
  require_real(s.kf_odometry_covariance, K, 9, "kf_odometry_covariance");
  require_real(s.kf_path_length, K, 1, "kf_path_length");
  require_shape(s.kf_num_lines, K, 1, "kf_num_lines");
  require_shape(s.kf_num_ranges, K, 1, "kf_num_ranges");
  require_real(s.kf_scan_geometry, K, 4, "kf_scan_geometry");
  require_real(s.kf_scan_mount, K, 4, "kf_scan_mount");
  require((s.kf_num_lines.array() >= 0).all(), "kf_num_lines must be >= 0");
  require((s.kf_num_ranges.array() >= -1).all(), "kf_num_ranges must be >= -1");
  const Eigen::Index L = s.kf_num_lines.sum();
  Eigen::Index R = 0;
  for (Eigen::Index k = 0; k < K; ++k) R += std::max<std::int64_t>(0, s.kf_num_ranges(k));
  require_shape(s.line_landmark, L, 1, "line_landmark");
  require_real(s.line_z, L, 2, "line_z");
  require_real(s.line_R, L, 4, "line_R");
  require_real(s.line_ends, L, 4, "line_ends");
  require_shape(s.line_loop, L, 1, "line_loop");
  require(s.scan_ranges_mm.size() == R, "scan_ranges_mm must hold " + std::to_string(R) +
                                            " ranges, holds " +
                                            std::to_string(s.scan_ranges_mm.size()));
  const Eigen::Index N = s.landmark_id.size();
  require_real(s.landmark_m, N, 2, "landmark_m");
  require_real(s.landmark_ends, N, 4, "landmark_ends");
  require_shape(s.landmark_keyframes, N, 2, "landmark_keyframes");
  require(s.alias.cols() == 2 || s.alias.rows() == 0, "alias must be (A, 2)");
  const Eigen::Index S = s.record_stamp.size();
  require_shape(s.record_keyframe, S, 1, "record_keyframe");
  require_real(s.record_relative, S, 3, "record_relative");
  require_finite(s.record_stamp, "record_stamp");
  require(s.since.size() == 3 && s.since.allFinite(), "since must be 3 finite values");
  require(s.since_covariance.size() == 9 && s.since_covariance.allFinite(),
          "since_covariance must be 9 finite values");
  require(s.scalars.size() == 5 && s.scalars.allFinite(),
          "scalars must be 5 values (since_distance, last_detection_path, pending_correction)");
  require(s.flags.size() == 11 && (s.flags.array() >= 0).all(), "flags must be 11 values >= 0");

  std::vector<Keyframe> keyframes(static_cast<std::size_t>(K));
  Eigen::Index li = 0, ri = 0;
  for (Eigen::Index k = 0; k < K; ++k) {
    Keyframe& kf = keyframes[static_cast<std::size_t>(k)];
    kf.stamp = s.kf_stamp(k);
    kf.pose = s.kf_pose.row(k).transpose();
    kf.filter_pose = s.kf_filter_pose.row(k).transpose();
    kf.odometry = s.kf_odometry.row(k).transpose();
    for (int i = 0; i < 9; ++i)
      kf.odometry_covariance(i / 3, i % 3) = s.kf_odometry_covariance(k, i);
    if (k > 0) {
      const Eigen::LLT<Eigen::Matrix3d> llt(kf.odometry_covariance);
      require(llt.info() == Eigen::Success &&
                  kf.odometry_covariance.isApprox(kf.odometry_covariance.transpose()),
              "keyframe " + std::to_string(k) +
                  ": odometry covariance is not symmetric positive definite");
    }
    kf.path_length = s.kf_path_length(k);
    kf.lines.resize(static_cast<std::size_t>(s.kf_num_lines(k)));
    for (KeyframeLine& l : kf.lines) {
      l.landmark_id = s.line_landmark(li);
      require(l.landmark_id >= -1, "line " + std::to_string(li) + ": landmark id below -1");
      l.z = s.line_z.row(li).transpose();
      l.R << s.line_R(li, 0), s.line_R(li, 1), s.line_R(li, 2), s.line_R(li, 3);
      const Eigen::LLT<Eigen::Matrix2d> llt(l.R);
      require(llt.info() == Eigen::Success && l.R(0, 1) == l.R(1, 0),
              "line " + std::to_string(li) + ": R is not symmetric positive definite");
      l.end0 << s.line_ends(li, 0), s.line_ends(li, 1);
      l.end1 << s.line_ends(li, 2), s.line_ends(li, 3);
      l.loop = s.line_loop(li) != 0;
      ++li;
    }
    if (s.kf_num_ranges(k) >= 0) {
      auto scan = std::make_shared<CompactScan>();
      scan->geometry = ScanGeometry{s.kf_scan_geometry(k, 0), s.kf_scan_geometry(k, 1),
                                    s.kf_scan_geometry(k, 2), s.kf_scan_geometry(k, 3)};
      scan->mount = SensorMount{s.kf_scan_mount(k, 0), s.kf_scan_mount(k, 1), s.kf_scan_mount(k, 2),
                                s.kf_scan_mount(k, 3) != 0.0};
      require(scan->geometry.range_min >= 0.0 &&
                  scan->geometry.range_max > scan->geometry.range_min &&
                  scan->geometry.angle_increment != 0.0,
              "keyframe " + std::to_string(k) + ": bad scan geometry");
      scan->ranges_mm.assign(s.scan_ranges_mm.data() + ri,
                             s.scan_ranges_mm.data() + ri + s.kf_num_ranges(k));
      ri += s.kf_num_ranges(k);
      kf.scan = scan;
    }
  }
  std::unordered_map<std::int64_t, Landmark> landmarks;
  for (Eigen::Index j = 0; j < N; ++j) {
    Landmark lm;
    lm.m = s.landmark_m.row(j).transpose();
    lm.end0 << s.landmark_ends(j, 0), s.landmark_ends(j, 1);
    lm.end1 << s.landmark_ends(j, 2), s.landmark_ends(j, 3);
    lm.first_keyframe = static_cast<int>(s.landmark_keyframes(j, 0));
    lm.last_keyframe = static_cast<int>(s.landmark_keyframes(j, 1));
    require(lm.first_keyframe >= -1 && lm.first_keyframe < K && lm.last_keyframe >= -1 &&
                lm.last_keyframe < K,
            "landmark " + std::to_string(s.landmark_id(j)) + ": keyframe index out of range");
    require(landmarks.emplace(s.landmark_id(j), lm).second,
            "landmark id " + std::to_string(s.landmark_id(j)) + " appears twice");
  }
  std::unordered_map<std::int64_t, std::int64_t> alias;
  for (Eigen::Index j = 0; j < s.alias.rows(); ++j) {
    require(s.alias(j, 0) != s.alias(j, 1),
            "alias row " + std::to_string(j) + " maps an id to itself");
    require(alias.emplace(s.alias(j, 0), s.alias(j, 1)).second,
            "alias row " + std::to_string(j) + " repeats an id");
  }
  std::vector<ScanRecord> records(static_cast<std::size_t>(S));
  for (Eigen::Index i = 0; i < S; ++i) {
    require(s.record_keyframe(i) >= 0 && s.record_keyframe(i) < K,
            "scan record " + std::to_string(i) + ": keyframe index out of range");
    records[static_cast<std::size_t>(i)] =
        ScanRecord{s.record_stamp(i), static_cast<int>(s.record_keyframe(i)),
                   s.record_relative.row(i).transpose()};
  }
  require(s.flags(0) == 0 || K > 0, "started without keyframes");
  // Everything checked: replace the store.
  reset();
  keyframes_ = std::move(keyframes);
  landmarks_ = std::move(landmarks);
  alias_ = std::move(alias);
  scans_ = std::move(records);
  // The side each landmark faces (not stored): that of its newest observation.
  for (const Keyframe& kf : keyframes_) {
    for (const KeyframeLine& l : kf.lines) {
      if (l.landmark_id < 0) continue;
      const auto it = landmarks_.find(resolve(l.landmark_id));
      if (it != landmarks_.end()) it->second.facing = observer_side(kf.pose, l.z);
    }
  }
  since_ = s.since;
  for (int i = 0; i < 9; ++i) since_cov_(i / 3, i % 3) = s.since_covariance(i);
  since_distance_ = s.scalars(0);
  last_detection_path_ = s.scalars(1);
  pending_correction_ = s.scalars.tail<3>();
  started_ = s.flags(0) != 0;
  global_due_ = s.flags(1) != 0;
  last_global_ = static_cast<int>(s.flags(2));
  pending_confirmations_ = static_cast<int>(s.flags(3));
  session_break_ = s.flags(4) != 0;
  counters_.keyframes_dropped = s.flags(5);
  counters_.loops_proposed = s.flags(6);
  counters_.loops_accepted = s.flags(7);
  counters_.loops_rejected = s.flags(8);
  counters_.loops_rolled_back = s.flags(9);
  counters_.solves = s.flags(10);
}

}  // namespace slam_core
