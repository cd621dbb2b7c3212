// One init function per component, each defined in its own translation unit.
#pragma once

#include <pybind11/pybind11.h>

// pybind11 2.6 renamed the module class to module_; Noetic's 2.4 only has module.
#if PYBIND11_VERSION_MAJOR == 2 && PYBIND11_VERSION_MINOR < 6
namespace pybind11 {
using module_ = module;
}  // namespace pybind11
#endif

namespace slam_core_bindings {
void init_lines(pybind11::module_& m);
void init_ekf(pybind11::module_& m);
void init_grid(pybind11::module_& m);
void init_depth(pybind11::module_& m);
}  // namespace slam_core_bindings
