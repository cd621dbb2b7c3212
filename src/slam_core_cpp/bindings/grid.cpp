#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstdint>

#include "bindings.hpp"
#include "slam_core/occupancy_grid.hpp"

namespace py = pybind11;
using namespace slam_core;

namespace slam_core_bindings {

void init_grid(py::module_& m) {
  py::class_<GridConfig>(m, "GridConfig")
      .def(py::init<>())
      .def_readwrite("resolution", &GridConfig::resolution)
      .def_readwrite("xmin", &GridConfig::xmin)
      .def_readwrite("ymin", &GridConfig::ymin)
      .def_readwrite("xmax", &GridConfig::xmax)
      .def_readwrite("ymax", &GridConfig::ymax)
      .def_readwrite("max_urange", &GridConfig::max_urange)
      .def_readwrite("no_return_clear_range", &GridConfig::no_return_clear_range)
      .def_readwrite("log_odds_hit", &GridConfig::log_odds_hit)
      .def_readwrite("log_odds_miss", &GridConfig::log_odds_miss)
      .def_readwrite("log_odds_min", &GridConfig::log_odds_min)
      .def_readwrite("log_odds_max", &GridConfig::log_odds_max)
      .def_readwrite("occ_thresh", &GridConfig::occ_thresh)
      .def_readwrite("hit_ratio", &GridConfig::hit_ratio)
      .def_readwrite("grow_margin", &GridConfig::grow_margin)
      .def_readwrite("max_cells", &GridConfig::max_cells)
      .def_readwrite("max_beams", &GridConfig::max_beams);

  py::class_<OccupancyGrid>(m, "OccupancyGrid")
      .def(py::init<const GridConfig&>(), py::arg("config"))
      .def(
          "integrate_scan",
          [](OccupancyGrid& self, double x, double y, double theta,
             py::array_t<float, py::array::c_style | py::array::forcecast> ranges, double angle_min,
             double angle_increment, double range_min, double range_max, double mount_x,
             double mount_y, double mount_theta, bool upside_down) {
            const ScanGeometry geometry{angle_min, angle_increment, range_min, range_max};
            const SensorMount mount{mount_x, mount_y, mount_theta, upside_down};
            const std::vector<float> r_copy = copy_1d(ranges);
            IntegrateResult r;
            {
              // Pure C++ from here (the ranges are copied): the Python wrapper's lock keeps one
              // grid to one thread.
              py::gil_scoped_release release;
              r = self.integrate_scan(Pose2(x, y, theta), r_copy.data(), r_copy.size(), geometry,
                                      mount);
            }
            return py::make_tuple(r.grown, r.growth_refused);
          },
          py::arg("x"), py::arg("y"), py::arg("theta"), py::arg("ranges"), py::arg("angle_min"),
          py::arg("angle_increment"), py::arg("range_min"), py::arg("range_max"),
          py::arg("mount_x") = 0.0, py::arg("mount_y") = 0.0, py::arg("mount_theta") = 0.0,
          py::arg("upside_down") = false,
          "Integrate one scan at robot pose (x, y, theta) in the map frame; returns (grown, "
          "growth_refused).")
      .def(
          "info",
          [](const OccupancyGrid& self) {
            const GridInfo i = self.info();
            return py::make_tuple(i.width, i.height, i.resolution, i.origin_x, i.origin_y);
          },
          "(width, height, resolution, origin_x, origin_y)")
      .def(
          "to_ros_data",
          [](const OccupancyGrid& self) {
            const GridInfo i = self.info();
            py::array_t<std::int8_t> out(static_cast<py::ssize_t>(i.width) *
                                         static_cast<py::ssize_t>(i.height));
            std::int8_t* data = out.mutable_data();
            {
              py::gil_scoped_release release;  // `out` is not visible to any other thread yet
              self.to_ros_data(data);
            }
            return out;
          },
          "Row-major int8 cells: -1 unknown, 0 free, 100 occupied.")
      .def(
          "log_odds",
          [](const OccupancyGrid& self) {
            const GridInfo i = self.info();
            py::array_t<float> out({i.height, i.width});
            float* data = out.mutable_data();
            {
              py::gil_scoped_release release;
              self.to_log_odds(data);
            }
            return out;
          },
          "(height, width) float32 copy of the log odds.")
      .def("allocated_cells", &OccupancyGrid::allocated_cells,
           "cells held in memory (tiles x 64^2)")
      .def("reset", &OccupancyGrid::reset, py::call_guard<py::gil_scoped_release>());
}

}  // namespace slam_core_bindings
