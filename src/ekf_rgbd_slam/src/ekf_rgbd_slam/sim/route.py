"""Scripted route: a pure-pursuit-like waypoint follower on the true pose.

The robot heads for the current waypoint with omega = heading_gain * bearing error (clipped), drives at
cruise_speed * cos(bearing error) and turns in place when the error exceeds turn_in_place_angle; a waypoint
counts as reached within waypoint_tolerance. Every lap ends back at the first waypoint, so routes close loops.
"""

import dataclasses
import math

import numpy as np

from slam_core.geometry import wrap_angle


@dataclasses.dataclass(frozen=True)
class FollowerConfig:
    cruise_speed: float = 0.4  # [m/s]
    max_angular_speed: float = 1.0  # [rad/s]
    heading_gain: float = 2.0  # omega per bearing error [1/s]
    turn_in_place_angle: float = 0.8  # above this bearing error the robot stops to turn [rad]
    waypoint_tolerance: float = 0.15  # [m]
    final_slowdown_distance: float = 0.6  # ramp the speed down over this distance to the last waypoint [m]


def closed_route(waypoints, laps):
    """The waypoint sequence of `laps` laps, each ending at the first waypoint."""
    wp = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    lap = np.vstack([wp[1:], wp[:1]]) if len(wp) > 1 else wp
    return np.vstack([wp[:1]] + [lap] * laps) if len(wp) else wp


def route_length(waypoints, laps=1):
    """Length [m] of the closed route's polyline."""
    pts = closed_route(waypoints, laps)
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) if len(pts) > 1 else 0.0


class WaypointFollower:
    def __init__(self, waypoints, config=FollowerConfig(), laps=1):
        self.config = config
        self.targets = closed_route(waypoints, laps)
        self.index = 0

    @property
    def done(self):
        return self.index >= len(self.targets)

    def command(self, pose):
        """(v [m/s], omega [rad/s]) toward the current waypoint from the true pose (x, y, theta)."""
        c = self.config
        x, y, th = pose
        while not self.done:
            tx, ty = self.targets[self.index]
            dist = math.hypot(tx - x, ty - y)
            if dist > c.waypoint_tolerance:
                break
            self.index += 1
        if self.done:
            return 0.0, 0.0
        err = wrap_angle(math.atan2(ty - y, tx - x) - th)
        w = float(np.clip(c.heading_gain * err, -c.max_angular_speed, c.max_angular_speed))
        if abs(err) > c.turn_in_place_angle:
            return 0.0, w
        v = c.cruise_speed * math.cos(err)
        if self.index == len(self.targets) - 1:
            v *= min(1.0, dist / c.final_slowdown_distance)
        return v, w
