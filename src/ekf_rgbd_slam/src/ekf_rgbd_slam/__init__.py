"""ekf_rgbd_slam: EKF line-feature 2D SLAM with a GMapping-compatible occupancy grid.

Layout: `config` (the typed config tree), `pipeline` (the ROS-free SLAM pipeline shared by the node and the
offline runner), `conversions` (ROS message <-> numpy), `node` (the thin rospy bridge), `sim` (the simulator).
"""

import os


def package_path(*parts):
    """A path inside the ekf_rgbd_slam package (config/, worlds/, launch/): the source tree, or the share
    directory of an install space."""
    source = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
    if not os.path.isdir(os.path.join(source, "worlds")):
        import rospkg  # installed: the Python package is under lib/, the data under share/

        source = rospkg.RosPack().get_path("ekf_rgbd_slam")
    return os.path.join(source, *parts)
