# SLAM node parameters for a Kinect-class depth camera turned into a scan (58 deg, 640 beams, 0.45-10 m):
# TurtleBot 2 + Kinect and the simulator's kinect sensor.
base_frame: base_footprint
