"""
What the three cmdf_ros nodes share: QoS profiles, topic names, parameters, main().

Parameters are declared from a frozen dataclass whose fields carry a description (and a
check) in their metadata, read once into an instance of that dataclass, and never read again.
`run` is the main() of every node, in the style of the ros2/demos of Jazzy, and turns a bad
scenario or parameter into one line on stderr and exit status 2.
"""

import faulthandler
import os
import sys
import threading
import time

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.task import Future

from .guard import NetworkGuard
from .logfile import close_log_file
# The parameter helpers, re-exported: nodes write common.param, common.ParamError, ...
from .params import AUTO_DEADLINE_CAP  # noqa: F401
from .params import AUTO_DEADLINE_FLOOR  # noqa: F401
from .params import at_least  # noqa: F401
from .params import declare_params
from .params import NodeParams  # noqa: F401
from .params import one_of  # noqa: F401
from .params import param  # noqa: F401
from .params import ParamError
from .params import required_path  # noqa: F401
from .params import resolve_L  # noqa: F401
from .params import resolve_steps  # noqa: F401
from .params import round_deadline  # noqa: F401
from .params import sensor_id  # noqa: F401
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


def sensor_topic(i, leaf):
    """Return the relative topic name of sensor i: s<i>/<leaf>."""
    return f's{int(i)}/{leaf}'


# The roles of the network's nodes, for NetworkGuard.absent_readers: who, and the topic that
# node alone publishes (names are the user's to choose; what a node publishes is not).
MONITOR_ROLE = ('the monitor', INDICES_TOPIC)


def plant_role(i):
    """Return the role of the plant that measures for sensor i."""
    return ('the plant', sensor_topic(i, 'measurement'))


def sensor_role(j):
    """Return the role of sensor j."""
    return (f'sensor {int(j)}', sensor_topic(j, 'estimate'))


def estimate_roles(i, readers, timing):
    """
    Return the roles that must read sensor i's estimates, for `readers` expected readers.

    With timing: the monitor. In plant mode 2 are the lockstep plant and the monitor; 1 is
    the monitor in rate mode, but the plant in a lockstep network without a monitor, so
    either will do. More are counted only.
    """
    if readers <= 0:
        return []
    if timing is not None:
        return [MONITOR_ROLE]
    if readers == 1:
        return [('the monitor or the plant', (INDICES_TOPIC, sensor_topic(i, 'measurement')))]
    return [MONITOR_ROLE, plant_role(i)]


class CmdfNode(NetworkGuard, Node):
    """
    What every cmdf_ros node shares: parameters, scenario, start barrier, done and stop.

    A subclass declares its parameters as a dataclass (`declare_params`), fills
    ``self.barrier`` (an `EndpointBarrier`) and calls `wait_for_start`; `on_start` runs once
    when the barrier opens (`barrier_ready`, `barrier_missing` are hooks for extra
    conditions). `stop(code)` ends the node's work; `run` spins such a node until `done` and
    then waits (bounded) until the publishers in `flushed` were acknowledged.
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
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.guard_setup()

    def wall_timer(self, period, callback):
        """
        Return a timer on the steady (wall) clock, whatever use_sim_time says.

        For the node's own housekeeping (the start barrier, deadlines, diagnostics): with
        use_sim_time a ROS-clock timer stands still while /clock does (cmdf-replay holds it
        while the nodes start), and a deadline measured in wall seconds must be checked so.
        """
        return self.create_timer(period, callback, clock=self._steady)

    @property
    def started(self):
        """Tell whether the start barrier has opened."""
        return self._wait is not None and self._barrier_timer is None

    def refuse_start(self, problem):
        """Do not start (exit status 1), naming `problem`; the network already here runs on."""
        if self._barrier_timer is not None:
            self.destroy_timer(self._barrier_timer)
            self._barrier_timer = None
        self.get_logger().error(f'not starting: {problem}')
        self.stop(1)

    def wait_for_start(self, timeout):
        """Check the start barrier every BARRIER_PERIOD until it opens (or `timeout` s pass)."""
        self._wait = start_wait(timeout)
        self._barrier_timer = self.wall_timer(BARRIER_PERIOD, self._check_barrier)

    def barrier_ready(self):
        """Tell whether the node may start (hook: every endpoint matched by default)."""
        return self.barrier.ready()

    def barrier_missing(self):
        """Return what the start still waits for (hook: the unmatched endpoints)."""
        return self.barrier.missing()

    def on_start(self, now):
        """Run once when the barrier opens (hook)."""

    def _check_barrier(self):
        if self._barrier_timer is None:
            # Opened already: a tick that was queued before the timer was destroyed (the
            # EventsExecutor may still deliver it) must not start the node twice.
            return
        now = time.monotonic()
        # Settled first: the settle's clock starts when the endpoints match, before the flags,
        # and barrier_ready's name check, once true, is not asked again for names_period.
        # The names of the publishers last: they come after the endpoints (names_known).
        if self.duplicates_settled(now) and self.barrier_ready() and self.names_known(now):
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
        """
        Finish with exit status `code`: the node is done (`run_nodes` flushes `flushed`).

        Not flushed here: in a sensor_group the first sensor done would hold the shared
        executor for its acknowledgements (a heartbeat period each), and the others' last
        estimates behind it: 0.3-0.6 s for the last step of ten sensors, measured.
        """
        self.exit_code = code
        if not self.done.done():
            self.done.set_result(code)


FLUSH_SLICE = 0.02
"""Seconds `flush` waits on one publisher before it asks the next one again."""


def flush(*publishers, seconds=2.0):
    """
    Wait until every matched reader acknowledged what the publishers sent: `seconds` in all.

    The publishers are asked in turn, a slice each, so that one whose reader never answers
    (killed, still matched until its lease ends) does not spend the others' time.
    """
    end = time.monotonic() + seconds
    pending = list(publishers)
    while pending:
        left = end - time.monotonic()
        pending = [pub for pub in pending if not pub.wait_for_all_acked(
            Duration(seconds=max(0.0, min(FLUSH_SLICE, left))))]
        if left <= 0:
            break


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
        _wedge(nodes)
        if rclpy.ok():
            # The last samples of every node that finished (also before a Ctrl-C), at once.
            flush(*(pub for node in nodes if node.done.done() for pub in node.flushed))
        for node in nodes:
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        _shutdown()
    _leave(status, executor)


def _wedge(nodes):
    """Fault injection `wedge_at_exit`: once done, hold the GIL in a C call, deaf to signals."""
    seconds = max((getattr(getattr(n, 'cfg', None), 'wedge_at_exit', 0.0) for n in nodes),
                  default=0.0)
    if seconds > 0 and all(n.done.done() for n in nodes):
        import ctypes
        import signal
        # As the hang that was seen: only SIGKILL (or faulthandler) ends it.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        ctypes.PyDLL(None).sleep(int(min(seconds, 3600.0) + 0.5))   # PyDLL: GIL kept


def _shutdown():
    """
    Shut the rclpy context down, without finalising rcl's logging.

    rclpy_logging_fini was seen to hang for ever holding the GIL at the end of a sensor
    (faulthandler: rclpy/context.py _logging_fini, from try_shutdown), where no watchdog
    thread can run. The process ends right after this (`_leave`, which closes the log file).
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
    close_log_file()
    os._exit(status)
