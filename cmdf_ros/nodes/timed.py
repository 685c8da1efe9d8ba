"""
Time-triggered steps for a node: the common start, and a sensor's input from a real driver.

With ``timing`` in the scenario there is no plant to pace the network: step k is the window of
header stamps (t0 + (k-1)T, t0 + kT] on the ROS clock (``use_sim_time`` makes /clock drive
it). `StartFlags` agrees on the first step from the latched ready flags (protocol.timing);
`TimedInput` subscribes a sensor's driver topic (any header-stamped message type, with the
scenario's field paths), keeps the latest measurement of each window and starts step k once
the window has closed plus ``transport_delay`` seconds, with or without a measurement.
"""

import numpy as np
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Float64MultiArray

from . import common
from .. import codec
from ..codec.inputs import Extractor
from ..codec.inputs import message_class
from ..protocol.timing import MeasurementWindows
from ..protocol.timing import Start
from ..protocol.timing import START_MARGIN
from ..protocol.timing import StartAgreement


def ros_now(node):
    """Return the node's ROS time in seconds (simulated time under use_sim_time)."""
    return node.get_clock().now().nanoseconds * 1e-9


class StartFlags:
    """
    The start of a timing network from the ready flags on ``ready``.

    A sensor (``own`` its id) publishes its flag with the earliest step it can start at and,
    once decided, the network's start; with ``monitor`` it also waits for the monitor's flag.
    The monitor (``own`` 0) publishes its flag and starts where the sensors say they started;
    the simulated drivers (``own`` None) only listen. ``on_decided`` gets the
    protocol.timing.Start.
    """

    def __init__(self, node, timing, N, own, on_decided, monitor=False, on_ready=None):
        """Subscribe the flags; publish nothing yet (`on_ready(step)`: once ready)."""
        self.node = node
        self.timing = timing
        self.own = own
        self.agreement = StartAgreement(range(1, N + 1), monitor=monitor and bool(own))
        self.decided = None
        self.ready_step = None
        self._on_decided = on_decided
        self._on_ready = on_ready
        self._N = N
        self.pub = None
        if own is not None:
            self.pub = node.create_publisher(Float64MultiArray, common.READY_TOPIC,
                                             common.LATCHED)
        node.create_subscription(Float64MultiArray, common.READY_TOPIC, self._on_flag,
                                 common.LATCHED_READER)

    def ready(self):
        """
        Say this node is ready: its earliest step is START_MARGIN steps from now.

        Under use_sim_time the ROS clock reads 0 until the first /clock: it waits for that
        (a step number from time 0 would start the network at step 2 and then run every
        step up to the simulated time at once). Returns the ready step, or None while waiting.
        """
        now = ros_now(self.node)
        if now <= 0.0:
            self.node.throttled('clock', 'info', 'waiting for the clock (/clock, use_sim_time)')
            timer = self.node.wall_timer(0.05, lambda: (self.node.destroy_timer(timer),
                                                        self.ready()))
            return None
        self.ready_step = self.timing.step_of(now) + START_MARGIN
        if self._on_ready is not None:
            self._on_ready(self.ready_step)
        if self.own is not None:
            self.agreement.add(self.own, self.ready_step)
            self._publish(0)
        self._decide()
        return self.ready_step

    def _publish(self, started):
        role = codec.ROLE_SENSOR if self.own else codec.ROLE_MONITOR
        self.pub.publish(codec.encode_ready(role, self.own, self.ready_step, started,
                                            fingerprint=self.node.fingerprint))

    def _on_flag(self, msg):
        flag = self.node.read_flag(msg)
        if flag is None:
            return
        if flag.sender != self.own and (flag.role == codec.ROLE_SENSOR or flag.ready_step):
            # The monitor's flag (sender 0) counts once it carries a ready step.
            self.agreement.add(flag.sender, flag.ready_step, flag.started)
            self._decide()

    def _decide(self):
        if self.decided is not None:
            return
        if self.own is None:
            # The simulated drivers start where the sensors say they started.
            started = self.agreement.network_start()
            start = None if started is None else Start('start', started, started)
        elif self.ready_step is None:
            return
        else:
            # A sensor, or the monitor (own 0): the same rule, so a monitor restarted in a
            # running network joins it at its own ready step instead of replaying it.
            start = self.agreement.decide(self.ready_step)
        if start is None:
            return
        self.decided = start
        if self.own is not None:
            self._publish(start.network)
        self._on_decided(start)


class TimedInput:
    """
    One sensor's measurements from its driver's topic, handed out step by step.

    ``on_step(k, y, stamp)`` runs at the ROS time t0 + kT + ``delay`` for every step from the
    first on, with the latest measurement of the window (None and None when none came).
    ``counters`` (the driver's) counts 'superseded', 'late' and 'malformed' input.
    """

    def __init__(self, node, inp, timing, delay, counters, on_step, reliable=False):
        """
        Subscribe the driver topic with the sensor-data QoS, or a reliable one.

        Best effort (the default) matches any driver; `reliable` loses nothing under load,
        but matches only reliable drivers.
        """
        self.node = node
        self.timing = timing
        self.delay = float(delay)
        self.counters = counters
        self.windows = MeasurementWindows(timing)
        self._extract = Extractor(inp).extract
        self._on_step = on_step
        self._next = None
        self._timer = None
        self.topic = inp.topic
        # Best effort by default: a reliable reader would not match a best-effort driver.
        qos = common.DRIVER_RELIABLE if reliable else qos_profile_sensor_data
        self.sub = node.create_subscription(message_class(inp.type), inp.topic,
                                            self._on_message, qos)

    def _on_message(self, msg):
        try:
            stamp, y = self._extract(msg)
        except (AttributeError, IndexError, TypeError, ValueError) as err:
            self._bad(f'{self.topic}: cannot read the measurement ({err})')
            return
        if not np.all(np.isfinite(y)):
            self._bad(f'{self.topic}: measurement stamped {stamp:.6f} is not finite: {y}')
            return
        header = msg.header.stamp
        if header.sec == 0 and header.nanosec == 0:
            self._bad(f'{self.topic}: header.stamp is 0 (the driver does not stamp its '
                      'messages; the step of a measurement is the window of its stamp)')
            return
        if stamp > ros_now(self.node) + self.timing.period:
            # Not yet possible: the driver's clock is ahead (hosts not synchronised).
            self.counters.inc('foreign')
            self.node.throttled(
                'future', 'warning',
                f'{self.topic}: measurement stamped {stamp - ros_now(self.node):.3f} s in the '
                'future; is the driver\'s clock synchronised with this host\'s? dropped')
            return
        status = self.windows.add((header.sec, header.nanosec), y)
        if status in ('superseded', 'late', 'stale'):
            self.counters.inc(status)
        elif status == 'early':
            self.counters.inc('foreign')

    def _bad(self, text):
        self.counters.inc('malformed')
        self.node.throttled('input', 'warning', text + '; dropped')

    def begin(self, first):
        """Run steps from `first` on (earlier windows are forgotten)."""
        self.windows.skip_to(first)
        self._next = first
        self._schedule()
        # A typo in the topic or the type looks like a silent driver: say so once.
        self._check = self.node.create_timer(5.0, self._check_publisher)

    def _check_publisher(self):
        self.node.destroy_timer(self._check)
        if self.sub.get_publisher_count() == 0:
            self.node.get_logger().warning(
                f'nothing publishes {self.topic} (the input of this sensor): every step runs '
                'without a measurement; check input.topic and input.type in the scenario')

    def _schedule(self):
        due = self.timing.end(self._next) + self.delay
        wait = max(due - ros_now(self.node), 1e-4)
        self._timer = self.node.create_timer(wait, self._fire)

    def _fire(self):
        self.node.destroy_timer(self._timer)
        self._timer = None
        # Each due time is computed afresh from the step number, so timer jitter never adds
        # up; a step whose time has passed (a pause, a slow machine) runs at once.
        while self._next is not None and ros_now(self.node) >= (
                self.timing.end(self._next) + self.delay):
            k = self._next
            got = self.windows.take(k)
            self._next = k + 1
            self._on_step(k, None if got is None else got.y, None if got is None else got.stamp)
        if self._next is not None and not self.node.done.done():
            self._schedule()

    def stop(self):
        """Run no further step."""
        self._next = None
