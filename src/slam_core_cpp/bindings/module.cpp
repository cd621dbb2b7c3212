// The private module slam_core._core: thin bindings only. Users import the typed wrappers in slam_core.
#include <pybind11/pybind11.h>

#include "bindings.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "ekf_rgbd_slam's C++ core (private: use the slam_core package)";
  slam_core_bindings::init_lines(m);
  slam_core_bindings::init_ekf(m);
  slam_core_bindings::init_grid(m);
  slam_core_bindings::init_depth(m);
}
