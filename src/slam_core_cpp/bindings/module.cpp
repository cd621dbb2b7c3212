// The private module slam_core._core: thin bindings only. Users import the typed wrappers in
// slam_core.
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>

#include "bindings.hpp"
#include "slam_core/geometry.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "ekf_rgbd_slam's C++ core (private: use the slam_core package)";
  using slam_core::Pose2;
  m.def("wrap_angle", &slam_core::wrap_angle, pybind11::arg("angle"),
        "Wrap an angle [rad] to (-pi, pi].");
  m.def("compose", &slam_core::compose, pybind11::arg("a"), pybind11::arg("b"), "SE(2) a (+) b.");
  m.def("inverse", &slam_core::inverse, pybind11::arg("a"), "SE(2) (-)a.");
  m.def("between", &slam_core::between, pybind11::arg("a"), pybind11::arg("b"),
        "SE(2) (-)a (+) b.");
  slam_core_bindings::init_lines(m);
  slam_core_bindings::init_ekf(m);
  slam_core_bindings::init_grid(m);
  slam_core_bindings::init_depth(m);
  slam_core_bindings::init_backend(m);
}
