"""
Sensor inputs from real drivers: any header-stamped message, with dotted paths to y.

A scenario sensor's ``input`` (anything with ``topic``, ``type`` and ``fields``) names a
message type such as 'geometry_msgs/msg/PointStamped' and the fields that hold its
measurement y, in order, such as ['point.x', 'point.y']. A field path is components joined
by '.', each a field name that may index an array or a bounded or unbounded sequence with
[i] ('pose.covariance[0]'); it must end at a number (float32, float64, int8..int64,
uint8..uint64). The type must have a std_msgs/Header ``header``, whose stamp is the time of
the measurement.

`check_input` resolves every path through the message definitions before a node starts;
`Extractor` reads (stamp, y) from a received message with getters compiled once;
`build_input` writes a message of the type (for drivers that simulate a sensor). Only the
message packages are imported, never rclpy.
"""

import functools
import importlib
import math
from operator import attrgetter
from operator import itemgetter
import re
from typing import NamedTuple

import numpy as np
from rosidl_parser import definition as idl

from .stamps import seconds
from .stamps import seconds_to_time
from .wire import CodecError
from ..core.errors import ScenarioError

_TYPE_NAME = re.compile(r'([a-z][a-z0-9_]*)/msg/([A-Z][A-Za-z0-9]*)\Z')
_COMPONENT = re.compile(r'([A-Za-z][A-Za-z0-9_]*)(?:\[([0-9]+)\])?\Z')
_FLOATS = frozenset(idl.FLOATING_POINT_TYPES)
_NUMBERS = _FLOATS | frozenset(idl.INTEGER_TYPES)
_HEADER = 'std_msgs/msg/Header'


def _is_message(cls):
    return isinstance(cls, type) and hasattr(cls, 'get_fields_and_field_types') and hasattr(
        cls, 'SLOT_TYPES')


def message_class(type_name, field='input.type'):
    """
    Return the generated class of a message type name 'package/msg/Name'.

    Imports ``package.msg`` and takes ``Name`` from it; a malformed name, a package that
    does not import or a name it does not have raises ScenarioError(`field`, problem).
    """
    match = _TYPE_NAME.match(type_name) if isinstance(type_name, str) else None
    if match is None:
        raise ScenarioError(field, f"{type_name!r} is not a message type of the form "
                            f"'package/msg/Name' (e.g. 'geometry_msgs/msg/PointStamped')")
    package, name = match.groups()
    try:
        module = importlib.import_module(f'{package}.msg')
    except ImportError as err:
        raise ScenarioError(field, f'{type_name!r}: no message package {package!r} (import '
                            f'{package}.msg failed: {err})') from None
    cls = getattr(module, name, None)
    if not _is_message(cls):
        known = sorted(k for k, v in vars(module).items() if _is_message(v))
        raise ScenarioError(field, f'{type_name!r}: {package}.msg has no message {name!r} '
                            f'(it has: {", ".join(known) or "none"})')
    return cls


def _type_text(slot, text):
    """Return how a field's type is named in messages: messages as 'package/msg/Name'."""
    if isinstance(slot, idl.NamespacedType):
        return '/'.join((*slot.namespaces, slot.name))
    return text


def _a(text):
    return ('an ' if text[:1] in tuple('aeio') else 'a ') + text


class _Problem(Exception):
    """A field path that does not lead to a number: the ScenarioError's problem text."""


class _Step(NamedTuple):
    """One component of a resolved path: a field name, the index into it or None."""

    name: str
    index: int = None
    grow: type = None
    """What an unbounded or bounded sequence is padded with to reach the index (None: fixed)."""


@functools.lru_cache(maxsize=None)
def _fields(cls):
    """Return {field name: (slot type, its text)} of a message class."""
    return {name: (slot, _type_text(slot, text)) for (name, text), slot in
            zip(cls.get_fields_and_field_types().items(), cls.SLOT_TYPES)}


def _field_list(cls):
    return ', '.join(_fields(cls))


def _element_text(slot, text):
    """Return the element type's text of an array or sequence text ('double[36]': 'double')."""
    if isinstance(slot.value_type, idl.NamespacedType):
        return _type_text(slot.value_type, '')
    return re.sub(r'^sequence<(.*?)(, [0-9]+)?>$|\[[0-9]+\]$', r'\1', text)


def _at(path, done):
    """Return how an error names the part of a path it is about: "'a.b[0].c': 'a.b'"."""
    part = '.'.join(done)
    return repr(path) if part == path else f'{path!r}: {part!r}'


def _padding(element):
    """Return what makes one more element of a sequence: an empty message, 0.0 or 0."""
    if isinstance(element, idl.NamespacedType):
        return message_class(_type_text(element, ''))
    return float if getattr(element, 'typename', None) in _FLOATS else int


def _resolve(cls, type_name, path):
    """
    Return (steps, scalar type name) of a path from message class `cls` to a number.

    Raises _Problem naming the first component that does not fit.
    """
    if not path:
        raise _Problem("'' is not a field path (e.g. 'point.x')")
    steps, done = [], []
    current, text = cls, type_name         # current: the message class, None past a scalar
    for comp in path.split('.'):
        match = _COMPONENT.match(comp)
        if match is None:
            raise _Problem(f'{path!r}: {comp!r} is not a field name or name[index]')
        if current is None:
            raise _Problem(f'{_at(path, done)} is {_a(text)}, not a message')
        name, index = match[1], match[2]
        if name not in _fields(current):
            raise _Problem(f'{path!r}: {text} has no field {name!r} (fields: '
                           f'{_field_list(current)})')
        slot, text = _fields(current)[name]
        done.append(name)
        grow = None
        if index is not None:
            if not isinstance(slot, idl.AbstractNestedType):
                raise _Problem(f'{_at(path, done)} is {_a(text)}, not an array')
            index = int(index)
            if isinstance(slot, idl.Array) and index >= slot.size:
                raise _Problem(f'{path!r}: index {index} out of range: {text} has {slot.size} '
                               f'values (0..{slot.size - 1})')
            limit = getattr(slot, 'maximum_size', None)
            if limit is not None and index >= limit:
                raise _Problem(f'{path!r}: index {index} out of range: {text} holds at most '
                               f'{limit} values (0..{limit - 1})')
            done[-1] = comp
            if isinstance(slot, idl.AbstractSequence):
                grow = _padding(slot.value_type)
            slot, text = slot.value_type, _element_text(slot, text)
        elif isinstance(slot, idl.AbstractNestedType):
            raise _Problem(f'{_at(path, done)} is an array ({text}): pick one value with '
                           f'[i], e.g. \'{".".join(done)}[0]\'')
        steps.append(_Step(name, index, grow))
        if isinstance(slot, idl.NamespacedType):
            current = message_class(text)
        else:
            current = None
            scalar = slot.typename if isinstance(slot, idl.BasicType) else None
    if current is not None:
        raise _Problem(f'{path!r} is {_a(text)} message, not a number (fields: '
                       f'{_field_list(current)})')
    if scalar not in _NUMBERS:
        raise _Problem(f'{path!r} is {_a(text)}, not a number')
    return tuple(steps), scalar


class _Plan(NamedTuple):
    """An input type resolved: its class, and per field (steps, scalar type name)."""

    cls: type
    paths: tuple


@functools.lru_cache(maxsize=256)
def _plan(type_name, fields):
    """Resolve an input; raise _Problem with args (field suffix, problem)."""
    try:
        cls = message_class(type_name, 'type')
    except ScenarioError as err:
        raise _Problem('type', err.problem) from None
    header = _fields(cls).get('header')
    if header is None or header[1] != _HEADER:
        what = ('is not stamped' if header is None else
                f"has a 'header' of type {header[1]}, not {_HEADER}")
        raise _Problem('type', f'has no header: {type_name} {what} (fields: '
                       f'{_field_list(cls)}); a sensor input needs a std_msgs/Header '
                       f'header whose stamp is the time of the measurement')
    if not fields:
        raise _Problem('fields', 'no fields: name the message fields that hold y')
    paths = []
    for j, path in enumerate(fields, start=1):
        try:
            paths.append(_resolve(cls, type_name, path))
        except _Problem as err:
            raise _Problem(f'fields[{j}]', err.args[0]) from None
        except ScenarioError as err:     # a nested type that does not import
            raise _Problem(f'fields[{j}]', f'{path!r}: {err.problem}') from None
    return _Plan(cls, tuple(paths))


def _resolved(inp, where='input'):
    """Return the _Plan of an input; raise ScenarioError('<where>.<field>', problem)."""
    fields = inp.fields
    if isinstance(fields, str) or not hasattr(fields, '__iter__'):
        raise ScenarioError(f'{where}.fields', f'must be a list of field paths, got '
                            f'{fields!r}')
    fields = tuple(fields)
    # Checked before _plan: its cache needs hashable arguments.
    if not isinstance(inp.type, str):
        raise ScenarioError(f'{where}.type', f'must be a message type name, got {inp.type!r}')
    for j, path in enumerate(fields, start=1):
        if not isinstance(path, str):
            raise ScenarioError(f'{where}.fields[{j}]', f"{path!r} is not a field path (e.g. "
                                "'point.x')")
    try:
        return _plan(inp.type, fields)
    except _Problem as err:
        suffix, problem = err.args
        raise ScenarioError(f'{where}.{suffix}', problem) from None


def check_input(inp, where='input'):
    """
    Check that an input's type is a stamped message and every field path ends at a number.

    `where` is the field prefix of the errors, e.g. 'sensors[2].input'; the j-th path (from 1)
    is '<where>.fields[<j>]'. Raises ScenarioError.
    """
    _resolved(inp, where)


def check_inputs(scenario):
    """
    Check the input of every sensor that has one (``scenario.sensors[i - 1].input``).

    Besides `check_input`, the number of fields must be the sensor's measurement size m.
    """
    for i, sensor in enumerate(scenario.sensors, start=1):
        inp = getattr(sensor, 'input', None)
        if inp is None:
            continue
        where = f'sensors[{i}].input'
        check_input(inp, where)
        m = getattr(sensor, 'm', None)
        if m is not None and len(inp.fields) != m:
            raise ScenarioError(f'{where}.fields', f'{len(inp.fields)} fields for a '
                                f'measurement of size m = {m} (the rows of H)')


def _getters(steps):
    """
    Return (attribute path, tail) of one field: attrgetter reads the first in one C call.

    The tail is a tuple of getters that go on past the first index (empty for most paths).
    """
    names, tail, run = [], [], None
    for step in steps:
        if run is None:
            names.append(step.name)
        else:
            run.append(step.name)
        if step.index is not None:
            if run:
                tail.append(attrgetter('.'.join(run)))
            tail.append(itemgetter(step.index))
            run = []
    if run:
        tail.append(attrgetter('.'.join(run)))
    return '.'.join(names), tuple(tail)


class Extractor:
    """
    Reads (stamp, y) from messages of one input, with getters compiled once.

    ``extract(msg)`` returns (header stamp in float seconds, y as a float64 array in the
    order of the fields). It raises CodecError ('input.fields[<j>]: ...') when a sequence
    is too short for its index or a value is not finite: a driver's NaN or Inf (a range
    sensor's 'no reading') is no measurement.
    """

    def __init__(self, inp, where='input'):
        """Resolve the input (ScenarioError if it does not fit) and compile its getters."""
        plan = _resolved(inp, where)
        self.cls = plan.cls
        self.fields = tuple(inp.fields)
        self.m = len(self.fields)
        heads, tails = zip(*(_getters(steps) for steps, _ in plan.paths))
        self._get = attrgetter('header.stamp.sec', 'header.stamp.nanosec', *heads)
        self._tails = tuple((k, tail) for k, tail in enumerate(tails) if tail)

    def extract(self, msg):
        """Return (stamp seconds, y) of a message of this input's type."""
        sec, nanosec, *values = self._get(msg)
        if self._tails:
            self._follow(values)
        if not all(map(math.isfinite, values)):
            j = next(j for j, v in enumerate(values) if not math.isfinite(v))
            raise CodecError('input', f'fields[{j + 1}]',
                             f'{self.fields[j]!r} is not finite: {values[j]!r}')
        return seconds(sec, nanosec), np.array(values, dtype=np.float64)

    def _follow(self, values):
        for k, tail in self._tails:
            value = values[k]
            try:
                for get in tail:
                    value = get(value)
            except IndexError:
                raise CodecError('input', f'fields[{k + 1}]', f'{self.fields[k]!r}: the '
                                 f'message has fewer values than the index needs') from None
            values[k] = value


def _value(scalar, value):
    # A float32 field keeps the float until it is serialized; an integer field is rounded,
    # as a driver's ADC would.
    return float(value) if scalar in _FLOATS else int(round(value))


def _container(obj, step):
    """Return the array or sequence of `step` in obj, padded to reach its index."""
    items = getattr(obj, step.name)
    if step.grow is not None and len(items) <= step.index:
        items.extend(step.grow() for _ in range(step.index + 1 - len(items)))
    return items


def build_input(inp, stamp, y, frame_id=''):
    """
    Return a new message of an input's type with header.stamp from float seconds and y set.

    For drivers that simulate a sensor. `stamp` must be >= 0 (ValueError); y has one value
    per field. Sequences are padded with zeros (or empty messages) to reach an index; integer
    fields get the rounded value.
    """
    plan = _resolved(inp)
    y = np.asarray(y, dtype=np.float64).ravel()
    if y.size != len(plan.paths):
        raise ValueError(f'{inp.type}: {len(plan.paths)} fields, got {y.size} values')
    msg = plan.cls()
    msg.header.stamp = seconds_to_time(stamp)
    msg.header.frame_id = frame_id
    for (steps, scalar), value in zip(plan.paths, y.tolist()):
        obj = msg
        for step in steps[:-1]:
            obj = getattr(obj, step.name) if step.index is None else _container(
                obj, step)[step.index]
        last = steps[-1]
        if last.index is None:
            setattr(obj, last.name, _value(scalar, value))
        else:
            _container(obj, last)[last.index] = _value(scalar, value)
    return msg
