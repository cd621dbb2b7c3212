#include "bindings.hpp"

namespace slam_core_bindings {
void init_ekf(pybind11::module_& /*m*/) {}
}  // namespace slam_core_bindings
