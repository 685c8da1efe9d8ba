"""
The plant node: the simulated target and every sensor's measurements.

Truth and measurements come from core.simulate.Plant under the actual Q and R_i, drawn from
np.random.default_rng(seed) in the fixed order of the core, so offline tools reproduce a run
exactly from the scenario and the seed.

Modes: ``lockstep`` (default) publishes step k + 1 only after every sensor published its
estimate of step k; ``rate`` publishes at a fixed frequency (``rate`` Hz; 0 = every step at
once, for throughput measurements). Step 1 goes out only after the start barrier: the
latched ready flag of every sensor (and of the monitor) and every own endpoint matched.

Topics (relative): publishes s<i>/measurement for every sensor and ``truth`` (x_k and all
y_{i,k}); subscribes ``ready`` and, in lockstep, s<i>/estimate of every sensor.
"""

from dataclasses import dataclass
import os
import time

import numpy as np
from std_msgs.msg import Float64MultiArray

from . import common
from .common import param
from .. import codec
from ..core.simulate import Plant
from ..protocol.consensus import MEASUREMENT_WINDOW
from ..protocol.joins import StepCollector
from ..protocol.startup import ReadyFlags


@dataclass(frozen=True)
class PlantParams(common.NodeParams):
    """The plant's parameters, read once at start."""

    seed: int = param(-1, 'Seed of the noise generator; -1 = the scenario value.',
                      common.at_least(-1))
    mode: str = param('lockstep', "'lockstep': step k+1 after every estimate of step k; "
                      "'rate': a fixed frequency.", common.one_of('lockstep', 'rate'))
    rate: float = param(10.0, 'Steps per second in rate mode; 0 = all steps at once.',
                        common.at_least(0.0))
    wait_for_monitor: bool = param(True, 'Also wait for the monitor before step 1.')
    extra_readers: int = param(
        0, 'Readers besides the network\'s own (a recorder: 1) that every measurement topic '
           'and the truth must have matched before step 1.', common.at_least(0))
    step_timeout: float = param(
        30.0, 'Lockstep: seconds to wait for every estimate of a step before giving up '
              '(exit status 1); 0 = wait forever.', common.at_least(0.0))
    estimate_deadline: float = param(
        10.0, 'Lockstep: seconds after publishing a step before the sensors that have not '
              'reported it are marked absent (not waited for until they publish again); '
              '0 = never.', common.at_least(0.0))
    hold_steps: str = param(
        '', "Fault injection: comma-separated steps k before which the plant pauses until "
            "the file <hold_dir>/resume_<k> exists (at most 30 s), e.g. '10,20'.")
    hold_dir: str = param('', 'Directory of the resume_<k> files of hold_steps.')


HOLD_TIMEOUT = 30.0
"""Seconds a hold waits for its resume file before the plant goes on anyway."""


def _steps_list(text):
    try:
        return frozenset(int(v) for v in text.replace(' ', '').split(',') if v)
    except ValueError:
        raise common.ParamError('hold_steps', f'expected steps such as 10,20, got {text!r}') \
            from None


class PlantNode(common.CmdfNode):
    """The simulated plant and sensors."""

    gives_up_for_all = True
    # The plant starts the network: a moment for another writer of its topics to be
    # discovered (a second plant started with it, a stray). Beside a running network the
    # sensors' flags say so at once (_on_ready); discovery of a writer that was there
    # first took longer than 0.25 s in CI, once longer than 0.5 s here.
    exclusive_settle = 0.5

    def __init__(self):
        """Declare parameters, load the scenario, seed the plant, create endpoints."""
        super().__init__('plant', PlantParams)
        cfg, scenario = self.cfg, self.scenario
        self.N = N = scenario.N
        self.steps = common.resolve_steps(cfg.steps, scenario)
        if cfg.mode == 'rate' and cfg.rate == 0 and not self.steps:
            raise common.ParamError('rate', '0 (all steps at once) needs a finite steps')
        if cfg.mode == 'rate' and cfg.rate == 0 and self.steps > MEASUREMENT_WINDOW:
            raise common.ParamError(
                'rate', f'0 (all steps at once) needs steps <= {MEASUREMENT_WINDOW}, not '
                f'{self.steps}: a sensor drops a measurement that far ahead of its own step '
                'as implausible; for a longer run use a rate > 0 or mode lockstep')
        self.seed = scenario.seed if cfg.seed < 0 else cfg.seed
        self.lockstep = cfg.mode == 'lockstep'
        self.hold_steps = set(_steps_list(cfg.hold_steps))
        self._held = None
        self.plant = Plant(scenario, np.random.default_rng(self.seed))
        self.k = 0
        qos = common.RELIABLE_ALL
        self._meas = [codec.MeasurementCodec(s.m, s.id, tagged=self.tagged)
                      for s in scenario.sensors]
        self._truth = codec.TruthCodec(scenario.n, [s.m for s in scenario.sensors])
        self._estimates = {s.id: codec.EstimateCodec(scenario.n, N, s.m, tagged=self.tagged)
                           for s in scenario.sensors}
        self.pubs_meas = [self.create_publisher(
            Float64MultiArray, common.sensor_topic(i, 'measurement'), qos)
            for i in range(1, N + 1)]
        self.pub_truth = self.create_publisher(Float64MultiArray, common.TRUTH_TOPIC, qos)
        self.flushed = (self.pub_truth, *self.pubs_meas)
        # A second plant on the domain publishes the same measurement topics.
        self.exclusive = [(common.sensor_topic(i, 'measurement'), False)
                          for i in range(1, N + 1)]
        self.ready = ReadyFlags(range(1, N + 1), monitor=cfg.wait_for_monitor)
        self.sub_ready = self.create_subscription(Float64MultiArray, common.READY_TOPIC,
                                                  self._on_ready, common.LATCHED_READER)
        self.collector = StepCollector(range(1, N + 1))
        self.subs_estimate = []
        if self.lockstep:
            self.subs_estimate = [self.create_subscription(
                Float64MultiArray, common.sensor_topic(i, 'estimate'),
                self._estimate_callback(i), qos, raw=True) for i in range(1, N + 1)]
        barrier = self.barrier
        # Counted only: each sensor's ready flag already names it (N graph queries per check
        # of the barrier would cost seconds at N = 100).
        for i, pub in enumerate(self.pubs_meas, start=1):
            barrier.expect(common.sensor_topic(i, 'measurement'), pub.get_subscription_count,
                           1 + cfg.extra_readers)
        truth_readers = int(cfg.wait_for_monitor) + cfg.extra_readers
        if truth_readers:
            barrier.expect(common.TRUTH_TOPIC, self.pub_truth.get_subscription_count,
                           truth_readers, self.absent_readers(
                               common.TRUTH_TOPIC, [common.MONITOR_ROLE][:cfg.wait_for_monitor]))
        for i, sub in enumerate(self.subs_estimate, start=1):
            barrier.expect(common.sensor_topic(i, 'estimate'), sub.get_publisher_count, 1)
        self._step_timer = None
        self._settle_timer = None
        self.grace = None
        self._next = None
        self._last_publish = None
        self._last_estimate = None
        self._neighbours = {i: scenario.in_neighbours(i) for i in range(1, N + 1)}
        self.get_logger().info(
            f'plant of {scenario.name}: N={N}, seed={self.seed}, '
            f'steps={self.steps or "unbounded"}, mode={cfg.mode}')
        self.wait_for_start(cfg.ready_timeout)

    # Start ----------------------------------------------------------------------------------

    def _on_ready(self, msg):
        flag = self.read_flag(msg)
        if flag is not None:
            self.ready.add('sensor' if flag.role == codec.ROLE_SENSOR else 'monitor',
                           flag.sender)
            if flag.started and not self.started:
                # Before this plant's first step a sensor has had a measurement: another
                # writer of the measurement topics runs this network. Its writers may not be
                # discovered yet (a loaded host), the sensor's latched flag is. At once, not
                # when the barrier opens: short of a dead sensor it never would, and giving
                # up would stop the whole network.
                self.refuse_start(
                    f'a network runs here already: sensor {flag.sender} has had a measurement '
                    f'of step {flag.started} (its ready flag) from another writer of the '
                    f'measurement topics (a second plant?) on this domain and namespace '
                    f'({self.get_namespace()})')

    def barrier_ready(self):
        """Every ready flag in and every own endpoint matched."""
        return self.ready.complete() and self.barrier.ready()

    def barrier_missing(self):
        """Return the ready flags and endpoints still missing."""
        return self.ready.missing() + self.barrier.missing()

    def on_start(self, now):
        """Publish step 1 (lockstep), start the step timer (rate) or publish every step."""
        if self.lockstep:
            deadline = common.round_deadline(self.cfg.round_deadline, self.scenario)
            if deadline > 0:
                self._round_deadline = deadline
                self.grace = deadline / 4
                self._settle_timer = self.create_timer(max(0.01, self.grace / 2),
                                                       self._check_settle)
            if self.cfg.step_timeout > 0 or self.cfg.estimate_deadline > 0:
                periods = [t / 4 for t in (self.cfg.step_timeout,
                                           self.cfg.estimate_deadline) if t > 0]
                self._step_timer = self.create_timer(min([1.0] + periods),
                                                     self._check_stall)
            self._publish_next()
        elif self.cfg.rate > 0:
            self._step_timer = self.create_timer(1.0 / self.cfg.rate, self._publish_next)
        else:
            while not self.done.done() and self._held is None:
                self._publish_next()

    # Steps ----------------------------------------------------------------------------------

    def _prepare(self):
        """Draw and serialize the next step ahead of time (off the lockstep critical path)."""
        x, ys = self.plant.step()
        k = self.plant.k
        if not (np.all(np.isfinite(x)) and all(np.all(np.isfinite(y)) for y in ys)):
            return k, None
        # Measurements first: they start the sensors; the truth only feeds the monitor.
        raws = [self.signed(pub, enc.encode_raw(k, y))
                for pub, enc, y in zip(self.pubs_meas, self._meas, ys)]
        return k, raws + [self._truth.encode_raw(k, x, ys)]

    def _publish_next(self):
        if self.steps and self.k >= self.steps:
            if not self.lockstep:
                self.stop(0)
            return
        if self._held is None and self.k + 1 in self.hold_steps:
            self._held = (self.k + 1, time.monotonic(), self.create_timer(0.02, self._check_hold))
            self.get_logger().info(f'holding before step {self.k + 1}')
            return
        if self._held is not None:
            return
        k, raws = self._next if self._next is not None else self._prepare()
        self._next = None
        self.k = k
        self._last_estimate = None
        if raws is None:
            # An unstable F (case5 has F = 2) overflows float64 after about 1000 steps.
            self.get_logger().error(f'step {k}: the simulated truth is no longer finite '
                                    '(unstable F); stopping')
            self.stop(1)
            return
        for pub, raw in zip(self.pubs_meas + [self.pub_truth], raws):
            self.send(pub, raw)
        self._last_publish = time.monotonic()
        if self.lockstep and not (self.steps and k >= self.steps):
            self._next = self._prepare()

    def _check_hold(self):
        k, since, timer = self._held
        path = os.path.join(self.cfg.hold_dir, f'resume_{k}')
        waited = time.monotonic() - since
        if not (os.path.exists(path) or waited > HOLD_TIMEOUT):
            return
        if waited > HOLD_TIMEOUT:
            self.get_logger().warning(f'hold before step {k}: no {path} after {waited:.0f} s')
        self.destroy_timer(timer)
        self._held = None
        self.hold_steps.discard(k)
        self.get_logger().info(f'resuming at step {k}')
        self._publish_next()
        if self._step_timer is None and not self.lockstep and self.cfg.rate == 0:
            while not self.done.done() and self._held is None:
                self._publish_next()

    def _estimate_callback(self, i):
        topic = self.resolve_topic_name(common.sensor_topic(i, 'estimate'))

        def callback(msg):
            if not self.authentic(topic, msg):
                return
            try:
                # Not the whole estimate: lockstep waits on this, and only the step and
                # who the sender went without matter here.
                step, _, went_without = self._estimates[i].decode_liveness(msg, i)
            except codec.CodecError as err:
                self.throttled('estimate', 'warning', str(err))
                return
            was_absent = i in self.collector.absent
            if was_absent:
                self.get_logger().info(f'sensor {i} reports again (step {step})')
            if step == self.k:
                self._last_estimate = time.monotonic()
            if self.collector.add(step, i, went_without) and step == self.k:
                self._step_complete()
        return callback

    def _check_settle(self):
        # The survivors' round deadlines have already shown who is dead: do not wait for
        # estimate_deadline as well.
        if self._last_publish is None or self.done.done() or self._held is not None:
            return
        now = time.monotonic()
        gone = self.collector.settle(self.k, now, self.grace)
        if gone:
            self.get_logger().warning(
                f'step {self.k}: sensor(s) {sorted(gone)} missing, and their neighbours went '
                'on without them; not waiting for them until they publish again')
            self._step_complete()
            return
        # Dead after its last round (its neighbours had every round of it): nothing in this
        # step shows it, so wait one round deadline after the last estimate, not
        # estimate_deadline.
        if self._last_estimate is not None and now - self._last_estimate > self._round_deadline:
            quiet = self.collector.finished_rounds(self.k, self._neighbours)
            if self.collector.mark_absent(quiet):
                self.get_logger().warning(
                    f'step {self.k}: no estimate from sensor(s) {sorted(quiet)} one round '
                    'deadline after its neighbours\' (which had all its rounds); not waiting '
                    'for them until they publish again')
                if self.collector.complete(self.k):
                    self._step_complete()

    def _step_complete(self):
        self.collector.forget_through(self.k)
        if self.steps and self.k >= self.steps:
            self.get_logger().info(f'done: {self.k} steps')
            self.stop(0)
        else:
            self._publish_next()

    def _check_stall(self):
        if self._last_publish is None or self.done.done() or self._held is not None:
            return
        waited = time.monotonic() - self._last_publish
        deadline = self.cfg.estimate_deadline
        if deadline > 0 and waited > deadline and not self.collector.complete(self.k):
            missing = [i for i in self.collector.missing(self.k)
                       if i not in self.collector.absent]
            if self.collector.mark_absent(missing):
                self.get_logger().warning(
                    f'step {self.k}: no estimate from sensor(s) {missing} within '
                    f'{deadline:g} s; not waiting for them until they publish again')
            if self.collector.complete(self.k):
                self._step_complete()
                return
        if self.cfg.step_timeout > 0 and waited > self.cfg.step_timeout:
            missing = self.collector.missing(self.k)
            self.abort(f'step {self.k}: no estimate from sensor(s) {missing} within '
                       f'{self.cfg.step_timeout:g} s')


def main(args=None):
    """Run the plant node (ros2 run cmdf_ros plant --ros-args -p scenario:=...)."""
    return common.run(PlantNode, 'plant', args)


if __name__ == '__main__':
    raise SystemExit(main())
