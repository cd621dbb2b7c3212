# SLAM node parameters for a 270 deg lidar (1081 beams, 0.05-30 m, e.g. Hokuyo UTM-30LX).
base_frame: base_link
