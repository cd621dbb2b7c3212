# SLAM node parameters for a 360 deg LDS-class lidar (TurtleBot3 LDS-01: 360 beams, 0.12-3.5 m).
base_frame: base_footprint
