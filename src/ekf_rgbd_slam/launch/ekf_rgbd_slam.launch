<!-- The SLAM node. Included by slam_launch's robot/bag/sim front-ends (which add rviz); usable on its own. -->
<launch>
  <arg name="scan_topic" default="scan" doc="sensor_msgs/LaserScan input"/>
  <arg name="odom_topic" default="odom" doc="nav_msgs/Odometry input (only with input/odometry: topic)"/>
  <arg name="depth_image_topic" default="depth/image" doc="sensor_msgs/Image input (only with input/source: depth)"/>
  <arg name="depth_info_topic" default="depth/camera_info" doc="sensor_msgs/CameraInfo of the depth images"/>
  <arg name="points_topic" default="depth/points" doc="sensor_msgs/PointCloud2 input (only with input/source: points)"/>
  <!-- Frames: empty = the value in the config YAML (whose defaults are GMapping's: base_link, odom, map). -->
  <arg name="base_frame" default=""/>
  <arg name="odom_frame" default=""/>
  <arg name="map_frame" default=""/>
  <arg name="config" default="$(find ekf_rgbd_slam)/config/kinect.yaml" doc="YAML of the node's private parameters"/>
  <arg name="mode" default="" doc="empty: the config YAML's mode (mapping); continue or localization need map"/>
  <arg name="map" default="" doc="saved map prefix (map/load_path), e.g. ~/.ros/office for office.slam.npz"/>
  <arg name="node_name" default="ekf_rgbd_slam"/>
  <arg name="output" default="screen"/>

  <!-- clear_params: keys left on a long-lived roscore by an earlier run (another config) must not leak in. -->
  <node pkg="ekf_rgbd_slam" type="ekf_rgbd_slam_node" name="$(arg node_name)" output="$(arg output)" clear_params="true">
    <rosparam command="load" file="$(arg config)"/>
    <param if="$(eval base_frame != '')" name="base_frame" value="$(arg base_frame)"/>
    <param if="$(eval odom_frame != '')" name="odom_frame" value="$(arg odom_frame)"/>
    <param if="$(eval map_frame != '')" name="map_frame" value="$(arg map_frame)"/>
    <param if="$(eval mode != '')" name="mode" value="$(arg mode)"/>
    <param if="$(eval map != '')" name="map/load_path" value="$(arg map)"/>
    <remap from="scan" to="$(arg scan_topic)"/>
    <remap from="odom" to="$(arg odom_topic)"/>
    <remap from="depth/image" to="$(arg depth_image_topic)"/>
    <remap from="depth/camera_info" to="$(arg depth_info_topic)"/>
    <remap from="depth/points" to="$(arg points_topic)"/>
  </node>
</launch>
