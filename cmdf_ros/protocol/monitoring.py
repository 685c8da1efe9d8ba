"""
The monitor's logic without ROS: `MonitorCore` turns decoded estimates into the indices.

Per step k it joins the truth (optional) and every sensor's estimate (`joins.StepAssembler`),
advances Sigma, Sigma^f and Sigma^t of all sensors with core.indices.index_step for the fusion
coefficients the sensors report, checks each reported Sigma^f against the analytic one, keeps
the error statistics, and hands back a `StepResult` per step: the indices, the statistics,
the levels and the record row. `statuses` gives what /diagnostics shows. The node only decodes,
feeds this class and publishes what it returns; the tests drive it directly.
"""

import time

import numpy as np

from . import record
from .health import check_all
from .health import covariance_watch
from .joins import StepAssembler
from .reporting import ErrorStats
from .reporting import fault_counts
from .reporting import INDEX_KEYS
from .reporting import SensorReports
from .reporting import SensorState
from .reporting import StepResult
from ..codec import Estimate
from ..codec import health_text
from ..codec import STATS_NAMES
from ..core import indices
from ..core import repeat

HISTORY = 256
"""Steps of indices kept (and late estimates per sensor): how far back a catch-up can reach."""


class MonitorCore(SensorReports):
    """
    The monitor of one network: feed it decoded messages, get back handed-out steps.

    `scenario` carries the L the sensors run; `steps` (0 = no end) is when it is `finished`;
    ``grace`` is the time a step missing only sensors its neighbours went without waits
    (the evidence rule); ``silence_timeout`` the fallback for a step missing a sensor without
    such evidence. ``record`` makes every `StepResult` carry its record row (``source`` is the
    scenario file named in it). ``log(level, text)`` receives 'info' and 'warning' lines.
    ``check`` is a protocol.datacheck.DataCheck (or None): the truth-free verdicts and the
    online identification, from the innovations of every handed-out step. What /diagnostics
    shows (`statuses`) comes from reporting.SensorReports.
    """

    def __init__(self, scenario, steps=0, *, sigma_f_rtol=1e-6, silence_timeout=5.0,
                 grace=1.25, fault_hold=10.0, record=False, source='', log=None,
                 wall=time.time, truth=True, check=None):
        """Start before step 1, every index at P0."""
        self.scenario = scenario
        self.N, self.n, self.L = scenario.N, scenario.n, scenario.L
        self.steps = int(steps)
        self.sigma_f_rtol = sigma_f_rtol
        self.silence_timeout = silence_timeout
        self.grace = grace
        self.fault_hold = fault_hold
        self.record = record
        self.source = source
        self._log = log or (lambda level, text: None)
        self._wall = wall
        self.ids = tuple(range(1, self.N + 1))
        self.terms = indices.phi_terms(scenario)
        self.sensors = {i: SensorState(i) for i in self.ids}
        self.watches = [covariance_watch(scenario, self.terms.phi_f[a], 'Sigma^f')
                        for a in range(self.N)]
        self._repeats = repeat.StackedRepeats(self.N)
        self._order = repeat.StackedRepeats(self.N)     # Sigma^t <= Sigma^f, sensor by sensor
        self._repeatable = not any(w.unseen for w in self.watches)
        start = np.broadcast_to(scenario.P0, (self.N, self.n, self.n))
        # Without the actual covariances only Sigma^f can be computed (what the filter believes).
        self.keys = INDEX_KEYS if scenario.has_actual else ('sigma_f',)
        self.state = {key: start.copy() for key in self.keys}
        self.history = {0: self.state}
        # truth=False: real sensors, no plant; a step is complete with the estimates alone.
        self.assembler = StepAssembler(self.ids, left_out=Estimate.went_without, truth=truth)
        self.last = self.steps
        # Timing: nothing is handed out before the sensors' first step is known (`begin`);
        # estimates that come before are kept.
        self._begun = bool(truth)
        self._first_row = True
        self.stats = ErrorStats(self.N, self.n)
        self.check = check
        self.k = 0
        self.finished = False

    def begin(self, step, network=None):
        """
        Start at `step` from P0 (timing: the network's first step, or a later one to join).

        `network` is the step the network started at (default `step`): the `steps` count from
        there, so a monitor that joins a running network still ends with the sensors.
        """
        self.assembler.begin(step)
        self._begun = True
        self.history = {step - 1: self.state}
        for s in self.sensors.values():
            s.indexed = step - 1
        if self.steps:
            self.last = (step if network is None else network) + self.steps - 1

    def start(self, now):
        """Count silence from `now`, when the start barrier opened."""
        for s in self.sensors.values():
            s.last_seen = now

    # Input ------------------------------------------------------------------------------

    def add_truth(self, truth, now):
        """Take the plant's truth of a step; return the steps it completes."""
        if self.assembler.add_truth(truth.step, truth, now) != 'ok':
            return []
        return self.process(now)

    def add_estimate(self, est, now):
        """Take a decoded estimate (codec.Estimate); return the steps it completes."""
        s = self.sensors[est.sender]
        s.rate.tick(now)
        s.last_seen = now
        s.silent = ''
        if fault_counts(est.counters) != fault_counts(s.counters):
            s.fault_moved = now
        s.counters = est.counters
        status = self.assembler.add_estimate(est.step, est.sender, est, now)
        if status == 'stale':
            s.late_count += 1
            if est.sender in self.assembler.absent and len(s.late) < HISTORY:
                # A sensor coming back (e.g. rejoining) after its steps were handed out: its
                # coefficient rows carry its indices to the next step it makes.
                s.late[est.step] = est
            return []
        return self.process(now) if status == 'ok' else []

    def add_forged(self, i, now):
        """Count a message on sensor i's estimate topic that failed authentication."""
        s = self.sensors[i]
        s.forged += 1
        s.fault_moved = now

    def on_timer(self, now):
        """Run the periodic check: overdue steps out, and all silent when nobody reports."""
        out = self.process(now, timeout=self.silence_timeout)
        # No estimate starts a step's clock when no sensor reports at all: the truth waits.
        waiting = self.assembler.has_truth(self.assembler.next_step)
        newest = max(s.last_seen for s in self.sensors.values())
        if waiting and now - newest > self.silence_timeout:
            for s in self.sensors.values():
                s.silent = f'no sensor has reported for {self.silence_timeout:g} s'
        return out

    def settle(self, now):
        """Hand out a step settled on the neighbours' evidence once its grace has passed."""
        return self.process(now) if self.assembler.settling() else []

    def process(self, now, timeout=None):
        """Return the steps ready at `now`, in order, up to the last step."""
        timeout = self.silence_timeout if self.silence_timeout > 0 else timeout
        out = []
        if self.finished or not self._begun:
            return out
        for k, truth, ests in self.assembler.pop_ready(now, timeout, self.grace):
            out.append(self._step(k, truth, ests, now))
            if self.last and k >= self.last:
                self.finished = True
                break
        return out

    # One step -----------------------------------------------------------------------------

    def _index_step(self, terms, cur):
        """One step of the indices this monitor can compute, from `cur` (a dict by key)."""
        res = indices.index_step(self.scenario, terms, cur.get('sigma'), cur['sigma_f'],
                                 cur.get('sigma_t'))
        return {key: res[key] for key in self.keys}

    def _terms(self, ests):
        """Return the Phi terms of the fusion coefficients the sensors report for this step."""
        WL = self.terms.WL
        C = WL.copy()
        for i, est in ests.items():
            if est.coefficients is not None and est.coefficients.any():   # zeros: unknown
                C[i - 1] = est.coefficients
        # A sensor that had no measurement sent U = 0, V = 0: its terms drop out of every Phi.
        # One that did not report is taken to have had one (its neighbours may have mixed its
        # round-0 terms before it died; if not, their coefficients leave it out anyway).
        available = np.array([ests[i].y is not None if i in ests else True for i in self.ids])
        # In normal operation C is W^L to rounding: the cached terms (exactly index_recursion).
        if available.all() and np.abs(C - WL).max() <= 1e-12:
            return self.terms
        return indices.phi_terms_from_coefficients(self.scenario, C, self.L,
                                                   available=available)

    def _start_from(self, cur, a, source):
        """Set sensor a's indices in `cur` to those of `source` (0: P0), as a rejoin does."""
        for key in self.keys:
            mat = cur[key].copy()
            mat[a] = mat[source - 1] if source else self.scenario.P0
            cur[key] = mat

    def _rejoins(self, k, ests):
        for i, est in ests.items():
            source, since = est.rejoin
            if since:
                self._start_from(self.state, i - 1, source)
                self._log('info', f'step {k}: sensor {i} rejoined from '
                          + (f"sensor {source}'s estimate of step {since}" if source else
                             f'x0, P0 at step {since} (indices assume P0: not exact)'))

    def _catch_up(self, k, i):
        """
        Carry sensor i's indices over steps it reported too late for.

        After a rejoin: from its rejoin source's indices at the rejoin step s, through k - 1,
        with the coefficient rows of its late estimates (W^L where one is missing; exact when
        every late estimate came). Otherwise (a sensor that was slow, not dead, when the step
        was settled without it): from its own indices at the last step the monitor has, when
        a late estimate came for every step in between (else they stay frozen, and it says so).
        """
        s = self.sensors[i]
        late, s.late = s.late, {}
        starts = [(t, e.rejoin) for t, e in late.items() if e.rejoin[1] and t < k]
        a = i - 1
        if starts:
            t0, (source, since) = max(starts)
        else:
            source, since = None, s.indexed
            if not all(t in late for t in range(since + 1, k)):
                self._log('warning', f'step {k}: sensor {i} is back after steps {since + 1}..'
                          f'{k - 1} without an estimate of each: its indices stay those of '
                          f'step {since}')
                return late
        base = self.history.get(since)
        if base is None:
            return late
        cur = {key: base[key].copy() for key in self.keys}
        if source is not None:
            self._start_from(cur, a, source)
        for t in range(since + 1, k):
            C = self.terms.WL.copy()
            if t in late and late[t].coefficients.any():
                C[a] = late[t].coefficients
            res = self._index_step(indices.phi_terms_from_coefficients(self.scenario, C), cur)
            # Each sensor's recursion is its own: only sensor a moves on.
            for key in self.keys:
                cur[key][a] = res[key][a]
        for key in self.keys:
            mat = self.state[key].copy()
            mat[a] = cur[key][a]
            self.state[key] = mat
        s.indexed = k - 1
        if source is None:
            self._log('info', f'step {k}: sensor {i} late for steps {since + 1}..{k - 1}; '
                      'indices carried over them')
        else:
            self._log('info', f'step {k}: sensor {i} rejoined at step {t0} from '
                      + (f'sensor {source}' if source else 'x0, P0')
                      + f'; indices carried over steps {since + 1}..{k - 1}')
        return late

    def _covariances(self, terms, old, frozen):
        """Return (indices, check_all's verdicts, finite) of a step; no data enters them."""
        res = self._index_step(terms, old)
        new = {key: res[key].copy() if frozen else res[key] for key in self.keys}
        for key in self.keys if frozen else ():
            new[key][frozen] = old[key][frozen]
        checked = tuple(check_all(self.watches, new['sigma_f'], skip=frozen))
        finite = np.logical_and.reduce([np.isfinite(new[key]).all(axis=(1, 2))
                                        for key in self.keys])
        return new, checked, finite

    def _advance(self, ests):
        """Return the indices of this step; a sensor absent or not finite keeps its last."""
        old = self.state
        terms = self._terms(ests)
        frozen = [a for a in range(self.N) if a + 1 not in ests]
        if terms is self.terms and not frozen and self._repeatable:
            # Normal operation: the same terms each step, so each sensor's indices repeat
            # (core.repeat). check_all keeps no state that its verdicts use when no watch
            # looks for growth.
            def compute():
                new, checked, finite = self._covariances(terms, old, frozen)
                return tuple(new[key] for key in self.keys) + (checked, finite)

            *mats, checked, finite = self._repeats.get(tuple(old[key] for key in self.keys),
                                                       compute)
            new = dict(zip(self.keys, mats))
        else:
            new, checked, finite = self._covariances(terms, old, frozen)
        if not finite.all():
            new = {key: new[key].copy() for key in self.keys}      # kept arrays are read-only
        for a in (a for a in range(self.N) if a + 1 in ests):
            s, (_, text), est = self.sensors[a + 1], checked[a], ests[a + 1]
            if est.health:
                text = '; '.join(t for t in (text, f'the sensor reports P '
                                             f'{health_text(est.health)}') if t)
            s.health = text
            if not finite[a]:
                # Never NaN in the record: a non-finite index keeps its last value.
                for key in self.keys:
                    new[key][a] = old[key][a]
                s.health = text or 'an index is not finite (frozen)'
        return new

    def _overconfident(self, sigma_t, sigma_f):
        """Return, sensor by sensor, whether Sigma^t <= Sigma^f fails (kept by its inputs)."""
        def compute():
            return (~np.isin(indices.loewner(sigma_t, sigma_f), ('<=', '=')),)
        return self._order.get((sigma_t, sigma_f), compute)[0]

    def _step(self, k, truth, ests, now):
        caught = {i: self._catch_up(k, i) for i in ests if self.sensors[i].late}
        # Only needed to say why a sensor is missing; nobody is, in normal operation.
        dropped_by = self.assembler.went_without(ests) if len(ests) < self.N else set()
        self._rejoins(k, ests)
        self.state = new = self._advance(ests)
        self.history[k] = new
        self.history.pop(k - HISTORY, None)
        self.k = k
        sigma, sigma_f, sigma_t = (new.get(key) for key in INDEX_KEYS)
        overconfident = (np.zeros(self.N, dtype=bool) if sigma_t is None else
                         self._overconfident(sigma_t, sigma_f))
        # Every sensor at once: one numpy call per quantity, not one per sensor.
        present = tuple(i for i in self.ids if i in ests)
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
                sq[idx] = self.stats.add(idx, truth.x - xs, reported,
                                         None if sigma_t is None else sigma_t[idx])
        verdicts, found = self.check.add(k, ests) if self.check else ({}, None)
        levels = np.zeros(self.N, dtype=int)
        messages = {}
        worse = False
        for i in self.ids:
            a, s = i - 1, self.sensors[i]
            s.step, s.indices = k, tuple(None if m is None else m[a]
                                         for m in (sigma, sigma_f, sigma_t))
            s.overconfident = bool(overconfident[a])
            if i not in ests:
                s.silent = s.silent or (
                    f'no estimate of step {k}; its neighbours went on without it (round '
                    'deadline)' if i in dropped_by else f'no estimate of step {k} within the '
                    'timeout')
            else:
                s.indexed = k
                s.sigma_f_rel_err = float(rel_err[a])
                s.max_sigma_f_rel_err = np.fmax(s.max_sigma_f_rel_err, rel_err[a])
            levels[a], messages[i] = self._verdict(s, now)
            worse = worse or levels[a] > s.level
        if self.record:         # the relation of each overconfident one, as /diagnostics says it
            over = [i for i in self.ids if messages[i].startswith('overconfident')]
            for i, text in self.relations(over).items():
                messages[i] = self._verdict(self.sensors[i], now, text)[1]
        stats = dict(zip(STATS_NAMES, (rel_err, sq, self.stats.mse, self.stats.nees,
                                       self.stats.nees_t, levels)))
        row = None
        if self.record:
            health = {i: s.health for i, s in self.sensors.items() if s.health}
            mats = {key: new.get(key) for key in INDEX_KEYS}
            row = record.step_row(k, self._wall(), truth, ests, mats, stats, health, caught)
            # Why each sensor has its level (cmdf-launch's table shows it).
            row['status'] = {str(i): text for i, text in messages.items()}
            if verdicts:
                row['consistency'] = record.verdict_row(verdicts)
            if found is not None:
                row['identified'] = record.identified_row(found, self.ids)
            if self._first_row:
                self._first_row = False
                row['run'] = {'scenario': self.source, 'name': self.scenario.name,
                              'N': self.N, 'n': self.n, 'L': self.L, 'steps': self.steps}
        return StepResult(k, sigma, sigma_f, sigma_t, stats, present, row, worse, found)
