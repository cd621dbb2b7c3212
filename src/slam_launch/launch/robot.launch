<!-- On a robot: the driver publishes scan and odom -> base tf; this starts the SLAM node (and rviz if asked).
     TurtleBot 2 + Kinect: run depthimage_to_laserscan (turtlebot_bringup 3dsensor.launch) or set config:=
     .../kinect_depth.yaml to map from the depth image directly (.../kinect_points.yaml: from its point cloud). -->
<launch>
  <arg name="scan_topic" default="scan"/>
  <arg name="base_frame" default="" doc="empty: the config YAML's base_frame"/>
  <arg name="odom_frame" default="" doc="empty: the config YAML's odom_frame"/>
  <arg name="map_frame" default="" doc="empty: the config YAML's map_frame"/>
  <arg name="config" default="$(find ekf_rgbd_slam)/config/kinect.yaml"/>
  <arg name="rviz" default="false"/>
  <arg name="depth_image_topic" default="/camera/depth/image_raw" doc="used with a depth config (input/source: depth)"/>
  <arg name="depth_info_topic" default="/camera/depth/camera_info"/>
  <arg name="points_topic" default="/camera/depth/points" doc="used with a points config (input/source: points)"/>

  <include file="$(find ekf_rgbd_slam)/launch/ekf_rgbd_slam.launch">
    <arg name="scan_topic" value="$(arg scan_topic)"/>
    <arg name="base_frame" value="$(arg base_frame)"/>
    <arg name="odom_frame" value="$(arg odom_frame)"/>
    <arg name="map_frame" value="$(arg map_frame)"/>
    <arg name="config" value="$(arg config)"/>
    <arg name="depth_image_topic" value="$(arg depth_image_topic)"/>
    <arg name="depth_info_topic" value="$(arg depth_info_topic)"/>
    <arg name="points_topic" value="$(arg points_topic)"/>
  </include>

  <include if="$(arg rviz)" file="$(dirname)/includes/rviz.launch.xml"/>
</launch>
