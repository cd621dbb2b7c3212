# Simulator: TurtleBot 2 with a Kinect-class depth camera publishing depth images (camera/depth/image_raw, 16UC1 mm,
# + camera_info), plus the same camera's scan (depthimage_to_laserscan style, at the camera's height).
# Keys mirror ekf_rgbd_slam.sim.SimConfig; unknown keys are errors.
world: office            # worlds/NAME.yaml or a path
seed: 0
dt: 0.02                 # physics and odometry step [s]
start_time: 100.0        # sim time of the first frame [s]
use_route: true          # follow the world's route (a cmd_vel overrides it)
laps: 1
duration: 0.0            # [s], 0 = until the route is finished
cmd_vel_timeout: 0.5     # [s]
robot:
  track_width: 0.230     # [m]
  radius: 0.177          # [m]
  base_link_z: 0.0102    # base_footprint -> base_link [m]
  max_linear_speed: 0.5  # [m/s]
  max_angular_speed: 1.0 # [rad/s]
  max_linear_accel: 0.6  # [m/s^2]
  max_angular_accel: 2.0 # [rad/s^2]
odometry_noise:
  left_scale_error: 0.0005   # [-]
  right_scale_error: 0.0002  # [-]
  track_width_error: 0.003   # [-]
  slip_sigma: 0.001          # [m / sqrt(m)]
follower:
  cruise_speed: 0.4          # [m/s]
  max_angular_speed: 1.0     # [rad/s]
  heading_gain: 2.0          # [1/s]
  turn_in_place_angle: 0.8   # [rad]
  waypoint_tolerance: 0.15   # [m]
  final_slowdown_distance: 0.6  # [m]
sensor:
  frame_id: camera_depth_frame
  num_beams: 640
  angle_min: -0.5061454830783556  # -29 deg [rad]
  angle_max: 0.5061454830783556   # +29 deg [rad]
  range_min: 0.45        # [m]
  range_max: 10.0        # [m]
  rate: 10.0             # [Hz]
  mount: [0.1, 0.0, 0.3, 0.0]         # x, y, z [m], yaw [rad] in base_link
  range_sigma: [0.005, 0.0, 0.0015]   # sigma(r) = s0 + s1 r + s2 r^2 [m]
  dropout_probability: 0.01
depth_camera:
  enabled: true
  images: true           # camera/depth/image_raw + camera_info
  points: false          # camera/depth/points (sensor_msgs/PointCloud2; see sim_kinect_points.yaml)
  frame_id: camera_depth_frame               # same frame and mount as the scan
  optical_frame_id: camera_depth_optical_frame
  width: 640             # [px]
  height: 480            # [px]
  focal_length: 525.0    # fx = fy [px] (62.7 deg horizontal field of view at 640 px)
  range_min: 0.45        # [m] depth limits
  range_max: 10.0        # [m]
  rate: 10.0             # [Hz]
  mount: [0.1, 0.0, 0.3, 0.0]         # x, y, z [m], yaw [rad] in base_link; the camera is level
  range_sigma: [0.005, 0.0, 0.0015]   # sigma(d) = s0 + s1 d + s2 d^2 on the depth [m]
  dropout_probability: 0.01
