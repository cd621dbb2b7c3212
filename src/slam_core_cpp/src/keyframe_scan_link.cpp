// Scan links between consecutive keyframes (see keyframe_backend.hpp): correlative scan matching
// (E. Olson, "Real-time correlative scan matching", ICRA 2009). The reference scan's endpoints make
// a likelihood field (a Gaussian of scan_link_sigma about the nearest endpoint, mixed with a
// uniform outlier term); the scan's endpoints are scored exhaustively over a window of poses around
// the guess, and the response distribution p(pose) ~ prod_i p(z_i | pose) gives the link's mean and
// covariance. Directions the distribution fills to the window's edge (a corridor seen with only its
// two long walls: motion along it is not observed) are left free instead of being clipped to the
// window, so the link never claims what the scans do not show.
#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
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
// Sub-cell refinement (refine_point_to_line).
constexpr int kRefineIterations = 20;
constexpr double kRefineMaxGap = 0.1;             // [m] neighbours farther apart: a depth edge ...
constexpr double kRefineMaxGapRatio = 0.05;       // ... or farther than this fraction of the range
constexpr double kRefineMinScale = 0.002;         // [m] floor of the residuals' robust scale
constexpr double kRefineMinInlierFraction = 0.3;  // of the scan's endpoints
constexpr double kRefineMaxCorrelation = 0.95;    // lag-1 residual correlation at most

std::vector<Eigen::Vector2d> near_points(const CompactScan& scan, double max_range,
                                         std::vector<int>* beams = nullptr) {
  const std::vector<float> r = scan.ranges();
  std::vector<Eigen::Vector2d> pts;
  std::vector<int> idx;
  try {
    pts = scan_to_points(r.data(), r.size(), scan.geometry, scan.mount, 1 << 30, &idx);
  } catch (const std::invalid_argument&) {
    return {};
  }
  const Eigen::Vector2d origin(scan.mount.x, scan.mount.y);
  std::vector<Eigen::Vector2d> out;
  out.reserve(pts.size());
  if (beams) beams->clear();
  for (std::size_t i = 0; i < pts.size(); ++i) {
    if ((pts[i] - origin).norm() <= max_range) {
      out.push_back(pts[i]);
      if (beams) beams->push_back(idx[i]);
    }
  }
  return out;
}

/// The reference's endpoints in buckets of `cell` for nearest-neighbour queries within `cell`.
class PointIndex {
 public:
  PointIndex(const std::vector<Eigen::Vector2d>& pts, double cell) : pts_(pts), cell_(cell) {
    lo_ = pts[0];
    Eigen::Vector2d hi = pts[0];
    for (const auto& p : pts) {
      lo_ = lo_.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    w_ = static_cast<int>(std::floor((hi(0) - lo_(0)) / cell_)) + 1;
    h_ = static_cast<int>(std::floor((hi(1) - lo_(1)) / cell_)) + 1;
    start_.assign(static_cast<std::size_t>(w_) * h_ + 1, 0);
    std::vector<int> cell_of(pts.size());
    for (std::size_t i = 0; i < pts.size(); ++i) {
      cell_of[i] = bucket(pts[i]);
      ++start_[static_cast<std::size_t>(cell_of[i]) + 1];
    }
    for (std::size_t c = 1; c < start_.size(); ++c) start_[c] += start_[c - 1];
    items_.resize(pts.size());
    std::vector<int> fill(start_.begin(), start_.end() - 1);
    for (std::size_t i = 0; i < pts.size(); ++i)
      items_[static_cast<std::size_t>(fill[static_cast<std::size_t>(cell_of[i])]++)] =
          static_cast<int>(i);
  }
  /// The nearest endpoint within `cell` of q, or -1.
  int nearest(const Eigen::Vector2d& q) const {
    const int cx = static_cast<int>(std::floor((q(0) - lo_(0)) / cell_));
    const int cy = static_cast<int>(std::floor((q(1) - lo_(1)) / cell_));
    int best = -1;
    double best_d2 = cell_ * cell_;
    for (int y = cy - 1; y <= cy + 1; ++y) {
      if (y < 0 || y >= h_) continue;
      for (int x = cx - 1; x <= cx + 1; ++x) {
        if (x < 0 || x >= w_) continue;
        const std::size_t c = static_cast<std::size_t>(y) * w_ + x;
        for (int k = start_[c]; k < start_[c + 1]; ++k) {
          const int i = items_[static_cast<std::size_t>(k)];
          const double d2 = (pts_[static_cast<std::size_t>(i)] - q).squaredNorm();
          if (d2 < best_d2) {
            best_d2 = d2;
            best = i;
          }
        }
      }
    }
    return best;
  }

 private:
  int bucket(const Eigen::Vector2d& p) const {
    const int x = std::min(w_ - 1, static_cast<int>(std::floor((p(0) - lo_(0)) / cell_)));
    const int y = std::min(h_ - 1, static_cast<int>(std::floor((p(1) - lo_(1)) / cell_)));
    return y * w_ + x;
  }
  const std::vector<Eigen::Vector2d>& pts_;
  double cell_;
  Eigen::Vector2d lo_;
  int w_ = 0, h_ = 0;
  std::vector<int> start_, items_;
};

struct Refinement {
  bool ok = false;
  Eigen::Vector3d pose = Eigen::Vector3d::Zero();
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();  // on the bounded subspace only
  int inliers = 0;
};

/// Point-to-line ICP (Censi, "An ICP variant using a point-to-line metric", ICRA 2008) from the
/// correlative estimate: each endpoint against the line through its nearest reference endpoint
/// and that one's closer neighbour on the same surface (adjacent beams, no range jump),
/// Gauss-Newton on the bounded subspace `basis` (3 x m: the directions the correlative response
/// bounds; the free ones stay where the correlative match put them), residuals trimmed at 3 robust
/// standard deviations. The covariance is the Gauss-Newton one, scaled by the residuals' own
/// variance and by the variance inflation of their correlation along the scan (neighbouring
/// endpoints on one surface share its modelling error: n of them do not carry n independent
/// measurements).
Refinement refine_point_to_line(const std::vector<Eigen::Vector2d>& ref,
                                const std::vector<int>& ref_beams,
                                const std::vector<Eigen::Vector2d>& pts,
                                const Eigen::Vector3d& start, const Eigen::MatrixXd& basis,
                                double gate) {
  Refinement out;
  const int m = static_cast<int>(basis.cols());
  if (m == 0 || ref.size() < 20 || pts.size() < 20) return out;
  const PointIndex index(ref, gate);
  auto same_surface = [&](int a, int b) {
    if (b < 0 || b >= static_cast<int>(ref.size())) return false;
    if (std::abs(ref_beams[static_cast<std::size_t>(a)] - ref_beams[static_cast<std::size_t>(b)]) !=
        1)
      return false;
    const Eigen::Vector2d& pa = ref[static_cast<std::size_t>(a)];
    const Eigen::Vector2d& pb = ref[static_cast<std::size_t>(b)];
    // Range jump: a depth edge between the beams, not a surface.
    return (pa - pb).norm() <= std::max(kRefineMaxGap, kRefineMaxGapRatio * pa.norm());
  };
  Eigen::Vector3d x = start;
  std::vector<double> r(pts.size());
  std::vector<Eigen::Vector3d> J(pts.size());
  std::vector<char> have(pts.size());
  double scale = gate / 3.0;
  bool converged = false;
  Eigen::MatrixXd H_b;
  double s2 = 0.0;
  int n_in = 0;
  std::vector<char> inlier(pts.size());
  for (int iter = 0; iter < kRefineIterations; ++iter) {
    const double c = std::cos(x(2)), s = std::sin(x(2));
    std::vector<double> absr;
    absr.reserve(pts.size());
    for (std::size_t i = 0; i < pts.size(); ++i) {
      have[i] = 0;
      const Eigen::Vector2d q(c * pts[i](0) - s * pts[i](1), s * pts[i](0) + c * pts[i](1));
      const Eigen::Vector2d p = q + x.head<2>();
      const int j = index.nearest(p);
      if (j < 0) continue;
      const bool prev = same_surface(j, j - 1), next = same_surface(j, j + 1);
      if (!prev && !next) continue;
      int k = prev ? j - 1 : j + 1;
      if (prev && next &&
          (ref[static_cast<std::size_t>(j + 1)] - p).squaredNorm() <
              (ref[static_cast<std::size_t>(j - 1)] - p).squaredNorm())
        k = j + 1;
      const Eigen::Vector2d d = ref[static_cast<std::size_t>(k)] - ref[static_cast<std::size_t>(j)];
      const Eigen::Vector2d n = Eigen::Vector2d(-d(1), d(0)).normalized();
      r[i] = n.dot(p - ref[static_cast<std::size_t>(j)]);
      J[i] = Eigen::Vector3d(n(0), n(1), n.dot(Eigen::Vector2d(-q(1), q(0))));
      have[i] = 1;
      absr.push_back(std::abs(r[i]));
    }
    if (absr.size() < 20) return out;
    // Robust scale: 1.4826 MAD, trimmed at 3 of it (never tighter than the floor).
    std::nth_element(absr.begin(), absr.begin() + absr.size() / 2, absr.end());
    scale = std::max(kRefineMinScale, 1.4826 * absr[absr.size() / 2]);
    Eigen::MatrixXd H = Eigen::MatrixXd::Zero(m, m);
    Eigen::VectorXd g = Eigen::VectorXd::Zero(m);
    double sr2 = 0.0;
    n_in = 0;
    for (std::size_t i = 0; i < pts.size(); ++i) {
      inlier[i] = have[i] && std::abs(r[i]) <= 3.0 * scale;
      if (!inlier[i]) continue;
      const Eigen::VectorXd Jb = basis.transpose() * J[i];
      H += Jb * Jb.transpose();
      g += Jb * r[i];
      sr2 += r[i] * r[i];
      ++n_in;
    }
    if (n_in < std::max(20, static_cast<int>(kRefineMinInlierFraction * pts.size()))) return out;
    const Eigen::LDLT<Eigen::MatrixXd> ldlt(H);
    if (ldlt.info() != Eigen::Success || ldlt.rcond() < 1e-12) return out;
    const Eigen::Vector3d dx = basis * ldlt.solve(-g);
    if (!dx.allFinite()) return out;
    H_b = H;
    s2 = sr2 / std::max(1, n_in - m);
    x += dx;
    // Converged: a step far below the sensor's noise (the associations can flip between two sets
    // a micrometre apart).
    if (dx.head<2>().norm() < 1e-4 && std::abs(dx(2)) < 3e-5) {
      converged = true;
      break;
    }
  }
  if (!converged) return out;
  // Lag-1 correlation of the residuals of consecutive inlier endpoints; the variance inflation of
  // an AR(1) sequence, (1 + rho) / (1 - rho).
  double num = 0.0, den = 0.0;
  for (std::size_t i = 0; i < pts.size(); ++i) {
    if (!inlier[i]) continue;
    den += r[i] * r[i];
    if (i + 1 < pts.size() && inlier[i + 1]) num += r[i] * r[i + 1];
  }
  const double rho = den > 0.0 ? std::min(kRefineMaxCorrelation, std::max(0.0, num / den)) : 0.0;
  const double inflation = (1.0 + rho) / (1.0 - rho);
  const Eigen::MatrixXd C_b = s2 * inflation * H_b.inverse();
  out.covariance = basis * C_b * basis.transpose();
  out.pose = x;
  out.inliers = n_in;
  out.ok = out.pose.allFinite() && out.covariance.allFinite();
  return out;
}

/// The PSD "maximum" of A and B on the subspace spanned by basis (3 x m, orthonormal columns):
/// B^(1/2) max(I, B^(-1/2) A B^(-1/2)) B^(1/2), never smaller than either.
Eigen::Matrix3d psd_max(const Eigen::Matrix3d& A, const Eigen::Matrix3d& B,
                        const Eigen::MatrixXd& basis) {
  const Eigen::MatrixXd a = basis.transpose() * A * basis, b = basis.transpose() * B * basis;
  const Eigen::LLT<Eigen::MatrixXd> llt(b);
  if (llt.info() != Eigen::Success) return A;
  const Eigen::MatrixXd L = llt.matrixL();
  const Eigen::MatrixXd Li = L.inverse();
  const Eigen::MatrixXd w = Li * a * Li.transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(0.5 * (w + w.transpose()));
  const Eigen::VectorXd d = es.eigenvalues().cwiseMax(1.0);
  const Eigen::MatrixXd c =
      L * es.eigenvectors() * d.asDiagonal() * es.eigenvectors().transpose() * L.transpose();
  return basis * c * basis.transpose();
}

}  // namespace

ScanLink match_scans(const CompactScan& reference, const CompactScan& scan, const Pose2& guess,
                     const BackendConfig& cfg) {
  ScanLink out;
  std::vector<int> ref_beams;
  const std::vector<Eigen::Vector2d> ref =
      near_points(reference, cfg.scan_link_max_range, &ref_beams);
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
  // The Gaussian is separable: exp(-(dx^2 + dy^2) / 2 sigma^2) = g(dx) g(dy), 2 (2k + 1) exp per
  // endpoint instead of (2k + 1)^2.
  std::vector<double> gx(static_cast<std::size_t>(2 * k + 1)), gy(gx.size());
  const double inv_two_var = 1.0 / (2.0 * sigma * sigma);
  for (const auto& p : ref) {
    const int cx = static_cast<int>(std::floor((p(0) - lo(0)) / res));
    const int cy = static_cast<int>(std::floor((p(1) - lo(1)) / res));
    for (int d = -k; d <= k; ++d) {
      const double ox = lo(0) + res * (cx + d + 0.5) - p(0);
      const double oy = lo(1) + res * (cy + d + 0.5) - p(1);
      gx[static_cast<std::size_t>(d + k)] = std::exp(-ox * ox * inv_two_var);
      gy[static_cast<std::size_t>(d + k)] = std::exp(-oy * oy * inv_two_var);
    }
    for (int dy = -k; dy <= k; ++dy) {
      const int y = cy + dy;
      if (y < 0 || y >= H) continue;
      const double g_y = gy[static_cast<std::size_t>(dy + k)];
      float* row = &field[static_cast<std::size_t>(y) * W];
      for (int dx = -k; dx <= k; ++dx) {
        const int x = cx + dx;
        if (x < 0 || x >= W) continue;
        const float v = static_cast<float>(g_y * gx[static_cast<std::size_t>(dx + k)]);
        row[x] = std::max(row[x], v);
      }
    }
  }
  const float log_empty = std::log(0.0f + static_cast<float>(kOutlierLikelihood));
  for (float& f : field)
    f = f > 0.0f ? std::log(f + static_cast<float>(kOutlierLikelihood)) : log_empty;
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
        if (score[idx] - score[best] < -27.7) continue;  // exp() < 1e-12 (ln 1e-12 = -27.63)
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
  Eigen::Vector3d rel(guess(0) + mean(0), guess(1) + mean(1), guess(2) + mean(2));
  if (cfg.scan_link_refine) {
    // Sub-cell refinement on the directions the response bounds.
    Eigen::MatrixXd basis(3, 3);
    int m = 0;
    for (int i = 0; i < 2; ++i) {
      if (ev(i) >= kUnconstrainedVariance) continue;
      basis.col(m++) << es.eigenvectors().col(i), 0.0;
    }
    if (!free_theta) basis.col(m++) = Eigen::Vector3d::UnitZ();
    const Refinement rf =
        refine_point_to_line(ref, ref_beams, pts, rel, basis.leftCols(m), 3.0 * sigma);
    // Converged near the correlative peak (within its search resolution): taken; else the
    // correlative estimate stays.
    const Eigen::Vector3d shift = rf.pose - rel;
    if (rf.ok && shift.head<2>().norm() <= 2.0 * std::max(res, sigma) &&
        std::abs(shift(2)) <= 2.0 * std::max(d_theta, sigma / kMaxStepRange)) {
      // Never more confident than the correlative response: the Gauss-Newton covariance sees only
      // the residuals' scatter, not what makes two real scans of one surface disagree (measured on
      // Intel and Orebro consecutive scans: the refined pose is 2-3 cm, 4 mrad from the reference
      // while the Hessian claims 1-2 mm, 1 mrad). In the correlative covariance's whitened frame,
      // the larger of the two on each axis of their joint eigenbasis.
      Eigen::Matrix3d c = psd_max(rf.covariance, cov, basis.leftCols(m));
      for (int i = 0; i < 2; ++i) {
        if (ev(i) < kUnconstrainedVariance) continue;
        Eigen::Vector3d v;
        v << es.eigenvectors().col(i), 0.0;
        c += kUnconstrainedVariance * v * v.transpose();
      }
      if (free_theta) c(2, 2) = kUnconstrainedVariance;
      cov = c;
      rel = rf.pose;
      out.refined = true;
    }
  }
  out.relative = Pose2(rel(0), rel(1), wrap_angle(rel(2)));
  out.covariance = 0.5 * (cov + cov.transpose());
  out.bounded = !free_xy && !free_theta;
  out.valid = out.relative.allFinite() && out.covariance.allFinite();
  return out;
}

}  // namespace slam_core
