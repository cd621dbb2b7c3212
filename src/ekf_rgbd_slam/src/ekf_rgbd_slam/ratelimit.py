"""Warnings rate-limited per cause, with the count of what was suppressed (node, offline runner, pipeline)."""

import re
import threading
import time

_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|\b(nan|inf)\b")


def cause_of(text):
    """The kind of a message: its text with the numbers taken out, so that every value of one problem shares a
    rate-limit key and different problems do not."""
    return _NUMBER.sub("#", str(text))


class RateLimitedLog:
    """One message per cause (`key`) per `period` seconds (wall clock); counts every message per cause, and the
    next message of a cause says how many were suppressed since its last one."""

    def __init__(self, sink, period=5.0):
        self.sink = sink
        self.period = period
        self._last = {}
        self._suppressed = {}  # key -> suppressed since the last message of that key
        self._last_suppressed = {}  # key -> the latest of them
        self.counts = {}  # key -> every message of that key, reported or not
        self._lock = threading.Lock()  # the node warns from several threads and flushes from the shutdown hook

    def __call__(self, key, message):
        with self._lock:
            self.counts[key] = self.counts.get(key, 0) + 1
            now = time.monotonic()
            last = self._last.get(key)
            if last is not None and now - last < self.period:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                self._last_suppressed[key] = message
                return
            skipped = self._suppressed.pop(key, 0)
            self._last[key] = now
        self.sink(message + (" (%d similar suppressed)" % skipped if skipped else ""))

    def flush(self):
        """Report the suppressed counts not yet reported (at the end of a run)."""
        with self._lock:
            pending = [(skipped, self._last_suppressed[key]) for key, skipped in sorted(self._suppressed.items())]
            self._suppressed.clear()
        for skipped, message in pending:
            self.sink("%d similar suppressed, the last: %s" % (skipped, message))

    @property
    def total(self):
        with self._lock:
            return sum(self.counts.values())

    def table(self):
        """{cause: count} of every message, for metrics.json."""
        with self._lock:
            return dict(sorted(self.counts.items()))
