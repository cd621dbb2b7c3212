"""ekf_rgbd_slam: EKF line-feature 2D SLAM with a GMapping-compatible occupancy grid.

Layout: `config` (the typed config tree), `pipeline` (the ROS-free SLAM pipeline shared by the node and the
offline runner), `conversions` (ROS message <-> numpy), `node` (the thin rospy bridge), `sim` (the simulator).
"""
