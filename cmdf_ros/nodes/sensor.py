"""
The CMDF sensor node: one sensor of the network.

On the measurement of step k it predicts, runs L consensus rounds exchanging (U, V) with its
in-neighbours, corrects, and publishes x_{k|k} and Sigma^f_{k|k}. The arithmetic is
core.cmdf.SensorFilter; the round buffering is protocol.consensus.ConsensusDriver; this node only
decodes, drives and publishes. Each round is mixed inside the subscription callback that
delivers its last missing pair, so no timer sits on the hot path.

Topics (relative, so ``-r __ns:=/x`` moves a whole network): subscribes s<i>/measurement (with
timing: the driver's ``input.topic`` instead, see nodes.timed) and s<j>/consensus of every
in-neighbour j; publishes s<i>/consensus, s<i>/estimate (and s<i>/odometry with timing and
``output``) and the latched ready flag on ``ready`` once every expected endpoint is matched.
"""

import os
import signal
import sys
import time

import numpy as np
from std_msgs.msg import Float64MultiArray

from . import common
from .rejoin import RejoinMixin
from .sensor_params import SensorParams
from .. import codec
from ..core.cmdf import SensorFilter
from ..core.indices import phi_f_of
from ..protocol.consensus import ConsensusDriver
from ..protocol.consensus import MEASUREMENT_WINDOW
from ..protocol.deadline import AutoDeadline
from ..protocol.health import covariance_watch

KILL_NOTE = 'fault injection: SIGKILL'
"""Start of the stderr line a sensor writes just before kill_at kills it (cmdf-launch reads it)."""


def _estimate_readers(count, timing):
    """Return the estimate readers to wait for: `count`, or the mode's default for -1."""
    if count >= 0:
        return count
    return 2 if timing is None else 1


def _kill_at(text, L):
    """Parse the kill_at parameter 'K:R' into (K, R), or None when empty."""
    if not text.strip():
        return None
    step, sep, rnd = text.partition(':')
    try:
        out = (int(step), int(rnd))
    except ValueError:
        out = None
    if not sep or out is None or out[0] < 1 or out[1] < 0:
        raise common.ParamError('kill_at', f"expected 'STEP:ROUND' such as '10:1', got "
                                f'{text!r}')
    if out[1] >= L:
        raise common.ParamError('kill_at', f'round {out[1]} is not in 0..{L - 1} (L = {L})')
    return out


class SensorNode(RejoinMixin, common.CmdfNode):
    """One CMDF sensor."""

    bus = None
    """A protocol.localbus.LocalBus for the neighbours in this process (sensor_group)."""

    def __init__(self):
        """Declare parameters, load the scenario, create endpoints and the start barrier."""
        super().__init__('sensor', SensorParams)
        cfg, scenario = self.cfg, self.scenario
        if cfg.sensor_id > scenario.N:
            raise common.ParamError('sensor_id', f'must be in 1..{scenario.N} for '
                                    f'{cfg.scenario}, got {cfg.sensor_id}')
        self.sensor_id = i = cfg.sensor_id
        self.L = common.resolve_L(cfg.consensus_rounds, scenario)
        self.steps = common.resolve_steps(cfg.steps, scenario)
        self.filter = SensorFilter(scenario, i, self.L)
        self._kill_at = _kill_at(cfg.kill_at, self.L)
        self.neighbours = self.filter.neighbours
        tagged = self.tagged
        self._consensus = codec.ConsensusCodec(scenario.n, scenario.N, tagged=tagged)
        self._measurement = codec.MeasurementCodec(scenario.sensors[i - 1].m, i, tagged=tagged)
        self._estimate = codec.EstimateCodec(scenario.n, scenario.N, scenario.sensors[i - 1].m,
                                             tagged=tagged)
        self._neighbour_estimate = {j: codec.EstimateCodec(scenario.n, scenario.N,
                                                           scenario.sensors[j - 1].m,
                                                           tagged=tagged)
                                    for j in self.neighbours}
        self.timing = scenario.timing
        self.last_step = self.steps     # in timing mode: counted from the network's start
        # hold: no step starts before the start barrier (a restarted sensor gets measurements
        # at once, but its estimates must reach plant and monitor); rejoin: see the driver.
        self.driver = ConsensusDriver(self.filter, self.L, self._send_round,
                                      self._send_estimate, deadline=self._deadline(),
                                      rejoin=True, hold=True, catch_up=cfg.catch_up,
                                      on_catch_up=self._on_catch_up)
        self._watch = covariance_watch(scenario, phi_f_of(scenario, i, self.L), 'P')
        self._last_good = (self.filter.x.copy(), self.filter.P.copy())
        qos = common.RELIABLE_ALL
        self.pub_round = self.create_publisher(
            Float64MultiArray, common.sensor_topic(i, 'consensus'), qos)
        self.pub_estimate = self.create_publisher(
            Float64MultiArray, common.sensor_topic(i, 'estimate'), qos)
        self.flushed = (self.pub_round, self.pub_estimate)
        # A second sensor with this id, a second plant, a stranger on a neighbour's topic.
        self.exclusive = [(common.sensor_topic(j, 'consensus'), True)
                          for j in (i,) + tuple(self.neighbours)]
        self.exclusive.append((common.sensor_topic(i, 'estimate'), True))
        if scenario.timing is None:
            self.exclusive.append((common.sensor_topic(i, 'measurement'), False))
        self._stamps = {}               # step -> header stamp of the measurement it used
        self.pub_odometry = None
        if self.timing is None:
            self.pub_ready = self.create_publisher(Float64MultiArray, common.READY_TOPIC,
                                                   common.LATCHED)
            # The first measured step, once known; the flag says it (`started`), so that a
            # second plant refuses a running network at once (nodes.plant, _on_ready).
            self._first_step = None
            self._flag_out = False
            # raw=True: the codec checks and cuts the serialized bytes itself, several times
            # cheaper than rclpy building a message object with its dims for each sample.
            self.sub_measurement = self.create_subscription(
                Float64MultiArray, common.sensor_topic(i, 'measurement'), self._on_measurement,
                qos, raw=True)
            self.barrier.expect(common.sensor_topic(i, 'measurement'),
                                self.sub_measurement.get_publisher_count, 1)
        else:
            self._timed_setup(scenario, i)
        # Consensus traffic is only needed when there are rounds to run. It reads its
        # in-neighbours' rounds and is read by its out-neighbours (the same in an undirected
        # graph); those in this process (sensor_group) use the local bus, not DDS.
        here = self.bus.ids if self.bus is not None else ()
        ins = self.neighbours if self.L > 0 else ()
        outs = scenario.out_neighbours(i) if self.L > 0 else ()
        self._local = tuple(k for k in outs if k in here)
        ins = tuple(j for j in ins if j not in here)
        outs = tuple(k for k in outs if k not in here)
        if self.bus is not None:
            self.bus.join(i, self.driver.on_round)
        self.subs_round = [
            self.create_subscription(Float64MultiArray, common.sensor_topic(j, 'consensus'),
                                     self._round_callback(j), qos, raw=True) for j in ins]
        barrier = self.barrier
        readers = _estimate_readers(cfg.estimate_subscribers, self.timing)
        barrier.expect(common.sensor_topic(i, 'estimate'),
                       self.pub_estimate.get_subscription_count, readers + cfg.extra_readers,
                       self.absent_readers(common.sensor_topic(i, 'estimate'),
                                           common.estimate_roles(i, readers, self.timing)))
        if self.L > 0:
            barrier.expect(common.sensor_topic(i, 'consensus') + ' readers',
                           self.pub_round.get_subscription_count, len(outs) + cfg.extra_readers,
                           self.absent_readers(common.sensor_topic(i, 'consensus'),
                                               [common.sensor_role(k) for k in outs]))
        for j, sub in zip(ins, self.subs_round):
            barrier.expect(common.sensor_topic(j, 'consensus'), sub.get_publisher_count, 1)
        # A restarted sensor starts from an in-neighbour's posterior (docs/NETWORK.md, Rejoin):
        # it subscribes to their estimates once its first measurement shows it is one.
        self.subs_neighbour_estimate = []
        self._rejoin_timer = None
        self.wait_for_start(cfg.ready_timeout)
        self._faults_logged = {}
        self.get_logger().info(
            f'sensor {i} of {scenario.name}: N={scenario.N}, n={scenario.n}, L={self.L}, '
            f'in-neighbours {list(self.neighbours)}, steps={self.steps or "unbounded"}')

    def _deadline(self):
        """Return the round deadline: fixed, or (auto) from its floor following the rounds."""
        seconds = common.round_deadline(self.cfg.round_deadline, self.scenario)
        if self.cfg.round_deadline < 0:
            return AutoDeadline(seconds, cap=max(common.AUTO_DEADLINE_CAP, seconds))
        return seconds

    # Start ----------------------------------------------------------------------------------

    def _timed_setup(self, scenario, i):
        """Time-triggered steps: the driver's topic, the start flags, the odometry output."""
        from nav_msgs.msg import Odometry

        from .timed import StartFlags
        from .timed import TimedInput

        inp = scenario.sensors[i - 1].input
        if inp is None:
            raise common.ParamError('scenario', f'sensors[{i}].input: required when the '
                                    'scenario has timing (the driver topic of this sensor)')
        self.timed = TimedInput(self, inp, self.timing, self.cfg.transport_delay,
                                self.driver.counters, self._on_timed_step,
                                reliable=self.cfg.input_reliable)
        # Wait for the monitor's flag too when it is expected: estimates sent before it
        # listens would be lost (its reader may match later than the neighbours' do).
        monitor = _estimate_readers(self.cfg.estimate_subscribers, self.timing) > 0
        if self.cfg.wait_for_input:
            self.barrier.expect(f'{inp.topic} (the driver)', self.timed.sub.get_publisher_count,
                                1)
        self.start_flags = StartFlags(self, self.timing, scenario.N, i, self._on_decided,
                                      monitor=monitor, on_ready=self._on_ready)
        if scenario.output is not None:
            self.pub_odometry = self.create_publisher(
                Odometry, common.sensor_topic(i, 'odometry'), common.RELIABLE_ALL)

    def on_start(self, now):
        """Say ready; in plant mode start the queued steps now, else once the start is agreed."""
        if self.timing is not None:
            self.start_flags.ready()
            return
        self._say_ready()
        self._begin_steps()

    def _say_ready(self):
        self.pub_ready.publish(codec.encode_ready(codec.ROLE_SENSOR, self.sensor_id,
                                                  started=self._first_step or 0,
                                                  fingerprint=self.fingerprint))
        self._flag_out = True

    def _on_ready(self, step):
        # Neighbours that decide first may send round 0 of the first step before this one
        # has decided: the driver must buffer from the earliest step the network can start.
        self.driver.expect_from = step

    def _on_decided(self, start):
        self.get_logger().info(f'{start.kind} at step {start.first} (the network started at '
                               f'step {start.network})')
        if start.kind == 'start':
            self.driver.start_at(start.first)
        else:
            # Joining a running network: its first timed step rejoins (docs/NETWORK.md). The
            # readers of the neighbours' estimates now, so that they match in the steps
            # before it (the rejoin timeout starts with that step).
            self._listen_to_neighbours()
        if self.steps:
            self.last_step = start.network + self.steps - 1
        self._begin_steps()
        self.timed.begin(start.first)

    def _on_timed_step(self, k, y, stamp):
        if self.last_step and k > self.last_step:
            self.timed.stop()
            return
        if y is None:
            self.driver.counters.inc('empty')
        self._stamps[k] = stamp
        self.driver.on_measurement(k, y)
        self._after_measurement()

    def _begin_steps(self):
        self.driver.release()
        self._after_measurement()
        deadline = common.round_deadline(self.cfg.round_deadline, self.scenario)
        if deadline > 0:
            # A tenth of the deadline: late by at most that (the monitor's grace for its
            # evidence, round_deadline / 4, must cover it); cheap next to a round.
            period = max(0.01, deadline / 10)
            self.wall_timer(period, self.driver.check_deadline)

    # Hot path -------------------------------------------------------------------------------

    def _on_measurement(self, msg):
        if not self.authentic(self.sub_measurement.topic_name, msg):
            self.driver.counters.inc('forged')
            return
        try:
            meas = self._measurement.decode(msg)
        except codec.CodecError as err:
            self._malformed(err)
            return
        driver = self.driver
        # Implausible steps (beyond the last one, or far beyond the step running) would make
        # every real measurement after them stale: drop them (bad input, not a lost step).
        if (self.steps and meas.step > self.steps) or (
                (driver.busy or driver.finished)
                and meas.step > driver.collecting[0] + MEASUREMENT_WINDOW):
            driver.counters.inc('foreign')
            self.throttled('implausible', 'warning',
                           f'measurement of step {meas.step} dropped: implausible (running '
                           f'step {driver.collecting[0]})')
            return
        driver.on_measurement(meas.step, meas.y)
        if self._first_step is None:
            self._first_step = meas.step
            if self._flag_out:          # else on_start says it, with this step
                self._say_ready()
        self._after_measurement()

    def _round_callback(self, j):
        decode = self._consensus.decode
        on_round = self.driver.on_round
        topic = self.resolve_topic_name(common.sensor_topic(j, 'consensus'))
        verify = None if self.signer is None else self.signer.verify

        def callback(msg):
            if verify is not None and not verify(topic, msg):
                self.authentic(topic, msg)      # logs it
                self.driver.counters.inc('forged')
                return
            try:
                m = decode(msg, j)
            except codec.CodecError as err:
                self._malformed(err)
                return
            on_round(m.step, m.rnd, m.sender, (m.U, m.V, m.c, m.flat))
        return callback

    def _send_round(self, step, rnd, terms):
        if self._local:
            self.bus.post(self.sensor_id, self._local, step, rnd, terms,
                          self.executor.create_task)
        if self.bus is None or self.pub_round.get_subscription_count():
            # The fusion coefficients c travel with the information pair (U, V).
            self.send(self.pub_round, self.signed(
                self.pub_round, self._consensus.encode_raw(step, rnd, self.sensor_id, *terms)))
        if self._kill_at == (step, rnd):
            # Acknowledged first, so the neighbours have this round and miss the next one:
            # a death in the middle of a step, at a known place.
            common.flush(self.pub_round)
            sys.stderr.write(f'{KILL_NOTE} after round {rnd} of step {step} at '
                             f'{time.time():.6f}\n')
            sys.stderr.flush()
            os.kill(os.getpid(), signal.SIGKILL)

    def _send_estimate(self, step, x, P, counters):
        driver = self.driver
        health, problems = self._watch.check(P)
        if not np.all(np.isfinite(x)):
            health |= 1
            problems = problems or 'x: contains NaN or Inf'
        if health & 1:
            # Never publish NaN: report the last finite posterior, flagged, and go on from it.
            x, P = self._last_good
            self.filter.reset(x, P, step)
        else:
            self._last_good = (np.array(x), np.array(P))
        if health:
            self.throttled('health', 'error',
                           f'step {step}: {problems or codec.health_text(health)}')
        rejoin = driver.rejoined if (driver.rejoined is not None
                                     and step == driver.rejoined[1] + 1) else (0, 0)
        y, nu, S = driver.used
        self.send(self.pub_estimate, self.signed(self.pub_estimate, self._estimate.encode_raw(
            step, self.sensor_id, time.time(), x, P, counters, driver.coefficients, rejoin,
            health, driver.missed, y=y, y_stamp=self._stamps.pop(step, None), innovation=nu,
            innovation_cov=S)))
        if self.pub_odometry is not None:
            self.send(self.pub_odometry, codec.odometry(self.timing.end_stamp(step), x, P,
                                                        self.scenario.output))
        faults = self.driver.counters.faults()
        if faults != self._faults_logged:
            # Dropped input (stale, duplicate, foreign, malformed ...): logged, throttled.
            self._faults_logged = faults
            self.throttled('faults', 'warning', f'step {step}: dropped input so far {faults}')
        if self.last_step and step >= self.last_step:
            faults = self.driver.counters.faults()
            self.get_logger().info(f'done after step {step}'
                                   + (f'; faults {faults}' if faults else ''))
            self.stop(0)

    def _malformed(self, err):
        self.driver.counters.inc('malformed')
        self.throttled('malformed', 'warning', str(err))


def main(args=None):
    """Run a sensor node (ros2 run cmdf_ros sensor --ros-args -p scenario:=... -p ...)."""
    return common.run(SensorNode, 'sensor', args)


if __name__ == '__main__':
    raise SystemExit(main())
