"""
What the monitor can say from the data alone: consistency verdicts and identified covariances.

`DataCheck` takes the estimates of every step the monitor hands out (each carries the
sensor's innovation y_i - H_i F x_{i,k-1|k-1} and the S_i its filter uses) and

- feeds them to core.consistency.ConsistencyMonitor: every `window` steps a `Verdict` per
  sensor (windowed NIS and innovation autocorrelation against their values under "the
  nominal covariances are the actual ones"). One rejecting window is a 5% event under that
  hypothesis, so a sensor's warning needs `confirm` rejecting windows in a row, each
  pointing the same way (about 1e-4 false warnings per window for 3), and it is cleared by
  `confirm` consistent windows in a row (a mismatch that a window misses now and then must
  not flicker);
- every `identify_every` steps, identifies Q and every R_i (core.identify, ALS over the
  network) from the innovations of the current stretch of complete steps: one in which a
  sensor has no measurement or no estimate changes every gain (the model is then not time
  invariant), so it starts a new stretch, used after the burn-in. At most `history` steps
  are kept (the newest).

Nothing here needs the truth or the actual covariances.
"""

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..core import lti
from ..core.consistency import ConsistencyMonitor
from ..core.errors import NotStabilisableError


@dataclass(frozen=True, eq=False)
class Identified:
    """One online identification: at step k, from `steps_used` steps; or why none."""

    k: int
    result: object = None         # core.identify.Identification, or None
    refused: str = ''             # why there is none (unidentifiable, no steady state, ...)

    def summary(self, ids):
        """Return one line: the identified traces, and what each sensor's error really is."""
        if self.result is None:
            return f'step {self.k}: no identification: {self.refused}'
        r = self.result
        worst = max(range(len(ids)), key=lambda a: self.excess(a))
        tf, tt = (float(np.trace(m[worst])) for m in (r.sigma_f, r.sigma_t))
        lo, hi = r.sigma_t_trace_ci95[worst]
        return (f'step {self.k}, {r.steps_used} steps: Tr Q-hat {np.trace(r.Q):.4g}; sensor '
                f'{ids[worst]} believes Tr Sigma^f = {tf:.4g}; its error is about Tr Sigma^t '
                f'= {tt:.4g} +/- {(hi - lo) / 2:.2g}')

    def excess(self, a):
        """Return sensor a's identified Tr Sigma^t over its Tr Sigma^f."""
        r = self.result
        return float(np.trace(r.sigma_t[a]) / np.trace(r.sigma_f[a]))

    def overconfident(self):
        """Return the 0-based sensors whose Tr Sigma^t interval lies above Tr Sigma^f."""
        if self.result is None:
            return []
        r = self.result
        return [a for a in range(len(r.sigma_f))
                if r.sigma_t_trace_ci95[a][0] > np.trace(r.sigma_f[a])]


class DataCheck:
    """Consistency verdicts and online identification of one network; see the module."""

    def __init__(self, scenario, window=20, confirm=3, identify_every=0, lags=10,
                 Q_structure='full', R_structure='full', history=5000, log=None):
        """Precompute the nominal model; `window` 0 (no verdicts) or identify_every 0 (none)."""
        self.scenario = scenario
        self.ids = tuple(s.id for s in scenario.sensors)
        self._log = log or (lambda level, text: None)
        self.confirm = max(1, int(confirm))
        self.every, self.lags = int(identify_every), int(lags)
        self.wanted = self.every > 0
        self.structures = (Q_structure, R_structure)
        self.consistency = None
        self.verdicts = {}                      # id: the last Verdict
        self.rejections = dict.fromkeys(self.ids, 0)    # windows in a row, one way
        self._accepted = dict.fromkeys(self.ids, 0)     # consistent windows in a row
        self._warning = dict.fromkeys(self.ids, '')
        self.refused = ''
        try:
            if window:
                self.consistency = ConsistencyMonitor(scenario, window=window)
            if self.every:
                self._setup_identification(scenario)
        except NotStabilisableError as err:
            self.consistency, self.every = None, 0
            self.refused = f'no steady state at L = {scenario.L}: {err}'
        if self.refused:
            self._log('warning', f'data checks: {self.refused}')
        self._e = deque(maxlen=max(int(history), _ident().min_steps(self.lags))
                        if self.every else 0)
        self._stretch = 0                       # complete steps in a row, burn-in included
        self._last = None
        self.identified = None

    def _setup_identification(self, scenario):
        ident = _ident()
        self._loop = lti.closed_loop(scenario)
        try:
            ident.check_identifiable(self._loop, lti.Parametrisation.of(
                scenario, *self.structures), self.lags)
        except ident.Unidentifiable as err:
            self.every = 0
            self.refused = str(err)
            return
        self.burn_in = ident.default_burn_in(scenario, self._loop)

    def add(self, k, ests):
        """
        Take step k's estimates {id: codec.Estimate}; return (verdicts, identified).

        `verdicts` {id: Verdict} when a consistency window completed (else {}), `identified`
        an `Identified` when one was due (else None).
        """
        nu = {i: (None if est.y is None else est.innovation) for i, est in ests.items()}
        S = {i: est.innovation_cov for i, est in ests.items() if est.y is not None}
        verdicts = {}
        if self.consistency is not None:
            verdicts = self.consistency.update(k, nu, S)
            for i, v in verdicts.items():
                self._debounce(i, v)
        return verdicts, self._identify_step(k, nu)

    def _debounce(self, i, v):
        old = self.verdicts.get(i)
        self.verdicts[i] = v
        if v.consistent:
            self.rejections[i] = 0
            self._accepted[i] += 1
            if self._accepted[i] >= self.confirm:
                self._warning[i] = ''
            return
        same = old is not None and old.finding == v.finding
        self.rejections[i] = self.rejections[i] + 1 if same else 1
        self._accepted[i] = 0
        if self.rejections[i] >= self.confirm:
            self._warning[i] = (f'{v.text} ({self.rejections[i]} windows of {v.window} steps '
                                'in a row)')

    def warning(self, i):
        """Return the consistency warning of sensor i (debounced; see the module), or ''."""
        return self._warning[i]

    def _identify_step(self, k, nu):
        if not self.every:
            return None
        complete = (self._last is None or k == self._last + 1) and all(
            nu.get(i) is not None for i in self.ids)
        self._last = k
        if not complete:
            self._stretch = 0
            self._e.clear()
            return None
        self._stretch += 1
        if self._stretch > self.burn_in:
            self._e.append(np.concatenate([nu[i] for i in self.ids]))
        if k % self.every or len(self._e) < _ident().min_steps(self.lags):
            return None
        self.identified = self.identify(k, np.array(self._e))
        return self.identified

    def identify(self, k, e):
        """Identify the covariances from stacked innovations e (T, m_tot); an `Identified`."""
        Qs, Rs = self.structures
        try:
            res = _ident().identify_innovations(self.scenario, e, self.lags, Qs, Rs,
                                                loop=self._loop, check=False)
        except (ValueError, NotStabilisableError, np.linalg.LinAlgError) as err:
            return Identified(k, refused=f'identification failed: {err}')
        return Identified(k, res)

    def status(self):
        """
        Return (level, message, values) of the identification for /diagnostics, or None.

        None when it is off; level None (STALE) before the first; WARN when refused, or when
        some sensor's identified Tr Sigma^t interval lies above its Tr Sigma^f.
        """
        if not self.wanted:
            return None
        found = self.identified
        if found is None:
            if self.refused:
                return 1, f'no identification: {self.refused}', {}
            return None, (f'waiting for {_ident().min_steps(self.lags)} complete steps after a '
                          f'burn-in of {self.burn_in}'), {'steps_kept': len(self._e)}
        if found.result is None:
            return 1, found.summary(self.ids), {}
        r = found.result
        values = {'step': found.k, 'steps_used': r.steps_used, 'trace_Q': np.trace(r.Q)}
        for i, a in zip(self.ids, range(len(self.ids))):
            lo, hi = r.sigma_t_trace_ci95[a]
            values.update({f'sensor_{i}_trace_R': np.trace(r.R[a]),
                           f'sensor_{i}_trace_sigma_f': np.trace(r.sigma_f[a]),
                           f'sensor_{i}_trace_sigma_t': np.trace(r.sigma_t[a]),
                           f'sensor_{i}_trace_sigma_t_lower': lo,
                           f'sensor_{i}_trace_sigma_t_upper': hi})
        over = found.overconfident()
        if over:
            names = ', '.join(str(self.ids[a]) for a in over)
            return 1, f'overconfident (sensors {names}): {found.summary(self.ids)}', values
        return 0, found.summary(self.ids), values


def _ident():
    """
    Return core.identify, imported when first needed.

    It loads scipy.optimize and scipy.stats (most of a monitor's start-up), which a monitor
    that does not identify never needs.
    """
    from ..core import identify
    return identify
