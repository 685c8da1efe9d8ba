"""
The monitor node: the three performance indices of every sensor, live, and its health.

Per step k it joins the truth and every sensor's estimate, advances Sigma, Sigma^f and Sigma^t
of all sensors with core.indices.index_step, checks each reported Sigma^f against the analytic
one (a relative mismatch beyond ``sigma_f_rtol`` is a consensus fault), keeps each sensor's
error statistics (MSE, NEES, empirical error covariance), publishes the indices on
``monitor/indices`` (when someone subscribes) and, every ``diagnostics_period`` seconds and at
the end, one diagnostic_msgs/DiagnosticStatus per sensor on /diagnostics
(protocol.monitoring.verdict: OK; WARN when overconfident, Sigma^t not <= Sigma^f, or
degraded; ERROR when silent or inconsistent; STALE before the first step).
The steady states and trace bounds of core.steady are published once on the latched
``monitor/steady``. With ``record`` set it writes one JSON line per step (see docs/NETWORK.md).
"""

from dataclasses import dataclass
import json
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import numpy as np
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray

from . import common
from .common import param
from .. import codec
from ..codec import COUNTER_NAMES
from ..protocol.monitoring import CovarianceWatch
from ..protocol.startup import EndpointBarrier
from ..protocol.monitoring import ErrorStats
from ..codec import FAULT_COUNTERS
from ..codec import health_text
from ..protocol.monitoring import RateMeter
from ..protocol.joins import StepAssembler
from ..protocol.monitoring import verdict
from ..core import indices
from ..core.errors import NotStabilisableError
from ..core.scenario import load_scenario
from ..core.steady import steady_state
from ..core.steady import unobservable_modes

_LEVEL_BYTES = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)


@dataclass(frozen=True)
class MonitorParams:
    """The monitor's parameters, read once at start."""

    scenario: str = param('', 'Scenario YAML file.', common.required_path)
    consensus_rounds: int = param(-1, 'Consensus rounds L of the sensors; -1 = the scenario '
                                  'value.', common.at_least(-1))
    steps: int = param(-1, 'Exit after this step; -1 = the scenario value, 0 = never.',
                       common.at_least(-1))
    record: str = param('', 'JSON Lines file to write, one line per step; empty = none.')
    sigma_f_rtol: float = param(
        1e-6, 'Relative Frobenius mismatch between reported and analytic Sigma^f above which '
              'a sensor is inconsistent.', common.at_least(0.0))
    silence_timeout: float = param(
        5.0, 'Seconds a step may wait for a sensor before the sensor counts as silent.',
        common.at_least(0.0))
    round_deadline: float = param(
        5.0, "The sensors' round deadline (the same parameter, so one params file sets both): "
             'a step that misses only sensors its neighbours went without is handed out '
             'round_deadline / 4 after that is known, the dead sensor ERROR.',
        common.at_least(0.0))
    fault_hold: float = param(
        10.0, 'Seconds a sensor stays WARN (degraded) after its fault counters last moved; '
              '0 = for the rest of the run.', common.at_least(0.0))
    diagnostics_period: float = param(1.0, 'Seconds between two /diagnostics messages.',
                                      common.at_least(0.01))
    indices_subscribers: int = param(
        0, 'Subscribers monitor/indices must have matched before the monitor reports ready '
           '(lets a test or recorder see step 1).', common.at_least(0))
    ready_timeout: float = param(60.0, 'Seconds to wait for the start barrier; 0 = forever.',
                                 common.at_least(0.0))


def _plain(value):
    """Return a JSON-safe copy of a float (NaN and Inf become None)."""
    value = float(value)
    return value if math.isfinite(value) else None


class MonitorNode(Node):
    """The live performance monitor."""

    def __init__(self):
        """Declare parameters, load the scenario, publish the steady states, wait for data."""
        super().__init__('monitor', start_parameter_services=False)
        self.done = Future()
        self.exit_code = 0
        cfg = common.declare_params(self, MonitorParams)
        scenario = load_scenario(cfg.scenario)
        self.cfg = cfg
        self.L = common.resolve_L(cfg.consensus_rounds, scenario)
        self.scenario = scenario.with_L(self.L)
        self.steps = common.resolve_steps(cfg.steps, scenario)
        N, n = self.N, self.n = scenario.N, scenario.n
        self.ids = tuple(range(1, N + 1))
        self.terms = indices.phi_terms(self.scenario)
        tr0 = float(np.trace(scenario.P0))
        # Numerical health of the analytic Sigma^f of every sensor (and of what it reports).
        self.watches = [CovarianceWatch(tr0, unobservable_modes(scenario.F,
                                                                self.terms.phi_f[a]),
                                        name='Sigma^f') for a in range(N)]
        self.health = dict.fromkeys(range(1, N + 1), '')
        self._late = {}                                 # id -> {step: stale estimate}
        self._caught = {}                               # this step's catch-ups, for the record
        self._history = {}                              # step -> state (the last 256)
        start = np.broadcast_to(scenario.P0, (N, n, n))
        self.state = {'sigma': start.copy(), 'sigma_f': start.copy(), 'sigma_t': start.copy()}
        self._history[0] = self.state
        # The sensors' round deadlines settle a step missing a dead sensor (its neighbours
        # went on without it), long before the monitor's own silence_timeout would.
        self.assembler = StepAssembler(self.ids, left_out=codec.Estimate.went_without)
        self._levels = dict.fromkeys(self.ids, -1)      # as last published on /diagnostics
        self._last = dict.fromkeys(self.ids, 0)         # last step whose indices it has
        self._fault_moved = dict.fromkeys(self.ids, 0.0)   # when its fault counters moved
        self.stats = ErrorStats(N, n)
        self.rates = {i: RateMeter() for i in self.ids}
        self.latest = {i: {} for i in self.ids}     # what /diagnostics reports per sensor
        self.silent = dict.fromkeys(self.ids, '')      # '' or why it counts as silent
        self.late = dict.fromkeys(self.ids, 0)
        self.last_seen = dict.fromkeys(self.ids, time.monotonic())
        self.k = 0
        self._truth = codec.TruthCodec(n, [s.m for s in scenario.sensors])
        self._estimate = codec.EstimateCodec(n, N)
        self._indices = codec.IndicesCodec(n, N)
        qos = common.RELIABLE_ALL
        self.pub_indices = self.create_publisher(Float64MultiArray, common.INDICES_TOPIC, qos)
        self.pub_steady = self.create_publisher(Float64MultiArray, common.STEADY_TOPIC,
                                                common.LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, common.DIAGNOSTICS_TOPIC,
                                              common.DIAGNOSTICS_QOS)
        self.pub_ready = self.create_publisher(Float64MultiArray, common.READY_TOPIC,
                                               common.LATCHED)
        # raw=True: the codec cuts the serialized bytes (no per-sample message objects).
        self.sub_truth = self.create_subscription(Float64MultiArray, common.TRUTH_TOPIC,
                                                  self._on_truth, qos, raw=True)
        self.subs_estimate = [self.create_subscription(
            Float64MultiArray, common.sensor_topic(i, 'estimate'), self._estimate_callback(i),
            qos, raw=True) for i in self.ids]
        self._record = None
        if cfg.record:
            try:
                self._record = open(cfg.record, 'w', encoding='utf-8')
            except OSError as err:
                raise common.ParamError('record', f'cannot write {cfg.record}: '
                                        f'{err.strerror or err}') from None
        self._publish_steady()
        barrier = EndpointBarrier()
        barrier.expect(common.TRUTH_TOPIC, self.sub_truth.get_publisher_count, 1)
        for i, sub in zip(self.ids, self.subs_estimate):
            barrier.expect(common.sensor_topic(i, 'estimate'), sub.get_publisher_count, 1)
        barrier.expect(common.INDICES_TOPIC + ' readers', self.pub_indices.get_subscription_count,
                       cfg.indices_subscribers)
        self._barrier = barrier
        self._wait = common.start_wait(cfg.ready_timeout)
        self._barrier_timer = self.create_timer(common.BARRIER_PERIOD, self._check_barrier)
        self._diag_timer = self.create_timer(cfg.diagnostics_period, self._on_diag_timer)
        # A step settled on the neighbours' evidence goes out when its grace has passed, even
        # if no further message comes to trigger it.
        self.grace = cfg.round_deadline / 4
        self._settle_timer = self.create_timer(max(0.01, self.grace / 2), self._on_settle_timer)
        self.get_logger().info(f'monitor of {scenario.name}: N={N}, n={n}, L={self.L}, '
                               f'steps={self.steps or "unbounded"}')

    def _publish_steady(self):
        try:
            result = steady_state(self.scenario)
        except NotStabilisableError as err:
            self.get_logger().warning(f'no steady state: {err}')
            result = None
        self.pub_steady.publish(codec.SteadyCodec(self.N, self.n).encode(result))

    def _check_barrier(self):
        now = time.monotonic()
        if self._barrier.ready():
            self.destroy_timer(self._barrier_timer)
            self._barrier_timer = None
            self.pub_ready.publish(codec.encode_ready(codec.ROLE_MONITOR, 0))
            self.last_seen = dict.fromkeys(self.ids, now)
            self.get_logger().info(f'ready after {now - self._wait.began:.2f} s')
        elif self._wait.overdue(now):
            self.get_logger().error('start barrier timed out; unmatched: '
                                    + ', '.join(self._barrier.missing()))
            self._stop(1)
        elif self._wait.report_due(now):
            self.get_logger().info('waiting for ' + ', '.join(self._barrier.missing()))

    # Input ----------------------------------------------------------------------------------

    def _on_truth(self, msg):
        try:
            truth = self._truth.decode(msg)
        except codec.CodecError as err:
            self.get_logger().warning(str(err), throttle_duration_sec=5.0)
            return
        now = time.monotonic()
        if self.assembler.add_truth(truth.step, truth, now) == 'ok':
            self._process(now)

    def _estimate_callback(self, i):
        def callback(msg):
            try:
                est = self._estimate.decode(msg, i)
            except codec.CodecError as err:
                self.get_logger().warning(str(err), throttle_duration_sec=5.0)
                return
            now = time.monotonic()
            self.rates[i].tick(now)
            self.last_seen[i] = now
            self.silent[i] = ''
            faults = _faults(est.counters)
            if faults != _faults(self.latest[i].get('counters', {})):
                self._fault_moved[i] = now
            self.latest[i]['counters'] = est.counters
            status = self.assembler.add_estimate(est.step, i, est, now)
            if status == 'stale':
                self.late[i] += 1
                if i in self.assembler.absent and len(self._late.get(i, ())) < 256:
                    # A sensor coming back (e.g. rejoining) after its steps were handed out:
                    # its rows are needed to carry its indices to the next step it makes.
                    self._late.setdefault(i, {})[est.step] = est
            elif status == 'ok':
                self._process(now)
        return callback

    def _on_diag_timer(self):
        if self._barrier_timer is None:
            now = time.monotonic()
            self._process(now, timeout=self.cfg.silence_timeout)
            # The truth of a step is in but no sensor at all has reported for a while: the
            # step-based test cannot see that (no estimate starts its clock): all silent.
            waiting = self.assembler.has_truth(self.assembler.next_step)
            if waiting and now - max(self.last_seen.values()) > self.cfg.silence_timeout:
                self.silent = dict.fromkeys(self.ids, 'no sensor has reported for '
                                            f'{self.cfg.silence_timeout:g} s')
        if not self.done.done():
            self._publish_diagnostics()

    def _on_settle_timer(self):
        if self._barrier_timer is None and self.assembler.settling():
            self._process(time.monotonic())

    # One step -------------------------------------------------------------------------------

    def _process(self, now, timeout=None):
        # Always with the silence timeout: a step that lacks a dead sensor's estimate is handed
        # out when it is overdue, and the dead sensor is not waited for after that.
        timeout = self.cfg.silence_timeout if self.cfg.silence_timeout > 0 else timeout
        for k, truth, ests in self.assembler.pop_ready(now, timeout, self.grace):
            self._step(k, truth, ests, now)
            if self.steps and k >= self.steps:
                self._finish()
                return

    def _terms(self, ests):
        """Return the Phi terms of the fusion coefficients the sensors report for this step."""
        WL = self.terms.WL
        C = WL.copy()
        for i, est in ests.items():
            row = est.coefficients
            if row is not None and row.any():       # all zeros: not known, assume W^L
                C[i - 1] = row
        # In normal operation C is W^L to rounding: the cached terms (exactly index_recursion).
        if np.abs(C - WL).max() <= 1e-12:
            return self.terms
        return indices.phi_terms_from_coefficients(self.scenario, C, self.L)

    def _rejoins(self, k, ests):
        """Start the indices of a rejoined sensor from those of the sensor it copied."""
        for i, est in ests.items():
            source, since = est.rejoin
            if not since:
                continue
            a = i - 1
            for key in ('sigma', 'sigma_f', 'sigma_t'):
                mat = self.state[key].copy()
                mat[a] = mat[source - 1] if source else self.scenario.P0
                self.state[key] = mat
            self.get_logger().info(
                f'step {k}: sensor {i} rejoined from '
                + (f"sensor {source}'s estimate of step {since}" if source else
                   f'x0, P0 at step {since} (indices assume P0: not exact)'))

    def _catch_up(self, k, i):
        """
        Carry sensor i's indices over steps it reported too late for.

        After a rejoin: from its rejoin source's indices at the rejoin step s, through k - 1,
        with the coefficient rows of its late estimates (W^L where one is missing; exact when
        every late estimate came). Otherwise (a sensor that was slow, not dead, when the step
        was settled without it): from its own indices at the last step the monitor has, when
        a late estimate came for every step in between (else it stays frozen, and says so).
        """
        late = self._late.pop(i, {})
        self._caught[i] = late
        starts = [(t, e.rejoin) for t, e in late.items() if e.rejoin[1] and t < k]
        a = i - 1
        if starts:
            t0, (source, since) = max(starts)
        else:
            t0, source, since = None, None, self._last[i]
            if not all(t in late for t in range(since + 1, k)):
                self.get_logger().warning(
                    f'step {k}: sensor {i} is back after steps {since + 1}..{k - 1} without '
                    'an estimate of each: its indices stay those of step '
                    f'{since}', throttle_duration_sec=5.0)
                return
        base = self._history.get(since)
        if base is None:
            return
        cur = {key: base[key].copy() for key in base}
        if source is not None:
            for key in cur:
                cur[key][a] = cur[key][source - 1] if source else self.scenario.P0
        for t in range(since + 1, k):
            C = self.terms.WL.copy()
            if t in late and late[t].coefficients.any():
                C[a] = late[t].coefficients
            res = indices.index_step(self.scenario,
                                     indices.phi_terms_from_coefficients(self.scenario, C),
                                     cur['sigma'], cur['sigma_f'], cur['sigma_t'])
            for key in cur:
                cur[key][a] = res[key][a]
        for key in cur:
            mat = self.state[key].copy()
            mat[a] = cur[key][a]
            self.state[key] = mat
        self._last[i] = k - 1
        if source is None:
            self.get_logger().info(f'step {k}: sensor {i} late for steps {since + 1}..{k - 1}; '
                                   'indices carried over them')
            return
        self.get_logger().info(f'step {k}: sensor {i} rejoined at step {t0} from '
                               + (f'sensor {source}' if source else 'x0, P0')
                               + f'; indices carried over steps {since + 1}..{k - 1}')

    def _step(self, k, truth, ests, now):
        self._caught = {}
        for i in ests:
            if i in self._late:
                self._catch_up(k, i)
        # Only needed to say why a sensor is missing; nobody is, in normal operation.
        dropped_by = self.assembler.went_without(ests) if len(ests) < self.N else set()
        self._rejoins(k, ests)
        old = self.state
        res = indices.index_step(self.scenario, self._terms(ests), old['sigma'],
                                 old['sigma_f'], old['sigma_t'])
        sigma, sigma_f, sigma_t = res['sigma'], res['sigma_f'], res['sigma_t']
        # A sensor that did not report this step keeps its indices of the last step it did.
        frozen = [i - 1 for i in self.ids if i not in ests]
        if frozen:
            sigma, sigma_f, sigma_t = sigma.copy(), sigma_f.copy(), sigma_t.copy()
            sigma[frozen] = old['sigma'][frozen]
            sigma_f[frozen] = old['sigma_f'][frozen]
            sigma_t[frozen] = old['sigma_t'][frozen]
        # Numerical health: a non-finite index is frozen too (never NaN in the record).
        for a in range(self.N):
            if a in frozen:
                continue
            bits, text = self.watches[a].check(sigma_f[a])
            est = ests.get(a + 1)
            if est is not None and est.health:
                text = '; '.join(t for t in (text, f'the sensor reports P '
                                             f'{health_text(est.health)}') if t)
            self.health[a + 1] = text
            if not (np.isfinite(sigma[a]).all() and np.isfinite(sigma_t[a]).all()
                    and np.isfinite(sigma_f[a]).all()):
                sigma[a], sigma_f[a], sigma_t[a] = (old['sigma'][a], old['sigma_f'][a],
                                                    old['sigma_t'][a])
                self.health[a + 1] = text or 'an index is not finite (frozen)'
        self.state = {'sigma': sigma, 'sigma_f': sigma_f, 'sigma_t': sigma_t}
        self._history[k] = self.state
        self._history.pop(k - 256, None)
        self.k = k
        overconfident = ~np.isin(indices.loewner(sigma_t, sigma_f), ('<=', '='))
        # Every sensor at once: one numpy call per quantity, not one per sensor.
        present = [i for i in self.ids if i in ests]
        rel_err = np.full(self.N, np.nan)
        sq = np.full(self.N, np.nan)
        if present:
            idx = np.array(present) - 1
            reported = np.stack([ests[i].sigma_f for i in present])
            analytic = sigma_f[idx]
            rel_err[idx] = np.sqrt(((reported - analytic) ** 2).sum(axis=(1, 2))
                                   / (analytic ** 2).sum(axis=(1, 2)))
            if truth is not None:
                xs = np.stack([ests[i].x for i in present])
                sq[idx] = self.stats.add(idx, truth.x - xs, reported, sigma_t[idx])
        mse, nees, nees_t = self.stats.mse, self.stats.nees, self.stats.nees_t
        # Nobody listening (the usual case of a recorded run): skip N serializations.
        publish = self.pub_indices.get_subscription_count() > 0
        record = None
        if self._record is not None:
            record = {'k': k, 'stamp': time.time(),
                      'truth': None if truth is None else truth.x.tolist(),
                      'measurements': {} if truth is None else
                      {str(i): y.tolist() for i, y in zip(self.ids, truth.ys)},
                      'estimates': {}, 'indices': {}, 'stats': {}}
            if k == 1:
                record['run'] = {'scenario': self.cfg.scenario, 'name': self.scenario.name,
                                 'N': self.N, 'n': self.n, 'L': self.L, 'steps': self.steps}
        worse = False
        for i in self.ids:
            a = i - 1
            est = ests.get(i)
            latest = self.latest[i]
            latest.update(step=k, sigma=sigma[a], sigma_f=sigma_f[a], sigma_t=sigma_t[a],
                          overconfident=bool(overconfident[a]))
            if est is None:
                if not self.silent[i]:
                    self.silent[i] = (f'no estimate of step {k}; its neighbours went on '
                                      'without it (round deadline)' if i in dropped_by else
                                      f'no estimate of step {k} within the timeout')
            else:
                self._last[i] = k
                latest['sigma_f_rel_err'] = float(rel_err[a])
                latest['max_sigma_f_rel_err'] = max(float(rel_err[a]),
                                                    latest.get('max_sigma_f_rel_err', 0.0))
            level, _ = verdict(self.silent[i], latest.get('sigma_f_rel_err'),
                               self.cfg.sigma_f_rtol, latest['overconfident'],
                               self._recent_faults(i, now), health=self.health[i])
            worse = worse or level > self._levels[i]
            stats = {'sigma_f_rel_err': rel_err[a], 'sq_err': sq[a], 'mse': mse[a],
                     'nees': nees[a], 'nees_t': nees_t[a], 'level': level}
            if publish:
                self.pub_indices.publish(self._indices.encode_raw(
                    k, i, sigma[a], sigma_f[a], sigma_t[a], stats))
            if record is not None:
                key = str(i)
                if est is not None:
                    record['estimates'][key] = {'x': est.x.tolist(),
                                                'sigma_f': est.sigma_f.tolist(),
                                                'stamp': est.stamp, 'counters': est.counters,
                                                'coefficients': est.coefficients.tolist(),
                                                'rejoin': list(est.rejoin),
                                                'health': est.health,
                                                'missed': est.missed.tolist()}
                record['indices'][key] = {'sigma': sigma[a].tolist(),
                                          'sigma_f': sigma_f[a].tolist(),
                                          'sigma_t': sigma_t[a].tolist()}
                record['stats'][key] = {name: _plain(v) for name, v in stats.items()}
                if self.health[i]:
                    record.setdefault('health', {})[key] = self.health[i]
        if record is not None:
            for i, late in self._caught.items():
                record.setdefault('late_estimates', {})[str(i)] = [
                    {'k': t, 'x': e.x.tolist(), 'sigma_f': e.sigma_f.tolist(),
                     'coefficients': e.coefficients.tolist(), 'rejoin': list(e.rejoin)}
                    for t, e in sorted(late.items())]
            self._record.write(json.dumps(record) + '\n')
            self._record.flush()
        if worse and not self.done.done():
            # A sensor got worse (e.g. went silent): say so now, not at the next period.
            self._publish_diagnostics()

    # Diagnostics ----------------------------------------------------------------------------

    def _recent_faults(self, i, now):
        """Return sensor i's non-zero fault counters if they moved within fault_hold s."""
        hold = self.cfg.fault_hold
        if hold and now - self._fault_moved[i] > hold:
            return {}
        return _faults(self.latest[i].get('counters', {}))

    def _publish_diagnostics(self):
        now = time.monotonic()
        out = DiagnosticArray()
        out.header.stamp = self.get_clock().now().to_msg()
        for i in self.ids:
            latest = self.latest[i]
            counters = latest.get('counters', dict.fromkeys(COUNTER_NAMES, 0))
            faults = self._recent_faults(i, now)
            if 'sigma' in latest:
                relation = indices.relation(latest['sigma'], latest['sigma_f'],
                                            latest['sigma_t'])
                level, message = verdict(self.silent[i], latest.get('sigma_f_rel_err'),
                                         self.cfg.sigma_f_rtol, latest['overconfident'],
                                         faults, relation, self.health[i])
                self._levels[i] = level
                level = _LEVEL_BYTES[level]
            else:
                level = DiagnosticStatus.STALE
                message = ('waiting for the start barrier' if self._barrier_timer is not None
                           else 'waiting for the first step')
            a = i - 1
            values = {'step': latest.get('step', 0), 'rate_steps_per_s': self.rates[i].rate(now),
                      'late_estimates': self.late[i],
                      'sigma_f_rel_err': latest.get('sigma_f_rel_err', float('nan')),
                      'max_sigma_f_rel_err': latest.get('max_sigma_f_rel_err', float('nan')),
                      'mse': self.stats.mse[a], 'nees': self.stats.nees[a],
                      'nees_t': self.stats.nees_t[a]}
            for key in ('sigma', 'sigma_f', 'sigma_t'):
                values[f'trace_{key}'] = (float(np.trace(latest[key])) if key in latest
                                          else float('nan'))
            values.update(counters)
            out.status.append(DiagnosticStatus(
                level=level, name=f'cmdf/sensor_{i}', message=message,
                hardware_id=f'sensor_{i}',
                values=[KeyValue(key=key, value=_text(v)) for key, v in values.items()]))
        self.pub_diag.publish(out)

    def _finish(self):
        self._publish_diagnostics()
        if self._record is not None:
            self._record.close()
            self._record = None
        summary = ', '.join(f'{i}: mse {self.stats.mse[i - 1]:.4g} '
                            f'nees {self.stats.nees[i - 1]:.3g}' for i in self.ids)
        self.get_logger().info(f'done: {self.k} steps; {summary}')
        self._stop(0)

    def _stop(self, code):
        self.exit_code = code
        common.flush(self.pub_indices, self.pub_diag)
        if not self.done.done():
            self.done.set_result(code)

    def destroy_node(self):
        """Close the record file (it is flushed after every line) and destroy the node."""
        if self._record is not None:
            self._record.close()
            self._record = None
        return super().destroy_node()


def _faults(counters):
    """Return the fault counters of a counters dict that are not zero."""
    return {c: counters[c] for c in FAULT_COUNTERS if counters.get(c)}


def _text(value):
    """Format a diagnostic value: integers as such, floats with 6 significant digits."""
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f'{float(value):.6g}'


def main(args=None):
    """Run the monitor node (ros2 run cmdf_ros monitor --ros-args -p scenario:=...)."""
    return common.run(MonitorNode, 'monitor', args)


if __name__ == '__main__':
    raise SystemExit(main())
