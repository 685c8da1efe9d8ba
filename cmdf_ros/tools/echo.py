"""
cmdf-echo: print the messages of a topic as YAML, in the manner of ``ros2 topic echo``.

    cmdf-echo TOPIC [--count N] [--domain-id D] [--timeout T]

It waits for the topic to appear, takes its type from the ROS graph, subscribes with a QoS
compatible with its publishers (transient local when they all are, so latched topics such as
``ready`` and ``monitor/steady`` come through), and prints every message followed by ``---``.
Float64MultiArray messages in the cmdf_ros layouts are decoded into named fields (codec),
others are split by their labelled dims; a DiagnosticArray is printed as its statuses with
the level names and the key/values as a mapping; any other type field by field.

Exit status: 0 when --count messages were printed (or, without --count, on Ctrl-C or at the
timeout), 1 when the topic did not appear or fewer than --count messages came within the
timeout, 2 a usage error.
"""

import importlib
import math
import sys
import time

import yaml

from .cli import CliError, EXIT_FAILED, EXIT_OK, EXIT_USAGE, one_line, Parser

PROG = 'cmdf-echo'

_LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def build_parser():
    """Return the argument parser of cmdf-echo."""
    p = Parser(prog=PROG, description='Print the messages of a topic as YAML, with the '
                                      'cmdf_ros layouts decoded into named fields.')
    p.add_argument('topic', metavar='TOPIC', help='topic name, e.g. /monitor/indices or truth')
    p.add_argument('--count', type=int, default=None, metavar='N',
                   help='exit after N messages')
    p.add_argument('--domain-id', type=int, default=None, metavar='D',
                   help='ROS domain id (default: ROS_DOMAIN_ID)')
    p.add_argument('--timeout', type=float, default=None, metavar='T',
                   help='give up after T seconds')
    return p


# Conversion to plain data ---------------------------------------------------------------------

def _message_data(value):
    """Return a ROS message (or one of its field values) as plain Python data for YAML."""
    if hasattr(value, 'get_fields_and_field_types'):
        return {name: _message_data(getattr(value, name))
                for name in value.get_fields_and_field_types()}
    if isinstance(value, bytes):
        return value[0] if len(value) == 1 else list(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        items = value.tolist() if hasattr(value, 'tolist') else value
        return [_message_data(v) for v in items]
    return value


def _nan_safe(value):
    """Replace non-finite floats (which YAML would print as .nan) with their names."""
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, dict):
        return {k: _nan_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_safe(v) for v in value]
    return value


def to_data(msg):
    """Return a message as plain data: our layouts decoded, diagnostics made readable."""
    name = type(msg).__name__
    if name == 'Float64MultiArray':
        from .. import codec
        try:
            return _nan_safe(codec.describe(msg))
        except codec.CodecError as err:
            return {'layout': None, 'error': str(err), 'data': [float(v) for v in msg.data]}
    if name == 'DiagnosticArray':
        return {'header': _message_data(msg.header), 'status': [{
            'level': _LEVELS.get(s.level[0], s.level[0]) if isinstance(s.level, bytes)
            else s.level,
            'name': s.name, 'message': s.message, 'hardware_id': s.hardware_id,
            'values': {kv.key: kv.value for kv in s.values}} for s in msg.status]}
    return _message_data(msg)


def dump(data):
    """Return the YAML text of one message, ending with the '---' separator."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100) + '---\n'


def _message_class(type_name):
    """Return the Python class of 'pkg/msg/Name'."""
    parts = type_name.split('/')
    if len(parts) != 3:
        raise CliError(f'cannot import the type {type_name!r}', EXIT_FAILED)
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise CliError(f'the type {type_name} is not installed here', EXIT_FAILED) from None


def _qos_for(node, topic):
    """Return a reader QoS compatible with every publisher of `topic`."""
    from rclpy.qos import DurabilityPolicy
    from rclpy.qos import HistoryPolicy
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy

    infos = node.get_publishers_info_by_topic(topic)
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = bool(infos) and all(
        i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


def echo(args, out):
    """Subscribe and print; return the exit status."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from ..nodes.common import make_executor

    try:
        rclpy.init(args=None, domain_id=args.domain_id)
    except Exception as err:  # noqa: B902 - rcl errors have no public class
        raise CliError(one_line(err) or repr(err), EXIT_USAGE) from None
    node = None
    try:
        node = Node(f'cmdf_echo_{int(time.time() * 1000) % 100000000}',
                    start_parameter_services=False)
        executor = make_executor()
        executor.add_node(node)
        topic = node.resolve_topic_name(args.topic)
        end = None if args.timeout is None else time.monotonic() + args.timeout
        type_name = None
        while type_name is None:
            for name, types in node.get_topic_names_and_types():
                if name == topic and types:
                    type_name = types[0]
            if type_name is None:
                if end is not None and time.monotonic() > end:
                    raise CliError(f'the topic {topic} did not appear within '
                                   f'{args.timeout:g} s', EXIT_FAILED)
                executor.spin_once(timeout_sec=0.1)
        # Publishers appear in the graph shortly after their topic does.
        settle = time.monotonic() + 0.3
        while not node.get_publishers_info_by_topic(topic) and time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
        printed = [0]

        def callback(msg):
            if args.count is not None and printed[0] >= args.count:
                return
            out.write(dump(to_data(msg)))
            out.flush()
            printed[0] += 1

        node.create_subscription(_message_class(type_name), topic, callback,
                                 _qos_for(node, topic))
        while args.count is None or printed[0] < args.count:
            if end is not None and time.monotonic() > end:
                if args.count is not None:
                    raise CliError(f'timed out after {args.timeout:g} s: {printed[0]} of '
                                   f'{args.count} messages on {topic}', EXIT_FAILED)
                break
            executor.spin_once(timeout_sec=0.1)
        return EXIT_OK
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_OK
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None):
    """Run cmdf-echo with `argv` (default sys.argv[1:]); return the exit status."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(argv)
        if args.count is not None and args.count < 1:
            raise CliError(f'--count: must be >= 1, got {args.count}')
        if args.domain_id is not None and not 0 <= args.domain_id <= 232:
            raise CliError(f'--domain-id: must be in 0..232, got {args.domain_id}')
        if args.timeout is not None and not args.timeout > 0:
            raise CliError(f'--timeout: must be > 0, got {args.timeout}')
        return echo(args, sys.stdout)
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return err.status
    except BrokenPipeError:
        return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
