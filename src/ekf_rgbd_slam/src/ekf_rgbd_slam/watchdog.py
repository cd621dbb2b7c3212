"""Time budget of the node's scan steps: a step over budget is reported with where its time went.

A step is timed by phases (tf wait, waiting for the previous step, filter, map update, map publishing); the warning
names the phases, the input size and the map size, so "slow" comes with its cause. ROS-free.
"""

import contextlib
import time


class Step:
    def __init__(self, stamp, size):
        self.stamp = stamp  # [s] the input's header stamp
        self.size = size  # beams or pixels
        self.start = time.monotonic()
        self.phases = []  # (name, seconds)

    @contextlib.contextmanager
    def phase(self, name):
        t0 = time.monotonic()
        try:
            yield
        finally:
            self.phases.append((name, time.monotonic() - t0))


class StepWatchdog:
    """budget [s] (0 = off); warn(key, message) is a RateLimitedLog."""

    def __init__(self, budget, warn):
        self.budget = budget
        self.warn = warn
        self.current = None
        self.over_budget = 0

    def start(self, stamp, size):
        self.current = Step(stamp, size)
        return self.current

    def running_seconds(self):
        step = self.current
        return 0.0 if step is None else time.monotonic() - step.start

    def finish(self, step, state):
        """state: what the map looked like (a short text for the message)."""
        self.current = None
        seconds = time.monotonic() - step.start
        if self.budget <= 0.0 or seconds <= self.budget:
            return
        self.over_budget += 1
        slowest = max(step.phases, key=lambda p: p[1])[0] if step.phases else "unknown"
        self.warn(
            "step_budget",
            "input at %.3f took %.3f s, over input/step_budget = %g s (%d so far); mostly %s "
            "(%s); %d beams/pixels, %s"
            % (
                step.stamp,
                seconds,
                self.budget,
                self.over_budget,
                slowest,
                ", ".join("%s %.3f s" % p for p in step.phases),
                step.size,
                state,
            ),
        )
