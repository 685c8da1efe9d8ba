"""
cmdf-replay of a time-triggered run: the drivers' measurements again, on a simulated clock.

A bag of a timing run (real drivers, or cmdf-launch --simulate) holds every sensor's
estimate, and each estimate the measurement its step used (``y`` and its header stamp, or
none). The replay publishes, for every recorded step k, each sensor's measurement as a
message of its input type (codec.inputs.build_input: the same doubles, the recorded stamp)
on its input topic, and drives /clock (rosgraph_msgs/Clock) so that the sensors, started
with ``use_sim_time``, run exactly the recorded steps:

1. /clock stands in window k0 - START_MARGIN (k0 the recorded network start) until every
   sensor (and the monitor) has announced the start k0 on ``ready``;
2. for each step k: the measurements of window k go out and are acknowledged (the sensors
   read their inputs reliably: ``input_reliable``), then /clock moves half a period past the
   window's end (the sensors' ``transport_delay`` must be shorter), and step k starts
   everywhere; the replay waits for every sensor's estimate of k before it moves on.

Simulated time stands still while the rounds run, so the pace is the sensors' and nothing is
late; with the same scenario and L the estimates equal the bag's bit for bit. A sensor that
had no measurement in a step (a dropout) gets none again. Limits: the recorded run must have
every sensor's estimate of every step it replays (a sensor killed in the recording is
refused by name), and the superseded measurements of a window are not replayed (only the
one each step used), so the `superseded` counters differ.
"""

import time

import numpy as np

CLOCK_TOPIC = '/clock'


class TimedRecording:
    """What a timing replay needs from a bag: per step and sensor the (y, stamp) used."""

    def __init__(self, path, steps=None):
        """Read the bag at `path`; BagError naming what is missing."""
        from ..protocol.bag import BagError, open_bag
        from ..protocol.bagrecord import scenario_of, Tolerant
        from .. import codec

        with open_bag(path) as bag:
            self.scenario = s = scenario_of(bag)
            self.namespace = ns = bag.meta.get('namespace', '/') or '/'
            prefix = ns.rstrip('/') + '/'
            topics = {f'{prefix}s{sen.id}/estimate': sen.id for sen in s.sensors}
            ests = {sen.id: Tolerant(lambda t, m=sen.m: codec.EstimateCodec(
                s.n, s.N, m, tagged=t)) for sen in s.sensors}
            self.used, self.recorded = {}, {}
            for name, _, data in bag.messages([t for t in topics if t in bag.topics]):
                i = topics[name]
                try:
                    est = ests[i].decode(data, i)
                except codec.CodecError as err:
                    raise BagError(path, f'{name} does not decode with its scenario: '
                                   f'{err}') from None
                self.recorded.setdefault((est.step, i), (est.x, est.sigma_f))
                self.used.setdefault((est.step, i), (est.y, est.y_stamp))
        if not self.recorded:
            raise BagError(path, 'no estimates in the bag: nothing to replay')
        ks = sorted({k for k, _ in self.recorded})
        self.first = ks[0]
        last = ks[-1] if steps is None else min(ks[-1], self.first + steps - 1)
        self.order = list(range(self.first, last + 1))
        for k in self.order:
            gone = [sen.id for sen in s.sensors if (k, sen.id) not in self.recorded]
            if gone:
                raise BagError(path, f'step {k} has no estimate of sensor(s) {gone}: a timing '
                               'run is replayed only while every sensor reported')


def node_class():
    """Return the timing replay node class (rclpy is imported only when it runs)."""
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    from .. import codec
    from ..codec.inputs import build_input, message_class
    from ..nodes import common
    from ..protocol.joins import StepCollector
    from ..protocol.startup import start_wait
    from ..protocol.timing import START_MARGIN

    class TimedReplayNode(Node):
        """Recorded measurements on the drivers' topics, and the clock that steps them."""

        def __init__(self, rec, args):
            super().__init__('replay', namespace=args.namespace or rec.namespace,
                             start_parameter_services=False)
            self.rec, self.args, s = rec, args, rec.scenario
            self.timing = s.timing
            ids = [sen.id for sen in s.sensors]
            self.inputs = {sen.id: sen.input for sen in s.sensors}
            self.pubs = {i: self.create_publisher(message_class(inp.type), inp.topic,
                                                  common.DRIVER_RELIABLE)
                         for i, inp in self.inputs.items()}
            self.pub_clock = self.create_publisher(Clock, CLOCK_TOPIC, 10)
            self.started = {}
            self.create_subscription(Float64MultiArray, common.READY_TOPIC, self._on_ready,
                                     common.LATCHED_READER)
            self.codecs = {i: _estimates(s, s.sensors[i - 1].m) for i in ids}
            self.subs = [self.create_subscription(
                Float64MultiArray, common.sensor_topic(i, 'estimate'), self._on_estimate(i),
                common.RELIABLE_ALL, raw=True) for i in ids]
            self.expected = set(ids) | (set() if args.no_monitor else {0})
            self.collector = StepCollector(ids)
            self.failure, self.finished, self.pos, self.k = None, False, 0, None
            self.diff, self.compared = None, 0
            self.wait = start_wait(args.ready_timeout)
            self.began = self.last = None
            # Window k0 - START_MARGIN: every node offers k0, the recorded start.
            self.now = self.timing.end(rec.first - START_MARGIN) - self.timing.period / 2
            self.timer = self.create_timer(0.05, self._check_start)

        def _tick(self, seconds):
            self.now = seconds
            msg = Clock()
            msg.clock = codec.seconds_to_time(seconds)
            self.pub_clock.publish(msg)

        def _on_ready(self, msg):
            try:
                flag = codec.decode_ready(msg, self.rec.scenario.N)
            except codec.CodecError:
                return
            self.started[flag.sender] = flag.started

        def _check_start(self):
            self._tick(self.now)
            if all(self.started.get(i) == self.rec.first for i in self.expected):
                self.destroy_timer(self.timer)
                self.began = time.monotonic()
                self.timer = self.create_timer(0.1, self._check_stall)
                self._publish_next()
            elif self.wait.overdue(time.monotonic()):
                waiting = sorted(i for i in self.expected
                                 if self.started.get(i) != self.rec.first)
                self.failure = (f'the nodes did not start at the recorded step '
                                f'{self.rec.first} within {self.args.ready_timeout:g} s '
                                f'(waiting for {waiting}; 0 is the monitor; '
                                f'started: {self.started})')

        def _publish_next(self):
            if self.pos >= len(self.rec.order):
                self.finished = True
                return
            self.k = k = self.rec.order[self.pos]
            self.pos += 1
            # Into window k first: a stamp more than a period ahead of the clock is foreign.
            self._tick(max(self.now, self.timing.end(k - 1) + self.timing.period / 2))
            for i, pub in self.pubs.items():
                y, stamp = self.rec.used[(k, i)]
                if y is not None:
                    pub.publish(build_input(self.inputs[i], stamp, y))
            # Acknowledged before the window closes on the simulated clock: none is late.
            common.flush(*self.pubs.values())
            # Half a period on: past the sensors' transport_delay (it must be shorter).
            self._tick(self.timing.end(k) + self.timing.period / 2)
            self.last = time.monotonic()

        def _on_estimate(self, i):
            def callback(raw):
                try:
                    est = self.codecs[i].decode(raw, i)
                except codec.CodecError:
                    return
                self._compare(est, i)
                if self.collector.add(est.step, i) and est.step == self.k:
                    self.collector.forget_through(self.k)
                    self._publish_next()
            return callback

        def _compare(self, est, i):
            old = self.rec.recorded.get((est.step, i))
            if old is None:
                return
            self.compared += 1
            same = (old[0].tobytes() == est.x.tobytes()
                    and old[1].tobytes() == est.sigma_f.tobytes())
            if not same and (self.diff is None or (est.step, i) < self.diff[:2]):
                self.diff = (est.step, i, float(np.abs(old[0] - est.x).max()))

        def _check_stall(self):
            self._tick(self.now)
            timeout = self.args.step_timeout
            if timeout and not self.finished and time.monotonic() - self.last > timeout:
                self.failure = (f'step {self.k}: no estimate from sensor(s) '
                                f'{self.collector.missing(self.k)} within {timeout:g} s')

    return TimedReplayNode


def _estimates(scenario, m):
    from .. import codec
    from ..protocol.bagrecord import Tolerant

    return Tolerant(lambda t: codec.EstimateCodec(scenario.n, scenario.N, m, tagged=t))
