"""
Results of deterministic covariance arithmetic, kept by the exact bytes of its inputs.

The covariance recursions of CMDF (a sensor's P_{k|k}) and of the indices (Sigma, Sigma^f,
Sigma^t) do not depend on the data: with the same fusion coefficients every step they reach,
in floating point, a fixed point or a short cycle, and from then on every step repeats the
same arithmetic on the same bytes. Iterated from P0 (core.indices.index_step, every sensor
measuring): case5 repeats after 16 steps (a cycle of 2), cv2d after 62 (2), robots_gps after
202 (6). `Repeats` keeps the results of the last few inputs and hands them back for the same
bytes: the same numbers bit for bit, without the arithmetic. Anything else (another
coefficient, a missed measurement, a rejoin) is new bytes and is computed as before.
"""

import numpy as np

SIZE = 8
"""Inputs kept: above the longest cycle seen (6), small enough to look up in no time."""


def key_of(*arrays):
    """Return the exact key of numpy arrays (shape, dtype and bytes of each)."""
    return tuple((a.shape, a.dtype.str, a.tobytes()) for a in map(np.asarray, arrays))


def frozen(value):
    """Make the arrays in `value` (an array, or a tuple, list or dict of them) read-only."""
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif isinstance(value, dict):
        for v in value.values():
            frozen(v)
    elif isinstance(value, (tuple, list)):
        for v in value:
            frozen(v)
    return value


class Repeats:
    """
    The results of a deterministic computation for its last `size` distinct inputs.

    ``get(key, compute)`` returns the result kept for `key` (from `key_of`), else
    ``compute()``, kept. Kept arrays are made read-only (`frozen`), since the same objects
    are handed out again: a caller that must change one copies it first. `hits` and `misses`
    count the calls (the benchmarks print them).
    """

    def __init__(self, size=SIZE):
        """Keep at most `size` inputs (the oldest goes first; 0: none, always compute)."""
        self.size = int(size)
        self._kept = {}
        self.hits = 0
        self.misses = 0

    def get(self, key, compute):
        """Return the result of `key`: the kept one, or ``compute()`` (then kept)."""
        out = self._kept.get(key)
        if out is not None:
            self.hits += 1
            return out
        self.misses += 1
        out = frozen(compute())
        if self.size <= 0:
            return out
        if len(self._kept) >= self.size:
            del self._kept[next(iter(self._kept))]
        self._kept[key] = out
        return out

    def clear(self):
        """Forget every kept result (e.g. after a reset that changes what the key omits)."""
        self._kept.clear()
