"""
What the three cmdf_ros nodes share: QoS profiles, topic names, parameters, main().

Parameters are declared from a frozen dataclass whose fields carry a description (and a
check) in their metadata, read once into an instance of that dataclass, and never read again.
`run` is the main() of every node, in the style of the ros2/demos of Jazzy, and turns a bad
scenario or parameter into one line on stderr and exit status 2.
"""

from dataclasses import dataclass
from dataclasses import field
from dataclasses import fields
import faulthandler
import os
import sys
import threading
import time

from rcl_interfaces.msg import ParameterDescriptor
import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.task import Future

from .guard import NetworkGuard
from ..codec.inputs import check_inputs
from ..core.actual import ActualCovariancesUnknown
from ..core.errors import one_line
from ..core.errors import ScenarioError
from ..core.scenario import load_scenario
from ..protocol.startup import EndpointBarrier
from ..protocol.startup import start_wait


def _reliable(history, depth, durability):
    return QoSProfile(history=history, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=durability)


# Filter traffic: nothing may be lost (KEEP_LAST drops unacknowledged samples under bursts,
# KEEP_ALL does not) and a late joiner has no use for old rounds (volatile).
RELIABLE_ALL = _reliable(HistoryPolicy.KEEP_ALL, 1, DurabilityPolicy.VOLATILE)

# Ready flags and steady states: the last value, also for subscribers that join later.
LATCHED = _reliable(HistoryPolicy.KEEP_LAST, 1, DurabilityPolicy.TRANSIENT_LOCAL)

# A reader of latched topics with many writers (every sensor publishes a ready flag).
LATCHED_READER = _reliable(HistoryPolicy.KEEP_ALL, 1, DurabilityPolicy.TRANSIENT_LOCAL)

# /diagnostics as every diagnostics tool expects it (the rclpy default profile); also the
# reader of a reliable driver (`input_reliable`).
DIAGNOSTICS_QOS = _reliable(HistoryPolicy.KEEP_LAST, 10, DurabilityPolicy.VOLATILE)
DRIVER_RELIABLE = DIAGNOSTICS_QOS

TRUTH_TOPIC = 'truth'
READY_TOPIC = 'ready'
INDICES_TOPIC = 'monitor/indices'
STEADY_TOPIC = 'monitor/steady'
IDENTIFIED_TOPIC = 'monitor/identified'
DIAGNOSTICS_TOPIC = '/diagnostics'

BARRIER_PERIOD = 0.02
"""Seconds between two checks of the start barrier (only until it opens)."""


def sensor_topic(sensor_id, leaf):
    """Return the relative topic name of sensor `sensor_id`: s<id>/<leaf>."""
    return f's{int(sensor_id)}/{leaf}'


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


@dataclass(frozen=True)
class NodeParams:
    """The parameters every node has (each node's own dataclass adds to them)."""

    scenario: str = param('', 'Scenario YAML file (the same one for every node).',
                          required_path)
    steps: int = param(-1, 'Last step: the node is done after it; -1 = the scenario value, '
                       '0 = never.', at_least(-1))
    round_deadline: float = param(
        5.0, 'Seconds a sensor\'s round may wait for its in-neighbours before it completes '
             'without them (counted dropped/degraded); 0 = wait forever. The plant (lockstep) '
             'and the monitor read the same value: a step missing only sensors that the others '
             'went without is settled round_deadline / 4 after that is known.', at_least(0.0))
    ready_timeout: float = param(60.0, 'Seconds to wait for the start barrier; 0 = forever.',
                                 at_least(0.0))
    auth_key_file: str = param(
        '', 'Network key file (codec.auth, mode 0600): measurement, consensus and estimate '
            'messages carry an HMAC-SHA256 tag, and untagged or wrongly tagged ones are '
            'dropped (counted forged); empty = no authentication.')
    run_id: str = param('', 'Run id the tags cover (the same on every node of one run), so '
                            'that messages of an earlier run are rejected.')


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


class CmdfNode(NetworkGuard, Node):
    """
    What every cmdf_ros node shares: parameters, scenario, start barrier, done and stop.

    A subclass declares its parameters as a dataclass (`declare_params`), fills
    ``self.barrier`` (an `EndpointBarrier`) and calls `wait_for_start`; `on_start` runs once
    when the barrier opens (`barrier_ready`, `barrier_missing` are hooks for extra
    conditions). `stop(code)` ends the spin after the publishers in `flushed` were
    acknowledged. `run` spins such a node until `done`.
    """

    def __init__(self, name, params):
        """Create the node `name`, read the parameters of dataclass `params`, load the scenario."""
        super().__init__(name, start_parameter_services=False)
        self.done = Future()
        self.exit_code = 0
        self.cfg = declare_params(self, params)
        self.scenario = load_scenario(self.cfg.scenario)
        # The input types and field paths need the message packages: checked here, at load.
        check_inputs(self.scenario)
        self.barrier = EndpointBarrier()
        self.flushed = ()
        self._wait = None
        self._barrier_timer = None
        self.guard_setup()

    @property
    def started(self):
        """Tell whether the start barrier has opened."""
        return self._wait is not None and self._barrier_timer is None

    def wait_for_start(self, timeout):
        """Check the start barrier every BARRIER_PERIOD until it opens (or `timeout` s pass)."""
        self._wait = start_wait(timeout)
        self._barrier_timer = self.create_timer(BARRIER_PERIOD, self._check_barrier)

    def barrier_ready(self):
        """Tell whether the node may start (hook: every endpoint matched by default)."""
        return self.barrier.ready()

    def barrier_missing(self):
        """Return what the start still waits for (hook: the unmatched endpoints)."""
        return self.barrier.missing()

    def on_start(self, now):
        """Run once when the barrier opens (hook)."""

    def _check_barrier(self):
        now = time.monotonic()
        if self.barrier_ready():
            self.destroy_timer(self._barrier_timer)
            self._barrier_timer = None
            if self.refuse_duplicates():
                return
            self.get_logger().info(f'ready after {now - self._wait.began:.2f} s')
            self.on_start(now)
        elif self._wait.overdue(now):
            self.give_up('start barrier timed out; unmatched: '
                         + ', '.join(self.barrier_missing()))
        elif self._wait.report_due(now):
            self.get_logger().info('waiting for ' + ', '.join(self.barrier_missing()))

    def stop(self, code):
        """Finish with exit status `code`: let the last samples be acknowledged, end the spin."""
        self.exit_code = code
        flush(*self.flushed)
        if not self.done.done():
            self.done.set_result(code)


def flush(*publishers, seconds=2.0):
    """Wait (bounded) until every matched reader acknowledged what the publishers sent."""
    for pub in publishers:
        pub.wait_for_all_acked(Duration(seconds=seconds))


def make_executor():
    """Return the EventsExecutor (2-9x faster than SingleThreadedExecutor here)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


EXIT_GRACE = 10.0
"""Seconds a node that has finished its work may take to shut down before it just exits."""


def _exit_watchdog(prog, node):
    """
    Make sure a node that is done exits, even if shutting down hangs.

    Seen once in a full test run: a sensor logged 'done after step 300' and its
    process never ended (somewhere in the executor or the DDS teardown), which held up
    cmdf-launch until its timeout. Nothing is left to do at that point but to exit.
    """
    def watch():
        time.sleep(EXIT_GRACE)
        sys.stderr.write(f'{prog}: warning: shutdown did not finish within {EXIT_GRACE:g} s '
                         'after the work was done; exiting\n')
        sys.stderr.flush()
        os._exit(node.exit_code)

    threading.Thread(target=watch, name='exit-watchdog', daemon=True).start()
    # A thread cannot run while another holds the GIL in a C call that never returns (seen in
    # the executor's teardown): faulthandler's C watchdog needs no GIL. It prints where every
    # thread is and exits with status 1, late enough to leave the thread the normal exit.
    faulthandler.dump_traceback_later(2 * EXIT_GRACE + 5.0, exit=True)


class _Group:
    """The nodes of one process, done when all are; its exit code is the largest."""

    def __init__(self, nodes):
        self.nodes = nodes

    @property
    def exit_code(self):
        return max((node.exit_code for node in self.nodes), default=0)

    def arm(self, prog):
        """Start the exit watchdog as soon as the last node is done (even mid-spin)."""
        armed = []

        def on_done(_):
            if not armed and all(node.done.done() for node in self.nodes):
                armed.append(True)
                _exit_watchdog(prog, self)
        for node in self.nodes:
            node.done.add_done_callback(on_done)


def run(node_class, prog, args=None):
    """
    Run one node until it is done, Ctrl-C or shutdown; exit with its status.

    The node class takes no arguments, has a `done` rclpy Future (completed when the node has
    finished its work) and an `exit_code`. A bad scenario or parameter gives
    '<prog>: error: <field>: <problem>' on stderr and status 2.
    """
    return run_nodes(lambda: [node_class()], prog, args)


def run_nodes(make_nodes, prog, args=None):
    """
    Run the nodes `make_nodes()` returns in one executor until all are done; exit the process.

    The status is the largest exit status of the nodes; 2 with one line for a bad scenario or
    parameter. Once every node is done the exit watchdog makes sure the process ends, and
    after the nodes are destroyed and rclpy is shut down the process leaves at once (`_leave`).
    """
    try:
        rclpy.init(args=args)
    except Exception as err:  # noqa: B902 - rcl argument errors have no public class
        print(f'{prog}: error: {one_line(err)}', file=sys.stderr)
        return 2
    nodes = []
    group = _Group(nodes)
    executor = None
    status = 0
    try:
        for node in make_nodes():
            nodes.append(node)
        group.arm(prog)
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        # In rclpy 7.1 EventsExecutor.spin_until_future_complete without a timeout never runs
        # timers and busy-waits; with a timeout it returns as soon as the future is done.
        while rclpy.ok():
            pending = [node for node in nodes if not node.done.done()]
            if not pending:
                break
            executor.spin_until_future_complete(pending[0].done, timeout_sec=1.0)
        status = group.exit_code
    except (ScenarioError, ParamError, ParameterException, ActualCovariancesUnknown) as err:
        print(f'{prog}: error: {one_line(err)}', file=sys.stderr)
        status = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        status = group.exit_code
    finally:
        for node in nodes:
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        _shutdown()
    _leave(status, executor)


def _shutdown():
    """
    Shut the rclpy context down, without finalising rcl's logging.

    rclpy_logging_fini was seen to hang for ever holding the GIL at the end of a sensor
    (faulthandler: rclpy/context.py _logging_fini, from try_shutdown), where no watchdog
    thread can run. The process ends right after this, and every log line is already written.
    """
    context = rclpy.get_default_context()
    context._logging_initialized = False
    rclpy.try_shutdown()


def _leave(status, executor):
    """
    End the process with `status` now: the work is done, rclpy is shut down.

    `executor` stays referenced until then, so that nothing destroys it.

    The interpreter's own teardown would destroy the EventsExecutor, and its destructor was
    seen to spin for ever holding the GIL (a done sensor at 100% CPU in
    EventHandler.__exit__, after rclpy.try_shutdown), where no watchdog thread can run.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
