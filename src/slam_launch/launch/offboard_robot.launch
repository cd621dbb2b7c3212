<!-- Off-board SLAM, robot side (with offboard_workstation.launch on the workstation): the ROS master and what the
     robot publishes, scan + tf odom -> base_footprint (+ its static tf). On a real robot that is its own drivers and
     this file is not needed; here the stand-ins: the built-in simulator (default) or a bag (bag:=...), both on
     simulated time. Environment on the robot: ROS_MASTER_URI=http://ROBOT:11311 and ROS_IP=ROBOT (README). -->
<launch>
  <arg name="bag" default="" doc="play this bag (--clock) instead of running the simulator"/>
  <arg name="rate" default="1.0" doc="bag playback rate"/>
  <arg name="sensor" default="kinect" doc="simulator sensor: kinect | kinect_depth | lds | lidar270 | sick_lms"/>
  <arg name="world" default="office"/>
  <arg name="speed" default="1.0" doc="simulated time per wall-clock second"/>

  <param name="/use_sim_time" value="true"/>
  <node if="$(eval bag != '')" pkg="rosbag" type="play" name="player" output="screen"
        args="--clock -r $(arg rate) $(arg bag)"/>
  <node unless="$(eval bag != '')" pkg="ekf_rgbd_slam" type="ekf_rgbd_slam_sim" name="simulator" output="screen"
        clear_params="true">
    <param name="sensor" value="$(arg sensor)"/>
    <param name="world" value="$(arg world)"/>
    <param name="speed" value="$(arg speed)"/>
  </node>
</launch>
