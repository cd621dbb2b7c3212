# Simulator: 180 deg SICK LMS-class lidar (181 beams at 1 deg, 0.05-50 m, 5 Hz), the CARMEN logs' sensor class,
# on the TurtleBot 2 base (sick_lms.yaml maps with it; scripts/bench_backend.py: the campus route).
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
  frame_id: laser
  num_beams: 181
  angle_min: -1.5707963267948966  # -90 deg [rad]
  angle_max: 1.5707963267948966   # +90 deg [rad]
  range_min: 0.05        # [m]
  range_max: 50.0        # [m]
  rate: 5.0              # [Hz]
  mount: [0.15, 0.0, 0.2, 0.0]        # x, y, z [m], yaw [rad] in base_link
  range_sigma: [0.01, 0.0, 0.0]       # sigma(r) = s0 + s1 r + s2 r^2 [m]
  dropout_probability: 0.005
