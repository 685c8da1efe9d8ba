"""The ``estimate`` codec: a sensor's posterior, its protocol state and what it measured."""

import math
import struct
from typing import NamedTuple

import numpy as np

from .layouts import ESTIMATE
from .layouts import HEADERS
from .names import COUNTER_NAMES
from .wire import _Codec
from .wire import _integer
from .wire import CodecError


class Estimate(NamedTuple):
    """
    A sensor's posterior x_{k|k}, Sigma^f_{k|k}, counters, publish time, c_i^(L), rejoin.

    y, y_stamp, innovation, innovation_cov: the measurement the step used, its header stamp
    (seconds; 0 when it had none), y - H x_{k|k-1} and H Sigma^f_{k|k-1} H^T + R^u; all None
    when the step used no measurement.
    """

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
    y: np.ndarray = None
    y_stamp: float = None
    innovation: np.ndarray = None
    innovation_cov: np.ndarray = None

    def went_without(self):
        """Return the ids of the in-neighbours its sender mixed without at some round."""
        return _went_without(self.missed)


def _went_without(missed):
    if missed is None:
        return []
    if type(missed) is np.ndarray and not missed.any():
        return []           # the usual case: one C call, not N plain floats
    # Plain floats: several times faster than np.flatnonzero at these sizes, the same ids.
    values = (missed.tolist() if type(missed) is np.ndarray and missed.ndim == 1
              else np.ravel(missed).tolist())
    return [i for i, v in enumerate(values, start=1) if v]


def _missed(data, sender):
    """Return the ``missed`` segment, checked to be counts."""
    if not ((data >= 0).all() and (data == np.floor(data)).all()):
        raise CodecError('estimate', 'missed', 'not all counts (integers >= 0): '
                         f'{data.tolist()}', sender)
    return data


class EstimateCodec(_Codec):
    """
    ``estimate`` messages of state size n from a sender whose measurements have m values.

    encode(step, sender, stamp, x, sigma_f, counters, coefficients=None, rejoin=(0, 0),
    health=0, missed=None, y=None, y_stamp=None, innovation=None, innovation_cov=None);
    `max_sender` is N (the length of coefficients and missed; None sends zeros: unknown
    coefficients, nobody missed). y (with its stamp, 0 for None, and innovation and
    innovation_cov, which it needs) is the measurement the step used; y=None says it used
    none. m=None means m = 0: y, innovation and innovation_cov are empty.
    """

    def __init__(self, n, max_sender, m=None, tagged=False):
        """Prebuild the layout (`tagged`: ends with the authentication tag, codec.auth)."""
        self.n = int(n)
        self.max_sender = int(max_sender)
        self.m = m = 0 if m is None else int(m)
        self._wire = w = ESTIMATE.resolve(n=self.n, N=self.max_sender, m_i=m, tagged=tagged)
        self._zeros = np.zeros(self.max_sender)
        # One array for the four segments: Wire.raw only joins the bytes, one call is cheaper.
        self._unused = (np.zeros(m + 2 + m + m * m),)
        # Everything from the stamp on must be finite (step and sender are checked as ints).
        self._stamp_on = slice(HEADERS['estimate'].index('stamp'), w.body.stop)
        self._measured = w.span('y', 'innovation_cov')
        # The fast path of serialized bytes of this writer: every value as a float at once.
        self._unpack = struct.Struct(f'<{w.count}d').unpack_from
        self._offset = len(w.prefix)
        at = w.slices
        self._at = tuple(at[lab] for lab in ('x', 'sigma_f', 'counters', 'coefficients',
                                             'rejoin', 'health', 'missed', 'used', 'y',
                                             'innovation', 'innovation_cov'))

    def _parts(self, step, sender, stamp, x, sigma_f, counters, coefficients=None,
               rejoin=(0, 0), health=0, missed=None, y=None, y_stamp=None, innovation=None,
               innovation_cov=None):
        # `counters` maps every name of COUNTER_NAMES to a count.
        zeros = self._zeros
        if y is None:
            if innovation is not None or innovation_cov is not None:
                raise ValueError('estimate: an innovation without the measurement y')
            measured = self._unused
        elif innovation is None or innovation_cov is None:
            raise ValueError('estimate: y needs its innovation and innovation_cov')
        else:
            measured = (y, (1.0, 0.0 if y_stamp is None else y_stamp), innovation,
                        innovation_cov)
        return ((step, sender, stamp), x, sigma_f, [float(counters[c]) for c in COUNTER_NAMES],
                zeros if coefficients is None else coefficients, (rejoin[0], rejoin[1]), health,
                zeros if missed is None else missed, *measured)

    def encode_raw(self, *args, **kwargs):
        """Return the serialized message; CodecError if a segment has the wrong size."""
        out = self._wire.raw(*self._parts(*args, **kwargs))
        if len(out) != self._wire.nbytes:
            raise self._size_error((len(out) - len(self._wire.prefix)) // 8, args)
        return out

    def encode(self, *args, **kwargs):
        """Return a Float64MultiArray; CodecError if a segment has the wrong size."""
        msg = self._wire.message(*self._parts(*args, **kwargs))
        if len(msg.data) != self._wire.count:
            raise self._size_error(len(msg.data), args)
        return msg

    def _size_error(self, count, args):
        # Caught here, not by the receiver: a sender's m is easily left out of the codec.
        return CodecError('estimate', 'data', f'{count} values for n = {self.n}, '
                          f'N = {self.max_sender}, m = {self.m} (expected {self._wire.count})',
                          args[1] if len(args) > 1 else None)

    def decode_header(self, msg, expect_sender=None):
        """Return (step, sender) only: the layout and header are checked, the body is not."""
        step, sender, _ = self._wire.header(self._wire.data(msg, expect_sender), expect_sender)
        return step, sender

    def decode(self, msg, expect_sender=None):
        """Decode a message object or its serialized bytes; raise CodecError on any mismatch."""
        values = self._values(msg, expect_sender)
        if values is not None:
            out = self._parse_fast(msg, values)
            if out is not None:
                return out
        return self._parse(self._wire.data(msg, expect_sender), expect_sender)

    def _values(self, msg, expect_sender):
        """
        Return every value of serialized bytes of this layout as floats, or None.

        None unless the bytes have the layout's prefix and size and a plausible header (step,
        the expected sender): the caller then takes the checked path, which names what is
        wrong. What this accepts, that path accepts with the same result.
        """
        w = self._wire
        if not (type(msg) is bytes and len(msg) == w.nbytes and msg.startswith(w.prefix)):
            return None
        values = self._unpack(msg, self._offset)
        step, sender = values[0], values[1]
        if (step >= 1 and step.is_integer() and 0 <= sender <= self.max_sender
                and (sender == expect_sender if expect_sender is not None
                     else sender.is_integer())):
            return values
        return None

    def _parse_fast(self, msg, values):
        """
        Return the Estimate of plausible serialized bytes (`_values`), or None.

        Plain floats, as `_parse` computes them (the same values, types and copies), for
        messages every check of `_parse` accepts; None for anything else (`_parse` raises).
        """
        (x, sigma_f, counters, coefficients, rejoin, health, missed, used, y, innovation,
         innovation_cov) = self._at
        if not all(map(math.isfinite, values[self._stamp_on])):
            return None
        source, since = values[rejoin]
        h = values[health.start]
        miss = values[missed]
        if not (source.is_integer() and 0 <= source <= self.max_sender and since.is_integer()
                and since >= 0 and h.is_integer() and h >= 0
                and all(v >= 0 and v.is_integer() for v in miss)):
            return None
        flag, y_stamp = values[used]
        data = np.frombuffer(msg, dtype=np.float64, offset=self._offset)
        if flag == 1.0:
            if y_stamp < 0:
                return None
            m = self.m
            measured = (data[y].copy(), y_stamp, data[innovation].copy(),
                        data[innovation_cov].reshape(m, m).copy())
        elif flag == 0.0 and not any(values[self._measured]):
            measured = (None, None, None, None)
        else:
            return None
        return Estimate(int(values[0]), int(values[1]), values[2], data[x].copy(),
                        data[sigma_f].reshape(self.n, self.n).copy(),
                        dict(zip(COUNTER_NAMES, map(int, values[counters]))),
                        data[coefficients].copy(), (int(source), int(since)), int(h),
                        data[missed].copy(), *measured)

    def decode_liveness(self, msg, expect_sender=None):
        """Return (step, sender, went_without): the header and ``missed`` only (the plant)."""
        values = self._values(msg, expect_sender)
        if values is not None:
            miss = values[self._at[6]]
            if all(v >= 0 and v.is_integer() for v in miss):
                return (int(values[0]), int(values[1]),
                        [i for i, v in enumerate(miss, start=1) if v])
        data = self._wire.data(msg, expect_sender)
        step, sender, _ = self._wire.header(data, expect_sender)
        return step, sender, _went_without(_missed(data[self._wire.slices['missed']], sender))

    def _parse(self, data, expect_sender):
        step, sender, stamp = self._wire.header(data, expect_sender)
        if not np.isfinite(data[self._stamp_on]).all():
            raise CodecError('estimate', self._not_finite(data), 'contains NaN or Inf', sender)
        at = self._wire.slices
        source, since = data[at['rejoin']].tolist()
        rejoin = (_integer(source, 'estimate', 'rejoin', sender, 0, self.max_sender),
                  _integer(since, 'estimate', 'rejoin', sender, 0))
        health = _integer(data[at['health']][0], 'estimate', 'health', sender, 0)
        missed = _missed(data[at['missed']], sender)
        return Estimate(step, sender, stamp, data[at['x']].copy(),
                        data[at['sigma_f']].reshape(self.n, self.n).copy(),
                        dict(zip(COUNTER_NAMES, map(int, data[at['counters']].tolist()))),
                        data[at['coefficients']].copy(), rejoin, health, missed.copy(),
                        *self._measurement(data, sender))

    def _not_finite(self, data):
        """Return the first segment (or 'header.stamp') with a NaN or Inf."""
        if not np.isfinite(data[self._stamp_on.start]):
            return 'header.stamp'
        return next(lab for lab, sl in self._wire.slices.items()
                    if lab not in ('header', 'tag') and not np.isfinite(data[sl]).all())

    def _measurement(self, data, sender):
        """Return (y, y_stamp, innovation, innovation_cov), all None when none was used."""
        at = self._wire.slices
        flag, y_stamp = data[at['used']].tolist()
        if flag != 1.0 and not _integer(flag, 'estimate', 'used', sender, 0, 1):
            # The flag is 0 too, so one test covers every value of the four segments.
            # Plain floats: faster than a numpy reduction over so few values.
            if any(data[self._measured].tolist()):
                raise CodecError('estimate', 'used', '0 (no measurement) but y, its stamp or '
                                 'the innovation is not zero', sender)
            return None, None, None, None
        if y_stamp < 0:
            raise CodecError('estimate', 'used', f'stamp {y_stamp!r} < 0', sender)
        m = self.m
        return (data[at['y']].copy(), y_stamp, data[at['innovation']].copy(),
                data[at['innovation_cov']].reshape(m, m).copy())
