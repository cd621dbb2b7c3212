"""Yaw [rad] <-> unit quaternion (x, y, z, w) of a rotation about z: the one conversion, ROS-free, used by the
genpy messages (conversions.py), the rosbags messages (rosbags_msgs.py), bags read (bagio.py) and TUM files.

yaw_from_quaternion is the z-y-x Euler yaw of any unit quaternion (exact for a rotation about z only), in
(-pi, pi] like slam_core.geometry.wrap_angle.
"""

import math

import numpy as np


def quaternion_from_yaw(yaw):
    """(qx, qy, qz, qw) of a rotation by yaw [rad] about z; for an array of yaws, each component is an array."""
    if np.ndim(yaw):
        half = 0.5 * np.asarray(yaw, dtype=np.float64)
        zero = np.zeros_like(half)
        return zero, zero.copy(), np.sin(half), np.cos(half)
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def yaw_from_quaternion(qx, qy, qz, qw):
    """Rotation about z [rad] of the quaternion (qx, qy, qz, qw)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
