"""Odometry poses from a nav_msgs/Odometry stream, interpolated to a scan's stamp (the seed's odometry source), and
the stamps of the odometry samples (either source) that say whether an interpolated pose is measured or guessed."""

import bisect
import collections
import threading

import numpy as np

from slam_core.geometry import between, compose


class SampleTimes:
    """Stamps [s] of the odometry samples of the last `max_age` seconds, each with an optional value (thread-safe:
    fed by a subscriber thread, read by the scan callback). bracket(t) gives the two samples around t, so a pose
    interpolated over an outage (seconds without odometry: a network cut, a stalled driver) can be told from one
    between neighbours."""

    def __init__(self, max_age=60.0):
        self.max_age = max_age  # [s]
        self._stamps = collections.deque()
        self._values = collections.deque()
        self._lock = threading.Lock()  # a read between the two appends would pair a stamp with the wrong value

    def add(self, stamp, value=None):
        with self._lock:
            if self._stamps and stamp <= self._stamps[-1]:
                if stamp < self._stamps[-1] - 1.0:  # time moved backwards: a new run
                    self._stamps.clear()
                    self._values.clear()
                else:
                    return
            self._stamps.append(stamp)
            self._values.append(value)
            while self._stamps[0] < stamp - self.max_age:
                self._stamps.popleft()
                self._values.popleft()

    def clear(self):
        with self._lock:
            self._stamps.clear()
            self._values.clear()

    def bracket(self, stamp):
        """(t0, t1): the samples just before and after `stamp`, or None when `stamp` is a sample itself or is not
        inside the known interval."""
        with self._lock:
            i = bisect.bisect_left(self._stamps, stamp)
            if i == 0 or i == len(self._stamps) or self._stamps[i] == stamp:
                return None
            return self._stamps[i - 1], self._stamps[i]

    def snapshot(self):
        """(stamps, values) as lists, taken together."""
        with self._lock:
            return list(self._stamps), list(self._values)


class OdometryBuffer(SampleTimes):
    """The last `max_age` seconds of (stamp, x, y, theta) from the odometry subscriber's thread; interpolation on
    SE(2) between the two poses around t for the scan callback."""

    def __init__(self, max_age=10.0, max_extrapolation=0.05):
        super().__init__(max_age)
        self.max_extrapolation = max_extrapolation  # [s] a scan this much after the newest odometry uses it as is

    def add(self, stamp, pose):
        super().add(stamp, np.asarray(pose, dtype=float))

    def interpolate(self, stamp):
        """The pose at `stamp`, or None when `stamp` is outside the buffered interval."""
        stamps, poses = self.snapshot()
        if not stamps:
            return None
        if stamp > stamps[-1]:
            return poses[-1].copy() if stamp - stamps[-1] <= self.max_extrapolation else None
        i = bisect.bisect_left(stamps, stamp)
        if stamps[i] == stamp:
            return poses[i].copy()
        if i == 0:
            return None
        t0, t1 = stamps[i - 1], stamps[i]
        p0, p1 = poses[i - 1], poses[i]
        fraction = (stamp - t0) / (t1 - t0)
        return compose(p0, fraction * between(p0, p1))

    def describe(self):
        stamps, _ = self.snapshot()
        if not stamps:
            return "no odometry message received yet"
        return "odometry covers %.3f .. %.3f" % (stamps[0], stamps[-1])
