# SLAM node parameters for a 360 deg LDS-class lidar (TurtleBot3 LDS-01: 360 beams, 0.12-3.5 m).
base_frame: base_footprint
extractor:
  # Short segments of far or cluttered returns are mostly noise fragments (measured in the office sim).
  min_length: 0.5   # [m]
  min_points: 10
ekf:
  # Extracted lines' (rho, alpha) errors are ~2.5x their TLS sigma (corners, partial views): R inflated by 2.5^2.
  noise_inflation: 6.25
