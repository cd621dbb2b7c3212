<?xml version="1.0"?>
<package format="3">
  <name>slam_core_cpp</name>
  <version>0.1.0</version>
  <description>
    The ROS-free performance core of ekf_rgbd_slam: split-and-merge and RANSAC line extraction, the EKF line-map
    estimator, the log-odds occupancy grid and depth-to-scan conversion (C++14, Eigen, PCL), with a thin private
    pybind11 module and typed Python wrappers (package slam_core).
  </description>
  <maintainer email="maintainers@ekf-rgbd-slam.invalid">ekf_rgbd_slam maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>
  <build_depend>pybind11-dev</build_depend>
  <build_depend>eigen</build_depend>
  <build_depend>libpcl-all-dev</build_depend>
  <build_depend>libceres-dev</build_depend>
  <build_export_depend>eigen</build_export_depend>
  <build_export_depend>libpcl-all-dev</build_export_depend>
  <exec_depend>libpcl-all</exec_depend>
  <exec_depend>libceres-dev</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-numpy</exec_depend>
  <test_depend condition="$ROS_PYTHON_VERSION == 3">python3-pytest</test_depend>
</package>
