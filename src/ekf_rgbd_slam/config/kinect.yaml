# SLAM node parameters for a Kinect-class depth camera turned into a scan (58 deg, 640 beams, 0.45-10 m):
# TurtleBot 2 + Kinect and the simulator's kinect sensor.
base_frame: base_footprint
extractor:
  # Depth noise grows ~r^2 (5 cm at 6 m): shorter segments are mostly noise fragments of far walls, and 58 % of
  # the lines of the defaults matched no wall in the office sim. With these, 99.8 % do (output/acc_diag/line_errors.py).
  min_length: 0.8   # [m]
  min_points: 30
ekf:
  # Measured in the office sim at the true pose: (rho, alpha) errors of extracted lines are ~2.5x the TLS sigma
  # (range_sigma 1 cm, biases from corners and partial views), so R is inflated by 2.5^2.
  noise_inflation: 6.25
