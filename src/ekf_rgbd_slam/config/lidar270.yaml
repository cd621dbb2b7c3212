# SLAM node parameters for a 270 deg lidar (1081 beams, 0.05-30 m, e.g. Hokuyo UTM-30LX).
base_frame: base_link
extractor:
  # Short segments of far or cluttered returns are mostly noise fragments (measured in the office sim).
  min_length: 0.5   # [m]
  min_points: 10
ekf:
  # Extracted lines' (rho, alpha) errors are ~2.5x their TLS sigma (corners, partial views): R inflated by 2.5^2.
  noise_inflation: 6.25
