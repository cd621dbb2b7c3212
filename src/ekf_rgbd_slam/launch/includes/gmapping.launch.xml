<!-- Same arguments as turtlebot_navigation's includes/gmapping/gmapping.launch.xml: a TurtleBot user points
     custom_gmapping_launch_file at this file (or includes it in place of GMapping's) and nothing else changes. -->
<launch>
  <arg name="scan_topic" default="scan"/>
  <arg name="base_frame" default="base_footprint"/>
  <arg name="odom_frame" default="odom"/>
  <arg name="config" default="$(find ekf_rgbd_slam)/config/kinect.yaml"/>

  <include file="$(find ekf_rgbd_slam)/launch/ekf_rgbd_slam.launch">
    <arg name="scan_topic" value="$(arg scan_topic)"/>
    <arg name="base_frame" value="$(arg base_frame)"/>
    <arg name="odom_frame" value="$(arg odom_frame)"/>
    <arg name="config" value="$(arg config)"/>
    <arg name="node_name" value="slam_gmapping"/>
  </include>
</launch>
