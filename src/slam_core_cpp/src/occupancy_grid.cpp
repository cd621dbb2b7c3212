#include "slam_core/occupancy_grid.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace slam_core {
namespace {

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

constexpr double kMaxAbsCoordinate = 1e9;  // [m] keeps cell indices far from int64 overflow
constexpr double kMaxCellIndex = 4.0e18;   // |cell index| saturates here, below int64's 9.2e18

/// Saturating: an end point far outside the grid must not overflow the cast (undefined behaviour).
std::int64_t floor_cell(double c) {
  return static_cast<std::int64_t>(
      std::floor(std::max(-kMaxCellIndex, std::min(kMaxCellIndex, c))));
}

/// Liang-Barsky: the part [t0, t1] of s + t (e - s), t in [0, 1], inside [lo, hi_x] x [lo, hi_y];
/// false if none.
bool clip_to_box(double sx, double sy, double ex, double ey, double lo_xy, double hi_x, double hi_y,
                 double* t0, double* t1) {
  const double d[2] = {ex - sx, ey - sy};
  const double lo[2] = {lo_xy - sx, lo_xy - sy},
               hi[2] = {hi_x - sx, hi_y - sy};  // d * t must stay in [lo, hi]
  *t0 = 0.0;
  *t1 = 1.0;
  for (int k = 0; k < 2; ++k) {
    if (d[k] == 0.0) {
      if (lo[k] > 0.0 || hi[k] < 0.0) return false;
      continue;
    }
    double a = lo[k] / d[k], b = hi[k] / d[k];
    if (a > b) std::swap(a, b);
    *t0 = std::max(*t0, a);
    *t1 = std::min(*t1, b);
    if (*t0 > *t1) return false;
  }
  return true;
}

}  // namespace

OccupancyGrid::OccupancyGrid(const GridConfig& config) : config_(config) {
  const auto& c = config_;
  // Bounds that keep cell indices and the origin finite (a 1.8e308 m cell made the origin inf when
  // growing).
  require(std::isfinite(c.resolution) && c.resolution >= 1e-6 && c.resolution <= 1e3,
          "resolution must be in [1e-6, 1e3] m");
  require(std::isfinite(c.xmin) && std::isfinite(c.xmax) && c.xmax > c.xmin, "need xmin < xmax");
  require(std::isfinite(c.ymin) && std::isfinite(c.ymax) && c.ymax > c.ymin, "need ymin < ymax");
  require(std::abs(c.xmin) < kMaxAbsCoordinate && std::abs(c.xmax) < kMaxAbsCoordinate &&
              std::abs(c.ymin) < kMaxAbsCoordinate && std::abs(c.ymax) < kMaxAbsCoordinate,
          "extent must lie within 1e9 m of the origin");
  require(std::isfinite(c.max_urange) && c.max_urange > 0.0, "max_urange must be > 0");
  require(std::isfinite(c.no_return_clear_range) && c.no_return_clear_range >= 0.0,
          "no_return_clear_range must be >= 0");
  require(std::isfinite(c.log_odds_hit) && c.log_odds_hit > 0.0, "log_odds_hit must be > 0");
  require(std::isfinite(c.log_odds_miss) && c.log_odds_miss < 0.0, "log_odds_miss must be < 0");
  require(std::isfinite(c.log_odds_min) && std::isfinite(c.log_odds_max) && c.log_odds_min < 0.0 &&
              c.log_odds_max > 0.0,
          "need log_odds_min < 0 < log_odds_max");
  require(c.occ_thresh > 0.0 && c.occ_thresh < 1.0, "occ_thresh must be in (0, 1)");
  require(std::isfinite(c.grow_margin) && c.grow_margin >= 0.0 &&
              c.grow_margin / c.resolution <=
                  static_cast<double>(std::numeric_limits<std::int32_t>::max()),
          "grow_margin must be >= 0 and at most 2^31 - 1 cells");
  require(c.max_cells > 0 && c.max_cells <= std::numeric_limits<std::int32_t>::max(),
          "max_cells must be in [1, 2^31 - 1]");
  require(c.max_beams > 0, "max_beams must be > 0");
  const double w = std::ceil((c.xmax - c.xmin) / c.resolution - 1e-6);
  const double h = std::ceil((c.ymax - c.ymin) / c.resolution - 1e-6);
  require(w * h <= static_cast<double>(c.max_cells),
          "initial extent has " + std::to_string(w * h) +
              " cells, more than max_cells=" + std::to_string(c.max_cells));
  reset();
}

OccupancyGrid::OccupancyGrid(const OccupancyGrid& other)
    : config_(other.config_),
      has_data_(other.has_data_),
      min_cx_(other.min_cx_),
      min_cy_(other.min_cy_),
      width_(other.width_),
      height_(other.height_),
      origin_x_(other.origin_x_),
      origin_y_(other.origin_y_),
      scan_stamp_(other.scan_stamp_) {
  tiles_.reserve(other.tiles_.size());
  for (const auto& kv : other.tiles_)
    tiles_.emplace(kv.first, std::unique_ptr<Tile>(new Tile(*kv.second)));
}

OccupancyGrid& OccupancyGrid::operator=(const OccupancyGrid& other) {
  if (this != &other) *this = OccupancyGrid(other);
  return *this;
}

void OccupancyGrid::reset() {
  const auto& c = config_;
  width_ = std::max(1, static_cast<int>(std::ceil((c.xmax - c.xmin) / c.resolution - 1e-6)));
  height_ = std::max(1, static_cast<int>(std::ceil((c.ymax - c.ymin) / c.resolution - 1e-6)));
  origin_x_ = c.xmin;
  origin_y_ = c.ymin;
  has_data_ = false;
  min_cx_ = min_cy_ = 0;
  tiles_.clear();
  cached_tile_ = nullptr;
  scan_stamp_ = 0;
}

GridInfo OccupancyGrid::info() const {
  return GridInfo{width_, height_, config_.resolution, origin_x_, origin_y_};
}

void OccupancyGrid::next_scan_stamp() {
  // The stamp lives in the upper 31 bits; on wrap-around keep only "observed" (stamp 1, no hit).
  if (scan_stamp_ >= (std::numeric_limits<std::uint32_t>::max() >> 1)) {
    for (auto& kv : tiles_) {
      for (auto& t : kv.second->touched) t = t != 0u ? 2u : 0u;
    }
    scan_stamp_ = 1;
  }
  ++scan_stamp_;
}

namespace {
/// Floor division by the tile side (cells of negative index belong to negative tiles).
std::int64_t tile_index(std::int64_t c) {
  return c >= 0 ? c / kTileSide : -((-c - 1) / kTileSide) - 1;
}
}  // namespace

OccupancyGrid::Tile* OccupancyGrid::tile_of(std::int64_t cx, std::int64_t cy, bool create,
                                            std::size_t* index) {
  const std::pair<std::int64_t, std::int64_t> key(tile_index(cx), tile_index(cy));
  *index = static_cast<std::size_t>((cy - key.second * kTileSide) * kTileSide +
                                    (cx - key.first * kTileSide));
  if (cached_tile_ != nullptr && key == cached_key_) return cached_tile_;
  auto it = tiles_.find(key);
  if (it == tiles_.end()) {
    if (!create) return nullptr;
    it = tiles_.emplace(key, std::unique_ptr<Tile>(new Tile())).first;
    if (config_.hit_ratio) it->second->misses.assign(kTileSide * kTileSide, 0.0f);
  }
  cached_key_ = key;
  cached_tile_ = it->second.get();
  return cached_tile_;
}

const OccupancyGrid::Tile* OccupancyGrid::find_tile(std::int64_t cx, std::int64_t cy,
                                                    std::size_t* index) const {
  const std::pair<std::int64_t, std::int64_t> key(tile_index(cx), tile_index(cy));
  *index = static_cast<std::size_t>((cy - key.second * kTileSide) * kTileSide +
                                    (cx - key.first * kTileSide));
  const auto it = tiles_.find(key);
  return it == tiles_.end() ? nullptr : it->second.get();
}

bool OccupancyGrid::grow_to_cover(std::int64_t min_cx, std::int64_t min_cy, std::int64_t max_cx,
                                  std::int64_t max_cy) {
  // In double first: for an end point far away the sizes overflow int64.
  const double margin = std::ceil(config_.grow_margin / config_.resolution);
  double lo_x = static_cast<double>(min_cx) - margin, lo_y = static_cast<double>(min_cy) - margin;
  double hi_x = static_cast<double>(max_cx) + margin, hi_y = static_cast<double>(max_cy) + margin;
  if (has_data_) {
    lo_x = std::min(lo_x, static_cast<double>(min_cx_));
    lo_y = std::min(lo_y, static_cast<double>(min_cy_));
    hi_x = std::max(hi_x, static_cast<double>(min_cx_ + width_ - 1));
    hi_y = std::max(hi_y, static_cast<double>(min_cy_ + height_ - 1));
  }
  if ((hi_x - lo_x + 1.0) * (hi_y - lo_y + 1.0) > static_cast<double>(config_.max_cells))
    return false;
  // Now all below max_cells <= 2^31 - 1 cells wide and high, within 1e9 m / 1e-6 m of the origin:
  // exact in int64.
  min_cx_ = static_cast<std::int64_t>(lo_x);
  min_cy_ = static_cast<std::int64_t>(lo_y);
  width_ = static_cast<int>(hi_x - lo_x + 1.0);
  height_ = static_cast<int>(hi_y - lo_y + 1.0);
  origin_x_ = static_cast<double>(min_cx_) * config_.resolution;
  origin_y_ = static_cast<double>(min_cy_) * config_.resolution;
  has_data_ = true;
  return true;
}

namespace {

void require_valid_scan(const Pose2& robot_pose, const ScanGeometry& geometry,
                        const SensorMount& mount) {
  require(robot_pose.allFinite(), "robot pose must be finite");
  require(
      std::abs(robot_pose(0)) < kMaxAbsCoordinate && std::abs(robot_pose(1)) < kMaxAbsCoordinate,
      "robot pose must lie within 1e9 m of the origin");
  require(std::isfinite(mount.x) && std::isfinite(mount.y) &&
              std::abs(mount.x) < kMaxAbsCoordinate && std::abs(mount.y) < kMaxAbsCoordinate,
          "sensor mount must lie within 1e9 m of the robot");
  require(std::isfinite(geometry.range_min) && std::isfinite(geometry.range_max) &&
              geometry.range_min >= 0.0 && geometry.range_max > geometry.range_min,
          "need finite 0 <= range_min < range_max, got range_min=" +
              std::to_string(geometry.range_min) +
              " range_max=" + std::to_string(geometry.range_max));
}

/// Each beam as the length it is integrated with: the range up to max_urange (a hit when within
/// it), a no-return as no_return_clear_range of free space (when > 0), NaN for a beam ignored.
struct IntegrationLengths {
  std::vector<float> length;  // [m], NaN = ignored
  std::vector<bool> is_hit;
};

IntegrationLengths integration_lengths(const GridConfig& c, const float* ranges,
                                       std::size_t num_ranges, const ScanGeometry& geometry) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const bool clear_no_return = c.no_return_clear_range > 0.0;
  IntegrationLengths out{std::vector<float>(num_ranges), std::vector<bool>(num_ranges)};
  for (std::size_t i = 0; i < num_ranges; ++i) {
    const double r = ranges[i];
    const bool no_return = std::isnan(r) || r > geometry.range_max;  // +inf included
    if (no_return) {
      const double clear = std::min(c.no_return_clear_range, kMaxAbsCoordinate);
      out.length[i] = clear_no_return ? static_cast<float>(clear) : nan;
      out.is_hit[i] = false;
    } else if (r < geometry.range_min) {  // -inf included
      out.length[i] = nan;
      out.is_hit[i] = false;
    } else {
      out.is_hit[i] = r <= std::min(c.max_urange, kMaxAbsCoordinate);
      // Beyond kMaxAbsCoordinate a beam cannot end in any grid this config allows.
      out.length[i] = static_cast<float>(std::min({r, c.max_urange, kMaxAbsCoordinate}));
    }
  }
  return out;
}

/// The sensor ([0]) and the end of every integrated beam ([1..]) in the map frame [m], with each
/// beam's hit flag.
struct MapBeamEnds {
  std::vector<Eigen::Vector2d> points;
  std::vector<bool> hit;  // per beam (points[b + 1])
};

MapBeamEnds beam_ends_in_map(const GridConfig& c, const Pose2& robot_pose,
                             const IntegrationLengths& lengths, const ScanGeometry& geometry,
                             const SensorMount& mount) {
  const std::size_t num_ranges = lengths.length.size();
  // The margin covers the float rounding of the lengths: every finite length must pass.
  const ScanGeometry lengths_geometry{
      geometry.angle_min, geometry.angle_increment, 0.0,
      std::min(std::max(c.max_urange, c.no_return_clear_range), kMaxAbsCoordinate) * (1.0 + 1e-6) +
          1e-6};
  const auto points =
      scan_to_points(lengths.length.data(), num_ranges, lengths_geometry, mount, c.max_beams);
  // Points are in beam order over the beams with a finite length.
  const std::size_t num_finite = static_cast<std::size_t>(std::count_if(
      lengths.length.begin(), lengths.length.end(), [](float l) { return !std::isnan(l); }));
  if (num_finite != points.size()) {
    throw std::logic_error("occupancy grid: beam/point bookkeeping mismatch");
  }

  const Pose2 sensor = compose(robot_pose, Pose2(mount.x, mount.y, 0.0));
  const double cos_t = std::cos(robot_pose(2)), sin_t = std::sin(robot_pose(2));
  MapBeamEnds out;
  out.points.reserve(points.size() + 1);
  out.hit.reserve(points.size());
  out.points.push_back(sensor.head<2>());
  std::size_t k = 0;
  for (std::size_t i = 0; i < num_ranges; ++i) {
    if (std::isnan(lengths.length[i])) continue;
    const Eigen::Vector2d& p = points[k++];
    out.points.emplace_back(robot_pose(0) + cos_t * p(0) - sin_t * p(1),
                            robot_pose(1) + sin_t * p(0) + cos_t * p(1));
    out.hit.push_back(lengths.is_hit[i]);
  }
  return out;
}

/// The lattice cells [min_x, max_x] x [min_y, max_y] holding every point (cell k spans
/// [k, k + 1) * resolution).
struct CellBounds {
  std::int64_t min_x = std::numeric_limits<std::int64_t>::max(), min_y = min_x;
  std::int64_t max_x = std::numeric_limits<std::int64_t>::min(), max_y = max_x;
};

CellBounds cell_bounds(const std::vector<Eigen::Vector2d>& points, double inv_res) {
  CellBounds b;
  for (const auto& e : points) {
    const std::int64_t cx = floor_cell(e(0) * inv_res), cy = floor_cell(e(1) * inv_res);
    b.min_x = std::min(b.min_x, cx);
    b.max_x = std::max(b.max_x, cx);
    b.min_y = std::min(b.min_y, cy);
    b.max_y = std::max(b.max_y, cy);
  }
  return b;
}

}  // namespace

IntegrateResult OccupancyGrid::integrate_scan(const Pose2& robot_pose, const float* ranges,
                                              std::size_t num_ranges, const ScanGeometry& geometry,
                                              const SensorMount& mount) {
  require_valid_scan(robot_pose, geometry, mount);
  const IntegrationLengths lengths = integration_lengths(config_, ranges, num_ranges, geometry);
  const MapBeamEnds ends = beam_ends_in_map(config_, robot_pose, lengths, geometry, mount);
  const double inv_res = 1.0 / config_.resolution;
  const CellBounds cells = cell_bounds(ends.points, inv_res);
  const IntegrateResult result = cover_cells(cells.min_x, cells.min_y, cells.max_x, cells.max_y);
  // Sensor and beam ends in cell units of the box.
  const double box_x = static_cast<double>(min_cx_), box_y = static_cast<double>(min_cy_);
  std::vector<Eigen::Vector2d> in_box;
  in_box.reserve(ends.points.size());
  for (const auto& p : ends.points) {
    in_box.emplace_back(p(0) * inv_res - box_x, p(1) * inv_res - box_y);
  }

  next_scan_stamp();
  // Hits first, so that no beam of this scan frees a cell another beam of it hit.
  for (std::size_t b = 0; b < ends.hit.size(); ++b) {
    if (ends.hit[b]) add_hit(in_box[b + 1]);
  }
  for (std::size_t b = 1; b < in_box.size(); ++b) add_free_cells(in_box[0], in_box[b]);
  return result;
}

IntegrateResult OccupancyGrid::cover_cells(std::int64_t min_cx, std::int64_t min_cy,
                                           std::int64_t max_cx, std::int64_t max_cy) {
  IntegrateResult result;
  if (has_data_ && min_cx >= min_cx_ && min_cy >= min_cy_ && max_cx < min_cx_ + width_ &&
      max_cy < min_cy_ + height_) {
    return result;
  }
  result.grown = grow_to_cover(min_cx, min_cy, max_cx, max_cy);
  result.growth_refused = !result.grown;
  if (!has_data_) {
    // Refused at the first scan: the configured extent (on the lattice) is the box the beams are
    // clipped to.
    const double inv_res = 1.0 / config_.resolution;
    has_data_ = true;
    min_cx_ = floor_cell(config_.xmin * inv_res + 1e-6);
    min_cy_ = floor_cell(config_.ymin * inv_res + 1e-6);
    origin_x_ = static_cast<double>(min_cx_) * config_.resolution;
    origin_y_ = static_cast<double>(min_cy_) * config_.resolution;
  }
  return result;
}

void OccupancyGrid::add_hit(const Eigen::Vector2d& end) {
  const std::int64_t ex = floor_cell(end(0)), ey = floor_cell(end(1));
  if (ex < 0 || ey < 0 || ex >= width_ || ey >= height_) return;
  const std::uint32_t hit_mark = (scan_stamp_ << 1) | 1u;
  std::size_t idx;
  Tile* tile = tile_of(min_cx_ + ex, min_cy_ + ey, true, &idx);
  if (tile->touched[idx] == hit_mark) return;
  tile->touched[idx] = hit_mark;
  if (config_.hit_ratio) {
    tile->log_odds[idx] += 1.0f;  // the hits
    return;
  }
  const float hit = static_cast<float>(config_.log_odds_hit);
  const float upper = static_cast<float>(config_.log_odds_max);
  tile->log_odds[idx] = std::min(upper, tile->log_odds[idx] + hit);
}

void OccupancyGrid::FreeCellWriter::enter_tile(std::int64_t cx, std::int64_t cy, std::int64_t* lx,
                                               std::int64_t* ly) {
  std::size_t idx;
  tile_ = grid_->tile_of(cx, cy, true, &idx);
  *lx = static_cast<std::int64_t>(idx) % kTileSide;
  *ly = static_cast<std::int64_t>(idx) / kTileSide;
  tile_cx_ = cx - *lx;
  tile_cy_ = cy - *ly;
}

void OccupancyGrid::add_free_cells(const Eigen::Vector2d& start, const Eigen::Vector2d& end) {
  // Only the part inside the grid is walked: the work per beam is bounded by the grid's size, not
  // the beam's length (a refused growth leaves long beams mostly outside).
  // The box is one cell wider than the grid all round: a clipped end then lies in an outside cell,
  // so the end-cell exclusion never drops an inside one.
  const double sx = start(0), sy = start(1);
  const std::int64_t w = width_, h = height_;
  double t0, t1;
  if (!clip_to_box(sx, sy, end(0), end(1), -1.0, w + 1.0, h + 1.0, &t0, &t1)) return;
  const double bx = t0 > 0.0 ? sx + t0 * (end(0) - sx) : sx;
  const double by = t0 > 0.0 ? sy + t0 * (end(1) - sy) : sy;
  const double ex = t1 < 1.0 ? sx + t1 * (end(0) - sx) : end(0);
  const double ey = t1 < 1.0 ? sy + t1 * (end(1) - sy) : end(1);
  // Every cell the segment crosses (Amanatides-Woo), end cell excluded: unlike Bresenham, a dense
  // fan of beams leaves no holes.
  const double inf = std::numeric_limits<double>::infinity();
  const double dx = ex - bx, dy = ey - by;
  const std::int64_t step_x = dx > 0.0 ? 1 : -1, step_y = dy > 0.0 ? 1 : -1;
  std::int64_t x = floor_cell(bx), y = floor_cell(by);
  const double t_delta_x = dx != 0.0 ? 1.0 / std::abs(dx) : inf;
  const double t_delta_y = dy != 0.0 ? 1.0 / std::abs(dy) : inf;
  double t_max_x = dx > 0.0 ? (x + 1 - bx) * t_delta_x : dx < 0.0 ? (bx - x) * t_delta_x : inf;
  double t_max_y = dy > 0.0 ? (y + 1 - by) * t_delta_y : dy < 0.0 ? (by - y) * t_delta_y : inf;
  // A fixed number of cell steps always ends in the end cell, whatever the rounding at cell
  // corners; never more than the clip box's perimeter.
  std::int64_t steps =
      std::min(std::abs(floor_cell(ex) - x) + std::abs(floor_cell(ey) - y), w + h + 4);
  FreeCellWriter cells(this);
  for (; steps > 0; --steps) {
    cells.add_miss(x, y);
    if (t_max_x < t_max_y) {
      t_max_x += t_delta_x;
      x += step_x;
    } else {
      t_max_y += t_delta_y;
      y += step_y;
    }
  }
}

template <typename T, typename F>
void OccupancyGrid::export_box(T* out, T unknown, F value) const {
  const std::size_t w = static_cast<std::size_t>(width_);
  std::fill(out, out + w * static_cast<std::size_t>(height_), unknown);
  if (!has_data_) return;
  for (int iy = 0; iy < height_; ++iy) {
    T* row = out + static_cast<std::size_t>(iy) * w;
    // One tile lookup per run of cells in the same tile.
    for (std::int64_t ix = 0; ix < width_;) {
      const std::int64_t cx = min_cx_ + ix, cy = min_cy_ + iy;
      const std::int64_t run =
          std::min<std::int64_t>(width_ - ix, kTileSide - (cx - tile_index(cx) * kTileSide));
      std::size_t idx;
      if (const Tile* tile = find_tile(cx, cy, &idx)) {
        for (std::int64_t k = 0; k < run; ++k) {
          const std::size_t c = idx + static_cast<std::size_t>(k);
          if (tile->touched[c] != 0u)
            row[ix + k] = value(tile->log_odds[c], tile->misses.empty() ? 0.0f : tile->misses[c]);
        }
      }
      ix += run;
    }
  }
}

void OccupancyGrid::to_ros_data(std::int8_t* out) const {
  const double p = config_.occ_thresh;
  if (config_.hit_ratio) {
    // hits / (hits + misses) > p, without the division: hits (1 - p) > misses p.
    export_box(out, std::int8_t{-1}, [p](float hits, float misses) {
      return hits * (1.0 - p) > misses * p ? std::int8_t{100} : std::int8_t{0};
    });
    return;
  }
  const float occ_log_odds = static_cast<float>(std::log(p / (1.0 - p)));
  export_box(out, std::int8_t{-1}, [occ_log_odds](float l, float) {
    return l > occ_log_odds ? std::int8_t{100} : std::int8_t{0};
  });
}

void OccupancyGrid::to_log_odds(float* out) const {
  if (config_.hit_ratio) {
    // The ratio's log odds, clamped to [log_odds_min, log_odds_max] (a cell only hit or only missed
    // is at a clamp).
    const double lo = config_.log_odds_min, hi = config_.log_odds_max;
    export_box(out, 0.0f, [lo, hi](float hits, float misses) {
      const double l = hits == 0.0f     ? lo
                       : misses == 0.0f ? hi
                                        : std::log(static_cast<double>(hits) / misses);
      return static_cast<float>(std::max(lo, std::min(hi, l)));
    });
    return;
  }
  export_box(out, 0.0f, [](float l, float) { return l; });
}

}  // namespace slam_core
