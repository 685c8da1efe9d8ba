"""
The ROS 2 message definitions a bag embeds: the installed .msg files, joined the rosbag2 way.

A recorder writes, for every message type, the text of its ``.msg`` file followed by the
file of every type it uses (depth first, each once), each after a line of 80 ``=`` and a line
``MSG: <package>/<Name>``: the ``ros2msg`` schema encoding of MCAP, as rosbag2 writes it.
The files are the ones the message packages install, ``<prefix>/share/<package>/msg/``
(found through the ament index, else under this interpreter's prefix), so the definitions
are exactly those of the type support in use. ``type_hash`` is the RIHS01 type description
hash the same packages install beside them (``<Name>.json``), which rosbag2 writes into a
bag's metadata. No rclpy here.
"""

import functools
import json
import os
import re
import sys

SEPARATOR = '=' * 80 + '\n'

_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'))
_TYPE_NAME = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(?:msg/)?([A-Za-z][A-Za-z0-9_]*)$')


class MsgDefError(LookupError):
    """A message type whose definition cannot be found or read; the text names it."""


def split_type(type_name):
    """Return (package, Name) of 'package/msg/Name' (or 'package/Name'); MsgDefError if not."""
    match = _TYPE_NAME.match(type_name) if isinstance(type_name, str) else None
    if match is None:
        raise MsgDefError(f'{type_name!r} is not a message type name such as '
                          "'std_msgs/msg/Float64MultiArray'")
    return match.groups()


def _share_dirs(package):
    """Yield the candidate share directories of `package`, best first."""
    try:
        from ament_index_python.packages import get_package_share_directory
        yield get_package_share_directory(package)
    except Exception:  # noqa: B902 - no AMENT_PREFIX_PATH, or not in the index: try the prefix
        pass
    yield os.path.join(sys.prefix, 'share', package)


def _package_file(package, name, suffix):
    for folder in _share_dirs(package):
        path = os.path.join(folder, 'msg', name + suffix)
        if os.path.isfile(path):
            return path
    return None


@functools.lru_cache(maxsize=None)
def msg_file(package, name):
    """Return the text of <share>/<package>/msg/<name>.msg; MsgDefError when there is none."""
    path = _package_file(package, name, '.msg')
    if path is None:
        raise MsgDefError(f'{package}/msg/{name}: no {name}.msg installed under share/'
                          f'{package}/msg (is the message package installed?)')
    try:
        with open(path, encoding='utf-8') as f:
            return f.read()
    except (OSError, UnicodeDecodeError) as err:
        raise MsgDefError(f'{path}: cannot read ({err})') from None


def used_types(package, text):
    """Return the message types (package, Name) the fields of a .msg text use, in order."""
    out = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        # The first word is the type: strip an array suffix ([], [3], [<=3]), a string bound.
        base = re.sub(r'\[.*\]$', '', line.split()[0]).split('<=', 1)[0]
        if base in _PRIMITIVES:
            continue
        if '/' in base:
            dep = split_type(base)
        else:
            dep = (package, base)
        if dep not in out:
            out.append(dep)
    return out


@functools.lru_cache(maxsize=None)
def definition(type_name):
    """
    Return the ros2msg schema text of `type_name` ('package/msg/Name'), dependencies included.

    Raises MsgDefError naming the type (and the file) that cannot be found.
    """
    package, name = split_type(type_name)
    text = msg_file(package, name)
    parts = [text if text.endswith('\n') else text + '\n']
    seen = {(package, name)}
    stack = list(reversed(used_types(package, text)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        dep_text = msg_file(*dep)
        parts.append(f'{SEPARATOR}MSG: {dep[0]}/{dep[1]}\n'
                     + (dep_text if dep_text.endswith('\n') else dep_text + '\n'))
        stack.extend(reversed(used_types(dep[0], dep_text)))
    return ''.join(parts)


@functools.lru_cache(maxsize=None)
def type_hash(type_name):
    """Return the installed RIHS01 hash of `type_name`, or '' when its package has none."""
    package, name = split_type(type_name)
    path = _package_file(package, name, '.json')
    if path is None:
        return ''
    try:
        with open(path, encoding='utf-8') as f:
            hashes = json.load(f).get('type_hashes', [])
    except (OSError, ValueError, AttributeError):
        return ''
    full = f'{package}/msg/{name}'
    return next((h.get('hash_string', '') for h in hashes
                 if isinstance(h, dict) and h.get('type_name') == full), '')
