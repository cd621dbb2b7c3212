<!-- rviz with the shipped config for a SLAM node of any name: the config's topics are relative (ekf_rgbd_slam/pose,
     ...) and remapped here to the node's, e.g. node_name:=slam_gmapping under a GMapping launch file. -->
<launch>
  <arg name="node_name" default="ekf_rgbd_slam"/>
  <arg name="rviz_config" default="$(find ekf_rgbd_slam)/rviz/ekf_rgbd_slam.rviz"/>

  <node pkg="rviz" type="rviz" name="rviz" args="-d $(arg rviz_config)">
    <remap from="ekf_rgbd_slam/markers" to="$(arg node_name)/markers"/>
    <remap from="ekf_rgbd_slam/path" to="$(arg node_name)/path"/>
    <remap from="ekf_rgbd_slam/pose" to="$(arg node_name)/pose"/>
  </node>
</launch>
