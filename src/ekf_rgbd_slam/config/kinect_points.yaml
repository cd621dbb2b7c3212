# SLAM node parameters for a Kinect-class depth camera read as its point cloud (TurtleBot 2 + Kinect with openni's
# /camera/depth/points, and the simulator's kinect_points sensor): every sensor_msgs/PointCloud2 on depth/points
# (x y z FLOAT32 in the camera's optical frame) becomes a planar scan of the points between 5 cm above the floor and
# 1 m, binned like kinect_depth.yaml's depth images (a 640 px image at fx = 525: 575 beams over +-31.3 deg).
base_frame: base_footprint
input:
  source: points
depth:
  min_height: 0.05       # [m] above the floor: the floor itself is not an obstacle
  max_height: 1.0        # [m]
  range_min: 0.45        # [m] planar distance (the camera's minimum depth)
  range_max: 10.0        # [m]
points:
  angle_min: -0.5466981954942817  # [rad] = -atan2(319.5, 525): the first column of a 640 px image at fx = 525
  angle_max: 0.5466981954942817   # [rad]
  num_bins: 575
extractor:
  # The same camera and noise as kinect.yaml's scan: keep its measured settings (see there).
  min_length: 0.8   # [m]
  min_points: 30
ekf:
  noise_inflation: 6.25
