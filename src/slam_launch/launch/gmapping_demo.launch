<!-- The arguments of turtlebot_navigation's gmapping_demo.launch, with ekf_rgbd_slam in place of GMapping.
     bringup:=true also starts turtlebot_bringup's 3dsensor.launch (depth -> /scan), as the original does;
     move_base is left to the user's navigation stack (not packaged in Debian). rviz:=true: rviz on the node's topics. -->
<launch>
  <arg name="3d_sensor" default="$(optenv TURTLEBOT_3D_SENSOR kinect)"/>
  <arg name="bringup" default="false"/>
  <arg name="scan_topic" default="/scan"/>
  <arg name="custom_gmapping_launch_file" default="$(find ekf_rgbd_slam)/launch/includes/gmapping.launch.xml"/>
  <arg name="rviz" default="false"/>

  <include if="$(arg bringup)" file="$(find turtlebot_bringup)/launch/3dsensor.launch">
    <arg name="3d_sensor" value="$(arg 3d_sensor)"/>
    <arg name="rgb_processing" value="false"/>
    <arg name="depth_registration" value="false"/>
    <arg name="depth_processing" value="false"/>
    <arg name="scan_topic" value="$(arg scan_topic)"/>
  </include>

  <include file="$(arg custom_gmapping_launch_file)">
    <arg name="scan_topic" value="$(arg scan_topic)"/>
  </include>

  <include if="$(arg rviz)" file="$(dirname)/includes/rviz.launch.xml">
    <arg name="node_name" value="slam_gmapping"/>
  </include>
</launch>
