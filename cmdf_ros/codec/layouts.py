"""
The declaration of every message layout, and what is derived from it for generic readers.

Each `Layout` names its header fields (with their bounds) and its segments (with their shape
in terms of the sizes n, N, m_i, C, S); `Layout.resolve` turns it into a `Wire` for actual
sizes. `HEADERS`, `identify`, `describe` and `layout_table` (the table in the package
docstring) all read these declarations, so a layout is stated in exactly one place.
"""

import itertools
import math
from typing import NamedTuple

from .names import COUNTER_NAMES
from .names import ROLE_MONITOR
from .names import ROLE_SENSOR
from .names import STATS_NAMES
from .names import STEADY_KEYS
from .wire import labels
from .wire import split
from .wire import Wire


class Field(NamedTuple):
    """
    One header value: its name and the bounds a decoder checks.

    `lo` and `hi` are numbers, size names ('N', 'n') or None (unbounded). `real` values (a
    time stamp) are passed through as float; every other value must be an integer. `ident`
    marks the sender id, which is checked first (against the expected sender) so that every
    other error can name it.
    """

    name: str
    lo: object = None
    hi: object = None
    real: bool = False
    ident: bool = False


class Segment(NamedTuple):
    """
    One segment after the header: its label and its shape.

    The shape's axes are numbers or size names; the segment holds their product in row-major
    order, and its stride is the last axis. `each` repeats it once per sensor i as
    '<label><i>', with m_i standing for that sensor's measurement size. `names` (with `kind`)
    name the values of a vector, for `describe`.
    """

    label: str
    shape: tuple
    each: bool = False
    names: tuple = ()
    kind: type = float


_FIXED_SIZES = {'C': len(COUNTER_NAMES), 'S': len(STATS_NAMES)}


def _bound(bound, sizes):
    return sizes.get(bound) if isinstance(bound, str) else bound


def _size(axis, sizes):
    if isinstance(axis, int):
        return axis
    if sizes.get(axis) is None:
        raise TypeError(f'this layout needs the size {axis!r}')
    return int(sizes[axis])


class Layout(NamedTuple):
    """A message layout: its name, its header `Field`s and its `Segment`s, in order."""

    name: str
    header: tuple
    segments: tuple

    def resolve(self, ms=None, empty=False, tagged=False, **sizes):
        """
        Return the `Wire` of this layout for the sizes n, N, m_i (keyword arguments).

        `ms` are the measurement sizes of sensors 1..N (for a per-sensor segment; N defaults
        to len(ms)). `empty` makes every segment after the header empty (``steady`` when no
        steady state exists). `tagged` adds the `TAG` segment last (codec.auth signs it). A
        bound that names a size not given is left open.
        """
        sizes = {**_FIXED_SIZES, 'N': None if ms is None else len(ms), **sizes}
        fields = [f._replace(lo=_bound(f.lo, sizes), hi=_bound(f.hi, sizes))
                  for f in self.header]
        dims = [('header', len(fields), len(fields))]
        shapes = [(len(fields),)]
        for seg in self.segments:
            if seg.each:
                copies = [(f'{seg.label}{i}', {**sizes, 'm_i': m})
                          for i, m in enumerate(ms or (), start=1)]
            else:
                copies = [(seg.label, sizes)]
            for label, local in copies:
                shape = (0,) if empty else tuple(_size(a, local) for a in seg.shape)
                dims.append((label, math.prod(shape), shape[-1]))
                shapes.append(shape)
        if tagged:
            dims.append((TAG.label, TAG.shape[0], TAG.shape[0]))
            shapes.append(TAG.shape)
        return Wire(self.name, fields, dims, shapes, tagged=tagged)

    def matches(self, names):
        """Return whether a tuple of segment labels is this layout's (for any sizes, untagged)."""
        fixed = ('header',) + tuple(s.label for s in self.segments if not s.each)
        each = [s.label for s in self.segments if s.each]
        if not each:
            return names == fixed
        return names[:len(fixed)] == fixed and all(
            lab == f'{each[0]}{i}' for i, lab in enumerate(names[len(fixed):], start=1))


TAG = Segment('tag', (4,))
"""The authentication tag a tagged message ends with: 32 bytes (HMAC-SHA256) as 4 doubles."""

_STEP = Field('step', 1)
_SENDER = Field('sender', 0, 'N', ident=True)
_SENSORS = Field('sensors', 'N', 'N')

CONSENSUS = Layout('consensus', (_STEP, Field('round', 0), _SENDER), (
    Segment('U', ('n', 'n')),
    Segment('V', ('n',)),
    Segment('c', ('N',)),
))
MEASUREMENT = Layout('measurement', (_STEP, Field('sender', 0, ident=True)), (
    Segment('y', ('m_i',)),
))
TRUTH = Layout('truth', (_STEP, _SENSORS), (
    Segment('x', ('n',)),
    Segment('y', ('m_i',), each=True),
))
ESTIMATE = Layout('estimate', (_STEP, _SENDER, Field('stamp', real=True)), (
    Segment('x', ('n',)),
    Segment('sigma_f', ('n', 'n')),
    Segment('counters', ('C',), names=COUNTER_NAMES, kind=int),
    Segment('coefficients', ('N',)),
    Segment('rejoin', (2,)),
    Segment('health', (1,)),
    Segment('missed', ('N',)),
    Segment('y', ('m_i',)),
    Segment('used', (2,)),
    Segment('innovation', ('m_i',)),
    Segment('innovation_cov', ('m_i', 'm_i')),
))
INDICES = Layout('indices', (_STEP, _SENDER), (
    Segment('sigma', ('n', 'n')),
    Segment('sigma_f', ('n', 'n')),
    Segment('sigma_t', ('n', 'n')),
    Segment('stats', ('S',), names=STATS_NAMES),
))
STEADY = Layout('steady', (_SENSORS, Field('n', 'n', 'n'), Field('available', 0, 1)), (
    *(Segment(key, ('N', 'n', 'n')) for key in STEADY_KEYS),
    Segment('trace_bound', ('N', 2)),
))
IDENTIFIED = Layout('identified', (_SENSORS, Field('n', 'n', 'n'), Field('available', 0, 1),
                                   Field('step', 0), Field('steps_used', 0), Field('lags', 0)), (
    Segment('Q', (3, 'n', 'n')),
    Segment('sigma_f', ('N', 'n', 'n')),
    Segment('sigma_t', ('N', 'n', 'n')),
    Segment('trace_sigma_t', ('N', 3)),
    Segment('R', (3, 'm_i', 'm_i'), each=True),
))
READY = Layout('ready', (Field('role', ROLE_SENSOR, ROLE_MONITOR), Field('sender', 0, 'N'),
                         Field('ready_step', 0), Field('started', 0)), (
    Segment('fingerprint', ('P',)),
))

LAYOUTS = {lay.name: lay for lay in (CONSENSUS, MEASUREMENT, TRUTH, ESTIMATE, INDICES, STEADY,
                                     IDENTIFIED, READY)}
"""Every layout, by name."""

HEADERS = {name: tuple(f.name for f in lay.header) for name, lay in LAYOUTS.items()}
"""Header field names of every layout, in order."""


# Most layouts have fixed labels: one dict lookup names them; the others are matched.
_BY_LABELS = {('header',) + tuple(s.label for s in lay.segments): name
              for name, lay in LAYOUTS.items() if not any(s.each for s in lay.segments)}
_MATCHED = [lay for lay in LAYOUTS.values() if any(s.each for s in lay.segments)]
_DECLARED = {name: {s.label: s for s in lay.segments} for name, lay in LAYOUTS.items()}


def identify(msg):
    """Return the layout name of a Float64MultiArray, or None when it is not one of ours."""
    names = labels(msg)
    if names[-1:] == (TAG.label,):
        names = names[:-1]
    if names in _BY_LABELS:
        return _BY_LABELS[names]
    return next((lay.name for lay in _MATCHED if lay.matches(names)), None)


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
    lay = LAYOUTS[name]
    out = {'layout': name}
    for field, value in zip(lay.header, segments.pop('header').ravel()):
        out[field.name] = float(value) if field.real else int(value)
    # A header field pinned to a size ('n = n') gives that size to shape the segments.
    sizes = {f.lo: out[f.name] for f in lay.header if f.lo == f.hi and isinstance(f.lo, str)}
    tag = segments.pop(TAG.label, None)
    if tag is not None:
        out[TAG.label] = tag.tobytes().hex()
    for lab, seg in segments.items():
        spec = _DECLARED[name].get(lab) or _DECLARED[name].get(lab.rstrip('0123456789'))
        if spec is not None and spec.names:
            out[lab] = {key: spec.kind(v) for key, v in zip(spec.names, seg)}
        elif spec is not None and len(spec.shape) == 3 and seg.size:
            # A stack of matrices: split() only cuts rows. A per-sensor size (m_i) is the
            # segment's stride, its last axis.
            local = {**sizes, spec.shape[-1]: seg.shape[-1]}
            rows, cols = (local.get(a, a) for a in spec.shape[1:])
            out[lab] = seg.reshape(-1, rows, cols).tolist()
        else:
            out[lab] = seg.tolist()
    return out


def _shape_text(seg):
    if seg.each:
        first, last = (' x '.join(str(a).replace('_i', j) for a in seg.shape)
                       for j in ('_1', '_N'))
        return f'{seg.label}1: {first}, ..., {seg.label}N: {last}'
    return ' x '.join(str(a) for a in seg.shape)


def _field_text(f):
    if f.real or f.lo is None:
        return f.name
    if f.lo == f.hi:
        return f.name if f.lo == f.name else f'{f.name} = {f.lo}'
    return f'{f.name} {f.lo}..{f.hi}' if f.hi is not None else f'{f.name} >= {f.lo}'


def _segments_text(lay):
    out = [f'header: {len(lay.header)}']
    # Consecutive segments of one shape are listed together: 'a, b: n x n each'.
    for _, group in itertools.groupby(lay.segments, key=lambda s: (s.shape, s.each)):
        group = list(group)
        if group[0].each:
            out.append(_shape_text(group[0]))
        elif len(group) == 1:
            out.append(f'{group[0].label}: {_shape_text(group[0])}')
        else:
            out += [s.label for s in group[:-1]]
            out.append(f'{group[-1].label}: {_shape_text(group[0])} each')
    return out


def _wrap(items, width):
    lines = ['']
    for i, item in enumerate(items):
        piece = item + (',' if i < len(items) - 1 else '')
        if lines[-1] and len(lines[-1]) + 1 + len(piece) > width:
            lines.append('')
        lines[-1] += (' ' if lines[-1] else '') + piece
    return lines


def layout_table(widths=(12, 48, 34)):
    """Return the reStructuredText table of every layout that the package docstring shows."""
    def row(*cells):
        return '  '.join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()

    rule = row(*('=' * w for w in widths))
    rows = [rule, row('layout', 'segments (label: shape)', 'header fields (bounds)'), rule]
    for name, lay in LAYOUTS.items():
        cells = ([name], _wrap(_segments_text(lay), widths[1]),
                 _wrap([_field_text(f) for f in lay.header], widths[2]))
        rows += [row(*line) for line in itertools.zip_longest(*cells, fillvalue='')]
    return '\n'.join(rows + [rule])
