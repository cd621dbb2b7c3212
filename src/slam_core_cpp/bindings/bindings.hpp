// One init function per component, each defined in its own translation unit.
#pragma once

#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <vector>

#include "slam_core/line_extraction.hpp"

namespace slam_core_bindings {
using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// Lines packed like slam_core.lines: rho (n), alpha (n), covariance (n, 3) = [var_rho, cov, var_alpha],
/// endpoints (n, 4) = [x0, y0, x1, y1] (robot frame).
std::vector<slam_core::LineSegment> unpack_lines(const Eigen::VectorXd& rho, const Eigen::VectorXd& alpha,
                                                 const RowMatrixXd& cov3, const RowMatrixXd& ends);
void init_backend(pybind11::module_& m);
void init_lines(pybind11::module_& m);
void init_ekf(pybind11::module_& m);
void init_grid(pybind11::module_& m);
void init_depth(pybind11::module_& m);
}  // namespace slam_core_bindings
