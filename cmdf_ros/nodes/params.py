"""
The parameters of the cmdf_ros nodes: declared once per node as a frozen dataclass.

Each field carries its description (and a check) in its metadata; `declare_params` declares
them all read-only, reads them once into an instance, and turns a bad value into a
`ParamError` naming the parameter. `NodeParams` are those every node has.
"""

from dataclasses import dataclass
from dataclasses import field
from dataclasses import fields

from rcl_interfaces.msg import ParameterDescriptor


class ParamError(ValueError):
    """A parameter value that cannot be used; the message is '<name>: <problem>'."""

    def __init__(self, name, problem):
        """Join the parameter name and the problem."""
        super().__init__(f'{name}: {problem}')
        self.name = name


def param(default, description, check=None):
    """Return a dataclass field for a ROS parameter; `check(value)` returns a problem or None."""
    return field(default=default, metadata={'description': description, 'check': check})


def at_least(lo):
    """Return a check that a number is >= lo."""
    def check(value):
        return None if value >= lo else f'must be >= {lo}, got {value}'
    return check


def one_of(*choices):
    """Return a check that a value is one of `choices`."""
    def check(value):
        return None if value in choices else f'must be one of {list(choices)}, got {value!r}'
    return check


def sensor_id(value):
    """Check that a 1-based sensor id was given."""
    if value == 0:
        return 'required: give the 1-based id of the sensor, e.g. -p sensor_id:=1'
    return None if value >= 1 else f'must be >= 1, got {value}'


def required_path(value):
    """Check that a file path was given."""
    return None if value else 'required: give the scenario file, e.g. -p scenario:=case5.yaml'


AUTO_DEADLINE_FLOOR = 2.0
"""Plant mode, round_deadline -1: the shortest round deadline (a dead neighbour's cost)."""
AUTO_DEADLINE_CAP = 5.0


def _deadline(value):
    return None if value == -1 or value >= 0 else f'must be -1 (auto) or >= 0, got {value!r}'


@dataclass(frozen=True)
class NodeParams:
    """The parameters every node has (each node's own dataclass adds to them)."""

    scenario: str = param('', 'Scenario YAML file (the same one for every node).',
                          required_path)
    steps: int = param(-1, 'Last step: the node is done after it; -1 = the scenario value, '
                       '0 = never.', at_least(-1))
    round_deadline: float = param(
        -1.0, 'Seconds a sensor\'s round may wait for its in-neighbours before it completes '
              'without them (counted dropped/degraded); 0 = wait forever; -1 = auto: 20 times '
              'the slowest recent round, at least the step period with timing (else '
              f'{AUTO_DEADLINE_FLOOR:g} s) and at most {AUTO_DEADLINE_CAP:g} s. The plant '
              '(lockstep) and the monitor read the same value: a step missing only sensors that '
              'the others went without is settled a quarter of it after that is known.',
        _deadline)
    ready_timeout: float = param(60.0, 'Seconds to wait for the start barrier; 0 = forever.',
                                 at_least(0.0))
    auth_key_file: str = param(
        '', 'Network key file (codec.auth, mode 0600): measurement, consensus and estimate '
            'messages carry an HMAC-SHA256 tag, and untagged or wrongly tagged ones are '
            'dropped (counted forged); empty = no authentication.')
    run_id: str = param('', 'Run id the tags cover (the same on every node of one run), so '
                            'that messages of an earlier run are rejected.')


def round_deadline(value, scenario):
    """
    Return the round deadline in seconds of a parameter value (-1 = auto, see NodeParams).

    Auto starts at the period with timing (a dead neighbour then costs about one period: the
    next steps start late and catch up), else at AUTO_DEADLINE_FLOOR; a sensor stretches it
    with its round times (protocol.consensus.AutoDeadline).
    """
    if value >= 0:
        return float(value)
    if scenario.timing is not None:
        return max(0.02, scenario.timing.period)
    return AUTO_DEADLINE_FLOOR


def declare_params(node, cls):
    """Declare every field of the dataclass `cls` as a read-only parameter; return the snapshot."""
    values = {}
    for f in fields(cls):
        meta = f.metadata
        # Dynamic typing, checked here: `-p round_deadline:=5` is an integer to rclpy, and a
        # float parameter must take it (rclpy alone would refuse it as the wrong type).
        descriptor = ParameterDescriptor(description=meta['description'], read_only=True,
                                         dynamic_typing=True)
        node.declare_parameter(f.name, f.default, descriptor)
        value = _typed(f.name, node.get_parameter(f.name).value, type(f.default))
        check = meta.get('check')
        problem = check(value) if check is not None else None
        if problem:
            raise ParamError(f.name, problem)
        values[f.name] = value
    return cls(**values)


def _typed(name, value, kind):
    """Return a parameter value as `kind` (an int for a float is fine), else a ParamError."""
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if value is None or type(value) is not kind:
        shown = {bool: 'true or false', int: 'an integer', float: 'a number',
                 str: 'a string'}.get(kind, kind.__name__)
        raise ParamError(name, f'expected {shown}, got {value!r}')
    return value


def resolve_steps(steps, scenario):
    """Return the step count: -1 means the scenario's `steps`, 0 means no end."""
    return scenario.steps if steps < 0 else int(steps)


def resolve_L(rounds, scenario):
    """Return the consensus rounds: -1 means the scenario's `consensus_rounds`."""
    return scenario.L if rounds < 0 else int(rounds)
