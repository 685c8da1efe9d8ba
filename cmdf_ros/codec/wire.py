"""
One layout at given sizes (`Wire`), the checks every decoder shares, and the generic reader.

A `Wire` is built once per codec by `Layout.resolve`; everything a message needs per call
(the MultiArrayLayout, the serialized prefix, the slice of every segment) is ready in it.
"""

import array
import math
import struct

import numpy as np
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import MultiArrayDimension
from std_msgs.msg import MultiArrayLayout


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


_CDR_LE = b'\x00\x01\x00\x00'
TAG_VALUES = 4
TAG_BYTES = 8 * TAG_VALUES
_ZERO_TAG = bytes(TAG_BYTES)
_asarray, _FLOAT64 = np.asarray, np.dtype(np.float64)


def _cdr_prefix(dims, count):
    """
    Return the serialized Float64MultiArray (XCDR1, little endian) up to its first double.

    Padding is zero, so the prefix of every message of one layout is the same bytes: a
    receiver checks a message with one comparison instead of building dims objects.
    """
    body = bytearray()

    def align(size):
        body.extend(b'\0' * (-len(body) % size))

    body += struct.pack('<I', len(dims))
    for label, size, stride in dims:
        text = label.encode('utf-8') + b'\0'
        align(4)
        body += struct.pack('<I', len(text)) + text
        align(4)
        body += struct.pack('<II', size, stride)
    align(4)
    body += struct.pack('<II', 0, count)     # data_offset, length of data
    align(8)
    return _CDR_LE + bytes(body)


def _deserialize(raw, layout_name, sender):
    """Return serialized bytes as a Float64MultiArray; raise CodecError if they are not one."""
    # Imported here: the codec (and the protocol layer above it) must not need rclpy.
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(raw, Float64MultiArray)
    except Exception as err:  # noqa: B902 - rclpy raises its own RMWError, not public
        raise CodecError(layout_name, 'data', f'not a Float64MultiArray '
                         f'({str(err).splitlines()[0] if str(err) else type(err).__name__})',
                         sender) from None


class Wire:
    """
    One layout at fixed sizes: what its messages look like, in both directions.

    `dims` are the (label, size, stride) of its segments, header first; `slices[label]` and
    `shapes[label]` cut a segment out of the flat data, `body` is everything after the header;
    `fields` are the header `Field`s with their bounds resolved to numbers.
    """

    def __init__(self, name, fields, dims, shapes, tagged=False):
        """Prebuild the MultiArrayLayout, the serialized prefix and the segment slices."""
        self.name = name
        # Tagged: the last segment is the 32-byte authentication tag, left out of `body` (its
        # bytes are any bytes, NaN patterns included); `raw` writes it as zeros to be signed.
        self.tagged = bool(tagged)
        self.fields = tuple(fields)
        # An empty segment has stride 0 (there is no row to measure).
        self.dims = tuple((lab, int(size), int(stride) if size else 0)
                          for lab, size, stride in dims)
        self.layout = MultiArrayLayout()
        self.layout.dim = [MultiArrayDimension(label=lab, size=size, stride=stride)
                           for lab, size, stride in self.dims]
        self.layout.data_offset = 0
        self.expected = [(lab, size) for lab, size, _ in self.dims]
        self.count = sum(size for _, size in self.expected)
        self.prefix = _cdr_prefix(self.dims, self.count)
        self.nbytes = len(self.prefix) + 8 * self.count
        self.body = slice(len(self.fields), self.count - TAG_VALUES if tagged else None)
        self.slices, self.shapes, pos = {}, {}, 0
        for (lab, size, _), shape in zip(self.dims, shapes):
            self.slices[lab], self.shapes[lab] = slice(pos, pos + size), tuple(shape)
            pos += size
        self._count = len(self.fields)
        self._head = struct.Struct(f'<{self._count}d')
        self._ident = next((i for i, f in enumerate(self.fields) if f.ident), None)
        self._ident_path = None if self._ident is None else (
            f'header.{self.fields[self._ident].name}')
        self._integers = [(i, f, f'header.{f.name}') for i, f in enumerate(self.fields)
                          if not (f.real or f.ident)]

    def span(self, first, last):
        """Return the slice from the start of segment `first` to the end of segment `last`."""
        return slice(self.slices[first].start, self.slices[last].stop)

    def view(self, data):
        """Return {label: segment of the flat data, in its declared shape} (views, no copies)."""
        return {lab: data[sl].reshape(self.shapes[lab]) for lab, sl in self.slices.items()}

    def raw(self, header, *segments):
        """
        Return a serialized message: the header values, then every segment in declared order.

        A segment is anything numpy turns into float64 values (a number, a sequence, an
        array of any shape, read row-major); the sizes are not checked here.
        """
        out = [self.prefix, self._head.pack(*header)]
        # A loop of local names, not a comprehension of np.*: the hot path of every publish.
        for seg in segments:
            out.append(_asarray(seg, _FLOAT64).tobytes())
        if self.tagged:
            out.append(_ZERO_TAG)
        return b''.join(out)

    def message(self, header, *segments):
        """Return the same values as `raw`, as a Float64MultiArray."""
        values = array.array('d')
        values.frombytes(memoryview(self.raw(header, *segments))[len(self.prefix):])
        msg = Float64MultiArray()
        msg.layout = self.layout
        # array.array('d') is the type the generated setter accepts without a per-value check.
        msg.data = values
        return msg

    def data(self, msg, sender):
        """Return the flat data of a message object or serialized bytes of this layout."""
        if isinstance(msg, bytes):
            if len(msg) == self.nbytes and msg.startswith(self.prefix):
                return np.frombuffer(msg, dtype=np.float64, offset=len(self.prefix))
            # Another writer (or a malformed message): the slow path names the problem.
            msg = _deserialize(msg, self.name, sender)
        return _check_dims(msg, self.name, self.expected, sender)

    def header(self, data, expect_sender=None):
        """
        Return the header values, each checked against its field's bounds.

        The sender is checked first (against `expect_sender` when given), so that every
        other error can name it; integer fields come back as int, real ones as float.
        """
        values = data[:self._count].tolist()
        sender = None
        if self._ident is not None:
            f = self.fields[self._ident]
            values[self._ident] = sender = _integer(values[self._ident], self.name,
                                                    self._ident_path, expect_sender, f.lo, f.hi)
            if expect_sender is not None and sender != expect_sender:
                raise CodecError(self.name, self._ident_path,
                                 f'{sender} published on the topic of sensor {expect_sender}',
                                 expect_sender)
        for i, f, path in self._integers:
            values[i] = _integer(values[i], self.name, path, sender, f.lo, f.hi)
        return values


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
    """Return a value as int, checking that it is integral and in [lo, hi] (`field`: its path)."""
    value = float(value)
    if not math.isfinite(value) or value != math.floor(value):
        raise CodecError(layout_name, field, f'not an integer: {value!r}', sender)
    out = int(value)
    if (lo is not None and out < lo) or (hi is not None and out > hi):
        bounds = f'{lo}..{hi}' if hi is not None else f'>= {lo}'
        raise CodecError(layout_name, field, f'{out} not in {bounds}', sender)
    return out


def _finite(values, layout_name, field, sender):
    """Raise CodecError unless every value is finite."""
    if not np.isfinite(values).all():
        raise CodecError(layout_name, field, 'contains NaN or Inf', sender)


def labels(msg):
    """Return the segment labels of a Float64MultiArray as a tuple."""
    return tuple(d.label for d in msg.layout.dim)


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


class _Codec:
    """Shared plumbing: a subclass sets `_wire` and defines `_parts(...)` and `_parse`."""

    def encode(self, *args, **kwargs):
        """Return a Float64MultiArray (see the subclass's `_parts` for the arguments)."""
        return self._wire.message(*self._parts(*args, **kwargs))

    def encode_raw(self, *args, **kwargs):
        """Return the same message serialized, for Publisher.publish(bytes) (no objects)."""
        return self._wire.raw(*self._parts(*args, **kwargs))

    def decode(self, msg, expect_sender=None):
        """Decode a message object or its serialized bytes; raise CodecError on any mismatch."""
        return self._parse(self._wire.data(msg, expect_sender), expect_sender)
