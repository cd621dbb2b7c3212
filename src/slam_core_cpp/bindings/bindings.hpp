// One init function per component, each defined in its own translation unit.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <cmath>
#include <stdexcept>
#include <string>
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
using DoubleArray =
    pybind11::array_t<double, pybind11::array::c_style | pybind11::array::forcecast>;

// Every 2x2 block crosses the binding as an (n, 2, 2) array: covariances of (rho, alpha)
// (symmetric) and segments [[x0, y0], [x1, y1]].

/// Lines packed like slam_core.lines.LineSet: rho (n), alpha (n), covariance (n, 2, 2), endpoints
/// (n, 2, 2) (robot frame). std::invalid_argument for other shapes or a covariance that is not
/// symmetric. Needs the GIL.
std::vector<slam_core::LineSegment> unpack_lines(const Eigen::VectorXd& rho,
                                                 const Eigen::VectorXd& alpha,
                                                 const DoubleArray& covariance,
                                                 const DoubleArray& endpoints);

/// The (n, 2, 2) array of block(0) .. block(n - 1) (each an Eigen::Matrix2d).
template <typename F>
pybind11::array_t<double> stack_2x2(std::size_t n, F block) {
  const pybind11::ssize_t two = 2;
  pybind11::array_t<double> out({static_cast<pybind11::ssize_t>(n), two, two});
  auto o = out.mutable_unchecked<3>();
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Matrix2d b = block(i);
    const auto k = static_cast<pybind11::ssize_t>(i);
    o(k, 0, 0) = b(0, 0);
    o(k, 0, 1) = b(0, 1);
    o(k, 1, 0) = b(1, 0);
    o(k, 1, 1) = b(1, 1);
  }
  return out;
}

/// The rows of m, each a row-major r x c block, as an (n, r, c) array (the same numbers).
template <typename Matrix>
pybind11::array_t<double> row_blocks(const Matrix& m, pybind11::ssize_t r, pybind11::ssize_t c) {
  const pybind11::ssize_t n = static_cast<pybind11::ssize_t>(m.rows());
  if (n > 0 && static_cast<pybind11::ssize_t>(m.cols()) != r * c) {
    throw std::logic_error("row_blocks: rows are not r x c blocks");
  }
  pybind11::array_t<double> out({n, r, c});
  double* o = out.mutable_data();
  for (pybind11::ssize_t i = 0; i < n; ++i) {
    for (pybind11::ssize_t k = 0; k < r * c; ++k) *o++ = m(i, k);
  }
  return out;
}

/// An (n, r, c) array as n rows of r * c (row-major blocks); std::invalid_argument naming the field
/// for another shape. Needs the GIL.
RowMatrixXd rows_of_blocks(const DoubleArray& a, pybind11::ssize_t r, pybind11::ssize_t c,
                           const char* name);

/// Property `name` of cls over a matrix member whose rows are row-major r x c blocks: Python reads
/// and writes (n, r, c) arrays.
template <typename Class, typename Matrix>
void def_row_blocks(pybind11::class_<Class>& cls, const char* name, Matrix Class::*member,
                    pybind11::ssize_t r, pybind11::ssize_t c, const char* doc) {
  cls.def_property(
      name, [member, r, c](const Class& s) { return row_blocks(s.*member, r, c); },
      [member, r, c, name](Class& s, const DoubleArray& a) {
        s.*member = rows_of_blocks(a, r, c, name);
      },
      doc);
}

/// numpy.allclose(c01, c10) (rtol 1e-9, atol 1e-15): a covariance's off-diagonal pair agrees.
inline bool symmetric_pair(double c01, double c10) {
  return c01 == c10 || std::abs(c01 - c10) <= 1e-15 + 1e-9 * std::abs(c10);
}

/// The 2x2 block [[a0, a1], [b0, b1]] of two points a, b (a segment's endpoints as rows).
inline Eigen::Matrix2d segment_rows(const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  return (Eigen::Matrix2d() << a(0), a(1), b(0), b(1)).finished();
}
/// A 1-D array's elements copied out, so that the C++ work that follows may run with the GIL
/// released.
template <typename T>
std::vector<T> copy_1d(
    const pybind11::array_t<T, pybind11::array::c_style | pybind11::array::forcecast>& a) {
  if (a.ndim() != 1) throw std::invalid_argument("ranges must be a 1-D array");
  return std::vector<T>(a.data(), a.data() + a.shape(0));
}

void init_backend(pybind11::module_& m);
void init_lines(pybind11::module_& m);
void init_ekf(pybind11::module_& m);
void init_grid(pybind11::module_& m);
void init_depth(pybind11::module_& m);
}  // namespace slam_core_bindings
