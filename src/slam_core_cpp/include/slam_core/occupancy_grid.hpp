// Log-odds occupancy grid in the map frame, exported like slam_gmapping's nav_msgs/OccupancyGrid.
//
// Cell (ix, iy) covers [origin_x + ix * resolution, origin_x + (ix + 1) * resolution) x (same in y); storage and
// export are row-major, index iy * width + ix. One scan updates every cell at most once: a hit cell gets
// log_odds_hit, a cell a beam crosses (exact cell traversal, end cell excluded as in GMapping) and no beam of this scan hit gets
// log_odds_miss, both clamped to [log_odds_min, log_odds_max]. Export: never observed -1, P(occ) > occ_thresh 100,
// else 0.
//
// Beams: range_min <= r <= max_urange: free up to the hit, hit cell occupied. max_urange < r <= range_max: free up
// to max_urange, no hit. NaN, +inf, r > range_max (no return): free up to no_return_clear_range (0 = ignored).
// -inf ("too close", REP 117) and r < range_min carry no information and are ignored.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "slam_core/geometry.hpp"
#include "slam_core/line_extraction.hpp"

namespace slam_core {

struct GridConfig {
  double resolution = 0.05;               // [m] cell side (GMapping's delta)
  double xmin = -10.0;                    // [m] initial extent in the map frame (grows when scans leave it)
  double ymin = -10.0;                    // [m]
  double xmax = 10.0;                     // [m]
  double ymax = 10.0;                     // [m]
  double max_urange = 8.0;                // [m] longer beams are free up to here, without a hit
  double no_return_clear_range = 0.0;     // [m] no-return beams clear free space this far (0 = off)
  double log_odds_hit = 2.0;              // added to a hit cell (P = 0.88)
  double log_odds_miss = -1.2;            // below logit(occ_thresh = 0.25) = -1.10: one free look exports 0,
                                          // like GMapping's hit/visit count
  double log_odds_min = -4.0;             // lower clamp: 2 hits turn the freest cell occupied
  double log_odds_max = 4.0;              // upper clamp: 5 free looks clear the most certain wall
  double occ_thresh = 0.25;               // P(occ) above this exports as 100 (GMapping's occ_thresh)
  double grow_margin = 5.0;               // [m] extra extent added beyond a scan that leaves the grid
  std::int64_t max_cells = 16777216;      // growth beyond this many cells is refused (4096^2, 128 MB)
  int max_beams = 100000;                 // scans with more beams are refused (error)
};

struct GridInfo {
  int width = 0;            // cells along x
  int height = 0;           // cells along y
  double resolution = 0.0;  // [m]
  double origin_x = 0.0;    // [m] lower-left corner of cell (0, 0) in the map frame
  double origin_y = 0.0;    // [m]
};

struct IntegrateResult {
  bool grown = false;           // the extent grew (origin and size may have changed)
  bool growth_refused = false;  // the scan left the extent and growing would exceed max_cells: the parts
                                // outside were dropped
};

class OccupancyGrid {
 public:
  /// Throws std::invalid_argument naming the first bad field.
  explicit OccupancyGrid(const GridConfig& config);

  const GridConfig& config() const { return config_; }
  GridInfo info() const;

  /// Integrate one scan taken at robot_pose (map frame) by a sensor at `mount` (robot frame).
  /// Throws std::invalid_argument on absurd input (non-finite pose, bad geometry, too many beams).
  IntegrateResult integrate_scan(const Pose2& robot_pose, const float* ranges, std::size_t num_ranges,
                                 const ScanGeometry& geometry, const SensorMount& mount);

  /// Row-major log odds, width * height (0 where never observed).
  const std::vector<float>& log_odds() const { return log_odds_; }

  /// nav_msgs/OccupancyGrid data (-1 / 0 / 100) into out[0 .. width * height).
  void to_ros_data(std::int8_t* out) const;

  /// Back to the initial extent, every cell unknown.
  void reset();

 private:
  /// Grow so that cells [min_cx, max_cx] x [min_cy, max_cy] (current indexing) exist; false if refused.
  bool grow_to_cover(std::int64_t min_cx, std::int64_t min_cy, std::int64_t max_cx, std::int64_t max_cy);
  void next_scan_stamp();

  GridConfig config_;
  int width_ = 0;
  int height_ = 0;
  double origin_x_ = 0.0;  // [m]
  double origin_y_ = 0.0;  // [m]
  std::vector<float> log_odds_;
  std::vector<std::uint32_t> touched_;  // (stamp of the last scan that updated the cell << 1) | hit; 0 = unknown
  std::uint32_t scan_stamp_ = 0;
};

}  // namespace slam_core
