"""Differential-drive robot: exact true motion from (v, omega) and wheel odometry with seeded errors.

True motion: constant (v, omega) over a step is an exact circular arc. Each wheel travels
d_l = (v - omega*b/2)*dt, d_r = (v + omega*b/2)*dt with the true track width b.
Odometry error model (per wheel, per step):
  d_odo = (1 + scale_error) * d_true + n,  n ~ N(0, slip_sigma^2 * |d_true|)
i.e. a systematic wheel-radius bias plus slip whose variance grows with the distance rolled (Borenstein's model),
and the odometry integrates with a track width b * (1 + track_width_error). Standing still adds no error.
A floor (World.floors, e.g. carpet) can scale both odometry readings by a further (1 + floor_scale_error).
"""

import dataclasses
import math

import numpy as np
from slam_core.geometry import wrap_angle


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    track_width: float = 0.230  # true distance between the wheels [m] (Kobuki)
    radius: float = 0.177  # footprint radius [m], for clearance checks
    base_link_z: float = 0.0102  # base_footprint -> base_link height [m] (Kobuki)
    max_linear_speed: float = 0.5  # [m/s]
    max_angular_speed: float = 1.0  # [rad/s]
    max_linear_accel: float = 0.6  # [m/s^2]
    max_angular_accel: float = 2.0  # [rad/s^2]


@dataclasses.dataclass(frozen=True)
class OdometryNoiseConfig:
    # Defaults: a calibrated TurtleBot 2 (Kobuki) on a hard floor; odometry-only ATE over the office route
    # is about 0.4-0.9 m depending on the seed.
    left_scale_error: float = 0.0005  # odometry over-reads the left wheel distance by this fraction [-]
    right_scale_error: float = 0.0002  # same for the right wheel [-]
    track_width_error: float = 0.003  # odometry track width = true * (1 + this) [-]
    slip_sigma: float = 0.001  # per-wheel distance noise [m / sqrt(m)]: variance = slip_sigma^2 * |d|


def integrate_arc(pose, d_center, d_theta):
    """Pose (x, y, theta) after rolling d_center [m] along an arc turning by d_theta [rad] (exact)."""
    x, y, th = pose
    if abs(d_theta) < 1e-9:
        # sin(dθ/2)/(dθ/2) -> 1: straight-line limit of the chord formula below
        chord = d_center
    else:
        chord = d_center * math.sin(0.5 * d_theta) / (0.5 * d_theta)
    mid = th + 0.5 * d_theta
    return (x + chord * math.cos(mid), y + chord * math.sin(mid), wrap_angle(th + d_theta))


def noisy_wheel_distances(d_left, d_right, noise, rng):
    """Odometry's reading of the wheel distances [m] (scalars or arrays) under the error model above."""
    d_left = np.asarray(d_left, dtype=float)
    d_right = np.asarray(d_right, dtype=float)
    n = rng.standard_normal((2,) + d_left.shape)
    left = (1.0 + noise.left_scale_error) * d_left + noise.slip_sigma * np.sqrt(np.abs(d_left)) * n[0]
    right = (1.0 + noise.right_scale_error) * d_right + noise.slip_sigma * np.sqrt(np.abs(d_right)) * n[1]
    return left, right


class DiffDriveRobot:
    """True pose (world frame) and odometry pose (odom frame, starts at the identity)."""

    def __init__(self, config, noise, start_pose, rng):
        self.config = config
        self.noise = noise
        self._rng = rng
        self.true_pose = tuple(float(v) for v in start_pose)
        self.odom_pose = (0.0, 0.0, 0.0)
        self.velocity = (0.0, 0.0)  # applied (v [m/s], omega [rad/s]) after the limits
        self.odom_twist = (0.0, 0.0)  # what the odometry measured over the last step

    def _limit(self, v_cmd, w_cmd, dt):
        c = self.config
        v_cmd = float(np.clip(v_cmd, -c.max_linear_speed, c.max_linear_speed))
        w_cmd = float(np.clip(w_cmd, -c.max_angular_speed, c.max_angular_speed))
        v0, w0 = self.velocity
        dv = c.max_linear_accel * dt
        dw = c.max_angular_accel * dt
        return float(np.clip(v_cmd, v0 - dv, v0 + dv)), float(np.clip(w_cmd, w0 - dw, w0 + dw))

    def step(self, v_cmd, w_cmd, dt, floor_scale_error=0.0):
        """Advance dt [s] under the command (clipped to speed and acceleration limits) on a floor whose
        odometry scale error is floor_scale_error [-]."""
        v, w = self._limit(v_cmd, w_cmd, dt)
        self.velocity = (v, w)
        b = self.config.track_width
        d_left = (v - 0.5 * w * b) * dt
        d_right = (v + 0.5 * w * b) * dt
        self.true_pose = integrate_arc(self.true_pose, v * dt, w * dt)
        if d_left == 0.0 and d_right == 0.0:
            self.odom_twist = (0.0, 0.0)
            return
        o_left, o_right = noisy_wheel_distances(d_left, d_right, self.noise, self._rng)
        if floor_scale_error:  # skipped on plain floors, so their readings stay bit-identical
            o_left, o_right = (1.0 + floor_scale_error) * o_left, (1.0 + floor_scale_error) * o_right
        b_odo = b * (1.0 + self.noise.track_width_error)
        d_center = 0.5 * float(o_left + o_right)
        d_theta = float(o_right - o_left) / b_odo
        self.odom_pose = integrate_arc(self.odom_pose, d_center, d_theta)
        self.odom_twist = (d_center / dt, d_theta / dt)
