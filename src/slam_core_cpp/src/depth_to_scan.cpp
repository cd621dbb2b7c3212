#include "slam_core/depth_to_scan.hpp"

#include <pcl/filters/voxel_grid.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "slam_core/geometry.hpp"

namespace slam_core {
namespace {

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

/// The camera pose split into the virtual scan's mount and the rotation from the optical frame into
/// the mount frame (whose z is the robot's, so a mount-frame point's z is its height above the
/// floor).
struct CameraInMount {
  Eigen::Matrix3d R_mount_camera;
  double height = 0.0;  // [m] camera z in the robot frame
  SensorMount mount;
};

CameraInMount camera_in_mount(const Eigen::Matrix4d& T_robot_camera) {
  require(T_robot_camera.allFinite(), "camera_pose must be finite");
  require(T_robot_camera.row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1), 1e-9),
          "camera_pose's last row must be [0, 0, 0, 1]");
  const Eigen::Matrix3d R = T_robot_camera.topLeftCorner<3, 3>();
  require((R.transpose() * R - Eigen::Matrix3d::Identity()).norm() < 1e-6 && R.determinant() > 0.0,
          "camera_pose's rotation must be orthonormal with determinant +1");
  const Eigen::Vector3d forward = R.col(2);  // optical axis in the robot frame
  require(std::hypot(forward(0), forward(1)) > 0.1,
          "camera looks within 6 deg of straight up or down: its heading (the scan's yaw) is "
          "undefined");
  CameraInMount c;
  const double yaw = std::atan2(forward(1), forward(0));
  c.R_mount_camera = Eigen::AngleAxisd(-yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix() * R;
  c.height = T_robot_camera(2, 3);
  c.mount = SensorMount{T_robot_camera(0, 3), T_robot_camera(1, 3), yaw, false};
  return c;
}

/// num_bins beams from angle_min, angle_increment apart; bin i takes angles within half an
/// increment of its beam.
struct AngularBins {
  double angle_min = 0.0;        // [rad]
  double angle_increment = 0.0;  // [rad], > 0
  int num_bins = 0;

  AngularBins(double angle_min_, double angle_max, int num_bins_)
      : angle_min(angle_min_), num_bins(num_bins_) {
    require(std::isfinite(angle_min_) && std::isfinite(angle_max) && angle_max > angle_min_,
            "need finite angle_min < angle_max");
    require(num_bins_ >= 2, "num_bins must be >= 2");
    angle_increment = (angle_max - angle_min_) / (num_bins_ - 1);
    require(angle_increment * num_bins_ <= 2.0 * kPi * (1.0 + 1e-9),
            "bins cover more than 2*pi: num_bins * angle_increment = " +
                std::to_string(angle_increment * num_bins_) + " rad");
  }

  /// Bin of the direction (x, y), -1 outside.
  int index(double x, double y) const {
    double a = std::atan2(y, x) - (angle_min - 0.5 * angle_increment);
    a -= 2.0 * kPi * std::floor(a / (2.0 * kPi));
    const int i = static_cast<int>(a / angle_increment);
    return i < num_bins ? i : -1;
  }
};

VirtualScan make_scan(std::vector<float> nearest, const AngularBins& bins,
                      const DepthToScanConfig& config, const SensorMount& mount) {
  for (float& r : nearest) {
    if (std::isinf(r)) r = std::numeric_limits<float>::quiet_NaN();
  }
  VirtualScan scan;
  scan.ranges = std::move(nearest);
  scan.geometry =
      ScanGeometry{bins.angle_min, bins.angle_increment, config.range_min, config.range_max};
  scan.mount = mount;
  return scan;
}

/// Nearest planar range per bin over in-band mount-frame points, voxel-filtered first when
/// configured.
std::vector<float> nearest_per_bin(const pcl::PointCloud<pcl::PointXYZ>::Ptr& in_band,
                                   const AngularBins& bins, const DepthToScanConfig& config) {
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud = in_band;
  if (config.voxel_size > 0.0 && !in_band->empty()) {
    cloud.reset(new pcl::PointCloud<pcl::PointXYZ>);
    pcl::VoxelGrid<pcl::PointXYZ> voxel_grid;
    voxel_grid.setInputCloud(in_band);
    const float leaf = static_cast<float>(config.voxel_size);
    voxel_grid.setLeafSize(leaf, leaf, leaf);
    voxel_grid.filter(*cloud);
  }
  std::vector<float> nearest(static_cast<std::size_t>(bins.num_bins),
                             std::numeric_limits<float>::infinity());
  for (const auto& p : cloud->points) {
    const double r = std::hypot(p.x, p.y);
    if (r < config.range_min || r > config.range_max) continue;
    const int b = bins.index(p.x, p.y);
    if (b >= 0) nearest[b] = std::min(nearest[b], static_cast<float>(r));
  }
  return nearest;
}

}  // namespace

DepthToScan::DepthToScan(const DepthToScanConfig& config) : config_(config) {
  const auto& c = config_;
  require(std::isfinite(c.min_height) && std::isfinite(c.max_height) && c.min_height < c.max_height,
          "need finite min_height < max_height");
  require(std::isfinite(c.range_min) && std::isfinite(c.range_max) && c.range_min >= 0.0 &&
              c.range_max > c.range_min,
          "need finite 0 <= range_min < range_max");
  require(std::isfinite(c.voxel_size) && c.voxel_size >= 0.0, "voxel_size must be >= 0");
  require(c.num_bins == 0 || (c.num_bins >= 2 && c.num_bins <= 32767),
          "num_bins must be 0 (one per column) or in [2, 32767]");
  require(c.max_points > 0, "max_points must be > 0");
}

void DepthToScan::update_pixel_rays(int width, int height, const PinholeIntrinsics& k,
                                    const Eigen::Matrix4d& T_robot_camera, double angle_min,
                                    double angle_increment, int num_bins) {
  PixelRays& r = rays_;
  if (r.width == width && r.height == height && r.num_bins == num_bins && r.intrinsics.fx == k.fx &&
      r.intrinsics.fy == k.fy && r.intrinsics.cx == k.cx && r.intrinsics.cy == k.cy &&
      r.T_robot_camera == T_robot_camera) {
    return;
  }
  const CameraInMount cam = camera_in_mount(T_robot_camera);
  const AngularBins bins(angle_min, angle_min + angle_increment * (num_bins - 1), num_bins);
  const Eigen::Matrix3f R = cam.R_mount_camera.cast<float>();
  r.column.resize(static_cast<std::size_t>(width));
  r.row.resize(static_cast<std::size_t>(height));
  for (int u = 0; u < width; ++u) r.column[u] = R.col(0) * static_cast<float>((u - k.cx) / k.fx);
  for (int v = 0; v < height; ++v)
    r.row[v] = R.col(1) * static_cast<float>((v - k.cy) / k.fy) + R.col(2);
  // Bin b is the wedge from edge[b] to edge[b + 1], narrower than pi: two cross products test
  // membership.
  std::vector<Eigen::Vector2d> edge(static_cast<std::size_t>(num_bins) + 1);
  for (int b = 0; b <= num_bins; ++b) {
    const double a = angle_min + (b - 0.5) * angle_increment;
    edge[b] = Eigen::Vector2d(std::cos(a), std::sin(a));
  }
  auto in_bin = [&](int b, double x, double y) {
    return b >= 0 && b < num_bins && edge[b](0) * y - edge[b](1) * x >= 0.0 &&
           edge[b + 1](0) * y - edge[b + 1](1) * x < 0.0;
  };
  r.bin.resize(static_cast<std::size_t>(width) * static_cast<std::size_t>(height));
  for (int v = 0; v < height; ++v) {
    int b = -1;
    for (int u = 0; u < width; ++u) {
      // The direction of a pixel's point in the mount frame does not depend on its depth. Along a
      // row it turns monotonically (a line's direction seen from a point off it), mostly by less
      // than a bin: try the previous pixel's bin and its neighbours before the atan2.
      const Eigen::Vector3f ray = r.column[u] + r.row[v];
      const double x = ray(0), y = ray(1);
      if (!in_bin(b, x, y)) {
        if (in_bin(b - 1, x, y)) {
          --b;
        } else if (in_bin(b + 1, x, y)) {
          ++b;
        } else {
          b = bins.index(x, y);
        }
      }
      r.bin[static_cast<std::size_t>(v) * width + u] = static_cast<std::int16_t>(b);
    }
  }
  r.width = width;
  r.height = height;
  r.num_bins = num_bins;
  r.intrinsics = k;
  r.T_robot_camera = T_robot_camera;
}

template <typename Depth, typename ToMetres>
VirtualScan DepthToScan::from_depth(const Depth* depth, int width, int height,
                                    const PinholeIntrinsics& k,
                                    const Eigen::Matrix4d& T_robot_camera, ToMetres to_metres) {
  require(width >= 2 && height >= 1, "depth image must be at least 2 pixels wide");
  require(config_.num_bins > 0 || width <= 32767,
          "depth image wider than 32767 columns needs num_bins");
  require(static_cast<double>(width) * height <= static_cast<double>(config_.max_points),
          "depth image has " + std::to_string(static_cast<double>(width) * height) +
              " pixels, more than max_points=" + std::to_string(config_.max_points));
  require(std::isfinite(k.fx) && std::isfinite(k.fy) && std::isfinite(k.cx) &&
              std::isfinite(k.cy) && k.fx > 0.0 && k.fy > 0.0,
          "need finite intrinsics with fx, fy > 0");
  const CameraInMount cam = camera_in_mount(T_robot_camera);
  // Beams through the centres of the first and last columns of a level camera. By default the
  // increment is the widest angle between neighbouring columns (at the principal point), so no bin
  // falls between two columns.
  const double angle_min = -std::atan2(width - 1 - k.cx, k.fx), angle_max = std::atan2(k.cx, k.fx);
  const int num_bins = config_.num_bins > 0
                           ? config_.num_bins
                           : 1 + static_cast<int>(std::floor((angle_max - angle_min) /
                                                             (2.0 * std::atan2(0.5, k.fx))));
  const AngularBins bins(angle_min, angle_max, num_bins);
  update_pixel_rays(width, height, k, T_robot_camera, bins.angle_min, bins.angle_increment,
                    num_bins);

  const float height_offset = static_cast<float>(cam.height);
  const float min_z = static_cast<float>(config_.min_height),
              max_z = static_cast<float>(config_.max_height);
  const float inf = std::numeric_limits<float>::infinity();
  if (config_.voxel_size > 0.0) {
    pcl::PointCloud<pcl::PointXYZ>::Ptr in_band(new pcl::PointCloud<pcl::PointXYZ>);
    for (int v = 0; v < height; ++v) {
      const Depth* depth_row = depth + static_cast<std::size_t>(v) * width;
      for (int u = 0; u < width; ++u) {
        const float d = to_metres(depth_row[u]);
        if (!(d > 0.0f && d < inf)) continue;
        const Eigen::Vector3f p = d * (rays_.column[u] + rays_.row[v]);
        const float z = p(2) + height_offset;
        if (z < min_z || z > max_z) continue;
        in_band->push_back(pcl::PointXYZ(p(0), p(1), z));
      }
    }
    return make_scan(nearest_per_bin(in_band, bins, config_), bins, config_, cam.mount);
  }
  // Squared planar ranges until the end: no square root per pixel.
  const float range_min_sq = static_cast<float>(config_.range_min * config_.range_min);
  const float range_max_sq = static_cast<float>(config_.range_max * config_.range_max);
  std::vector<float> nearest(static_cast<std::size_t>(num_bins), inf);
  for (int v = 0; v < height; ++v) {
    const std::size_t row_start = static_cast<std::size_t>(v) * width;
    const Depth* depth_row = depth + row_start;
    const std::int16_t* bin_row = rays_.bin.data() + row_start;
    const Eigen::Vector3f row = rays_.row[v];
    for (int u = 0; u < width; ++u) {
      const float d = to_metres(depth_row[u]);
      if (!(d > 0.0f && d < inf)) continue;
      const Eigen::Vector3f& column = rays_.column[u];
      const float z = d * (column(2) + row(2)) + height_offset;
      const float x = d * (column(0) + row(0)), y = d * (column(1) + row(1));
      const float r_sq = x * x + y * y;
      const std::int16_t b = bin_row[u];
      if (z < min_z || z > max_z || r_sq < range_min_sq || r_sq > range_max_sq || b < 0) continue;
      nearest[b] = std::min(nearest[b], r_sq);
    }
  }
  for (float& r : nearest) r = std::sqrt(r);
  return make_scan(std::move(nearest), bins, config_, cam.mount);
}

VirtualScan DepthToScan::from_depth_image(const std::uint16_t* depth_mm, int width, int height,
                                          const PinholeIntrinsics& intrinsics,
                                          const Eigen::Matrix4d& T_robot_camera) {
  return from_depth(depth_mm, width, height, intrinsics, T_robot_camera,
                    [](std::uint16_t mm) { return 0.001f * static_cast<float>(mm); });
}

VirtualScan DepthToScan::from_depth_image(const float* depth_m, int width, int height,
                                          const PinholeIntrinsics& intrinsics,
                                          const Eigen::Matrix4d& T_robot_camera) {
  return from_depth(depth_m, width, height, intrinsics, T_robot_camera, [](float m) { return m; });
}

VirtualScan DepthToScan::from_points(const float* xyz, std::size_t num_points,
                                     const Eigen::Matrix4d& T_robot_camera, double angle_min,
                                     double angle_max, int num_bins) const {
  require(num_points <= static_cast<std::size_t>(config_.max_points),
          "cloud has " + std::to_string(num_points) +
              " points, more than max_points=" + std::to_string(config_.max_points));
  const CameraInMount cam = camera_in_mount(T_robot_camera);
  const AngularBins bins(angle_min, angle_max, num_bins);
  const Eigen::Matrix3f R = cam.R_mount_camera.cast<float>();
  const float height_offset = static_cast<float>(cam.height);
  pcl::PointCloud<pcl::PointXYZ>::Ptr in_band(new pcl::PointCloud<pcl::PointXYZ>);
  for (std::size_t i = 0; i < num_points; ++i) {
    const Eigen::Map<const Eigen::Vector3f> p_camera(xyz + 3 * i);
    if (!p_camera.allFinite()) continue;
    Eigen::Vector3f p = R * p_camera;
    p(2) += height_offset;
    if (p(2) < config_.min_height || p(2) > config_.max_height) continue;
    in_band->push_back(pcl::PointXYZ(p(0), p(1), p(2)));
  }
  return make_scan(nearest_per_bin(in_band, bins, config_), bins, config_, cam.mount);
}

}  // namespace slam_core
