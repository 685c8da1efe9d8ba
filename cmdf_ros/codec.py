"""
Every cmdf_ros message layout: packing, unpacking and validation, in one place.

All filter traffic is ``std_msgs/Float64MultiArray``. ``layout.data_offset`` is 0 and
``layout.dim`` is a list of labelled *segments* that cut ``data`` into consecutive pieces, in
order, so a generic reader can split any message without knowing the layout::

    dim[s].label   segment name ('header', 'U', 'V', ...)
    dim[s].size    number of values in the segment
    dim[s].stride  row length: a segment is a row-major matrix of size // stride rows and
                   stride columns (for a vector, stride == size)

The sizes add up to ``len(data)``. The first segment is always ``header``: small integers
(and one time stamp) stored as float64, which holds integers up to 2^53 exactly. Sensor ids
are 1-based, steps k count from 1, rounds m from 0 (round m carries U^(m), V^(m)).
Matrices are row-major; ``n`` is the state size, ``m_i`` sensor i's measurement size.

=============  ========================================================  =====================
layout         segments (label: size [stride])                           header fields
=============  ========================================================  =====================
consensus      header: 3, U: n*n [n], V: n, c: N                         step, round, sender
measurement    header: 2, y: m_i                                         step, sender
truth          header: 2, x: n, y1: m_1, ..., yN: m_N                    step, sensors (N)
estimate       header: 3, x: n, sigma_f: n*n [n], counters: C,           step, sender, stamp
               coefficients: N, rejoin: 2, health: 1, missed: N
indices        header: 2, sigma, sigma_f, sigma_t: n*n [n] each,         step, sender
               stats: S
steady         header: 3, sigma_prior, sigma, sigma_f_prior, sigma_f,    sensors (N), n,
               sigma_t_prior, sigma_t: N*n*n [n] each,                   available (1/0)
               trace_bound: N*2 [2]
ready          header: 2                                                 role, sender
=============  ========================================================  =====================

- ``consensus.c`` is the sender's fusion coefficient vector c^(m) (c^(0) = e_sender), mixed
  with the same effective weights as U and V.
- ``estimate.stamp`` is the sender's wall clock (seconds since the epoch) when it published.
- ``estimate.coefficients`` is c_i^(L): U^(L)_i = sum_j c_j U^(0)_j (all zeros: unknown).
- ``estimate.rejoin`` is (source, s) on the first estimate after a rejoin: the sensor started
  from in-neighbour source's posterior of step s (source 0: from x0, P0); (0, 0) otherwise.
- ``estimate.health`` is a bit mask of `HEALTH_BITS` (0 = healthy).
- ``estimate.missed`` counts, per sensor id - 1, the rounds of this step in which that
  in-neighbour's pair did not come in time (or it was absent) and the sender's own pair stood
  in for it; the monitor takes it as evidence that the neighbour is down.
- ``estimate.counters`` are the sensor's protocol counters, in the order of
  `COUNTER_NAMES` (C values).
- ``indices.stats`` are, in the order of `STATS_NAMES` (S values): the relative Frobenius
  error of the reported Sigma^f against the analytic one, the squared error |x - x_hat|^2 of
  this step, the running mean squared error, the running mean NEES against the reported
  Sigma^f and against the analytic Sigma^t, and the diagnostic level (0 OK, 1 WARN, 2 ERROR).
- ``steady.available`` is 0 when no steady state exists (then every matrix segment is empty).
- ``ready.role`` is 1 for a sensor (sender = its id), 2 for the monitor (sender = 0).

Decoding validates the number and labels of the segments, their sizes against the receiver's
scenario, the header values, the expected sender and that every value is finite, and raises
`CodecError` ('<layout>.<field> from sender <id>: <problem>') rather than a numpy error.

Each codec has ``encode`` (a message object), ``encode_raw`` (the same message serialized, as
XCDR1 little endian with zero padding, for ``Publisher.publish(bytes)``) and ``decode``, which
takes a message object or serialized bytes (a ``raw=True`` subscription). For bytes, one
comparison with the layout's serialized prefix replaces building the message and its dims
objects; bytes that do not match it (another writer's padding, a malformed message) are
deserialized and checked field by field, so the error still names the field.
"""

import array
import math
import struct
from typing import NamedTuple

import numpy as np
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import MultiArrayDimension
from std_msgs.msg import MultiArrayLayout

COUNTER_NAMES = ('rounds', 'dropped', 'duplicate', 'stale', 'future', 'mixed', 'foreign',
                 'malformed', 'degraded')
"""
Per-sensor protocol counters, in the order of the ``counters`` segment of an estimate.

rounds: consensus rounds mixed. dropped: in-neighbour messages (or measurements) that never
came, replaced at the round deadline. duplicate: a second message for the same (step, round,
sender). stale: a message for a round (or a measurement for a step) already done. future:
messages that came early for a later round or step and were buffered (normal, not a fault).
mixed: a round whose buffered pairs carried another (step, round) than the one being mixed
(refused; impossible unless the buffering is broken). foreign: a sender that is not an
in-neighbour, a round >= L, or a step implausibly far ahead. malformed: messages that failed
to decode. degraded: rounds completed at the deadline without every in-neighbour.
"""

FAULT_COUNTERS = tuple(c for c in COUNTER_NAMES if c not in ('rounds', 'future'))
"""The counters that stay zero in normal operation."""

OK, WARN, ERROR = 0, 1, 2
"""Diagnostic levels, as in diagnostic_msgs/DiagnosticStatus (and ``indices.stats.level``)."""

LEVEL_NAMES = ('OK', 'WARN', 'ERROR')
"""The names of the levels OK, WARN, ERROR, by level."""

HEALTH_BITS = ('not finite', 'lost symmetry', 'not positive definite', 'growing without bound')
"""Bits of the ``health`` value a sensor sends with its estimate (bit 0 first; 0 = ok)."""


def health_text(bits):
    """Return the problems of a ``health`` bit mask joined by ', ' ('' for 0)."""
    return ', '.join(name for b, name in enumerate(HEALTH_BITS) if int(bits) >> b & 1)


STATS_NAMES = ('sigma_f_rel_err', 'sq_err', 'mse', 'nees', 'nees_t', 'level')
"""Order of the values in the ``stats`` segment of an ``indices`` message."""

ROLE_SENSOR = 1
ROLE_MONITOR = 2

STEADY_KEYS = ('sigma_prior', 'sigma', 'sigma_f_prior', 'sigma_f', 'sigma_t_prior', 'sigma_t')

HEADERS = {
    'consensus': ('step', 'round', 'sender'),
    'measurement': ('step', 'sender'),
    'truth': ('step', 'sensors'),
    'estimate': ('step', 'sender', 'stamp'),
    'indices': ('step', 'sender'),
    'steady': ('sensors', 'n', 'available'),
    'ready': ('role', 'sender'),
}
"""Header field names of every layout, in order."""

_FIXED_LABELS = {
    ('header', 'U', 'V', 'c'): 'consensus',
    ('header', 'y'): 'measurement',
    ('header', 'x', 'sigma_f', 'counters', 'coefficients', 'rejoin', 'health',
     'missed'): 'estimate',
    ('header', 'sigma', 'sigma_f', 'sigma_t', 'stats'): 'indices',
    ('header',) + STEADY_KEYS + ('trace_bound',): 'steady',
    ('header',): 'ready',
}


class CodecError(ValueError):
    """A message that does not match its documented layout."""

    def __init__(self, layout, field, problem, sender=None):
        """Build '<layout>.<field> from sender <sender>: <problem>'."""
        where = f'{layout}.{field}' if field else layout
        if sender is not None:
            where += f' from sender {sender}'
        super().__init__(f'{where}: {problem}')
        self.layout = layout
        self.field = field
        self.sender = sender
        self.problem = problem


# Generic helpers ----------------------------------------------------------------------------

def _layout(segments):
    """Return a MultiArrayLayout for [(label, size, stride), ...]."""
    layout = MultiArrayLayout()
    layout.dim = [MultiArrayDimension(label=label, size=int(size), stride=int(stride))
                  for label, size, stride in segments]
    layout.data_offset = 0
    return layout


def _message(layout, values):
    """Return a Float64MultiArray with a prebuilt layout and a float64 numpy vector."""
    msg = Float64MultiArray()
    msg.layout = layout
    # array.array('d') is the type the generated setter accepts without a per-value check.
    msg.data = array.array('d', np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return msg


def _cdr_prefix(segments, count):
    """
    Return the serialized Float64MultiArray (XCDR1, little endian) up to its first double.

    Padding is zero, so the prefix of every message of one layout is the same bytes: a
    receiver checks a message with one comparison instead of building dims objects.
    """
    body = bytearray()

    def align(size):
        body.extend(b'\0' * (-len(body) % size))

    body += struct.pack('<I', len(segments))
    for label, size, stride in segments:
        text = label.encode('utf-8') + b'\0'
        align(4)
        body += struct.pack('<I', len(text)) + text
        align(4)
        body += struct.pack('<II', size, stride)
    align(4)
    body += struct.pack('<II', 0, count)     # data_offset, length of data
    align(8)
    return _CDR_LE + bytes(body)


_CDR_LE = b'\x00\x01\x00\x00'


def _deserialize(raw, layout_name, sender):
    # Imported here: the codec (and the protocol layer above it) must not need rclpy.
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(raw, Float64MultiArray)
    except Exception as err:  # noqa: B902 - rclpy raises its own RMWError, not public
        raise CodecError(layout_name, 'data', f'not a Float64MultiArray '
                         f'({str(err).splitlines()[0] if str(err) else type(err).__name__})',
                         sender) from None


class _Wire:
    """One fixed layout: its MultiArrayLayout and its serialized form, for both directions."""

    def __init__(self, name, segments):
        """Prebuild the layout object and the serialized prefix of `segments`."""
        self.name = name
        segments = [(lab, int(size), int(stride)) for lab, size, stride in segments]
        self.layout = _layout(segments)
        self.expected = [(lab, size) for lab, size, _ in segments]
        self.count = sum(size for _, size in self.expected)
        self.prefix = _cdr_prefix(segments, self.count)
        self.nbytes = len(self.prefix) + 8 * self.count

    def message(self, values):
        """Return the values as a Float64MultiArray."""
        return _message(self.layout, values)

    def raw(self, values):
        """Return the values as a serialized Float64MultiArray (bytes for publish)."""
        return self.prefix + np.ascontiguousarray(values, dtype=np.float64).tobytes()

    def data(self, msg, sender):
        """Return the flat data of a message object or serialized bytes of this layout."""
        if isinstance(msg, bytes):
            if len(msg) == self.nbytes and msg.startswith(self.prefix):
                return np.frombuffer(msg, dtype=np.float64, offset=len(self.prefix))
            # Another writer (or a malformed message): the slow path names the problem.
            msg = _deserialize(msg, self.name, sender)
        return _check_dims(msg, self.name, self.expected, sender)


def labels(msg):
    """Return the segment labels of a Float64MultiArray as a tuple."""
    return tuple(d.label for d in msg.layout.dim)


def identify(msg):
    """Return the layout name of a Float64MultiArray, or None when it is not one of ours."""
    names = labels(msg)
    if names in _FIXED_LABELS:
        return _FIXED_LABELS[names]
    if len(names) >= 2 and names[:2] == ('header', 'x') and all(
            lab == f'y{i}' for i, lab in enumerate(names[2:], start=1)):
        return 'truth'
    return None


def split(msg, layout_name='message', sender=None):
    """
    Cut a Float64MultiArray into its labelled segments.

    Returns {label: numpy array}; a segment whose stride is smaller than its size comes back
    as a (size // stride, stride) matrix. Raises CodecError when the sizes do not add up.
    """
    data = np.frombuffer(msg.data, dtype=np.float64) if len(msg.data) else np.empty(0)
    out = {}
    pos = int(msg.layout.data_offset)
    for d in msg.layout.dim:
        size, stride = int(d.size), int(d.stride)
        if pos + size > data.size:
            raise CodecError(layout_name, d.label,
                             f'segment of {size} values runs past the end of data '
                             f'({data.size} values)', sender)
        seg = data[pos:pos + size]
        if 0 < stride < size and size % stride == 0:
            seg = seg.reshape(size // stride, stride)
        out[d.label] = seg
        pos += size
    if pos != data.size:
        raise CodecError(layout_name, 'data',
                         f'segments cover {pos} values but data has {data.size}', sender)
    return out


def _check_dims(msg, layout_name, expected, sender):
    """Check labels and sizes against [(label, size), ...]; return the flat data."""
    dims = msg.layout.dim
    if len(dims) != len(expected):
        got = [d.label for d in dims]
        raise CodecError(layout_name, 'layout',
                         f'expected segments {[e[0] for e in expected]}, got {got}', sender)
    pos = 0
    for d, (label, size) in zip(dims, expected):
        if d.label != label:
            raise CodecError(layout_name, label, f'segment labelled {d.label!r}', sender)
        if d.size != size:
            raise CodecError(layout_name, label, f'expected {size} values, got {d.size}',
                             sender)
        pos += size
    if msg.layout.data_offset != 0:
        raise CodecError(layout_name, 'layout.data_offset',
                         f'expected 0, got {msg.layout.data_offset}', sender)
    if len(msg.data) != pos:
        raise CodecError(layout_name, 'data', f'expected {pos} values, got {len(msg.data)}',
                         sender)
    return np.frombuffer(msg.data, dtype=np.float64) if pos else np.empty(0)


def _integer(value, layout_name, field, sender, lo=None, hi=None):
    """Return a header value as int, checking that it is integral and in [lo, hi]."""
    value = float(value)
    if not math.isfinite(value) or value != math.floor(value):
        raise CodecError(layout_name, f'header.{field}', f'not an integer: {value!r}', sender)
    out = int(value)
    if (lo is not None and out < lo) or (hi is not None and out > hi):
        bounds = f'{lo}..{hi}' if hi is not None else f'>= {lo}'
        raise CodecError(layout_name, f'header.{field}', f'{out} not in {bounds}', sender)
    return out


def _finite(values, layout_name, field, sender):
    if not np.isfinite(values).all():
        raise CodecError(layout_name, field, 'contains NaN or Inf', sender)


def _sender(header, index, layout_name, expect_sender, max_sender):
    """Return the validated sender id of a header."""
    sender = _integer(header[index], layout_name, 'sender', expect_sender, 0, max_sender)
    if expect_sender is not None and sender != expect_sender:
        raise CodecError(layout_name, 'header.sender',
                         f'{sender} published on the topic of sensor {expect_sender}',
                         expect_sender)
    return sender


class _Codec:
    """Shared encode/decode plumbing: subclasses define `_values(...)` and `_parse(data)`."""

    def encode(self, *args):
        """Return a Float64MultiArray (see the subclass's `_values` for the arguments)."""
        return self._wire.message(self._values(*args))

    def encode_raw(self, *args):
        """Return the same message serialized, for Publisher.publish(bytes) (no objects)."""
        return self._wire.raw(self._values(*args))

    def decode(self, msg, expect_sender=None):
        """Decode a message object or its serialized bytes; raise CodecError on any mismatch."""
        return self._parse(self._wire.data(msg, expect_sender), expect_sender)


# Consensus ----------------------------------------------------------------------------------

class Consensus(NamedTuple):
    """One consensus message: sender's round-`rnd` (U^(rnd), V^(rnd), c^(rnd)) of `step`."""

    step: int
    rnd: int
    sender: int
    U: np.ndarray
    V: np.ndarray
    c: np.ndarray = None


class ConsensusCodec(_Codec):
    """
    ``consensus`` messages of state size n: encode(step, round, sender, U, V, c=None).

    `max_sender` is N, the number of sensors (the length of c); c=None sends e_sender.
    """

    def __init__(self, n, max_sender):
        """Prebuild the layout, shared by every message of this size."""
        self.n = n = int(n)
        self.max_sender = N = int(max_sender)
        self._wire = _Wire('consensus', [('header', 3, 3), ('U', n * n, n), ('V', n, n),
                                         ('c', N, N)])
        self._u_end = 3 + n * n
        self._v_end = self._u_end + n
        self._unpack = struct.Struct(f'<{self._wire.count}d').unpack_from
        self._offset = len(self._wire.prefix)

    def decode(self, msg, expect_sender=None):
        """Decode a message object or its serialized bytes; raise CodecError on any mismatch."""
        w = self._wire
        if type(msg) is bytes and len(msg) == w.nbytes and msg.startswith(w.prefix):
            # The hot path (one per in-neighbour and round): plain floats, no numpy checks.
            values = self._unpack(msg, self._offset)
            step, rnd, sender = values[:3]
            if (sender == expect_sender and step >= 1 and rnd >= 0 and step.is_integer()
                    and rnd.is_integer() and all(map(math.isfinite, values[3:]))):
                data = np.frombuffer(msg, dtype=np.float64, offset=self._offset)
                n = self.n
                return Consensus(int(step), int(rnd), int(sender),
                                 data[3:self._u_end].reshape(n, n),
                                 data[self._u_end:self._v_end], data[self._v_end:])
        return self._parse(w.data(msg, expect_sender), expect_sender)

    def _unit(self, sender, c):
        if c is not None:
            return np.asarray(c, dtype=np.float64)
        out = np.zeros(self.max_sender)
        if 1 <= sender <= self.max_sender:
            out[int(sender) - 1] = 1.0
        return out

    def _values(self, step, rnd, sender, U, V, c=None):
        return np.concatenate(((float(step), float(rnd), float(sender)), np.ravel(U),
                               np.ravel(V), np.ravel(self._unit(sender, c))))

    def encode_raw(self, step, rnd, sender, U, V, c=None):
        """Return the serialized message (the hot path: no concatenation, no objects)."""
        out = b''.join((self._wire.prefix, struct.pack('<3d', step, rnd, sender),
                        np.asarray(U, dtype=np.float64).tobytes(),
                        np.asarray(V, dtype=np.float64).tobytes(),
                        self._unit(sender, c).tobytes()))
        if len(out) != self._wire.nbytes:
            raise CodecError('consensus', 'U/V/c', f'expected {self.n}x{self.n}, {self.n} and '
                             f'{self.max_sender} values', sender)
        return out

    def _parse(self, data, expect_sender):
        step, rnd, sender = data[:3].tolist()
        # One test for the common case; the detailed checks below name what is wrong.
        if not (step >= 1 and rnd >= 0 and step.is_integer() and rnd.is_integer()
                and (sender == expect_sender if expect_sender is not None
                     else sender.is_integer() and 0 <= sender <= self.max_sender)):
            sender = _sender(data, 2, 'consensus', expect_sender, self.max_sender)
            _integer(step, 'consensus', 'step', sender, 1)
            _integer(rnd, 'consensus', 'round', sender, 0)
        sender = int(sender)
        _finite(data[3:], 'consensus', 'U/V/c', sender)
        n = self.n
        return Consensus(int(step), int(rnd), sender, data[3:self._u_end].reshape(n, n),
                         data[self._u_end:self._v_end], data[self._v_end:])


# Measurement --------------------------------------------------------------------------------

class Measurement(NamedTuple):
    """y_{sender, step}."""

    step: int
    sender: int
    y: np.ndarray


class MeasurementCodec(_Codec):
    """``measurement`` messages of one sensor (m values): encode(step, y)."""

    def __init__(self, m, sender):
        """Prebuild the layout of sensor `sender` whose measurements have m values."""
        self.m = int(m)
        self.sender = int(sender)
        self._wire = _Wire('measurement', [('header', 2, 2), ('y', self.m, self.m)])

    def _values(self, step, y):
        return np.concatenate(((float(step), float(self.sender)), np.ravel(y)))

    def decode(self, msg, expect_sender=None):
        """Decode; the sender must be this codec's sensor."""
        return self._parse(self._wire.data(msg, self.sender), self.sender)

    def _parse(self, data, expect_sender):
        sender = _sender(data, 1, 'measurement', self.sender, None)
        step = _integer(data[0], 'measurement', 'step', sender, 1)
        _finite(data[2:], 'measurement', 'y', sender)
        return Measurement(step, sender, data[2:].copy())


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
        self._wire = _Wire('truth', [('header', 2, 2), ('x', self.n, self.n)]
                           + [(f'y{i}', m, m) for i, m in enumerate(self.ms, start=1)])
        self._cuts = np.cumsum([2, self.n] + list(self.ms))[:-1]

    def _values(self, step, x, ys):
        parts = [(float(step), float(self._N)), np.ravel(x)] + [np.ravel(y) for y in ys]
        return np.concatenate(parts)

    def _parse(self, data, expect_sender):
        step = _integer(data[0], 'truth', 'step', None, 1)
        _integer(data[1], 'truth', 'sensors', None, self._N, self._N)
        _finite(data[2:], 'truth', 'x/y', None)
        pieces = np.split(data, self._cuts)
        return Truth(step, pieces[1].copy(), tuple(p.copy() for p in pieces[2:]))


# Estimate -----------------------------------------------------------------------------------

class Estimate(NamedTuple):
    """A sensor's posterior x_{k|k}, Sigma^f_{k|k}, counters, publish time, c_i^(L), rejoin."""

    step: int
    sender: int
    stamp: float
    x: np.ndarray
    sigma_f: np.ndarray
    counters: dict
    coefficients: np.ndarray = None
    rejoin: tuple = (0, 0)
    health: int = 0
    missed: np.ndarray = None

    def went_without(self):
        """Return the ids of the in-neighbours its sender mixed without at some round."""
        return _went_without(self.missed)


def _went_without(missed):
    return [] if missed is None else (np.flatnonzero(missed) + 1).tolist()


def _missed(data, sender):
    """Return the ``missed`` segment (the last N values), checked to be counts."""
    if not (np.all(data >= 0) and np.array_equal(data, np.floor(data))):
        raise CodecError('estimate', 'missed', 'not all counts (integers >= 0): '
                         f'{data.tolist()}', sender)
    return data


class EstimateCodec(_Codec):
    """
    ``estimate`` messages of state size n.

    encode(step, sender, stamp, x, sigma_f, counters, coefficients=None, rejoin=(0, 0),
    health=0, missed=None); `max_sender` is N (the length of coefficients and missed; None
    sends zeros: unknown coefficients, nobody missed).
    """

    def __init__(self, n, max_sender):
        """Prebuild the layout."""
        self.n = n = int(n)
        self.max_sender = N = int(max_sender)
        C = len(COUNTER_NAMES)
        self._wire = _Wire('estimate', [('header', 3, 3), ('x', n, n), ('sigma_f', n * n, n),
                                        ('counters', C, C), ('coefficients', N, N),
                                        ('rejoin', 2, 2), ('health', 1, 1),
                                        ('missed', N, N)])
        self._c_start = 3 + n + n * n + C

    def _values(self, step, sender, stamp, x, sigma_f, counters, coefficients=None,
                rejoin=(0, 0), health=0, missed=None):
        # `counters` maps every name of COUNTER_NAMES to a count.
        zeros = np.zeros(self.max_sender)
        c = zeros if coefficients is None else np.ravel(coefficients)
        return np.concatenate(((float(step), float(sender), float(stamp)), np.ravel(x),
                               np.ravel(sigma_f), [float(counters[c]) for c in COUNTER_NAMES],
                               c, [float(rejoin[0]), float(rejoin[1]), float(health)],
                               zeros if missed is None else np.ravel(missed)))

    def decode_header(self, msg, expect_sender=None):
        """Return (step, sender) only: the layout and header are checked, the body is not."""
        data = self._wire.data(msg, expect_sender)
        sender = _sender(data, 1, 'estimate', expect_sender, self.max_sender)
        return _integer(data[0], 'estimate', 'step', sender, 1), sender

    def decode_liveness(self, msg, expect_sender=None):
        """Return (step, sender, went_without): the header and ``missed`` only (the plant)."""
        data = self._wire.data(msg, expect_sender)
        sender = _sender(data, 1, 'estimate', expect_sender, self.max_sender)
        step = _integer(data[0], 'estimate', 'step', sender, 1)
        return step, sender, _went_without(_missed(data[-self.max_sender:], sender))

    def _parse(self, data, expect_sender):
        sender = _sender(data, 1, 'estimate', expect_sender, self.max_sender)
        step = _integer(data[0], 'estimate', 'step', sender, 1)
        n = self.n
        _finite(data[2:], 'estimate', 'x/sigma_f/counters', sender)
        x = data[3:3 + n]
        sf = data[3 + n:3 + n + n * n].reshape(n, n)
        c0 = self._c_start
        counts = data[3 + n + n * n:c0]
        c1 = c0 + self.max_sender
        source = _integer(data[c1], 'estimate', 'rejoin', sender, 0, self.max_sender)
        since = _integer(data[c1 + 1], 'estimate', 'rejoin', sender, 0)
        health = _integer(data[c1 + 2], 'estimate', 'health', sender, 0)
        missed = _missed(data[c1 + 3:], sender)
        return Estimate(step, sender, float(data[2]), x.copy(), sf.copy(),
                        {c: int(v) for c, v in zip(COUNTER_NAMES, counts)},
                        data[c0:c1].copy(), (source, since), health, missed.copy())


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
    """``indices`` messages: encode(step, sender, sigma, sigma_f, sigma_t, stats)."""

    def __init__(self, n, max_sender):
        """Prebuild the layout."""
        self.n = n = int(n)
        self.max_sender = int(max_sender)
        S = len(STATS_NAMES)
        self._wire = _Wire('indices', [('header', 2, 2), ('sigma', n * n, n),
                                       ('sigma_f', n * n, n), ('sigma_t', n * n, n),
                                       ('stats', S, S)])

    def _values(self, step, sender, sigma, sigma_f, sigma_t, stats):
        # `stats` maps every name of STATS_NAMES to a number (NaN allowed).
        return np.concatenate(((float(step), float(sender)), np.ravel(sigma),
                               np.ravel(sigma_f), np.ravel(sigma_t),
                               [float(stats[s]) for s in STATS_NAMES]))

    def _parse(self, data, expect_sender):
        sender = _sender(data, 1, 'indices', expect_sender, self.max_sender)
        step = _integer(data[0], 'indices', 'step', sender, 1)
        nn = self.n * self.n
        mats = data[2:2 + 3 * nn]
        _finite(mats, 'indices', 'sigma/sigma_f/sigma_t', sender)
        mats = mats.reshape(3, self.n, self.n).copy()
        stats = {s: float(v) for s, v in zip(STATS_NAMES, data[2 + 3 * nn:])}
        return Indices(step, sender, mats[0], mats[1], mats[2], stats)


# Steady state -------------------------------------------------------------------------------

class SteadyCodec:
    """Pack and unpack the latched ``steady`` message (all sensors at once)."""

    name = 'steady'

    def __init__(self, N, n):
        """Remember the sizes; the layout depends on whether a steady state exists."""
        self.N = int(N)
        self.n = int(n)

    def _expected(self, available):
        size = self.N * self.n * self.n if available else 0
        return ([('header', 3)] + [(key, size) for key in STEADY_KEYS]
                + [('trace_bound', 2 * self.N if available else 0)])

    def encode(self, steady=None):
        """Return the message for a core `SteadyState`, or the 'not available' message."""
        available = steady is not None
        exp = self._expected(available)
        strides = [3] + [self.n] * len(STEADY_KEYS) + [2]
        layout = _layout([(lab, size, stride if size else 0)
                          for (lab, size), stride in zip(exp, strides)])
        parts = [(float(self.N), float(self.n), 1.0 if available else 0.0)]
        if available:
            parts += [np.ravel(getattr(steady, key)) for key in STEADY_KEYS]
            parts.append(np.ravel(steady.trace_bound))
        return _message(layout, np.concatenate(parts))

    def decode(self, msg):
        """Return None (not available) or {key: (N, n, n) array, 'trace_bound': (N, 2)}."""
        if isinstance(msg, bytes):
            msg = _deserialize(msg, self.name, None)
        dims = msg.layout.dim
        if not dims or dims[0].label != 'header' or dims[0].size != 3 or len(msg.data) < 3:
            raise CodecError(self.name, 'header', 'missing or not 3 values')
        available = _integer(msg.data[2], self.name, 'available', None, 0, 1)
        data = _check_dims(msg, self.name, self._expected(available), None)
        _integer(data[0], self.name, 'sensors', None, self.N, self.N)
        _integer(data[1], self.name, 'n', None, self.n, self.n)
        if not available:
            return None
        _finite(data[3:], self.name, 'matrices', None)
        out = {}
        pos, size = 3, self.N * self.n * self.n
        for key in STEADY_KEYS:
            out[key] = data[pos:pos + size].reshape(self.N, self.n, self.n).copy()
            pos += size
        out['trace_bound'] = data[pos:].reshape(self.N, 2).copy()
        return out


# Ready flag ---------------------------------------------------------------------------------

_READY = _Wire('ready', [('header', 2, 2)])


def encode_ready(role, sender):
    """Return the ready flag of a sensor (role 1, its id) or of the monitor (role 2, 0)."""
    return _READY.message((float(role), float(sender)))


def decode_ready(msg, max_sender):
    """Return (role, sender) of a ready flag; raise CodecError on any mismatch."""
    data = _READY.data(msg, None)
    role = _integer(data[0], 'ready', 'role', None, ROLE_SENSOR, ROLE_MONITOR)
    sender = _integer(data[1], 'ready', 'sender', None, 0, max_sender)
    if (role == ROLE_SENSOR) != (sender >= 1):
        raise CodecError('ready', 'header.sender',
                         f'{sender} is not valid for role {role}', sender)
    return role, sender


# Generic, for tools -------------------------------------------------------------------------

def describe(msg):
    """
    Return a Float64MultiArray as a plain dict of named fields, for printing.

    Our layouts come back as {'layout': name, <header fields>..., <segment>: lists}; anything
    else as {'layout': None, <label>: list} (or {'data': list} without dims).
    """
    name = identify(msg)
    if name is None and not msg.layout.dim:
        return {'layout': None, 'data': [float(v) for v in msg.data]}
    segments = split(msg, name or 'message')
    if name is None:
        return {'layout': None, **{lab: seg.tolist() for lab, seg in segments.items()}}
    out = {'layout': name}
    header = segments.pop('header').ravel()
    for field, value in zip(HEADERS[name], header):
        out[field] = float(value) if field == 'stamp' else int(value)
    for lab, seg in segments.items():
        if name == 'estimate' and lab == 'counters':
            out[lab] = {c: int(v) for c, v in zip(COUNTER_NAMES, seg)}
        elif name == 'indices' and lab == 'stats':
            out[lab] = {s: float(v) for s, v in zip(STATS_NAMES, seg)}
        elif name == 'steady' and lab != 'trace_bound' and seg.size:
            n = int(header[1])
            out[lab] = seg.reshape(-1, n, n).tolist()
        else:
            out[lab] = seg.tolist()
    return out
