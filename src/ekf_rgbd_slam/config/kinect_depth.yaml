# SLAM node parameters for a Kinect-class depth camera read as depth images (TurtleBot 2 + Kinect, and the
# simulator's kinect_depth sensor): every 16UC1/32FC1 image on depth/image + depth/camera_info becomes a planar scan
# of the points between 5 cm above the floor and 1 m (what a TurtleBot can hit, table tops included).
base_frame: base_footprint
input:
  source: depth
depth:
  min_height: 0.05       # [m] above the floor: the floor itself is not an obstacle
  max_height: 1.0        # [m]
  range_min: 0.45        # [m] planar distance (the camera's minimum depth)
  range_max: 10.0        # [m]
extractor:
  # The same camera and noise as kinect.yaml's scan: keep its measured settings (see there).
  min_length: 0.8   # [m]
  min_points: 30
ekf:
  noise_inflation: 6.25
