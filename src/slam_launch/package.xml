<?xml version="1.0"?>
<package format="3">
  <name>slam_launch</name>
  <version>0.1.0</version>
  <description>Launch front-ends of ekf_rgbd_slam: on a robot, on a bag, in the built-in simulator.</description>
  <maintainer email="maintainers@ekf-rgbd-slam.invalid">ekf_rgbd_slam maintainers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>catkin</buildtool_depend>
  <exec_depend>ekf_rgbd_slam</exec_depend>
  <exec_depend>rosbag</exec_depend>
  <exec_depend>rviz</exec_depend>  <!-- rviz:=true; the robot needs it only with that -->
</package>
