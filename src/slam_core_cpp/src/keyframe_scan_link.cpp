// Scan links between consecutive keyframes (see keyframe_backend.hpp): correlative scan matching
// (E. Olson, "Real-time correlative scan matching", ICRA 2009). The reference scan's endpoints make
// a likelihood field (a Gaussian of scan_link_sigma about the nearest endpoint, mixed with a
// uniform outlier term); the scan's endpoints are scored exhaustively over a window of poses around
// the guess, and the response distribution p(pose) ~ prod_i p(z_i | pose) gives the link's mean and
// covariance. Directions the distribution fills to the window's edge (a corridor seen with only its
// two long walls: motion along it is not observed) are left free instead of being clipped to the
// window, so the link never claims what the scans do not show.
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

#include "slam_core/keyframe_backend.hpp"

namespace slam_core {
namespace {

constexpr double kOutlierLikelihood = 0.1;      // uniform part of an endpoint's likelihood
constexpr double kUnconstrainedVariance = 1e4;  // [m^2], [rad^2] a direction the scans leave free
constexpr int kMaxPoints = 240;                 // the scan's endpoints are subsampled to this
constexpr double kMaxStepRange = 5.0;           // [m] see the heading step

std::vector<Eigen::Vector2d> near_points(const CompactScan& scan, double max_range) {
  const std::vector<float> r = scan.ranges();
  std::vector<Eigen::Vector2d> pts;
  try {
    pts = scan_to_points(r.data(), r.size(), scan.geometry, scan.mount, 1 << 30);
  } catch (const std::invalid_argument&) {
    return {};
  }
  const Eigen::Vector2d origin(scan.mount.x, scan.mount.y);
  std::vector<Eigen::Vector2d> out;
  out.reserve(pts.size());
  for (const auto& p : pts) {
    if ((p - origin).norm() <= max_range) out.push_back(p);
  }
  return out;
}

}  // namespace

ScanLink match_scans(const CompactScan& reference, const CompactScan& scan, const Pose2& guess,
                     const BackendConfig& cfg) {
  ScanLink out;
  const std::vector<Eigen::Vector2d> ref = near_points(reference, cfg.scan_link_max_range);
  std::vector<Eigen::Vector2d> pts = near_points(scan, cfg.scan_link_max_range);
  if (ref.size() < 20 || !guess.allFinite()) return out;
  // Only the scan's endpoints that the reference could have seen: beyond the reference's range the
  // field is empty, and endpoints there would pull the match back towards the reference (towards
  // no motion along a corridor). The margin covers the window and the field's blur.
  {
    const double reach = std::min(reference.geometry.range_max, cfg.scan_link_max_range) -
                         cfg.scan_link_window_xy - 3.0 * cfg.scan_link_sigma;
    const Eigen::Vector2d ref_origin(reference.mount.x, reference.mount.y);
    std::vector<Eigen::Vector2d> seen;
    seen.reserve(pts.size());
    for (const auto& p : pts) {
      if ((transform_point(guess, p) - ref_origin).norm() <= reach) seen.push_back(p);
    }
    pts.swap(seen);
  }
  if (pts.size() < 20) return out;
  if (pts.size() > static_cast<std::size_t>(kMaxPoints)) {
    std::vector<Eigen::Vector2d> sub;
    const double step = static_cast<double>(pts.size()) / kMaxPoints;
    for (int i = 0; i < kMaxPoints; ++i) sub.push_back(pts[static_cast<std::size_t>(i * step)]);
    pts.swap(sub);
  }
  const double res = cfg.scan_link_resolution, sigma = cfg.scan_link_sigma;
  const int n_xy = std::max(1, static_cast<int>(std::ceil(cfg.scan_link_window_xy / res)));
  // Heading step: an endpoint kMaxStepRange away moves by about one cell (farther ones by a few
  // cells, within the field's blur).
  double r_max = 0.0;
  for (const auto& p : pts) r_max = std::max(r_max, p.norm());
  const double d_theta = res / std::min(std::max(r_max, 1.0), kMaxStepRange);
  const int n_theta =
      std::max(1, static_cast<int>(std::ceil(cfg.scan_link_window_theta / d_theta)));
  // The likelihood field over the reference's endpoints, with room for the window.
  const double pad = 3.0 * sigma + cfg.scan_link_window_xy + res;
  Eigen::Vector2d lo = ref[0], hi = ref[0];
  for (const auto& p : ref) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  lo -= Eigen::Vector2d(pad, pad);
  hi += Eigen::Vector2d(pad, pad);
  const int W = static_cast<int>(std::ceil((hi(0) - lo(0)) / res)) + 1;
  const int H = static_cast<int>(std::ceil((hi(1) - lo(1)) / res)) + 1;
  if (static_cast<double>(W) * H > 4e7) return out;
  std::vector<float> field(static_cast<std::size_t>(W) * H, 0.0f);
  const int k = static_cast<int>(std::ceil(3.0 * sigma / res));
  for (const auto& p : ref) {
    const int cx = static_cast<int>(std::floor((p(0) - lo(0)) / res));
    const int cy = static_cast<int>(std::floor((p(1) - lo(1)) / res));
    for (int dy = -k; dy <= k; ++dy) {
      const int y = cy + dy;
      if (y < 0 || y >= H) continue;
      for (int dx = -k; dx <= k; ++dx) {
        const int x = cx + dx;
        if (x < 0 || x >= W) continue;
        const Eigen::Vector2d c = lo + res * Eigen::Vector2d(x + 0.5, y + 0.5);
        const float v =
            static_cast<float>(std::exp(-(c - p).squaredNorm() / (2.0 * sigma * sigma)));
        float& f = field[static_cast<std::size_t>(y) * W + x];
        f = std::max(f, v);
      }
    }
  }
  for (float& f : field) f = std::log(f + static_cast<float>(kOutlierLikelihood));
  const float log_hit = static_cast<float>(std::log(std::exp(-0.5) + kOutlierLikelihood));
  // Exhaustive search: for each heading the scan's cells, then every translation on the grid (each
  // endpoint adds a contiguous row of the field per row of translations). An endpoint whose window
  // leaves the field is far from every reference endpoint at all offsets: a constant, left out.
  const int nt = 2 * n_theta + 1, nx = 2 * n_xy + 1;
  std::vector<double> score(static_cast<std::size_t>(nt) * nx * nx, 0.0);
  std::vector<int> cx(pts.size()), cy(pts.size());
  auto cells = [&](int it) {
    const double th = guess(2) + (it - n_theta) * d_theta;
    const double c = std::cos(th), s = std::sin(th);
    for (std::size_t i = 0; i < pts.size(); ++i) {
      const double x = guess(0) + c * pts[i](0) - s * pts[i](1);
      const double y = guess(1) + s * pts[i](0) + c * pts[i](1);
      cx[i] = static_cast<int>(std::floor((x - lo(0)) / res));
      cy[i] = static_cast<int>(std::floor((y - lo(1)) / res));
    }
  };
  for (int it = 0; it < nt; ++it) {
    cells(it);
    double* sc = &score[static_cast<std::size_t>(it) * nx * nx];
    for (std::size_t i = 0; i < pts.size(); ++i) {
      const int x0 = cx[i] - n_xy, y0 = cy[i] - n_xy;
      if (x0 < 0 || y0 < 0 || x0 + nx > W || y0 + nx > H) continue;
      for (int iy = 0; iy < nx; ++iy) {
        const float* row = &field[static_cast<std::size_t>(y0 + iy) * W + x0];
        double* out_row = sc + static_cast<std::size_t>(iy) * nx;
        for (int ix = 0; ix < nx; ++ix) out_row[ix] += row[ix];
      }
    }
  }
  const std::size_t best =
      static_cast<std::size_t>(std::max_element(score.begin(), score.end()) - score.begin());
  {
    const int bt = static_cast<int>(best / (static_cast<std::size_t>(nx) * nx));
    const int by = static_cast<int>((best / nx) % nx), bx = static_cast<int>(best % nx);
    // Overlap: the endpoints within one sigma of a reference endpoint at the best pose.
    cells(bt);
    int h = 0;
    for (std::size_t i = 0; i < pts.size(); ++i) {
      const int x = cx[i] + bx - n_xy, y = cy[i] + by - n_xy;
      if (x >= 0 && x < W && y >= 0 && y < H &&
          field[static_cast<std::size_t>(y) * W + x] >= log_hit)
        ++h;
    }
    out.overlap = static_cast<double>(h) / static_cast<double>(pts.size());
  }
  if (out.overlap < cfg.scan_link_min_overlap) return out;
  // Moments of the response distribution (offsets from the guess).
  double wsum = 0.0;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  Eigen::Matrix3d second = Eigen::Matrix3d::Zero();
  for (int it = 0; it < nt; ++it) {
    for (int iy = 0; iy < nx; ++iy) {
      for (int ix = 0; ix < nx; ++ix) {
        const std::size_t idx = (static_cast<std::size_t>(it) * nx + iy) * nx + ix;
        const double w = std::exp(score[idx] - score[best]);
        if (w < 1e-12) continue;
        const Eigen::Vector3d d((ix - n_xy) * res, (iy - n_xy) * res, (it - n_theta) * d_theta);
        wsum += w;
        mean += w * d;
        second += w * d * d.transpose();
      }
    }
  }
  mean /= wsum;
  Eigen::Matrix3d cov = second / wsum - mean * mean.transpose();
  // Quantization of the search grid.
  cov(0, 0) += res * res / 12.0;
  cov(1, 1) += res * res / 12.0;
  cov(2, 2) += d_theta * d_theta / 12.0;
  // A direction whose spread reaches half of a uniform distribution over the window is not bounded
  // by the scans (only by the window): free it.
  const double uniform_xy = cfg.scan_link_window_xy * cfg.scan_link_window_xy / 3.0;
  const double uniform_theta = cfg.scan_link_window_theta * cfg.scan_link_window_theta / 3.0;
  const bool free_theta = cov(2, 2) > 0.5 * uniform_theta;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(cov.topLeftCorner<2, 2>());
  Eigen::Vector2d ev = es.eigenvalues();
  bool free_xy = false;
  for (int i = 0; i < 2; ++i) {
    if (ev(i) > 0.5 * uniform_xy) {
      ev(i) = kUnconstrainedVariance;
      free_xy = true;
    }
  }
  if (free_xy && free_theta) return out;  // nothing left to say
  {
    // A peak on the window's edge in a bounded direction is no peak: the best match is probably
    // outside the window (the guess was off by more than it), and the window holds a slope. No
    // link.
    const int bt = static_cast<int>(best / (static_cast<std::size_t>(nx) * nx));
    const int by = static_cast<int>((best / nx) % nx), bx = static_cast<int>(best % nx);
    if (!free_theta && (bt == 0 || bt == nt - 1)) return out;
    const Eigen::Vector2d offset((bx - n_xy) * res, (by - n_xy) * res);
    for (int i = 0; i < 2; ++i) {
      if (ev(i) < kUnconstrainedVariance &&
          std::abs(es.eigenvectors().col(i).dot(offset)) >= (n_xy - 1) * res)
        return out;
    }
  }
  if (free_xy || free_theta) {
    // The free directions get no information; the bounded part keeps its spread (the xy-heading
    // correlation is dropped with a free direction).
    Eigen::Matrix3d c = Eigen::Matrix3d::Zero();
    c.topLeftCorner<2, 2>() = es.eigenvectors() * ev.asDiagonal() * es.eigenvectors().transpose();
    c(2, 2) = free_theta ? kUnconstrainedVariance : cov(2, 2);
    cov = c;
  }
  out.relative = Pose2(guess(0) + mean(0), guess(1) + mean(1), wrap_angle(guess(2) + mean(2)));
  out.covariance = 0.5 * (cov + cov.transpose());
  out.bounded = !free_xy && !free_theta;
  out.valid = out.relative.allFinite() && out.covariance.allFinite();
  return out;
}

}  // namespace slam_core
