"""
Results of deterministic covariance arithmetic, kept by the exact bytes of its inputs.

The covariance recursions of CMDF (a sensor's P_{k|k}) and of the indices (Sigma, Sigma^f,
Sigma^t) do not depend on the data: with the same fusion coefficients every step they reach,
in floating point, a fixed point or a short cycle, and from then on every step repeats the
same arithmetic on the same bytes. Iterated from P0 (core.indices.index_step, every sensor
measuring): case5 repeats after 16 steps (a cycle of 2), cv2d after 62 (2), robots_gps after
202 (6). `Repeats` keeps the results of the last few inputs and hands them back for the same
bytes: the same numbers bit for bit, without the arithmetic; `StackedRepeats` does it item
by item for a batched computation (the monitor's sensors). Anything else (another
coefficient, a missed measurement, a rejoin) is new bytes and is computed as before.
"""

import numpy as np

SIZE = 8
"""Inputs kept: above the longest cycle seen of one covariance (6), looked up in no time."""

STACKED_SIZE = 32
"""
Inputs kept per item of a stack: one sensor's three indices together have longer cycles
(bench_scale's ring of 100: 1 to 30 steps); a cycle longer than this is never found.
"""


def key_of(*arrays):
    """Return the exact key of numpy arrays (shape, dtype and bytes of each)."""
    return tuple((a.shape, a.dtype.str, a.tobytes()) for a in map(np.asarray, arrays))


def read_only(value):
    """Make the arrays in `value` (an array, or a tuple, list or dict of them) read-only."""
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif isinstance(value, dict):
        for v in value.values():
            read_only(v)
    elif isinstance(value, (tuple, list)):
        for v in value:
            read_only(v)
    return value


class Repeats:
    """
    The results of a deterministic computation for its last `size` distinct inputs.

    ``get(key, compute)`` returns the result kept for `key` (from `key_of`), else
    ``compute()``, kept. Kept arrays are made read-only (`read_only`), since the same objects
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
        return self.put(key, read_only(compute()))

    def peek(self, key):
        """Return the result kept for `key`, or None (counts nothing)."""
        return self._kept.get(key)

    def put(self, key, value):
        """Keep `value` (not None) for `key`, the oldest input going first; return it."""
        if self.size <= 0:
            return value
        if key not in self._kept and len(self._kept) >= self.size:
            del self._kept[next(iter(self._kept))]
        self._kept[key] = value
        return value


class StackedRepeats:
    """
    `Repeats` item by item of a stacked computation whose items are independent.

    The monitor advances every sensor's indices in one call on (N, n, n) stacks, but each
    sensor's recursion is its own. The stack repeats only when every sensor is back in the
    same phase of its cycle, after the least common multiple of their lengths (at N = 100
    840 steps, for cycles of 1 to 30), while each sensor alone repeats within a few steps.
    So the results are kept per item: ``get(inputs, compute)`` with `inputs` a tuple of
    arrays along the items (axis 0) returns ``compute()``'s parts (arrays along the items,
    or sequences of one value per item) for the whole stack; when every item's inputs are
    kept it assembles them from the kept items instead (arrays stacked, sequences as
    tuples). Exact when an item's results depend only on its own inputs, its place in the
    stack (each table is one place) and the stack's shape: batched numpy arithmetic has no
    terms across items, but a matrix product of the stack may round its last row otherwise
    when the stack has another number of rows, so a new layout starts empty tables.
    """

    def __init__(self, count, size=STACKED_SIZE):
        """Keep up to `size` inputs for each of `count` items."""
        self.count = int(count)
        self.size = size
        self._items = [Repeats(size) for _ in range(self.count)]
        self._inputs = None         # (shape, dtype) of each input, the tables' layout
        self._parts = None          # (shape, dtype) of each array part, None for sequences
        self.hits = 0
        self.misses = 0

    def get(self, inputs, compute):
        """Return the parts of ``compute()`` for `inputs`, from the kept items if all are."""
        inputs = [np.ascontiguousarray(x) for x in inputs]
        layout = tuple((x.shape, x.dtype.str) for x in inputs)
        if layout != self._inputs:
            if any(x.shape[:1] != (self.count,) or x.dtype.hasobject for x in inputs):
                raise ValueError(f'StackedRepeats: inputs must be numeric arrays of '
                                 f'{self.count} items along axis 0, got {layout}')
            # Also the stack's shape, not only the keys' widths (see the class docstring).
            self._items = [Repeats(self.size) for _ in range(self.count)]
            self._inputs, self._parts = layout, None
        # An item's key: its slice of each input's bytes (the layout is fixed above). Bytes,
        # not arrays, both ways: 100 slices and one join cost less than 100 small arrays.
        blobs = [x.tobytes() for x in inputs]
        widths = [len(b) // self.count for b in blobs]
        keys = [tuple(b[a * w:(a + 1) * w] for b, w in zip(blobs, widths))
                for a in range(self.count)]
        kept = [table.peek(key) for table, key in zip(self._items, keys)]
        if self._parts is not None and all(k is not None for k in kept):
            self.hits += 1
            return tuple(tuple(k[p] for k in kept) if form is None else
                         np.frombuffer(b''.join(k[p] for k in kept), form[1]).reshape(form[0])
                         for p, form in enumerate(self._parts))
        self.misses += 1
        parts = read_only(tuple(p if isinstance(p, np.ndarray) else tuple(p) for p in compute()))
        forms = tuple((p.shape, p.dtype) if isinstance(p, np.ndarray) else None for p in parts)
        if any(len(p) != self.count for p in parts):
            raise ValueError(f'StackedRepeats: every part must have {self.count} items')
        if forms != self._parts:
            # Kept bytes are only joined into the forms they were kept in.
            self._items = [Repeats(self.size) for _ in range(self.count)]
            self._parts = forms
        for a, (table, key, got) in enumerate(zip(self._items, keys, kept)):
            if got is None:
                table.put(key, tuple(p[a] if form is None else p[a].tobytes()
                                     for p, form in zip(parts, forms)))
        return parts
