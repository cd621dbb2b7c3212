#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <stdexcept>

#include "bindings.hpp"
#include "slam_core/line_extraction.hpp"

namespace py = pybind11;
using namespace slam_core;

namespace slam_core_bindings {
namespace {

using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// Lines packed as arrays: rho (n), alpha (n), covariance (n, 2, 2), endpoints (n, 2, 2) = [[x0,
/// y0], [x1, y1]], num_points (n), residual_rms (n), index_span (n, 2) = [first, last];
/// unpack_lines reads the first four.
py::tuple pack(const std::vector<LineSegment>& lines) {
  // Built in their final shapes here, so the Python wrapper does no per-call reshaping.
  const py::ssize_t n = static_cast<py::ssize_t>(lines.size());
  py::array_t<double> rho(n), alpha(n), rms(n);
  py::array_t<int> support(n), span({n, py::ssize_t(2)});
  auto r = rho.mutable_unchecked<1>();
  auto a = alpha.mutable_unchecked<1>();
  auto q = rms.mutable_unchecked<1>();
  auto k = support.mutable_unchecked<1>();
  auto f = span.mutable_unchecked<2>();
  for (py::ssize_t i = 0; i < n; ++i) {
    const auto& l = lines[static_cast<std::size_t>(i)];
    r(i) = l.rho;
    a(i) = l.alpha;
    k(i) = l.num_points;
    q(i) = l.residual_rms;
    f(i, 0) = l.first_index;
    f(i, 1) = l.last_index;
  }
  const auto cov = stack_2x2(lines.size(), [&](std::size_t i) { return lines[i].covariance; });
  const auto ends = stack_2x2(
      lines.size(), [&](std::size_t i) { return segment_rows(lines[i].start, lines[i].end); });
  return py::make_tuple(rho, alpha, cov, ends, support, rms, span);
}

}  // namespace

void init_lines(py::module_& m) {
  py::enum_<LineMethod>(m, "LineMethod")
      .value("split_and_merge", LineMethod::kSplitAndMerge)
      .value("ransac", LineMethod::kRansac);

  py::class_<LineExtractorConfig>(m, "LineExtractorConfig")
      .def(py::init<>())
      .def_readwrite("method", &LineExtractorConfig::method)
      .def_readwrite("split_thres", &LineExtractorConfig::split_thres)
      .def_readwrite("inter_thres", &LineExtractorConfig::inter_thres)
      .def_readwrite("min_points", &LineExtractorConfig::min_points)
      .def_readwrite("dist_thres", &LineExtractorConfig::dist_thres)
      .def_readwrite("ang_thres", &LineExtractorConfig::ang_thres)
      .def_readwrite("range_sigma", &LineExtractorConfig::range_sigma)
      .def_readwrite("min_length", &LineExtractorConfig::min_length)
      .def_readwrite("max_beams", &LineExtractorConfig::max_beams)
      .def_readwrite("ransac_dist_thres", &LineExtractorConfig::ransac_dist_thres)
      .def_readwrite("ransac_max_iterations", &LineExtractorConfig::ransac_max_iterations)
      .def_readwrite("max_lines", &LineExtractorConfig::max_lines);

  py::class_<LineExtractor>(m, "LineExtractor")
      .def(py::init<const LineExtractorConfig&>(), py::arg("config"))
      .def(
          "extract",
          [](const LineExtractor& self,
             py::array_t<float, py::array::c_style | py::array::forcecast> ranges, double angle_min,
             double angle_increment, double range_min, double range_max, double mount_x,
             double mount_y, double mount_theta, bool upside_down) {
            if (ranges.ndim() != 1) throw std::invalid_argument("ranges must be a 1-D array");
            const ScanGeometry geometry{angle_min, angle_increment, range_min, range_max};
            const SensorMount mount{mount_x, mount_y, mount_theta, upside_down};
            std::vector<LineSegment> lines;
            {
              py::gil_scoped_release release;
              lines = self.extract(ranges.data(), static_cast<std::size_t>(ranges.shape(0)),
                                   geometry, mount);
            }
            return pack(lines);
          },
          py::arg("ranges"), py::arg("angle_min"), py::arg("angle_increment"), py::arg("range_min"),
          py::arg("range_max"), py::arg("mount_x") = 0.0, py::arg("mount_y") = 0.0,
          py::arg("mount_theta") = 0.0, py::arg("upside_down") = false,
          "Extract lines; returns (rho, alpha, covariance (n, 2, 2), endpoints (n, 2, 2), "
          "num_points, residual_rms, index_span (n, 2)).")
      .def(
          "extract_from_points",
          [](const LineExtractor& self, const RowMatrixXd& points, double origin_x,
             double origin_y) {
            if (points.cols() != 2) throw std::invalid_argument("points must have shape (n, 2)");
            std::vector<Eigen::Vector2d> pts(static_cast<std::size_t>(points.rows()));
            for (Eigen::Index i = 0; i < points.rows(); ++i)
              pts[static_cast<std::size_t>(i)] = points.row(i).transpose();
            std::vector<LineSegment> lines;
            {
              py::gil_scoped_release release;
              lines = self.extract_from_points(pts, Eigen::Vector2d(origin_x, origin_y));
            }
            return pack(lines);
          },
          py::arg("points"), py::arg("origin_x") = 0.0, py::arg("origin_y") = 0.0,
          "Extract lines from ordered points (robot frame) seen from the sensor at (origin_x, "
          "origin_y).");

  m.def(
      "fit_line_tls",
      [](const RowMatrixXd& points, double origin_x, double origin_y, double range_sigma) {
        if (points.cols() != 2 || points.rows() < 2)
          throw std::invalid_argument("points must have shape (n>=2, 2)");
        if (!points.allFinite()) throw std::invalid_argument("points must be finite");
        // Beyond this the sums of squares overflow (NaN lines past ~1e154 m).
        if (points.cwiseAbs().maxCoeff() > LineExtractor::kMaxCoordinate ||
            !std::isfinite(origin_x) || !std::isfinite(origin_y) ||
            std::abs(origin_x) > LineExtractor::kMaxCoordinate ||
            std::abs(origin_y) > LineExtractor::kMaxCoordinate) {
          throw std::invalid_argument("points and origin must lie within 1e12 m");
        }
        if (!(range_sigma > 0.0) || !(range_sigma <= 1e6))
          throw std::invalid_argument("range_sigma must be in (0, 1e6]");
        std::vector<Eigen::Vector2d> pts(static_cast<std::size_t>(points.rows()));
        for (Eigen::Index i = 0; i < points.rows(); ++i)
          pts[static_cast<std::size_t>(i)] = points.row(i).transpose();
        return pack({fit_line_tls(pts.data(), static_cast<int>(pts.size()),
                                  Eigen::Vector2d(origin_x, origin_y), range_sigma)});
      },
      py::arg("points"), py::arg("origin_x") = 0.0, py::arg("origin_y") = 0.0,
      py::arg("range_sigma") = 0.01,
      "Total-least-squares line fit with its (rho, alpha) covariance; same packing as "
      "LineExtractor.extract.");
}

}  // namespace slam_core_bindings
