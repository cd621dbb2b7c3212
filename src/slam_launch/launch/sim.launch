<!-- The built-in simulator + the SLAM node (+ rviz). Headless: rviz:=false. Drive it yourself: use_route:=false and
     publish geometry_msgs/Twist on /cmd_vel (e.g. teleop_twist_keyboard); the first command stops the route.
     sensor:=kinect_depth maps the camera's depth images (camera/depth/image_raw + camera_info) instead of a scan,
     sensor:=kinect_points its point cloud (camera/depth/points). -->
<launch>
  <arg name="sensor" default="kinect" doc="kinect | kinect_depth | kinect_points | lds | lidar270 | sick_lms"/>
  <arg name="world" default="office" doc="office | corridor | path of a world YAML"/>
  <arg name="seed" default="0"/>
  <arg name="speed" default="1.0" doc="simulated time per wall-clock second"/>
  <arg name="laps" default="1"/>
  <arg name="duration" default="0.0" doc="[s] sim time to run; 0 = until the route ends"/>
  <arg name="use_route" default="true"/>
  <arg name="exit_when_done" default="false" doc="end the launch when the route ends"/>
  <arg name="config" default="$(find ekf_rgbd_slam)/config/$(arg sensor).yaml" doc="SLAM node YAML"/>
  <arg name="sim_config" default="" doc="simulator YAML (robot, sensor, odometry noise); empty: config/sim_SENSOR.yaml"/>
  <arg name="rviz" default="true"/>

  <param name="/use_sim_time" value="true"/>
  <node pkg="ekf_rgbd_slam" type="ekf_rgbd_slam_sim" name="simulator" output="screen" required="$(arg exit_when_done)"
        clear_params="true">
    <param name="config" value="$(arg sim_config)"/>
    <param name="sensor" value="$(arg sensor)"/>
    <param name="world" value="$(arg world)"/>
    <param name="seed" value="$(arg seed)"/>
    <param name="speed" value="$(arg speed)"/>
    <param name="laps" value="$(arg laps)"/>
    <param name="duration" value="$(arg duration)"/>
    <param name="use_route" value="$(arg use_route)"/>
    <param name="exit_when_done" value="$(arg exit_when_done)"/>
  </node>

  <include file="$(find ekf_rgbd_slam)/launch/ekf_rgbd_slam.launch">
    <arg name="base_frame" value="base_footprint"/>
    <arg name="config" value="$(arg config)"/>
    <arg name="depth_image_topic" value="camera/depth/image_raw"/>
    <arg name="depth_info_topic" value="camera/depth/camera_info"/>
    <arg name="points_topic" value="camera/depth/points"/>
  </include>

  <include if="$(arg rviz)" file="$(dirname)/includes/rviz.launch.xml"/>
</launch>
