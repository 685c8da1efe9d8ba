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
        self.window = int(window)
        # (round number, seconds) of the rounds that are the largest of the window from
        # their place on: the front is the window's maximum (O(1) a round, not O(window)).
        self._peaks = deque()
        self._count = 0
        self.value = self.floor

    def observe(self, seconds):
        """Take the duration of one complete round; return the deadline now."""
        peaks = self._peaks
        while peaks and peaks[-1][1] <= seconds:
            peaks.pop()
        peaks.append((self._count, seconds))
        self._count += 1
        if peaks[0][0] <= self._count - 1 - self.window:
            peaks.popleft()
        self.value = min(self.cap, max(self.floor, self.factor * peaks[0][1]))
        return self.value
