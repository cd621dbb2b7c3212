// One init function per component, each defined in its own translation unit.
#pragma once

#include <pybind11/pybind11.h>

namespace slam_core_bindings {
void init_lines(pybind11::module_& m);
void init_ekf(pybind11::module_& m);
void init_grid(pybind11::module_& m);
void init_depth(pybind11::module_& m);
}  // namespace slam_core_bindings
