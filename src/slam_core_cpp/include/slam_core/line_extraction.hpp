// Line extraction from one planar scan: split-and-merge (iterative end-point fit) and sequential
// RANSAC (PCL).
//
// Input: a LaserScan's ranges, beam i at angle angle_min + i * angle_increment in the sensor frame,
// and the sensor's mount pose in the robot frame. NaN, +-inf, r < range_min and r > range_max are
// no-returns. A negative angle_increment is a legal clockwise scan; zero, a fan wider than 2*pi,
// range_min >= range_max or more than max_beams beams are refused (std::invalid_argument). An empty
// or all-invalid scan gives no lines. Output: lines in the robot frame in Hessian normal form (rho,
// alpha): p . [cos alpha, sin alpha] = rho, rho >= 0, alpha in (-pi, pi], each refit by total least
// squares with the 2x2 covariance of (rho, alpha), its endpoints (projections of the first and last
// supporting points) and its support.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <string>
#include <utility>
#include <vector>

namespace slam_core {

enum class LineMethod { kSplitAndMerge = 0, kRansac = 1 };

struct LineExtractorConfig {
  LineMethod method = LineMethod::kSplitAndMerge;
  double split_thres =
      0.1;  // [m] split at the farthest point when it is farther than this from the chord
  double inter_thres = 0.3;  // [m] split where consecutive points are farther apart than this
  int min_points = 6;        // drop segments with fewer supporting points
  double dist_thres = 0.12;  // [m] merge consecutive segments whose gap is below this ...
  double ang_thres =
      0.17453292519943295;    // [rad] ... and whose directions differ by less than this (10 deg)
  double range_sigma = 0.01;  // [m] standard deviation of the sensor's range noise
  double min_length = 0.0;    // [m] drop segments shorter than this
  int max_beams = 100000;  // scans with more beams are refused (error), bounding the work per call
  double ransac_dist_thres = 0.03;  // [m] RANSAC inlier distance
  int ransac_max_iterations = 200;  // RANSAC iterations per extracted line
  int max_lines = 64;               // RANSAC: stop after this many lines
};

/// Where the scan's frame sits in the robot frame. upside_down: the sensor's z axis points down
/// (rolled by pi), which mirrors its beam angles.
struct SensorMount {
  double x = 0.0;      // [m]
  double y = 0.0;      // [m]
  double theta = 0.0;  // [rad]
  bool upside_down = false;
};

struct ScanGeometry {
  double angle_min = 0.0;        // [rad]
  double angle_increment = 0.0;  // [rad], may be negative (clockwise scanners); never zero
  double range_min = 0.0;        // [m]
  double range_max = 0.0;        // [m]
};

struct LineSegment {
  double rho = 0.0;    // [m], >= 0
  double alpha = 0.0;  // [rad], (-pi, pi]
  Eigen::Matrix2d covariance =
      Eigen::Matrix2d::Zero();  // of (rho, alpha): [m^2, m rad; m rad, rad^2]
  Eigen::Vector2d start =
      Eigen::Vector2d::Zero();  // [m] first supporting point projected on the line
  Eigen::Vector2d end = Eigen::Vector2d::Zero();  // [m] last supporting point projected on the line
  int num_points = 0;
  double residual_rms = 0.0;  // [m] RMS point-to-line distance
  // First and last supporting point: beam indices for extract(), point indices for
  // extract_from_points(). Split-and-merge supports every valid point between them; RANSAC its
  // inliers among them. In a full-circle scan a line may run across the last beam to the first:
  // then first_index > last_index.
  int first_index = 0;
  int last_index = 0;
};

/// Valid beams as points in the robot frame, in beam order; throws std::invalid_argument on absurd
/// input. beam_indices, when given, receives each point's beam index.
std::vector<Eigen::Vector2d> scan_to_points(const float* ranges, std::size_t num_ranges,
                                            const ScanGeometry& geometry, const SensorMount& mount,
                                            int max_beams,
                                            std::vector<int>* beam_indices = nullptr);

/// Total-least-squares line through pts[0..n), n >= 2, with the first-order covariance of (rho,
/// alpha) for independent points whose noise is range_sigma along the beam from sensor_origin; when
/// the residuals are wider than that model (model error), the covariance is scaled up to match
/// them. Indices are 0 and n - 1.
LineSegment fit_line_tls(const Eigen::Vector2d* pts, int n, const Eigen::Vector2d& sensor_origin,
                         double range_sigma);

class LineExtractor {
 public:
  /// Throws std::invalid_argument naming the first bad field.
  explicit LineExtractor(const LineExtractorConfig& config);

  const LineExtractorConfig& config() const { return config_; }

  std::vector<LineSegment> extract(const float* ranges, std::size_t num_ranges,
                                   const ScanGeometry& geometry, const SensorMount& mount) const;

  /// Lines from points already in the robot frame, in scan order. Non-finite points are no-returns;
  /// coordinates beyond kMaxCoordinate are refused (std::invalid_argument).
  std::vector<LineSegment> extract_from_points(const std::vector<Eigen::Vector2d>& points,
                                               const Eigen::Vector2d& sensor_origin) const;

  static constexpr double kMaxCoordinate = 1e12;  // [m] keeps every sum of squares finite

 private:
  /// Lines from valid points; indices[k] is point k's index reported in first_index / last_index.
  /// closed: the points go round a full circle, the last one next to the first.
  std::vector<LineSegment> extract_valid(const std::vector<Eigen::Vector2d>& points,
                                         const std::vector<int>& indices,
                                         const Eigen::Vector2d& sensor_origin, bool closed) const;
  /// Clusters by gap (inter_thres), split at the farthest point from the chord
  /// (split_thres), consecutive pieces merged (merge_collinear_pieces), across the seam too when
  /// closed, short ones dropped (keep).
  std::vector<LineSegment> split_and_merge(const std::vector<Eigen::Vector2d>& points,
                                           const Eigen::Vector2d& sensor_origin, bool closed) const;
  /// Neighbouring lines gap [m] apart may be one: both have a direction (2+ points), the gap is
  /// below dist_thres and their directions differ by less than ang_thres.
  bool mergeable(const LineSegment& a, const LineSegment& b, double gap) const;
  /// The TLS fit of pts[0..n) into *line; true when it holds every point within split_thres.
  bool fit_within_split_thres(const Eigen::Vector2d* pts, int n,
                              const Eigen::Vector2d& sensor_origin, LineSegment* line) const;
  /// The fit of each piece (inclusive point ranges, in scan order), each joined to the one before
  /// when mergeable and the joined fit holds every point within split_thres.
  std::vector<LineSegment> merge_collinear_pieces(const std::vector<Eigen::Vector2d>& points,
                                                  const std::vector<std::pair<int, int>>& pieces,
                                                  const Eigen::Vector2d& sensor_origin) const;
  /// The last line joined to the first across the seam of a full circle, by the same test.
  void merge_across_seam(const std::vector<Eigen::Vector2d>& points,
                         const Eigen::Vector2d& sensor_origin,
                         std::vector<LineSegment>* lines) const;
  std::vector<LineSegment> ransac(const std::vector<Eigen::Vector2d>& points,
                                  const Eigen::Vector2d& sensor_origin, bool closed) const;
  bool keep(const LineSegment& line) const;

  LineExtractorConfig config_;
};

}  // namespace slam_core
