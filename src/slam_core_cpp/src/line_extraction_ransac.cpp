// Sequential RANSAC line extraction with PCL's sample-consensus line model.
// Each round fits the best line to the remaining points, cuts its inliers into runs of consecutive
// points (no gap wider than inter_thres, so collinear walls with a door between stay two lines),
// keeps runs of min_points or more, and removes all the round's inliers. PCL's models are seeded
// with a fixed seed, so results are repeatable.
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/sample_consensus/ransac.h>
#include <pcl/sample_consensus/sac_model_line.h>

#include <algorithm>
#include <cstdint>
#include <iterator>

#include "slam_core/line_extraction.hpp"

namespace slam_core {

std::vector<LineSegment> LineExtractor::ransac(const std::vector<Eigen::Vector2d>& points,
                                               const Eigen::Vector2d& sensor_origin,
                                               bool closed) const {
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  cloud->points.reserve(points.size());
  for (const auto& p : points)
    cloud->points.emplace_back(static_cast<float>(p(0)), static_cast<float>(p(1)), 0.0f);
  cloud->width = static_cast<std::uint32_t>(cloud->points.size());
  cloud->height = 1;

  std::vector<int> remaining(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) remaining[i] = static_cast<int>(i);

  std::vector<LineSegment> lines;
  std::vector<Eigen::Vector2d> run;
  int run_first = 0, run_last = 0;  // point indices of the run's first and last inlier
  while (static_cast<int>(remaining.size()) >= config_.min_points &&
         static_cast<int>(lines.size()) < config_.max_lines) {
    pcl::SampleConsensusModelLine<pcl::PointXYZ>::Ptr model(
        new pcl::SampleConsensusModelLine<pcl::PointXYZ>(cloud, remaining, /*random=*/false));
    pcl::RandomSampleConsensus<pcl::PointXYZ> sac(model, config_.ransac_dist_thres);
    sac.setMaxIterations(config_.ransac_max_iterations);
    if (!sac.computeModel()) break;
    std::vector<int> inliers;
    sac.getInliers(inliers);
    if (static_cast<int>(inliers.size()) < config_.min_points) break;
    std::sort(inliers.begin(), inliers.end());
    std::vector<int> runs_order = inliers;
    if (closed) {  // start the runs after a gap, so that a run across the seam stays one
      const std::size_t m = runs_order.size();
      for (std::size_t k = 0; k < m; ++k) {
        const auto& p = points[static_cast<std::size_t>(runs_order[k])];
        const auto& q = points[static_cast<std::size_t>(runs_order[(k + m - 1) % m])];
        if ((p - q).norm() > config_.inter_thres) {
          std::rotate(runs_order.begin(), runs_order.begin() + static_cast<std::ptrdiff_t>(k),
                      runs_order.end());
          break;
        }
      }
    }

    auto flush = [&]() {
      if (static_cast<int>(run.size()) >= config_.min_points) {
        LineSegment line = fit_line_tls(run.data(), static_cast<int>(run.size()), sensor_origin,
                                        config_.range_sigma);
        line.first_index = run_first;
        line.last_index = run_last;
        if (keep(line) && static_cast<int>(lines.size()) < config_.max_lines) lines.push_back(line);
      }
      run.clear();
    };
    for (const int index : runs_order) {
      const Eigen::Vector2d& p = points[static_cast<std::size_t>(index)];
      if (!run.empty() && (p - run.back()).norm() > config_.inter_thres) flush();
      if (run.empty()) run_first = index;
      run.push_back(p);
      run_last = index;
    }
    flush();

    std::vector<int> rest;
    rest.reserve(remaining.size() - inliers.size());
    std::set_difference(remaining.begin(), remaining.end(), inliers.begin(), inliers.end(),
                        std::back_inserter(rest));
    remaining.swap(rest);
  }
  // Scan order like split-and-merge, for stable output (a run across the seam of a closed scan
  // sorts by its start).
  std::sort(lines.begin(), lines.end(), [](const LineSegment& a, const LineSegment& b) {
    return a.first_index < b.first_index;
  });
  return lines;
}

}  // namespace slam_core
