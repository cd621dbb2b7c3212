<!-- Off-board SLAM, workstation side: the SLAM node and rviz, against the robot's master (ROS_MASTER_URI=
     http://ROBOT:11311, ROS_IP=WORKSTATION; README "Off-board SLAM"). Scans and odometry tf come over the network;
     map, map -> odom tf and ~pose go back. The robot side: the robot's drivers, or offboard_robot.launch. -->
<launch>
  <arg name="scan_topic" default="scan"/>
  <arg name="base_frame" default="base_footprint"/>
  <arg name="config" default="$(find ekf_rgbd_slam)/config/kinect.yaml"/>
  <arg name="rviz" default="true"/>

  <include file="$(find ekf_rgbd_slam)/launch/ekf_rgbd_slam.launch">
    <arg name="scan_topic" value="$(arg scan_topic)"/>
    <arg name="base_frame" value="$(arg base_frame)"/>
    <arg name="config" value="$(arg config)"/>
    <arg name="depth_image_topic" value="camera/depth/image_raw"/>
    <arg name="depth_info_topic" value="camera/depth/camera_info"/>
    <arg name="points_topic" value="camera/depth/points"/>
  </include>

  <include if="$(arg rviz)" file="$(dirname)/includes/rviz.launch.xml"/>
</launch>
