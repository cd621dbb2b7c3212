// Log-odds occupancy grid in the map frame, exported like slam_gmapping's nav_msgs/OccupancyGrid.
//
// Storage is sparse: square tiles of kTileSide^2 cells, created when a scan first touches them, on
// the fixed lattice of cells [k * resolution, (k + 1) * resolution) of the map frame. Memory
// follows the observed area, not its bounding box. The exported grid (info, to_ros_data, log_odds)
// covers the bounding box of the data: the cells every scan so far reached (sensor and beam ends),
// plus grow_margin, and never more than max_cells; before the first scan it is the configured
// extent xmin..xmax, all unknown. Cell (ix, iy) of the export covers [origin_x + ix * resolution,
// origin_x + (ix + 1) * resolution) x (same in y), row-major, index iy * width + ix. One scan
// updates every cell at most once: a hit cell gets log_odds_hit, a cell a beam crosses (exact cell
// traversal, end cell excluded as in GMapping) and no beam of this scan hit gets log_odds_miss,
// both clamped to [log_odds_min, log_odds_max]. Export: never observed -1, P(occ) > occ_thresh 100,
// else 0. With hit_ratio, P(occ) is instead the cell's hits / (hits + misses) over the scans that
// updated it (GMapping's estimate, unclamped; log_odds_* unused): a wall crossed by grazing beams
// of later scans stays occupied while most of its looks hit it, where clamped log odds forget it.
//
// Beams: range_min <= r <= max_urange: free up to the hit, hit cell occupied. max_urange < r <=
// range_max: free up to max_urange, no hit. NaN, +inf, r > range_max (no return): free up to
// no_return_clear_range (0 = ignored). -inf ("too close", REP 117) and r < range_min carry no
// information and are ignored.
#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <unordered_map>
#include <vector>

#include "slam_core/geometry.hpp"
#include "slam_core/line_extraction.hpp"

namespace slam_core {

struct GridConfig {
  double resolution = 0.05;  // [m] cell side (GMapping's delta)
  double xmin = -10.0;       // [m] extent of the map before the first scan (then the data's box)
  double ymin = -10.0;       // [m]
  double xmax = 10.0;        // [m]
  double ymax = 10.0;        // [m]
  double max_urange = 8.0;   // [m] longer beams are free up to here, without a hit
  double no_return_clear_range = 0.0;  // [m] no-return beams clear free space this far (0 = off)
  double log_odds_hit = 2.0;           // added to a hit cell (P = 0.88)
  double log_odds_miss = -1.2;  // below logit(occ_thresh = 0.25) = -1.10: one free look exports 0,
                                // like GMapping's hit/visit count
  double log_odds_min = -4.0;   // lower clamp: 2 hits turn the freest cell occupied
  double log_odds_max = 4.0;    // upper clamp: 5 free looks clear the most certain wall
  double occ_thresh = 0.25;     // P(occ) above this exports as 100 (GMapping's occ_thresh)
  bool hit_ratio = false;    // P(occ) = hits / (hits + misses) of the cell (GMapping), not log odds
  double grow_margin = 0.5;  // [m] the exported box reaches this far beyond the data
  std::int64_t max_cells = 67108864;  // the exported box may not exceed this many cells (8192^2)
  int max_beams = 100000;             // scans with more beams are refused (error)
};

struct GridInfo {
  int width = 0;            // cells along x
  int height = 0;           // cells along y
  double resolution = 0.0;  // [m]
  double origin_x = 0.0;    // [m] lower-left corner of cell (0, 0) in the map frame
  double origin_y = 0.0;    // [m]
};

struct IntegrateResult {
  bool grown = false;           // the exported box changed (origin and size may have changed)
  bool growth_refused = false;  // the scan left the box and growing it would exceed max_cells: the
                                // parts outside were dropped
};

constexpr int kTileSide = 64;  // cells per tile side (a tile holds 64^2 cells, 32 KiB)

class OccupancyGrid {
 public:
  /// Throws std::invalid_argument naming the first bad field.
  explicit OccupancyGrid(const GridConfig& config);
  OccupancyGrid(const OccupancyGrid& other);  // deep: copies every tile
  OccupancyGrid& operator=(const OccupancyGrid& other);
  OccupancyGrid(OccupancyGrid&&) = default;
  OccupancyGrid& operator=(OccupancyGrid&&) = default;

  const GridConfig& config() const { return config_; }
  GridInfo info() const;

  /// Integrate one scan taken at robot_pose (map frame) by a sensor at `mount` (robot frame).
  /// Throws std::invalid_argument on absurd input (non-finite pose, bad geometry, too many beams).
  IntegrateResult integrate_scan(const Pose2& robot_pose, const float* ranges,
                                 std::size_t num_ranges, const ScanGeometry& geometry,
                                 const SensorMount& mount);

  /// Row-major log odds of the exported box into out[0 .. width * height) (0 where never observed).
  void to_log_odds(float* out) const;

  /// nav_msgs/OccupancyGrid data (-1 / 0 / 100) of the exported box into out[0 .. width * height).
  void to_ros_data(std::int8_t* out) const;

  /// Cells held in memory (tiles created so far x kTileSide^2).
  std::int64_t allocated_cells() const {
    return static_cast<std::int64_t>(tiles_.size()) * kTileSide * kTileSide;
  }

  /// Back to the configured extent, every cell unknown, no tile.
  void reset();

 private:
  struct Tile {
    std::array<float, kTileSide * kTileSide> log_odds{};  // hit_ratio: the hits
    std::vector<float> misses;  // hit_ratio only (kTileSide^2): the scans that crossed the cell
    std::array<std::uint32_t, kTileSide * kTileSide>
        touched{};  // (stamp of the last scan that updated the
                    // cell << 1) | hit; 0 = unknown
  };
  struct TileKeyHash {
    std::size_t operator()(const std::pair<std::int64_t, std::int64_t>& k) const {
      return std::hash<std::int64_t>()(k.first * static_cast<std::int64_t>(0x9E3779B97F4A7C15ull) ^
                                       k.second);
    }
  };
  using TileMap =
      std::unordered_map<std::pair<std::int64_t, std::int64_t>, std::unique_ptr<Tile>, TileKeyHash>;

  /// The box [min_cx, max_cx] x [min_cy, max_cy] (lattice cells) joined to the data's box plus the
  /// margin; false (box unchanged) if that would exceed max_cells.
  bool grow_to_cover(std::int64_t min_cx, std::int64_t min_cy, std::int64_t max_cx,
                     std::int64_t max_cy);
  /// The box made to hold lattice cells [min_cx, max_cx] x [min_cy, max_cy] (grown, or growth
  /// refused).
  IntegrateResult cover_cells(std::int64_t min_cx, std::int64_t min_cy, std::int64_t max_cx,
                              std::int64_t max_cy);
  // Log-odds updates of this scan (scan_stamp_), points in cell units of the box (cell (i, j) spans
  // [i, i + 1) x [j, j + 1)); outside the box nothing changes.
  /// The cell holding a beam's end: hit, once per scan.
  void add_hit(const Eigen::Vector2d& end);
  /// The misses of one beam: cell (x, y) seen free, unless this scan already hit or freed it. Keeps
  /// the tile of the previous cell, so that a beam looks a tile up only where it enters one.
  class FreeCellWriter {
   public:
    explicit FreeCellWriter(OccupancyGrid* grid)
        : grid_(grid),
          stamp_(grid->scan_stamp_),
          ratio_(grid->config_.hit_ratio),
          miss_(static_cast<float>(grid->config_.log_odds_miss)),
          lower_(static_cast<float>(grid->config_.log_odds_min)) {}
    void add_miss(std::int64_t x, std::int64_t y) {
      if (x < 0 || y < 0 || x >= grid_->width_ || y >= grid_->height_) return;
      std::int64_t lx = grid_->min_cx_ + x - tile_cx_, ly = grid_->min_cy_ + y - tile_cy_;
      if (tile_ == nullptr || lx < 0 || ly < 0 || lx >= kTileSide || ly >= kTileSide)
        enter_tile(grid_->min_cx_ + x, grid_->min_cy_ + y, &lx, &ly);
      const std::size_t idx = static_cast<std::size_t>(ly * kTileSide + lx);
      if ((tile_->touched[idx] >> 1) == stamp_) return;  // this scan already hit or freed it
      tile_->touched[idx] = stamp_ << 1;
      if (ratio_)
        tile_->misses[idx] += 1.0f;
      else
        tile_->log_odds[idx] = std::max(lower_, tile_->log_odds[idx] + miss_);
    }

   private:
    /// The tile holding lattice cell (cx, cy) (created if absent) and the cell's place in it.
    void enter_tile(std::int64_t cx, std::int64_t cy, std::int64_t* lx, std::int64_t* ly);
    OccupancyGrid* grid_;
    std::uint32_t stamp_;
    bool ratio_;
    float miss_, lower_;
    Tile* tile_ = nullptr;
    std::int64_t tile_cx_ = 0, tile_cy_ = 0;  // lattice cell of the tile's first cell
  };
  /// Every cell the beam from start to end crosses, its end cell excluded.
  void add_free_cells(const Eigen::Vector2d& start, const Eigen::Vector2d& end);
  /// The tile holding lattice cell (cx, cy) (nullptr if absent and !create), and the cell's index
  /// in it.
  Tile* tile_of(std::int64_t cx, std::int64_t cy, bool create, std::size_t* index);
  const Tile* find_tile(std::int64_t cx, std::int64_t cy, std::size_t* index) const;
  template <typename T, typename F>
  void export_box(T* out, T unknown, F value) const;
  void next_scan_stamp();

  GridConfig config_;
  bool has_data_ = false;  // false: the box is the configured extent (origin_x_ = xmin exactly)
  std::int64_t min_cx_ = 0,
               min_cy_ = 0;  // lattice cell of the box's lower-left corner (once has_data_)
  int width_ = 0;
  int height_ = 0;
  double origin_x_ = 0.0;  // [m]
  double origin_y_ = 0.0;  // [m]
  TileMap tiles_;
  std::pair<std::int64_t, std::int64_t> cached_key_{
      0, 0};  // the last tile looked up (beams stay in a tile)
  Tile* cached_tile_ = nullptr;
  std::uint32_t scan_stamp_ = 0;
};

}  // namespace slam_core
