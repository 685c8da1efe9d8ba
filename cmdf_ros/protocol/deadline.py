"""A round deadline that follows the measured round times (no rclpy)."""

from collections import deque


class AutoDeadline:
    """
    A round deadline that follows the measured round times.

    It is `factor` times the slowest of the last `window` complete rounds, never below
    `floor` nor above `cap` (seconds).

    A dead neighbour then costs about `floor` in normal operation instead of a fixed 5 s,
    while a machine that slows down (every round slower) stretches the deadline with it,
    so that a slow but live neighbour is not dropped.
    """

    def __init__(self, floor, cap=5.0, factor=20.0, window=200):
        """Start at `floor` (no round measured yet)."""
        self.floor, self.cap, self.factor = float(floor), float(cap), float(factor)
        self._times = deque(maxlen=int(window))
        self.value = self.floor

    def observe(self, seconds):
        """Take the duration of one complete round; return the deadline now."""
        self._times.append(seconds)
        self.value = min(self.cap, max(self.floor, self.factor * max(self._times)))
        return self.value
