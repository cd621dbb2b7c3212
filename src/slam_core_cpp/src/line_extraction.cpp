#include "slam_core/line_extraction.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>

#include "slam_core/geometry.hpp"

namespace slam_core {
namespace {

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

/// Distance of p from the chord a-b (from a when the chord is degenerate).
double chord_distance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                      const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len = ab.norm();
  if (len < 1e-12) return (p - a).norm();
  return std::abs(ab(0) * (p(1) - a(1)) - ab(1) * (p(0) - a(0))) / len;
}

/// Difference of two line orientations, modulo pi, in [0, pi/2].
double orientation_difference(double alpha_a, double alpha_b) {
  double d = std::fmod(std::abs(wrap_angle(alpha_a - alpha_b)), kPi);
  return std::min(d, kPi - d);
}

using PointRange = std::pair<int, int>;  // inclusive point indices [first, last]

/// Runs of points broken where consecutive points are farther apart than inter_thres.
std::vector<PointRange> clusters_by_gap(const std::vector<Eigen::Vector2d>& points,
                                        double inter_thres) {
  const int n = static_cast<int>(points.size());
  std::vector<PointRange> clusters;
  int first = 0;
  const double inter_thres_sq = inter_thres * inter_thres;
  for (int i = 1; i <= n; ++i) {
    if (i == n || (points[i] - points[i - 1]).squaredNorm() > inter_thres_sq) {
      clusters.emplace_back(first, i - 1);
      first = i;
    }
  }
  return clusters;
}

/// The interior point of r farthest from its chord (index -1 when r has none) and that distance.
std::pair<int, double> farthest_from_chord(const std::vector<Eigen::Vector2d>& points,
                                           const PointRange& r) {
  // Compare |ab x (p - a)| and divide by |ab| once (chord_distance's formula).
  const Eigen::Vector2d& a = points[r.first];
  const Eigen::Vector2d ab = points[r.second] - a;
  const double chord_length = ab.norm();
  double worst = -1.0;
  int worst_index = -1;
  for (int i = r.first + 1; i < r.second; ++i) {
    const Eigen::Vector2d& p = points[i];
    const double cross = std::abs(ab(0) * (p(1) - a(1)) - ab(1) * (p(0) - a(0)));
    const double d = chord_length < 1e-12 ? (p - a).norm() : cross;
    if (d > worst) {
      worst = d;
      worst_index = i;
    }
  }
  if (chord_length >= 1e-12) worst /= chord_length;
  return {worst_index, worst};
}

/// Each cluster split at its farthest point k from the chord while that is farther than
/// split_thres, into [first, k] and [k + 1, last] or [first, k - 1] and [k, last]: k goes with the
/// side whose chord it is nearer (a corner point of the other wall would bias a short piece's fit).
/// Explicit stack: no recursion depth limit; pieces come out in scan order.
std::vector<PointRange> split_at_farthest_points(const std::vector<Eigen::Vector2d>& points,
                                                 const std::vector<PointRange>& clusters,
                                                 double split_thres) {
  std::vector<PointRange> pieces;
  std::vector<PointRange> stack;
  for (const PointRange& cluster : clusters) {
    stack.push_back(cluster);
    while (!stack.empty()) {
      const PointRange r = stack.back();
      stack.pop_back();
      const std::pair<int, double> farthest = farthest_from_chord(points, r);
      const int k = farthest.first;
      if (k >= 0 && farthest.second > split_thres) {
        const double left = chord_distance(points[k], points[r.first], points[k - 1]);
        const double right = chord_distance(points[k], points[k + 1], points[r.second]);
        const int split = left <= right ? k : k - 1;  // last index of the left part
        stack.emplace_back(split + 1, r.second);
        stack.emplace_back(r.first, split);
      } else {
        pieces.push_back(r);
      }
    }
  }
  return pieces;
}

/// Largest distance of pts[0..n) from the line.
double max_line_residual(const Eigen::Vector2d* pts, int n, const LineSegment& line) {
  const Eigen::Vector2d normal(std::cos(line.alpha), std::sin(line.alpha));
  double worst = 0.0;
  for (int i = 0; i < n; ++i) worst = std::max(worst, std::abs(normal.dot(pts[i]) - line.rho));
  return worst;
}

}  // namespace

std::vector<Eigen::Vector2d> scan_to_points(const float* ranges, std::size_t num_ranges,
                                            const ScanGeometry& g, const SensorMount& mount,
                                            int max_beams, std::vector<int>* beam_indices) {
  // Messages are built only on failure: this runs for every scan.
  if (num_ranges > static_cast<std::size_t>(std::max(max_beams, 0))) {
    require(false, "scan has " + std::to_string(num_ranges) +
                       " beams, more than max_beams=" + std::to_string(max_beams));
  }
  require(std::isfinite(g.angle_min) && std::isfinite(g.angle_increment),
          "angle_min and angle_increment must be finite");
  require(g.angle_increment != 0.0, "angle_increment must not be zero");
  // The fan from the first to the last beam may close the circle (drivers differ by one increment)
  // but no more: a wider one is an increment in the wrong unit.
  const double fan =
      std::abs(g.angle_increment) * static_cast<double>(num_ranges > 0 ? num_ranges - 1 : 0);
  if (!(fan <= 2.0 * kPi + std::abs(g.angle_increment) + 1e-6)) {
    require(false, "beams cover more than 2*pi: |angle_increment| * (len(ranges) - 1) = " +
                       std::to_string(fan) + " rad");
  }
  if (!(std::isfinite(g.range_min) && std::isfinite(g.range_max) && g.range_min >= 0.0 &&
        g.range_max > g.range_min)) {
    // One message per way of being wrong: the node rate-limits its warnings per message kind.
    const std::string why = !(std::isfinite(g.range_min) && g.range_min >= 0.0)
                                ? "range_min is not finite and >= 0"
                            : !std::isfinite(g.range_max) ? "range_max is not finite"
                                                          : "range_min >= range_max";
    require(false, "need finite 0 <= range_min < range_max (" + why + "), got range_min=" +
                       std::to_string(g.range_min) + " range_max=" + std::to_string(g.range_max));
  }
  require(std::isfinite(mount.x) && std::isfinite(mount.y) && std::isfinite(mount.theta) &&
              std::abs(mount.x) <= LineExtractor::kMaxCoordinate &&
              std::abs(mount.y) <= LineExtractor::kMaxCoordinate,
          "sensor mount pose must be finite and within 1e12 m");

  const double c = std::cos(mount.theta), s = std::sin(mount.theta);
  // Upside down = rolled by pi about x: the sensor's y axis is the robot's -y, which mirrors the
  // bearings.
  const double mirror = mount.upside_down ? -1.0 : 1.0;
  std::vector<Eigen::Vector2d> points;
  points.reserve(num_ranges);
  if (beam_indices) {
    beam_indices->clear();
    beam_indices->reserve(num_ranges);
  }
  // Beam directions by rotating the previous one by the increment (exact sin/cos every kReseed
  // beams keeps the rounding below 1e-13 rad): the trigonometry would otherwise dominate the
  // extraction time.
  constexpr std::size_t kReseed = 64;
  const double cos_step = std::cos(mirror * g.angle_increment),
               sin_step = std::sin(mirror * g.angle_increment);
  double cos_phi = 1.0, sin_phi = 0.0;
  for (std::size_t i = 0; i < num_ranges; ++i) {
    if (i % kReseed == 0) {
      const double phi = mirror * (g.angle_min + static_cast<double>(i) * g.angle_increment);
      cos_phi = std::cos(phi);
      sin_phi = std::sin(phi);
    } else {
      const double c_next = cos_phi * cos_step - sin_phi * sin_step;
      sin_phi = sin_phi * cos_step + cos_phi * sin_step;
      cos_phi = c_next;
    }
    const double r = ranges[i];
    if (!std::isfinite(r) || r < g.range_min || r > g.range_max) continue;
    const double xs = r * cos_phi, ys = r * sin_phi;
    points.emplace_back(mount.x + c * xs - s * ys, mount.y + s * xs + c * ys);
    if (beam_indices) beam_indices->push_back(static_cast<int>(i));
  }
  return points;
}

LineSegment fit_line_tls(const Eigen::Vector2d* pts, int n, const Eigen::Vector2d& sensor_origin,
                         double range_sigma) {
  LineSegment line;
  line.num_points = n;
  line.first_index = 0;
  line.last_index = n - 1;
  if (n < 2) return line;
  Eigen::Vector2d centroid = Eigen::Vector2d::Zero();
  for (int i = 0; i < n; ++i) centroid += pts[i];
  centroid /= n;
  double sxx = 0.0, syy = 0.0, sxy = 0.0;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector2d d = pts[i] - centroid;
    sxx += d(0) * d(0);
    syy += d(1) * d(1);
    sxy += d(0) * d(1);
  }
  // Minimiser of sum((n . (p - c))^2) over unit normals n = [cos alpha, sin alpha].
  const double alpha_fit = 0.5 * std::atan2(-2.0 * sxy, syy - sxx);
  Eigen::Vector2d m(centroid(0) * std::cos(alpha_fit) + centroid(1) * std::sin(alpha_fit),
                    alpha_fit);
  if (!make_rho_non_negative(&m)) m(1) = wrap_angle(m(1));
  const double rho = m(0), alpha = m(1);
  const Eigen::Vector2d normal(std::cos(alpha), std::sin(alpha));
  const Eigen::Vector2d direction(-normal(1), normal(0));

  // First-order propagation: a normal offset e_i of point i moves the fit by
  // d(alpha)/d(e_i) = -t_i / sum(t^2) and d(rho)/d(e_i) = 1/n + (direction . centroid)
  // d(alpha)/d(e_i), t_i = direction . (p_i - centroid); e_i has variance (range_sigma
  // cos(incidence_i))^2.
  double sum_sq_residual = 0.0, sum_sq_along = 0.0, sum_var = 0.0, sum_var_t = 0.0,
         sum_var_t_sq = 0.0;
  for (int i = 0; i < n; ++i) {
    const double residual = normal.dot(pts[i]) - rho;
    sum_sq_residual += residual * residual;
    const double t = direction.dot(pts[i] - centroid);
    sum_sq_along += t * t;
    const Eigen::Vector2d beam = pts[i] - sensor_origin;
    const double beam_sq = beam.squaredNorm(), beam_normal = normal.dot(beam);
    const double cos_sq_incidence = beam_sq > 1e-24 ? beam_normal * beam_normal / beam_sq : 1.0;
    const double var = range_sigma * range_sigma * cos_sq_incidence;
    sum_var += var;
    sum_var_t += var * t;
    sum_var_t_sq += var * t * t;
  }
  // Residuals wider than the range noise explains (model error, unmodelled noise) scale the
  // covariance up.
  const double var_residual = n > 2 ? sum_sq_residual / (n - 2) : 0.0;
  const double scale = std::max(1.0, var_residual / std::max(sum_var / n, 1e-300));
  const double drho_dalpha = direction.dot(centroid);
  double var_alpha, cov_e_alpha;
  if (sum_sq_along > 1e-18) {
    var_alpha = scale * sum_var_t_sq / (sum_sq_along * sum_sq_along);
    cov_e_alpha = -scale * sum_var_t / (n * sum_sq_along);
  } else {
    var_alpha =
        kPi * kPi / 3.0;  // all points coincide: the direction is unknown (uniform on (-pi, pi])
    cov_e_alpha = 0.0;
  }
  // Variance of the normal offset at the centroid, floored so that the matrix stays positive
  // definite.
  const double var_e = std::max(scale * sum_var / (static_cast<double>(n) * n), 1e-24);
  line.rho = rho;
  line.alpha = alpha;
  line.covariance << var_e + 2.0 * drho_dalpha * cov_e_alpha +
                         drho_dalpha * drho_dalpha * var_alpha,
      cov_e_alpha + drho_dalpha * var_alpha, cov_e_alpha + drho_dalpha * var_alpha, var_alpha;
  line.start = pts[0] - (normal.dot(pts[0]) - rho) * normal;
  line.end = pts[n - 1] - (normal.dot(pts[n - 1]) - rho) * normal;
  line.residual_rms = std::sqrt(sum_sq_residual / n);
  return line;
}

constexpr double LineExtractor::kMaxCoordinate;

LineExtractor::LineExtractor(const LineExtractorConfig& config) : config_(config) {
  const auto& c = config_;
  require(c.method == LineMethod::kSplitAndMerge || c.method == LineMethod::kRansac,
          "unknown line method");
  require(c.split_thres > 0.0, "split_thres must be > 0");
  require(c.inter_thres > 0.0, "inter_thres must be > 0");
  require(c.min_points >= 2, "min_points must be >= 2");
  require(c.dist_thres >= 0.0, "dist_thres must be >= 0");
  require(c.ang_thres >= 0.0 && c.ang_thres <= kPi / 2, "ang_thres must be in [0, pi/2]");
  require(c.range_sigma > 0.0, "range_sigma must be > 0");
  require(c.min_length >= 0.0, "min_length must be >= 0");
  require(c.max_beams > 0, "max_beams must be > 0");
  require(c.ransac_dist_thres > 0.0, "ransac_dist_thres must be > 0");
  // Upper bounds keep one scan's work bounded (2^31 iterations took 38 s).
  require(c.ransac_max_iterations > 0 && c.ransac_max_iterations <= 100000,
          "ransac_max_iterations must be in [1, 100000]");
  require(c.max_lines > 0 && c.max_lines <= 10000, "max_lines must be in [1, 10000]");
}

std::vector<LineSegment> LineExtractor::extract(const float* ranges, std::size_t num_ranges,
                                                const ScanGeometry& geometry,
                                                const SensorMount& mount) const {
  std::vector<int> beam_indices;
  const auto points =
      scan_to_points(ranges, num_ranges, geometry, mount, config_.max_beams, &beam_indices);
  // A full circle has no ends: a wall across its seam is one line (merged across it, first_index >
  // last_index).
  const bool closed =
      std::abs(geometry.angle_increment) * (static_cast<double>(num_ranges) + 0.5) >= 2.0 * kPi;
  return extract_valid(points, beam_indices, Eigen::Vector2d(mount.x, mount.y), closed);
}

std::vector<LineSegment> LineExtractor::extract_from_points(
    const std::vector<Eigen::Vector2d>& points, const Eigen::Vector2d& sensor_origin) const {
  if (points.size() > static_cast<std::size_t>(config_.max_beams)) {
    require(false, "got " + std::to_string(points.size()) +
                       " points, more than max_beams=" + std::to_string(config_.max_beams));
  }
  require(sensor_origin.allFinite() && sensor_origin.cwiseAbs().maxCoeff() <= kMaxCoordinate,
          "sensor origin must be finite and within 1e12 m");
  std::vector<Eigen::Vector2d> valid;
  std::vector<int> indices;
  valid.reserve(points.size());
  indices.reserve(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!points[i].allFinite()) continue;
    if (points[i].cwiseAbs().maxCoeff() > kMaxCoordinate)
      require(false, "point " + std::to_string(i) + " is beyond 1e12 m");
    valid.push_back(points[i]);
    indices.push_back(static_cast<int>(i));
  }
  return extract_valid(valid, indices, sensor_origin, /*closed=*/false);
}

std::vector<LineSegment> LineExtractor::extract_valid(const std::vector<Eigen::Vector2d>& points,
                                                      const std::vector<int>& indices,
                                                      const Eigen::Vector2d& sensor_origin,
                                                      bool closed) const {
  if (static_cast<int>(points.size()) < config_.min_points) return {};
  auto lines = config_.method == LineMethod::kRansac
                   ? ransac(points, sensor_origin, closed)
                   : split_and_merge(points, sensor_origin, closed);
  for (auto& line : lines) {
    line.first_index = indices[static_cast<std::size_t>(line.first_index)];
    line.last_index = indices[static_cast<std::size_t>(line.last_index)];
  }
  return lines;
}

bool LineExtractor::keep(const LineSegment& line) const {
  return line.num_points >= config_.min_points &&
         (line.end - line.start).norm() >= config_.min_length;
}

std::vector<LineSegment> LineExtractor::split_and_merge(const std::vector<Eigen::Vector2d>& points,
                                                        const Eigen::Vector2d& sensor_origin,
                                                        bool closed) const {
  const auto pieces = split_at_farthest_points(points, clusters_by_gap(points, config_.inter_thres),
                                               config_.split_thres);
  auto merged = merge_collinear_pieces(points, pieces, sensor_origin);
  if (closed) merge_across_seam(points, sensor_origin, &merged);
  std::vector<LineSegment> lines;
  for (const auto& line : merged) {
    if (keep(line)) lines.push_back(line);
  }
  return lines;
}

bool LineExtractor::mergeable(const LineSegment& a, const LineSegment& b, double gap) const {
  return a.num_points >= 2 && b.num_points >= 2 && gap < config_.dist_thres &&
         orientation_difference(a.alpha, b.alpha) < config_.ang_thres;
}

bool LineExtractor::fit_within_split_thres(const Eigen::Vector2d* pts, int n,
                                           const Eigen::Vector2d& sensor_origin,
                                           LineSegment* line) const {
  *line = fit_line_tls(pts, n, sensor_origin, config_.range_sigma);
  return max_line_residual(pts, n, *line) <= config_.split_thres;
}

std::vector<LineSegment> LineExtractor::merge_collinear_pieces(
    const std::vector<Eigen::Vector2d>& points, const std::vector<std::pair<int, int>>& pieces,
    const Eigen::Vector2d& sensor_origin) const {
  std::vector<LineSegment> merged;
  for (const auto& piece : pieces) {
    LineSegment line = fit_line_tls(points.data() + piece.first, piece.second - piece.first + 1,
                                    sensor_origin, config_.range_sigma);
    line.first_index = piece.first;
    line.last_index = piece.second;
    if (!merged.empty()) {
      LineSegment& previous = merged.back();
      const double gap = (points[piece.first] - points[previous.last_index]).norm();
      LineSegment joined;
      const int joined_count = piece.second - previous.first_index + 1;
      if (mergeable(previous, line, gap) &&
          fit_within_split_thres(points.data() + previous.first_index, joined_count, sensor_origin,
                                 &joined)) {
        joined.first_index = previous.first_index;
        joined.last_index = piece.second;
        previous = joined;
        continue;
      }
    }
    merged.push_back(line);
  }
  return merged;
}

void LineExtractor::merge_across_seam(const std::vector<Eigen::Vector2d>& points,
                                      const Eigen::Vector2d& sensor_origin,
                                      std::vector<LineSegment>* lines) const {
  if (lines->size() < 2) return;
  LineSegment& head = lines->front();
  const LineSegment& tail = lines->back();
  if (!mergeable(head, tail, (points.front() - points.back()).norm())) return;
  // From the tail's first point round the seam to the head's last.
  std::vector<Eigen::Vector2d> joined(points.begin() + tail.first_index, points.end());
  joined.insert(joined.end(), points.begin(), points.begin() + head.last_index + 1);
  LineSegment line;
  const int count = static_cast<int>(joined.size());
  if (!fit_within_split_thres(joined.data(), count, sensor_origin, &line)) return;
  line.first_index = tail.first_index;
  line.last_index = head.last_index;
  head = line;
  lines->pop_back();
}

}  // namespace slam_core
