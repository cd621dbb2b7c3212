# SLAM node parameters for 180 deg SICK LMS-class lidars (the CARMEN logs: Intel Research Lab etc.).
base_frame: base_link
ekf:
  # Motion noise fitted on the Intel log: its odometry increments vs the reference's over 10 records
  # (output/intel_diag/motion_calib.py: k_d 0.0006, k_theta 1e-5, k_d_theta 6e-5), about doubled for margin.
  # The log's "odometry" is chained scan matching, far better than the wheel-odometry defaults assumed.
  motion_k_d: 0.001         # [m^2/m]
  motion_k_theta: 0.0001    # [rad^2/rad]
  motion_k_d_theta: 0.0001  # [rad^2/m]
  # Lines of two scans compared through the reference pose (output/intel_diag/line_errors.py): errors are ~2x the
  # TLS sigma for short segments and level off at ~1.6 cm / ~0.55 deg per line for long ones (clutter, corners).
  noise_inflation: 4.0
  var_floor_rho: 2.5e-4     # [m^2]   (1.6 cm)^2
  var_floor_alpha: 1.0e-4   # [rad^2] (0.57 deg)^2
  # Clutter lines (chairs, desks) come and go: drop unconfirmed features sooner, and match only nearby extents.
  prune_miss_limit: 5
  extent_margin: 0.2        # [m]
  # The heading noise estimated online from scan matches of turning scans (never below motion_k_theta): the CARMEN
  # logs' odometry ranges from chained scan matching (Intel: the estimate rises above the configured 1e-4 only for a
  # while; loop error 0.10105 -> 0.10099 m)
  # to raw wheel odometry whose turns are 4 % over-read (Örebro: ~7e-4). On the 21-setting sensitivity sweep Örebro's
  # filtered loop error median 1.68 -> 0.31 m, optimized 1.54 -> 0.14 m; Edmonton identical; Intel within its noise.
  motion_adapt: true
  # A wall is seen from one side only (its two faces are two lines): a line never matches or merges with a feature
  # seen from its other side, nor pairs with one in the back end's loop search. Without it a robot off by about a
  # corridor's width takes a corridor's far wall for the back of the wall it mapped on the way out. On the 21-setting
  # sensitivity sweep, geo-mean ratio of the loop error (filtered / optimized): Intel 0.76 / 0.78, Örebro 0.80 /
  # 0.70 (worst setting 1.08 -> 0.36 m filtered, 1.06 -> 0.20 m optimized), Edmonton 1.17 / 0.99.
  line_sides: true
backend:
  loop_line_sides: true
  # The loop search's heading window: loop_search_angle plus 3 sigmas of the odometry's heading since the candidate
  # landmarks were last seen (instead of growing by loop_search_growth rad per metre, which opens it to +-pi after
  # ~30 m). On the simulated campus with a SICK (sim_sick_lms.yaml, 1.63 km, 54-63 m odometry drift), seeds 0 / 1:
  # optimized ATE 0.439 / 0.771 -> 0.451 / 0.509 m, closures rolled back 34 / 45 -> 0 / 0, back end 17 / 56 -> 4 / 14 s.
  # On the 21-setting sweep, geo-mean ratio of the loop error (filtered / optimized): Intel 0.99 / 0.96, Örebro 0.98 /
  # 0.97, Edmonton 1.00 / 1.00, no setting more than 20 % worse.
  loop_search_angle_sigmas: 3
  # Verification also counts, unexplained, the endpoints an old scan saw through (negative information): on the
  # simulated campus with a SICK (seeds 0 / 1 / 2; walkways of repeated facades) a closure hypothesis that the next
  # closure contradicted by 2.15 m passed the endpoint check at seed 0 (score 0.89) and folded the map; with free space
  # optimized ATE 0.451 / 0.509 / 0.689 -> 0.114 / 0.509 / 0.403 m. On the sweep: Intel and Örebro the same (geo-mean
  # 1.00 / 1.00), Edmonton optimized 0.97 (<= 0.15 m in 19 of 21 settings instead of 17), filtered 1.06 (three settings
  # more than 20 % worse).
  loop_verify_free_space: true
  # Verify the 3 best distinct hypotheses and close only when the best beats the others by loop_verify_margin (an
  # ambiguous place, e.g. a walkway of repeated facades, closes a few keyframes later or not at all): SICK campus seeds
  # 0 / 1 / 2 optimized ATE 0.114 / 0.509 / 0.403 -> 0.114 / 0.207 / 0.372 m. On the sweep, geo-mean ratio (filtered /
  # optimized): Intel 1.02 / 1.00, Örebro 0.96 / 0.97, Edmonton 0.98 / 1.01.
  loop_verify_hypotheses: 3
