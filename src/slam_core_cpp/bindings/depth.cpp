#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstdint>
#include <vector>

#include "bindings.hpp"
#include "slam_core/depth_to_scan.hpp"

namespace py = pybind11;
using namespace slam_core;

namespace slam_core_bindings {
namespace {

/// (ranges, angle_min, angle_increment, range_min, range_max, mount_x, mount_y, mount_theta)
py::tuple pack(const VirtualScan& s) {
  py::array_t<float> ranges(static_cast<py::ssize_t>(s.ranges.size()));
  std::copy(s.ranges.begin(), s.ranges.end(), ranges.mutable_data());
  return py::make_tuple(ranges, s.geometry.angle_min, s.geometry.angle_increment,
                        s.geometry.range_min, s.geometry.range_max, s.mount.x, s.mount.y,
                        s.mount.theta);
}

template <typename Depth>
py::tuple from_depth_image(DepthToScan& self, py::array_t<Depth, py::array::c_style> depth,
                           double fx, double fy, double cx, double cy,
                           const Eigen::Matrix4d& camera_pose) {
  if (depth.ndim() != 2) throw std::invalid_argument("depth must be a 2-D (height, width) array");
  const PinholeIntrinsics intrinsics{fx, fy, cx, cy};
  const int width = static_cast<int>(depth.shape(1)), height = static_cast<int>(depth.shape(0));
  const std::vector<Depth> pixels(depth.data(), depth.data() + depth.size());
  VirtualScan scan;
  {
    // Pure C++ on the copied pixels; the Python wrapper's lock keeps the per-pixel ray cache to one
    // thread.
    py::gil_scoped_release release;
    scan = self.from_depth_image(pixels.data(), width, height, intrinsics, camera_pose);
  }
  return pack(scan);
}

}  // namespace

void init_depth(py::module_& m) {
  py::class_<DepthToScanConfig>(m, "DepthToScanConfig")
      .def(py::init<>())
      .def_readwrite("min_height", &DepthToScanConfig::min_height)
      .def_readwrite("max_height", &DepthToScanConfig::max_height)
      .def_readwrite("range_min", &DepthToScanConfig::range_min)
      .def_readwrite("range_max", &DepthToScanConfig::range_max)
      .def_readwrite("voxel_size", &DepthToScanConfig::voxel_size)
      .def_readwrite("num_bins", &DepthToScanConfig::num_bins)
      .def_readwrite("max_points", &DepthToScanConfig::max_points);

  const char* packing =
      "Returns (ranges, angle_min, angle_increment, range_min, range_max, mount_x, mount_y, "
      "mount_theta).";
  py::class_<DepthToScan>(m, "DepthToScan")
      .def(py::init<const DepthToScanConfig&>(), py::arg("config"))
      .def("from_depth_image_mm", &from_depth_image<std::uint16_t>, py::arg("depth"), py::arg("fx"),
           py::arg("fy"), py::arg("cx"), py::arg("cy"), py::arg("camera_pose"), packing)
      .def("from_depth_image_m", &from_depth_image<float>, py::arg("depth"), py::arg("fx"),
           py::arg("fy"), py::arg("cx"), py::arg("cy"), py::arg("camera_pose"), packing)
      .def(
          "from_points",
          [](const DepthToScan& self,
             py::array_t<float, py::array::c_style | py::array::forcecast> points,
             const Eigen::Matrix4d& camera_pose, double angle_min, double angle_max, int num_bins) {
            if (points.ndim() != 2 || points.shape(1) != 3)
              throw std::invalid_argument("points must have shape (n, 3)");
            VirtualScan scan;
            {
              py::gil_scoped_release release;
              scan = self.from_points(points.data(), static_cast<std::size_t>(points.shape(0)),
                                      camera_pose, angle_min, angle_max, num_bins);
            }
            return pack(scan);
          },
          py::arg("points"), py::arg("camera_pose"), py::arg("angle_min"), py::arg("angle_max"),
          py::arg("num_bins"), packing);
}

}  // namespace slam_core_bindings
