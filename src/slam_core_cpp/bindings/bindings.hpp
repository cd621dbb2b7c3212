// One init function per component, each defined in its own translation unit.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <stdexcept>
#include <vector>

#include "slam_core/line_extraction.hpp"

// pybind11 2.6 renamed the module class to module_; Noetic's 2.4 only has module.
#if PYBIND11_VERSION_MAJOR == 2 && PYBIND11_VERSION_MINOR < 6
namespace pybind11 {
using module_ = module;
}  // namespace pybind11
#endif

namespace slam_core_bindings {
using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// Lines packed like slam_core.lines: rho (n), alpha (n), covariance (n, 3) = [var_rho, cov, var_alpha],
/// endpoints (n, 4) = [x0, y0, x1, y1] (robot frame).
std::vector<slam_core::LineSegment> unpack_lines(const Eigen::VectorXd& rho, const Eigen::VectorXd& alpha,
                                                 const RowMatrixXd& cov3, const RowMatrixXd& ends);
/// A 1-D array's elements copied out, so that the C++ work that follows may run with the GIL released.
template <typename T>
std::vector<T> copy_1d(const pybind11::array_t<T, pybind11::array::c_style | pybind11::array::forcecast>& a) {
  if (a.ndim() != 1) throw std::invalid_argument("ranges must be a 1-D array");
  return std::vector<T>(a.data(), a.data() + a.shape(0));
}

void init_backend(pybind11::module_& m);
void init_lines(pybind11::module_& m);
void init_ekf(pybind11::module_& m);
void init_grid(pybind11::module_& m);
void init_depth(pybind11::module_& m);
}  // namespace slam_core_bindings
