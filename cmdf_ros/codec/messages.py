"""The codec of each layout: encode to a message or bytes, decode and validate either."""

import functools
import math
import struct
from typing import NamedTuple

import numpy as np

from .layouts import CONSENSUS
from .layouts import IDENTIFIED
from .layouts import INDICES
from .layouts import MEASUREMENT
from .layouts import READY
from .layouts import STEADY
from .layouts import TRUTH
from .names import ROLE_SENSOR
from .names import STATS_NAMES
from .wire import _Codec
from .wire import _deserialize
from .wire import _finite
from .wire import _integer
from .wire import CodecError
from ..core.fingerprint import FIXED_PARTS


# Consensus ----------------------------------------------------------------------------------

class Consensus(NamedTuple):
    """One consensus message: sender's round-`rnd` (U^(rnd), V^(rnd), c^(rnd)) of `step`."""

    step: int
    rnd: int
    sender: int
    U: np.ndarray
    V: np.ndarray
    c: np.ndarray = None
    flat: np.ndarray = None
    """U, V and c end to end, as on the wire (of which the three are views)."""


class ConsensusCodec(_Codec):
    """
    ``consensus`` messages of state size n: encode(step, round, sender, U, V, c=None).

    `max_sender` is N, the number of sensors (the length of c); c=None sends e_sender.
    """

    def __init__(self, n, max_sender, tagged=False):
        """Prebuild the layout, shared by every message of this size (`tagged`: codec.auth)."""
        self.n = n = int(n)
        self.max_sender = int(max_sender)
        self._wire = w = CONSENSUS.resolve(n=n, N=self.max_sender, tagged=tagged)
        # Row s is e_s, c^(0) of sender s, built once: most messages carry one. Row 0 (no
        # such sender) is all zeros.
        units = np.eye(self.max_sender + 1)[:, 1:]
        units.setflags(write=False)
        self._units = tuple(units)
        self._unpack = struct.Struct(f'<{w.count}d').unpack_from
        self._offset = len(w.prefix)
        self._U, self._V, self._c = (w.slices[lab] for lab in ('U', 'V', 'c'))
        self._flat = w.span('U', 'c')

    def decode(self, msg, expect_sender=None):
        """Decode a message object or its serialized bytes; raise CodecError on any mismatch."""
        w = self._wire
        if type(msg) is bytes and len(msg) == w.nbytes and msg.startswith(w.prefix):
            # The hot path (one per in-neighbour and round): plain floats test faster.
            values = self._unpack(msg, self._offset)
            data = np.frombuffer(msg, dtype=np.float64, offset=self._offset)
        else:
            data = w.data(msg, expect_sender)
            values = data.tolist()
        step, rnd, sender = values[:3]
        # One test for the common case; w.header only when it fails, to name what is wrong.
        if (step >= 1 and rnd >= 0 and step.is_integer() and rnd.is_integer()
                and (sender == expect_sender if expect_sender is not None
                     else sender.is_integer() and 0 <= sender <= self.max_sender)):
            step, rnd, sender = int(step), int(rnd), int(sender)
        else:
            step, rnd, sender = w.header(data, expect_sender)
        if not all(map(math.isfinite, values[w.body])):
            raise CodecError('consensus', 'U/V/c', 'contains NaN or Inf', sender)
        return Consensus(step, rnd, sender, data[self._U].reshape(self.n, self.n),
                         data[self._V], data[self._c], data[self._flat])

    def _unit(self, sender, c):
        if c is not None:
            return c
        return self._units[int(sender) if 1 <= sender <= self.max_sender else 0]

    def _parts(self, step, rnd, sender, U, V, c=None):
        return (step, rnd, sender), U, V, self._unit(sender, c)

    def encode_raw(self, step, rnd, sender, U, V, c=None, flat=None):
        """
        Return the serialized message (the hot path: no concatenation, no objects).

        `flat`: U, V and c end to end (core.cmdf.RoundTerms.flat), written in one piece.
        """
        if flat is not None:
            out = self._wire.raw((step, rnd, sender), flat)
        else:
            out = self._wire.raw((step, rnd, sender), U, V, self._unit(sender, c))
        if len(out) != self._wire.nbytes:
            raise CodecError('consensus', 'U/V/c', f'expected {self.n}x{self.n}, {self.n} and '
                             f'{self.max_sender} values', sender)
        return out


# Measurement --------------------------------------------------------------------------------

class Measurement(NamedTuple):
    """y_{sender, step}."""

    step: int
    sender: int
    y: np.ndarray


class MeasurementCodec(_Codec):
    """``measurement`` messages of one sensor (m values): encode(step, y)."""

    def __init__(self, m, sender, tagged=False):
        """Prebuild the layout of sensor `sender` whose measurements have m values."""
        self.m = int(m)
        self.sender = int(sender)
        self._wire = w = MEASUREMENT.resolve(m_i=self.m, tagged=tagged)
        self._unpack = struct.Struct(f'<{w.count}d').unpack_from
        self._offset = len(w.prefix)

    def _parts(self, step, y):
        return (step, self.sender), y

    def decode(self, msg, expect_sender=None):
        """Decode; the sender must be this codec's sensor."""
        w = self._wire
        if type(msg) is bytes and len(msg) == w.nbytes and msg.startswith(w.prefix):
            # The hot path (one per step): plain floats; anything else takes the checked
            # path, which names what is wrong.
            values = self._unpack(msg, self._offset)
            step, sender = values[0], values[1]
            if (step >= 1 and step.is_integer() and sender == self.sender and sender >= 0
                    and all(map(math.isfinite, values[w.body]))):
                y = np.frombuffer(msg, dtype=np.float64, offset=self._offset)[w.body]
                return Measurement(int(step), self.sender, y.copy())
        return self._parse(self._wire.data(msg, self.sender), self.sender)

    def _parse(self, data, expect_sender):
        step, sender = self._wire.header(data, self.sender)
        y = data[self._wire.body]
        _finite(y, 'measurement', 'y', sender)
        return Measurement(step, sender, y.copy())


# Truth --------------------------------------------------------------------------------------

class Truth(NamedTuple):
    """The plant's ground truth x_k and every sensor's measurement y_{i,k}."""

    step: int
    x: np.ndarray
    ys: tuple


class TruthCodec(_Codec):
    """``truth`` messages, state size n, measurement sizes ms[i - 1]: encode(step, x, ys)."""

    def __init__(self, n, ms):
        """Prebuild the layout for state size n and the sensors' measurement sizes."""
        self.n = int(n)
        self.ms = tuple(int(m) for m in ms)
        self._N = len(self.ms)
        self._wire = w = TRUTH.resolve(n=self.n, ms=self.ms)
        self._unpack = struct.Struct(f'<{w.count}d').unpack_from
        self._offset = len(w.prefix)
        self._x = w.slices['x']
        self._ys = tuple(w.slices[f'y{i}'] for i in range(1, self._N + 1))

    def _parts(self, step, x, ys):
        return ((step, self._N), x, *ys)

    def decode(self, msg, expect_sender=None):
        """Decode a message object or its serialized bytes; raise CodecError on any mismatch."""
        w = self._wire
        if type(msg) is bytes and len(msg) == w.nbytes and msg.startswith(w.prefix):
            # The monitor's hot path (one per step): plain floats; anything else takes the
            # checked path, which names what is wrong.
            values = self._unpack(msg, self._offset)
            step = values[0]
            if (step >= 1 and step.is_integer() and values[1] == self._N
                    and all(map(math.isfinite, values[w.body]))):
                data = np.frombuffer(msg, dtype=np.float64, offset=self._offset)
                return Truth(int(step), data[self._x].copy(),
                             tuple(data[sl].copy() for sl in self._ys))
        return super().decode(msg, expect_sender)

    def _parse(self, data, expect_sender):
        w = self._wire
        step, _ = w.header(data)
        _finite(data[w.body], 'truth', 'x/y', None)
        seg = w.view(data)
        return Truth(step, seg['x'].copy(),
                     tuple(seg[f'y{i}'].copy() for i in range(1, self._N + 1)))


# Indices ------------------------------------------------------------------------------------

class Indices(NamedTuple):
    """The monitor's analytic Sigma, Sigma^f, Sigma^t of one sensor and step, and its stats."""

    step: int
    sender: int
    sigma: np.ndarray
    sigma_f: np.ndarray
    sigma_t: np.ndarray
    stats: dict


class IndicesCodec(_Codec):
    """
    ``indices`` messages: encode(step, sender, sigma, sigma_f, sigma_t, stats).

    Without the actual covariances Sigma and Sigma^t are unknown: all NaN, decoded as None.
    """

    def __init__(self, n, max_sender):
        """Prebuild the layout."""
        self.n = int(n)
        self.max_sender = int(max_sender)
        self._wire = INDICES.resolve(n=self.n, N=self.max_sender)

    def _parts(self, step, sender, sigma, sigma_f, sigma_t, stats):
        # `stats` maps every name of STATS_NAMES to a number (NaN allowed).
        return (step, sender), sigma, sigma_f, sigma_t, [float(stats[s]) for s in STATS_NAMES]

    def _parse(self, data, expect_sender):
        w = self._wire
        step, sender = w.header(data, expect_sender)
        at, n = w.slices, self.n
        _finite(data[at['sigma_f']], 'indices', 'sigma_f', sender)
        known = []
        for key in ('sigma', 'sigma_t'):
            seg = data[at[key]]
            if np.isnan(seg).all():
                known.append(None)
                continue
            _finite(seg, 'indices', key, sender)
            known.append(seg.reshape(n, n).copy())
        return Indices(step, sender, known[0], data[at['sigma_f']].reshape(n, n).copy(),
                       known[1], dict(zip(STATS_NAMES, data[at['stats']].tolist())))


# Steady state -------------------------------------------------------------------------------

class SteadyCodec:
    """Pack and unpack the latched ``steady`` message (all sensors at once)."""

    name = 'steady'

    def __init__(self, N, n):
        """Prebuild both layouts: with a steady state, and the empty one without."""
        self.N = int(N)
        self.n = int(n)
        self._wires = (STEADY.resolve(N=self.N, n=self.n, empty=True),
                       STEADY.resolve(N=self.N, n=self.n))

    def encode(self, steady=None):
        """Return the message for a core `SteadyState`, or the 'not available' message."""
        available = steady is not None
        parts = [(self.N, self.n, available)]
        if available:
            parts += [getattr(steady, seg.label) for seg in STEADY.segments]
        return self._wires[available].message(*parts)

    def decode(self, msg):
        """Return None (not available) or {key: (N, n, n) array, 'trace_bound': (N, 2)}."""
        if isinstance(msg, bytes):
            msg = _deserialize(msg, self.name, None)
        dims, size = msg.layout.dim, len(STEADY.header)
        if not dims or dims[0].label != 'header' or dims[0].size != size or len(msg.data) < size:
            raise CodecError(self.name, 'header', f'missing or not {size} values')
        # `available` decides which layout the rest must have, so it is checked first.
        i, f = next((i, f) for i, f in enumerate(STEADY.header) if f.name == 'available')
        available = _integer(msg.data[i], self.name, f'header.{f.name}', None, f.lo, f.hi)
        w = self._wires[available]
        data = w.data(msg, None)
        w.header(data)
        if not available:
            return None
        _finite(data[w.body], self.name, 'matrices', None)
        seg = w.view(data)
        return {s.label: seg[s.label].copy() for s in STEADY.segments}


# Online identification ----------------------------------------------------------------------

class IdentifiedCodec:
    """
    Pack and unpack the latched ``identified`` message of the monitor.

    Q and every R_i come as (3, ., .): the estimate, then the lower and upper ends of its 95%
    interval; trace_sigma_t per sensor as (value, lower, upper). `available` 0: none yet (or
    refused; /diagnostics says why), every segment empty.
    """

    name = 'identified'

    def __init__(self, n, ms):
        """Prebuild both layouts, for state size n and the sensors' measurement sizes."""
        self.n, self.ms = int(n), tuple(int(m) for m in ms)
        self.N = len(self.ms)
        self._wires = (IDENTIFIED.resolve(n=self.n, ms=self.ms, empty=True),
                       IDENTIFIED.resolve(n=self.n, ms=self.ms))

    def encode(self, k=0, result=None):
        """Return the message of a core.identify `Identification` at step k, or 'none yet'."""
        if result is None:
            return self._wires[0].message((self.N, self.n, 0, k, 0, 0))
        r = result
        tr = np.trace(r.sigma_t, axis1=1, axis2=2)
        return self._wires[1].message(
            (self.N, self.n, 1, k, r.steps_used, r.lags), (r.Q, *r.Q_ci95), r.sigma_f,
            r.sigma_t, np.column_stack([tr, r.sigma_t_trace_ci95]),
            *((R, *ci) for R, ci in zip(r.R, r.R_ci95)))

    def decode(self, msg):
        """Return None (none yet) or {'step', 'steps_used', 'lags', segment label: array}."""
        if isinstance(msg, bytes):
            msg = _deserialize(msg, self.name, None)
        dims, size = msg.layout.dim, len(IDENTIFIED.header)
        if not dims or dims[0].label != 'header' or dims[0].size != size or len(msg.data) < size:
            raise CodecError(self.name, 'header', f'missing or not {size} values')
        i, f = next((i, f) for i, f in enumerate(IDENTIFIED.header) if f.name == 'available')
        available = _integer(msg.data[i], self.name, f'header.{f.name}', None, f.lo, f.hi)
        w = self._wires[available]
        data = w.data(msg, None)
        _, _, _, step, used, lags = w.header(data)
        if not available:
            return None
        _finite(data[w.body], self.name, 'matrices', None)
        out = {key: value.copy() for key, value in w.view(data).items() if key != 'header'}
        out.update(step=step, steps_used=used, lags=lags)
        return out


# Ready flag ---------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _ready(max_sender, parts):
    return READY.resolve(N=max_sender, P=parts)


class Ready(NamedTuple):
    """
    A ready flag: who sent it, and what it knows of the start.

    ready_step: the earliest step the sender could start at in a time-triggered network (0
    otherwise); started: the step the network started at as the sender knows it (0 before;
    in plant mode a sensor's first measured step);
    fingerprint: core.fingerprint of the sender's scenario (() when it sent none).
    """

    role: int
    sender: int
    ready_step: int = 0
    started: int = 0
    fingerprint: tuple = ()


def encode_ready(role, sender, ready_step=0, started=0, fingerprint=()):
    """Return the ready flag of a sensor (role 1, its id) or of the monitor (role 2, 0)."""
    return _ready(None, len(fingerprint)).message((role, sender, ready_step, started),
                                                  fingerprint)


def decode_ready(msg, max_sender):
    """
    Return the `Ready` of a ready flag; raise CodecError on any mismatch.

    Its fingerprint has the size of an N = `max_sender` network's, or none at all; any other
    size is the flag of a network of another size.
    """
    dims = msg.layout.dim if not isinstance(msg, bytes) else _deserialize(
        msg, 'ready', None).layout.dim
    size = dims[1].size if len(dims) == 2 else 0
    parts = len(FIXED_PARTS) + int(max_sender)
    if size not in (0, parts):
        raise CodecError('ready', 'fingerprint', f'{size} values, expected {parts} (a '
                         f'node of a network of {size - len(FIXED_PARTS)} sensors, not '
                         f'{max_sender})')
    w = _ready(max_sender, size)
    data = w.data(msg, None)
    ready = Ready(*w.header(data), tuple(data[w.slices['fingerprint']].tolist()))
    if (ready.role == ROLE_SENSOR) != (ready.sender >= 1):
        raise CodecError('ready', 'header.sender',
                         f'{ready.sender} is not valid for role {ready.role}', ready.sender)
    return ready
