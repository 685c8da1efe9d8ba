"""
Where a scenario meets ROS: each sensor's ``input`` topic and the network's ``output``.

    sensors:
      - {H: ..., R_nominal: ...,
         input: {topic: /robot1/gps, type: geometry_msgs/msg/PointStamped,
                 fields: [point.x, point.y]}}
    output: {frame_id: map, child_frame_id: base_link, position: [0, 2], velocity: [1, 3]}

Core checks the structure only, without any ROS package: the topic is a valid ROS 2 topic
name (absolute, relative or private ``~/...``; no substitutions), the type has the form
``pkg/msg/Name``, every field is a dotted path of identifiers each optionally followed by
``[index]``, one field per row of that sensor's H (y_i = the fields, in this order). Whether
the type exists and the fields are numbers needs the message packages and is checked by the
nodes. ``output`` names 0-based state indices (at most 3 each, distinct, in 0..n-1) that
are the position and velocity of what the sensors publish, in frame ``frame_id``.
"""

from dataclasses import dataclass
import re

from .errors import ScenarioError
from .fields import check_keys, describe, integer, plain, string

MAX_TOPIC_LENGTH = 247
"""RMW_TOPIC_MAX_NAME_LENGTH: 255 minus the 8 characters DDS prefixes take."""

_TOKEN_START_DIGIT = re.compile(r'(?:^|/)([0-9][^/]*)')
_PACKAGE = re.compile(r'(?!.*__)(?!.*_\Z)[a-z][a-z0-9_]*\Z')
_MESSAGE = re.compile(r'[A-Z][A-Za-z0-9]*\Z')
_COMPONENT = re.compile(r'([A-Za-z_][A-Za-z0-9_]*)(?:\[([0-9]+)\])?\Z')


@dataclass(frozen=True)
class Input:
    """One sensor's measurement source: y_i is `fields` of messages `type` on `topic`."""

    topic: str
    type: str  # noqa: A003 (the name the scenario file uses)
    fields: tuple[str, ...]

    def __post_init__(self):
        """Store the fields as a tuple."""
        object.__setattr__(self, 'fields', tuple(self.fields))

    @property
    def paths(self):
        """Return each field as ((name, index or None), ...), e.g. 'a.b[2]' -> a, (b, 2)."""
        return tuple(field_path(text) for text in self.fields)

    def to_dict(self):
        """Return the plain ``input`` section that reads back as this."""
        return {'topic': self.topic, 'type': self.type, 'fields': list(self.fields)}


@dataclass(frozen=True)
class Output:
    """What the network publishes: frames and the 0-based state indices of p and v."""

    frame_id: str
    child_frame_id: str = None
    position: tuple[int, ...] = ()
    velocity: tuple[int, ...] = ()

    def __post_init__(self):
        """Store the indices as tuples of int."""
        for name in ('position', 'velocity'):
            object.__setattr__(self, name, tuple(int(i) for i in getattr(self, name)))

    def to_dict(self):
        """Return the plain ``output`` section that reads back as this."""
        out = {'frame_id': self.frame_id}
        if self.child_frame_id is not None:
            out['child_frame_id'] = self.child_frame_id
        for name in ('position', 'velocity'):
            if getattr(self, name):
                out[name] = list(getattr(self, name))
        return out


def topic_problem(name):
    """Return what is wrong with a ROS 2 topic name, or None when it is valid."""
    if not name:
        return 'must not be empty'
    if len(name) > MAX_TOPIC_LENGTH:
        return f'longer than {MAX_TOPIC_LENGTH} characters ({len(name)})'
    if '{' in name or '}' in name:
        return 'substitutions ({...}) are not supported here; write the name out'
    bad = [c for c in name if not (c.isascii() and (c.isalnum() or c in '_/~'))]
    if bad:
        return (f'character {bad[0]!r} is not allowed (only letters, digits, _ and /, and a '
                'leading ~)')
    if '~' in name[1:]:
        return '~ (the private namespace) may only be the first character'
    if name.startswith('~') and len(name) > 1 and name[1] != '/':
        return '~ must be followed by /, as in ~/name'
    if name != '~' and name.endswith('/'):
        return 'must not end with /'
    if '//' in name:
        return 'must not contain //'
    digit = _TOKEN_START_DIGIT.search(name)
    if digit:
        return f'name part {digit.group(1)!r} starts with a digit'
    return None


def field_path(text):
    """Split a field path such as 'pose.position.x' or 'data[2]'; ValueError when malformed."""
    parts = []
    for part in text.split('.'):
        match = _COMPONENT.match(part)
        if not match:
            raise ValueError(f'{part!r} is not an identifier optionally followed by [index]')
        parts.append((match.group(1), None if match.group(2) is None else int(match.group(2))))
    return tuple(parts)


def _type_problem(text):
    parts = text.split('/')
    if len(parts) == 2 and _PACKAGE.match(parts[0]) and _MESSAGE.match(parts[1]):
        return f'expected pkg/msg/Name; write {parts[0]}/msg/{parts[1]}'
    if len(parts) != 3:
        return 'expected pkg/msg/Name, e.g. geometry_msgs/msg/PointStamped'
    package, kind, name = parts
    if not _PACKAGE.match(package):
        return (f'package name {package!r} is not valid (lower case letters, digits and single '
                'underscores, starting with a letter)')
    if kind != 'msg':
        return f'expected pkg/msg/Name: a topic carries messages, not {kind!r}'
    if not _MESSAGE.match(name):
        return (f'message name {name!r} is not valid (letters and digits, starting with an '
                'upper case letter)')
    return None


def parse_input(value, path, m):
    """Read a sensor's ``input`` section; `m` is the number of rows of its H."""
    check_keys(value, path, ('topic', 'type', 'fields'))
    topic = string(value['topic'], f'{path}.topic')
    problem = topic_problem(topic)
    if problem:
        raise ScenarioError(f'{path}.topic', f'not a valid ROS 2 topic name: {problem}')
    kind = string(value['type'], f'{path}.type')
    problem = _type_problem(kind)
    if problem:
        raise ScenarioError(f'{path}.type', problem)
    fields = plain(value['fields'])
    if not isinstance(fields, (list, tuple)) or not fields:
        raise ScenarioError(f'{path}.fields', 'expected a non-empty list of field paths, got '
                            f'{describe(fields)}')
    for k, text in enumerate(fields, start=1):
        string(text, f'{path}.fields[{k}]')
        try:
            field_path(text)
        except ValueError as err:
            raise ScenarioError(f'{path}.fields[{k}]', f'not a field path: {err}') from None
    if len(fields) != m:
        owner = path.rsplit('.', 1)[0]
        raise ScenarioError(f'{path}.fields', f'expected {m} fields, one per row of {owner}.H '
                            f'(m = {m}), got {len(fields)}')
    return Input(topic=topic, type=kind, fields=tuple(fields))


def _frame(value, field):
    text = string(value, field)
    if not text:
        raise ScenarioError(field, 'must not be empty')
    if text.startswith('/'):
        raise ScenarioError(field, f'tf2 frame ids have no leading slash; write '
                            f'{text.lstrip("/")!r}')
    return text


def _indices(value, field, n, taken):
    value = plain(value)
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= 3:
        raise ScenarioError(field, f'expected a list of 1 to 3 state indices, got '
                            f'{describe(value)}')
    out = []
    for k, entry in enumerate(value, start=1):
        i = integer(entry, f'{field}[{k}]', minimum=0)
        if i >= n:
            raise ScenarioError(f'{field}[{k}]', f'state index {i} out of range (0-based: the '
                                f'state has n = {n} entries, 0..{n - 1})')
        if i in out:
            raise ScenarioError(f'{field}[{k}]', f'state index {i} is listed twice')
        if i in taken:
            raise ScenarioError(f'{field}[{k}]', f'state index {i} is also in {taken[i]}')
        out.append(i)
    return tuple(out)


def parse_output(value, n, path='output'):
    """Read the ``output`` section for a state of size n."""
    check_keys(value, path, ('frame_id',), ('child_frame_id', 'position', 'velocity'))
    frame_id = _frame(value['frame_id'], f'{path}.frame_id')
    child = None
    if 'child_frame_id' in value:
        child = _frame(value['child_frame_id'], f'{path}.child_frame_id')
        if child == frame_id:
            raise ScenarioError(f'{path}.child_frame_id', f'equals frame_id {frame_id!r}')
    if 'position' not in value and 'velocity' not in value:
        raise ScenarioError(path, 'expected position or velocity (or both): the 0-based state '
                            'indices to publish')
    found = {}
    position = velocity = ()
    if 'position' in value:
        position = _indices(value['position'], f'{path}.position', n, found)
        found.update((i, f'{path}.position') for i in position)
    if 'velocity' in value:
        velocity = _indices(value['velocity'], f'{path}.velocity', n, found)
    return Output(frame_id=frame_id, child_frame_id=child, position=position, velocity=velocity)
