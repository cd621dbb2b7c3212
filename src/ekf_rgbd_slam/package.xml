<?xml version="1.0"?>
<package format="3">
  <name>ekf_rgbd_slam</name>
  <version>0.1.0</version>
  <description>
    EKF line-feature 2D SLAM for wheeled robots with odometry and a depth camera or planar laser, publishing an
    occupancy grid exactly as slam_gmapping does (drop-in replacement), plus the built-in 2D simulator and the
    offline tools (bag runner, CARMEN converter, accuracy scoring).
  </description>
  <maintainer email="maintainers@ekf-rgbd-slam.invalid">ekf_rgbd_slam maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>
  <build_depend condition="$ROS_PYTHON_VERSION == 3">python3-setuptools</build_depend>

  <!-- The node and the simulator -->
  <exec_depend>slam_core_cpp</exec_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>genpy</exec_depend>
  <exec_depend>rosgraph</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>map_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>tf2_py</exec_depend>
  <exec_depend>message_filters</exec_depend>
  <exec_depend>rosbag</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-numpy</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-yaml</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-rospkg</exec_depend>
  <!-- The offline tools (slam_offline, carmen_to_bag, score_trajectory, sim_record): bag I/O, map.png, scoring.
       python3-evo-pip is not in rosdistro's rosdep: add rosdep/ekf_rgbd_slam.yaml to the sources (README). -->
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-rosbags-pip</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-tqdm</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-matplotlib</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-scipy</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-evo-pip</exec_depend>

  <test_depend>rostest</test_depend>
  <test_depend>tf2_msgs</test_depend>
  <test_depend>roslaunch</test_depend>
  <test_depend>rosbash</test_depend>
  <test_depend>rviz</test_depend>
  <test_depend>xvfb</test_depend>
  <test_depend>imagemagick</test_depend>
  <test_depend condition="$ROS_PYTHON_VERSION == 3">python3-pytest</test_depend>
  <test_depend condition="$ROS_PYTHON_VERSION == 3">python3-pytest-timeout</test_depend>
  <test_depend condition="$ROS_PYTHON_VERSION == 3">python3-hypothesis</test_depend>
  <test_depend condition="$ROS_PYTHON_VERSION == 3">python3-catkin-pkg</test_depend>
</package>
