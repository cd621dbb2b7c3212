<!-- Map a recorded bag: rosbag play with clock, /use_sim_time, the SLAM node, optional rviz.
     The node keeps running after the bag ends, so the map can still be saved:
       rosservice call /ekf_rgbd_slam/save_map "filename: {data: 'mymap'}" (under ~/.ros) -->
<launch>
  <arg name="bag" doc="path of the ROS 1 bag to play"/>
  <arg name="rate" default="1.0" doc="playback rate factor"/>
  <arg name="start" default="0.0" doc="[s] start this far into the bag"/>
  <arg name="delay" default="2.0" doc="[s] wait before playing, so the node is subscribed"/>
  <arg name="scan_topic" default="scan"/>
  <!-- A Kinect's topics (openni / the simulator), used with a depth or points config (input/source: depth, points) -->
  <arg name="depth_image_topic" default="camera/depth/image_raw"/>
  <arg name="depth_info_topic" default="camera/depth/camera_info"/>
  <arg name="points_topic" default="camera/depth/points"/>
  <arg name="base_frame" default="" doc="empty: the config YAML's base_frame"/>
  <arg name="odom_frame" default="" doc="empty: the config YAML's odom_frame"/>
  <arg name="map_frame" default="" doc="empty: the config YAML's map_frame"/>
  <arg name="config" default="$(find ekf_rgbd_slam)/config/kinect.yaml"/>
  <arg name="mode" default="" doc="empty: the config's (mapping); continue or localization need map"/>
  <arg name="map" default="" doc="saved map prefix to continue or localize on (map/load_path)"/>
  <arg name="rviz" default="false"/>
  <arg name="player_args" default="" doc="more rosbag play options, e.g. --loop"/>

  <param name="/use_sim_time" value="true"/>
  <node pkg="rosbag" type="play" name="player" output="screen"
        args="--clock -d $(arg delay) -r $(arg rate) -s $(arg start) $(arg player_args) $(arg bag)"/>

  <include file="$(find ekf_rgbd_slam)/launch/ekf_rgbd_slam.launch">
    <arg name="scan_topic" value="$(arg scan_topic)"/>
    <arg name="depth_image_topic" value="$(arg depth_image_topic)"/>
    <arg name="depth_info_topic" value="$(arg depth_info_topic)"/>
    <arg name="points_topic" value="$(arg points_topic)"/>
    <arg name="base_frame" value="$(arg base_frame)"/>
    <arg name="odom_frame" value="$(arg odom_frame)"/>
    <arg name="map_frame" value="$(arg map_frame)"/>
    <arg name="config" value="$(arg config)"/>
    <arg name="mode" value="$(arg mode)"/>
    <arg name="map" value="$(arg map)"/>
  </include>

  <include if="$(arg rviz)" file="$(dirname)/includes/rviz.launch.xml"/>
</launch>
