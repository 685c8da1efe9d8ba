"""
Time-triggered steps: ``timing: {period: T, epoch: t0}`` of a scenario.

Step k is the window of header stamps (t0 + (k-1)T, t0 + kT]: open at the start, closed at
the end, so a stamp equal to t0 + kT belongs to step k, not k+1, and t0 itself to step 0.

Rounding rule. Header stamps count whole nanoseconds, and so do the boundaries; stamps are
compared with them in exact arithmetic, never in floats:

- ``period`` and ``epoch`` are taken as the decimal numbers written in the file (the shortest
  decimal that reads back as the same float) rounded to the nearest nanosecond (halves to
  even), so ``period: 0.1`` is exactly 100 000 000 ns and every boundary t0 + kT is a whole
  number of nanoseconds (``period: 0.3333333333333333`` is 333 333 333 ns);
- a stamp with integer ``sec`` and ``nanosec`` (a ``builtin_interfaces/msg/Time``, such as
  ``msg.header.stamp``), with integer ``nanoseconds`` (an ``rclpy.time.Time``), a pair
  ``(sec, nanosec)`` of integers, an int or a ``fractions.Fraction`` is exact as it is;
- a float stamp (seconds) is taken at its shortest decimal and rounded to the nearest whole
  nanosecond (halves to even), as header stamps are: 0.3 and 0.30000000000000004 (3 * 0.1)
  both mean 0.3 s exactly. A float of a Unix time has a resolution of about 0.24 us, so give
  the stamp itself for exact boundaries there.
"""

from dataclasses import dataclass, field
from decimal import Decimal
from fractions import Fraction
import math
import numbers

from .errors import ScenarioError
from .fields import check_keys, number, positive

NANO = 10 ** 9


def exact_seconds(stamp):
    """Return a stamp as an exact Fraction of seconds (see the module docstring)."""
    if isinstance(stamp, bool):
        raise TypeError(f'stamp: expected a time, got {stamp!r}')
    if hasattr(stamp, 'sec') and hasattr(stamp, 'nanosec'):
        return Fraction(_whole(stamp.sec, 'sec')) + Fraction(_whole(stamp.nanosec, 'nanosec'),
                                                             NANO)
    if hasattr(stamp, 'nanoseconds'):
        return Fraction(_whole(stamp.nanoseconds, 'nanoseconds'), NANO)
    if isinstance(stamp, tuple) and len(stamp) == 2:
        return Fraction(_whole(stamp[0], 'sec')) + Fraction(_whole(stamp[1], 'nanosec'), NANO)
    if isinstance(stamp, numbers.Rational):
        return Fraction(int(stamp.numerator), int(stamp.denominator))
    if isinstance(stamp, Decimal):
        if not stamp.is_finite():
            raise ValueError(f'stamp: must be finite, got {stamp}')
        return Fraction(stamp)
    if isinstance(stamp, numbers.Real):
        x = float(stamp)
        if not math.isfinite(x):
            raise ValueError(f'stamp: must be finite, got {x}')
        return Fraction(_nanoseconds(x), NANO)
    raise TypeError(f'stamp: expected seconds, a (sec, nanosec) pair or a time message, got '
                    f'{type(stamp).__name__}')


def _whole(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f'stamp: {name} must be an integer, got {value!r}')
    return int(value)


def _nanoseconds(x):
    """Return the decimal a float was written as, rounded to whole nanoseconds."""
    return round(Fraction(repr(float(x))) * NANO)


@dataclass(frozen=True)
class Timing:
    """Step windows (t0 + (k-1)T, t0 + kT] of a time-triggered network; seconds."""

    period: float
    epoch: float = 0.0
    period_ns: int = field(init=False, repr=False, compare=False)
    epoch_ns: int = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        """Check the numbers and keep their exact values."""
        for name in ('period', 'epoch'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise TypeError(f'{name}: expected a number, got {value!r}')
            if not math.isfinite(float(value)):
                raise ValueError(f'{name}: must be finite, got {value}')
            object.__setattr__(self, name, float(value))
        period_ns, epoch_ns = _nanoseconds(self.period), _nanoseconds(self.epoch)
        if period_ns < 1:
            raise ValueError(f'period: must be at least 1 ns, got {self.period:g}')
        object.__setattr__(self, 'period_ns', period_ns)
        object.__setattr__(self, 'epoch_ns', epoch_ns)

    def step_of(self, stamp):
        """
        Return the step k whose window (t0 + (k-1)T, t0 + kT] holds `stamp`.

        Exact at the boundaries: t0 + kT itself is in step k. k may be 0 or negative for
        stamps at or before the epoch; the caller decides what those mean.
        """
        return math.ceil((exact_seconds(stamp) * NANO - self.epoch_ns) / self.period_ns)

    def exact_end(self, k):
        """Return t0 + kT as an exact Fraction of seconds."""
        return Fraction(self.epoch_ns + _step(k) * self.period_ns, NANO)

    def end_stamp(self, k):
        """
        Return t0 + kT exactly as (sec, nanosec), the form of a header stamp.

        A float cannot carry it: at Unix times its resolution is about 240 ns, enough to move
        a stamp across a window boundary.
        """
        return divmod(self.epoch_ns + _step(k) * self.period_ns, NANO)

    def end(self, k):
        """Return the end t0 + kT of step k's window (in it), as the nearest float."""
        return float(self.exact_end(k))

    def window(self, k):
        """Return step k's interval (start, end] = (t0 + (k-1)T, t0 + kT] as two floats."""
        k = _step(k)
        return float(self.exact_end(k - 1)), float(self.exact_end(k))

    def to_dict(self):
        """Return the plain ``timing`` section that reads back as this."""
        return {'period': self.period, 'epoch': self.epoch}


def _step(k):
    if isinstance(k, bool) or not isinstance(k, numbers.Integral):
        raise TypeError(f'k: expected an integer step, got {k!r}')
    return int(k)


def parse_timing(value, path='timing'):
    """Read the ``timing`` section: period > 0 (at least 1 ns), optional finite epoch."""
    check_keys(value, path, ('period',), ('epoch',))
    period = positive(value['period'], f'{path}.period')
    if _nanoseconds(period) < 1:
        raise ScenarioError(f'{path}.period', f'must be at least 1 ns (1e-9), got {period:g}')
    epoch = number(value.get('epoch', 0.0), f'{path}.epoch')
    return Timing(period=period, epoch=epoch)
