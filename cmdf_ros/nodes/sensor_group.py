"""
Several CMDF sensor nodes in one process: one rclpy context, one executor.

    python -m cmdf_ros.nodes.sensor_group --ids 1-5,9 --ros-args -p scenario:=... [-p ...]

Each sensor is a `cmdf_ros.nodes.sensor.SensorNode` with its own node name (``sensor_<i>``),
its own ``sensor_id`` and its own topics, so the rest of the network cannot tell it from a
sensor in a process of its own. The ROS arguments after ``--ros-args`` (scenario, steps,
consensus_rounds, round_deadline, ..., ``-r __ns:=``, ``--params-file``) apply to every
sensor of the group; ``sensor_id`` and the node name are set per sensor. This is what
``cmdf-launch --sensors-per-process K`` starts: about 65 MB of resident memory per process
are shared by K sensors, and N = 100 sensors fit on a small machine. Neighbours within the
group exchange their rounds over a `protocol.localbus.LocalBus` (the objects themselves,
no DDS); a round goes out over DDS only when some reader outside the process matched it.

The process exits when every sensor is done, with the largest of their exit statuses; a bad
scenario or parameter gives one line '<prog>: error: <field>: <problem>' and status 2.
"""

import sys

PROG = 'sensor_group'


def parse_ids(text):
    """Return the sorted sensor ids of '1-5,9' (ranges and single ids, 1-based)."""
    ids = set()
    for part in text.split(','):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition('-')
        try:
            first = int(lo)
            last = int(hi) if sep else first
        except ValueError:
            raise ValueError(f'--ids: expected ids or ranges such as 1-5,9, got {text!r}') \
                from None
        if first < 1 or last < first:
            raise ValueError(f'--ids: bad range {part!r} (ids are 1-based)')
        ids.update(range(first, last + 1))
    if not ids:
        raise ValueError('--ids: required, e.g. --ids 1-5')
    return sorted(ids)


def _split_argv(argv):
    """Return (own arguments, ROS arguments including '--ros-args')."""
    if '--ros-args' in argv:
        at = argv.index('--ros-args')
        return argv[:at], argv[at:]
    return argv, []


def _group_node_class(SensorNode, Node, bus):
    """Return a SensorNode subclass whose Node gets per-sensor arguments (name, sensor_id)."""

    class _PerSensorNode(Node):
        # Sits between SensorNode and Node in the MRO: SensorNode's super().__init__(...)
        # lands here and gains the node's own cli_args.
        def __init__(self, node_name, **kwargs):
            kwargs['cli_args'] = list(self._group_cli_args) + list(kwargs.get('cli_args') or ())
            super().__init__(node_name, **kwargs)

    class GroupSensorNode(SensorNode, _PerSensorNode):
        """A SensorNode named sensor_<i> with sensor_id i, in a shared context and bus."""

        def __init__(self, sensor_id):
            self._group_cli_args = ['--ros-args', '-r', f'__node:=sensor_{sensor_id}',
                                    '-p', f'sensor_id:={sensor_id}']
            super().__init__()

    GroupSensorNode.bus = bus
    return GroupSensorNode


def _check_ids(ids, Node):
    """Check --ids against the scenario before any sensor starts (one line, not N logs)."""
    from . import common
    from ..core.scenario import load_scenario

    probe = Node(PROG, start_parameter_services=False)
    try:
        probe.declare_parameter('scenario', '')
        path = probe.get_parameter('scenario').value
    finally:
        probe.destroy_node()
    problem = common.required_path(path)
    if problem:
        raise common.ParamError('scenario', problem)
    N = load_scenario(path).N
    if ids[-1] > N:
        raise common.ParamError('--ids', f'sensor {ids[-1]} is not in 1..{N} for {path}')


def main(args=None):
    """Run the sensors of --ids in one process; return the exit status."""
    argv = list(sys.argv[1:] if args is None else args)
    own, ros = _split_argv(argv)
    try:
        if len(own) != 2 or own[0] != '--ids':
            raise ValueError('usage: sensor_group --ids 1-5 --ros-args -p scenario:=FILE ...')
        ids = parse_ids(own[1])
    except ValueError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 2

    from rclpy.node import Node

    from . import common
    from .sensor import SensorNode
    from ..protocol.localbus import LocalBus

    cls = _group_node_class(SensorNode, Node, LocalBus(ids))

    def make_nodes():
        _check_ids(ids, Node)
        for i in ids:
            yield cls(i)

    return common.run_nodes(make_nodes, PROG, [sys.argv[0]] + ros)


if __name__ == '__main__':
    raise SystemExit(main())
