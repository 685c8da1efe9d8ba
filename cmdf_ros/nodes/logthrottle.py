"""
Throttled logging that decides before rclpy looks for the caller.

rclpy's ``throttle_duration_sec`` keys its throttle on the call site, and finds that site
(``inspect.getframeinfo``, a stat of the source file) on every call, logged or not: about
0.2 ms a call on the 2-core VM. The nodes log one line per dropped message (forged,
malformed, implausible), so a flood of bad input cost a node that much per message, a core
at about 4 000 messages a second. `LogThrottle` checks its own clock first.
"""

import time

THROTTLE_S = 5.0
"""Default seconds between two lines of one key."""


class LogThrottle:
    """
    Pass a line to `logger` at most once per `period` seconds per key.

    The first line of a key is logged, then nothing of that key until `period` has passed
    (rclpy's semantics). A key names the call site (e.g. ``'forged'``).
    """

    def __init__(self, logger, clock=time.monotonic):
        self._logger = logger
        self._clock = clock
        self._last = {}

    def __call__(self, key, level, text, period=THROTTLE_S):
        """Log `text` at `level` ('info', 'warning', 'error') unless `key` is throttled."""
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last < period:
            return False
        self._last[key] = now
        self._emit(level, text)
        return True

    def _emit(self, level, text):
        # rclpy ties a call site (file and line) to the severity first logged from it, and
        # raises ValueError for another: one line per level.
        if level == 'info':
            self._logger.info(text)
        elif level == 'warning':
            self._logger.warning(text)
        elif level == 'error':
            self._logger.error(text)
        else:
            raise ValueError(f"level: expected 'info', 'warning' or 'error', got {level!r}")
