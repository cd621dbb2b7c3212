// Depth image / point cloud -> planar "virtual" laser scan in the robot frame.
//
// Frames: camera optical frame (z forward, x right, y down); robot frame (x forward, y left, z up,
// z = 0 on the floor); T_robot_camera maps optical-frame points into the robot frame. The virtual
// scan's frame ("mount") sits at the camera's position projected to the floor, rotated by the
// camera's yaw (heading of its optical axis). A pixel (u, v) with depth d [m] is the optical-frame
// point d * ((u - cx) / fx, (v - cy) / fy, 1). Kept: points whose robot-frame z is in [min_height,
// max_height] and whose planar distance from the mount is in [range_min, range_max]; optionally
// thinned by pcl::VoxelGrid (voxel centroids). Bin i is centred at angle_min + i * angle_increment
// and spans half an increment either side; it holds the nearest kept point's planar range, NaN when
// empty. Depth 0, NaN and +-inf are no-returns.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "slam_core/line_extraction.hpp"

namespace slam_core {

struct DepthToScanConfig {
  double min_height = 0.05;  // [m] robot-frame z band kept: above the floor ...
  double max_height = 1.0;   // [m] ... and below what the robot can pass under
  double range_min = 0.45;   // [m] planar distance from the mount (camera's minimum depth)
  double range_max = 10.0;   // [m]
  double voxel_size = 0.0;   // [m] pcl::VoxelGrid leaf for the in-band points (0 = off)
  int num_bins = 0;          // bins of a depth image's scan, <= 32767 (0 = the most that leaves no
                     // bin between two columns: field of view / (1 / fx), e.g. 575 for 640 px)
  std::int64_t max_points =
      10000000;  // larger images / clouds are refused (error), bounding the work
};

struct PinholeIntrinsics {
  double fx = 0.0;  // [px]
  double fy = 0.0;  // [px]
  double cx = 0.0;  // [px]
  double cy = 0.0;  // [px]
};

struct VirtualScan {
  std::vector<float> ranges;  // [m], NaN for empty bins
  ScanGeometry geometry;
  SensorMount mount;  // in the robot frame, never upside down
};

/// Not thread-safe: from_depth_image caches per-pixel rays for the last (size, intrinsics, pose).
class DepthToScan {
 public:
  /// Throws std::invalid_argument naming the first bad field.
  explicit DepthToScan(const DepthToScanConfig& config);

  const DepthToScanConfig& config() const { return config_; }

  /// depth_mm: 16UC1 millimetres (0 = no return), row-major height x width. Beams span the centres
  /// of the first and last columns of a level camera.
  VirtualScan from_depth_image(const std::uint16_t* depth_mm, int width, int height,
                               const PinholeIntrinsics& intrinsics,
                               const Eigen::Matrix4d& T_robot_camera);
  /// depth_m: 32FC1 metres (0, NaN, inf = no return), row-major height x width.
  VirtualScan from_depth_image(const float* depth_m, int width, int height,
                               const PinholeIntrinsics& intrinsics,
                               const Eigen::Matrix4d& T_robot_camera);

  /// xyz: num_points optical-frame points, 3 floats each (NaN = no return); num_bins >= 2 beams
  /// from angle_min to angle_max inclusive [rad], in the mount frame.
  VirtualScan from_points(const float* xyz, std::size_t num_points,
                          const Eigen::Matrix4d& T_robot_camera, double angle_min, double angle_max,
                          int num_bins) const;

 private:
  template <typename Depth, typename ToMetres>
  VirtualScan from_depth(const Depth* depth, int width, int height,
                         const PinholeIntrinsics& intrinsics, const Eigen::Matrix4d& T_robot_camera,
                         ToMetres to_metres);
  void update_pixel_rays(int width, int height, const PinholeIntrinsics& intrinsics,
                         const Eigen::Matrix4d& T_robot_camera, double angle_min,
                         double angle_increment, int num_bins);

  DepthToScanConfig config_;
  // The ray of unit depth through pixel (u, v) in the mount frame is column[u] + row[v] (the
  // pinhole ray is linear in u and v); bin[v * width + u] is its bin (-1 = outside the field of
  // view).
  struct PixelRays {
    int width = 0, height = 0, num_bins = 0;
    PinholeIntrinsics intrinsics;
    Eigen::Matrix4d T_robot_camera = Eigen::Matrix4d::Zero();
    std::vector<Eigen::Vector3f> column, row;
    std::vector<std::int16_t> bin;
  } rays_;
};

}  // namespace slam_core
