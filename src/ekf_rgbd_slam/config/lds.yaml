# SLAM node parameters for a 360 deg LDS-class lidar (TurtleBot3 LDS-01: 360 beams, 0.12-3.5 m).
base_frame: base_footprint
extractor:
  # Short segments of far or cluttered returns are mostly noise fragments (measured in the office sim).
  min_length: 0.5   # [m]
  min_points: 10
ekf:
  # Extracted lines' (rho, alpha) errors are ~2.5x their TLS sigma (corners, partial views): R inflated by 2.5^2.
  noise_inflation: 6.25
  # A wall is seen from one side only (as in sick_lms.yaml; the simulator's back-end worlds have 10 cm walls): a robot
  # off by a corridor's width no longer takes the far wall for the back of the one it mapped on the way out.
  line_sides: true
backend:
  # Scan links (the LDS sees 360 deg; measured on the loop worlds: loop 0.936 -> 0.143 m optimized ATE, ghost
  # cells 36.6 -> 0.3 %; loop_short 0.506 -> 0.118 m with backend/closure_landmark_medoid, on by default): the
  # carpet's over-read odometry is replaced where the scans bound the motion, instead of being spread as white noise.
  scan_link: true
  # The loop worlds' carpet and the robot's wheels over-read the odometry: its scale and drift as states of the bundle
  # adjustment, so a closure corrects the odometry instead of spreading its error as white noise.
  odometry_bias: true
  loop_line_sides: true
  # Corridor revisits: the crossing lines that fix the position along a corridor are the ones the filter already
  # matched on the way in; they anchor the loop hypotheses (a closure still needs 3 old landmarks).
  loop_seen_anchors: true
  # The heading window from the odometry's heading variance (the LDS robot's heading drifts little), not from travel:
  # at 68 m a corridor's 180-degree-turned look-alike is no longer searched.
  loop_search_angle_sigmas: 3.0
  # Measured in the thick-walled worlds (seeds 0 / 1 / 2; before: line_sides, odometry_bias and the anchors off),
  # optimized ATE: loop 0.126 / 0.154 / 0.163 -> 0.042 / 0.042 / 0.069 m, loop_short 0.673 / 0.099 / 0.930 ->
  # 0.021 / 0.041 / 0.035 m, campus 1.442 / 2.574 -> 0.234 / 0.209 m (seeds 0 / 1).
