"""
Time stamps: float seconds to builtin_interfaces/msg/Time and back.

Every header stamp the codec writes or reads goes through these two functions, so a sensor
input, its simulated driver and the odometry output agree to the nanosecond.
"""

import math

from builtin_interfaces.msg import Time

_NS = 10 ** 9
_MAX_SEC = 2 ** 31 - 1
"""builtin_interfaces/msg/Time.sec is an int32."""


def split_seconds(seconds):
    """
    Return (sec, nanosec) of float seconds, nanosec rounded to the nearest nanosecond.

    Raises ValueError for a negative, non-finite or too large stamp (sec is an int32).
    """
    seconds = float(seconds)
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f'a stamp must be finite seconds >= 0, got {seconds!r}')
    sec = math.floor(seconds)
    # seconds - sec is exact in float64; only the scaling to ns rounds, by far less than 1 ns.
    nanosec = round((seconds - sec) * _NS)
    if nanosec == _NS:
        sec, nanosec = sec + 1, 0
    if sec > _MAX_SEC:
        raise ValueError(f'a stamp must be at most {_MAX_SEC} s (int32), got {seconds!r}')
    return int(sec), int(nanosec)


def seconds_to_time(seconds):
    """
    Return a stamp as a builtin_interfaces/msg/Time.

    `seconds` is float seconds (>= 0), or an exact (sec, nanosec) pair (core.timing's
    `Timing.end_stamp`), which is taken as it is.
    """
    if isinstance(seconds, tuple):
        sec, nanosec = (int(v) for v in seconds)
        if sec < 0 or sec > _MAX_SEC or not 0 <= nanosec < _NS:
            raise ValueError(f'a stamp (sec, nanosec) must have 0 <= sec <= {_MAX_SEC} and '
                             f'0 <= nanosec < 1e9, got {seconds!r}')
    else:
        sec, nanosec = split_seconds(seconds)
    return Time(sec=sec, nanosec=nanosec)


def seconds(sec, nanosec):
    """Return a stamp's (sec, nanosec) as float seconds."""
    return sec + nanosec * 1e-9


def time_to_seconds(stamp):
    """Return a builtin_interfaces/msg/Time (anything with sec, nanosec) as float seconds."""
    return seconds(stamp.sec, stamp.nanosec)
