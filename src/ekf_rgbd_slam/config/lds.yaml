# SLAM node parameters for a 360 deg LDS-class lidar (TurtleBot3 LDS-01: 360 beams, 0.12-3.5 m).
base_frame: base_footprint
extractor:
  # Short segments of far or cluttered returns are mostly noise fragments (measured in the office sim).
  min_length: 0.5   # [m]
  min_points: 10
ekf:
  # Extracted lines' (rho, alpha) errors are ~2.5x their TLS sigma (corners, partial views): R inflated by 2.5^2.
  noise_inflation: 6.25
backend:
  # Scan links (the LDS sees 360 deg; measured on the loop worlds: loop 0.936 -> 0.143 m optimized ATE, ghost
  # cells 36.6 -> 0.3 %; loop_short 0.506 -> 0.118 m with backend/closure_landmark_medoid, on by default): the
  # carpet's over-read odometry is replaced where the scans bound the motion, instead of being spread as white noise.
  scan_link: true
