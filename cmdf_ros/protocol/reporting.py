"""
What the monitor reports per sensor: error statistics, rates, the diagnostic verdict.

`SensorReports` turns them into each sensor's level, message and /diagnostics values
(`statuses`), with the Loewner relations of all sensors in one stacked call.
"""

from collections import deque
from dataclasses import dataclass
from dataclasses import field

import numpy as np

from ..codec import COUNTER_NAMES
from ..codec import ERROR
from ..codec import FAULT_COUNTERS
from ..codec import OK
from ..codec import WARN
from ..core.relations import relation_texts

INDEX_KEYS = ('sigma', 'sigma_f', 'sigma_t')


class ErrorStats:
    """
    Running error statistics of N sensors at once: MSE, NEES and empirical error covariance.

    Batched over the sensors so that the monitor pays one numpy call per step, not N.
    """

    def __init__(self, N, n):
        """Start empty for N sensors of state size n."""
        self.count = np.zeros(N, dtype=int)
        self._sum_sq = np.zeros(N)
        self._sum_nees = np.zeros(N)
        self._sum_nees_t = np.zeros(N)
        self._outer = np.zeros((N, n, n))

    def add(self, index, errors, sigma_f, sigma_t):
        """
        Add one step's errors e = x - x_hat of the sensors at 0-based `index` (M,).

        errors (M, n), sigma_f and sigma_t (M, n, n); returns the squared norms |e|^2 (M,).
        `sigma_t` None (the actual covariances are not known): nees_t stays NaN.
        """
        index = np.asarray(index, dtype=int)
        e = np.asarray(errors, dtype=float)
        sq = np.einsum('ma,ma->m', e, e)
        nees = np.einsum('ma,ma->m', e, np.linalg.solve(sigma_f, e[..., None])[..., 0])
        nees_t = (np.full(len(e), np.nan) if sigma_t is None else
                  np.einsum('ma,ma->m', e, np.linalg.solve(sigma_t, e[..., None])[..., 0]))
        self.count[index] += 1
        self._sum_sq[index] += sq
        self._sum_nees[index] += nees
        self._sum_nees_t[index] += nees_t
        self._outer[index] += np.einsum('ma,mb->mab', e, e)
        return sq

    def _mean(self, total):
        with np.errstate(invalid='ignore', divide='ignore'):
            return np.where(self.count > 0, total / np.maximum(self.count, 1), np.nan)

    @property
    def mse(self):
        """Return the mean |e|^2 of each sensor over its steps so far (NaN before the first)."""
        return self._mean(self._sum_sq)

    @property
    def nees(self):
        """Return the mean NEES e^T (Sigma^f)^-1 e (n for a consistent filter), per sensor."""
        return self._mean(self._sum_nees)

    @property
    def nees_t(self):
        """Return the mean e^T (Sigma^t)^-1 e (n when Sigma^t is the true error covariance)."""
        return self._mean(self._sum_nees_t)

    @property
    def empirical(self):
        """Return the time-averaged e e^T of each sensor (N, n, n)."""
        return self._mean(self._outer.reshape(len(self.count), -1).T).T.reshape(
            self._outer.shape)


class RateMeter:
    """Events per second over a sliding window."""

    def __init__(self, window=2.0):
        """Average over the last `window` seconds."""
        self.window = float(window)
        self._times = deque()

    def tick(self, now):
        """Record one event at time `now`."""
        self._times.append(now)
        self._trim(now)

    def _trim(self, now):
        while self._times and now - self._times[0] > self.window:
            self._times.popleft()

    def rate(self, now):
        """Return the events per second in the window ending at `now`."""
        self._trim(now)
        if len(self._times) < 2:
            return 0.0
        span = max(now - self._times[0], 1e-9)
        return (len(self._times) - 1) / span


def verdict(*, silent='', sigma_f_error=None, sigma_f_rtol=0.0, overconfident=False,
            faults=None, relation='', health='', consistency=''):
    """
    Return (level, message) of one sensor for /diagnostics.

    ERROR when `silent` (the reason it counts as silent), numerically unhealthy (`health`:
    the problems found in its covariance or its indices) or when its reported Sigma^f
    differs from the analytic one by more than `sigma_f_rtol` (a consensus fault); WARN when
    degraded (`faults`: protocol fault counters not zero), overconfident (Sigma^t is not
    <= Sigma^f; `relation` says how they compare) or when its innovations contradict the
    nominal covariances (`consistency`: which way, from protocol.datacheck); else OK.
    """
    if silent:
        return ERROR, f'silent: {silent}'
    if health:
        return ERROR, f'numerical: {health}'
    if sigma_f_error is not None and not sigma_f_error <= sigma_f_rtol:
        return ERROR, (f'inconsistent: reported Sigma^f differs from the analytic one by '
                       f'{sigma_f_error:.3g} (relative, tolerance {sigma_f_rtol:g})')
    if faults:
        shown = ', '.join(f'{k}={v}' for k, v in sorted(faults.items()))
        return WARN, f'degraded: {shown}'
    if overconfident:
        return WARN, 'overconfident: Sigma^t is not <= Sigma^f' + (f' ({relation})'
                                                                   if relation else '')
    if consistency:
        return WARN, consistency
    return OK, f'ok ({relation})' if relation else 'ok'


def fault_counts(counters):
    """Return the fault counters of a counters dict that are not zero."""
    return {c: counters[c] for c in FAULT_COUNTERS if counters.get(c)}


@dataclass
class SensorState:
    """What the monitor knows of one sensor (one record instead of parallel dicts)."""

    id: int
    rate: RateMeter = field(default_factory=RateMeter)
    counters: dict = field(default_factory=lambda: dict.fromkeys(COUNTER_NAMES, 0))
    last_seen: float = 0.0
    fault_moved: float = 0.0        # when its fault counters last changed
    silent: str = ''                # '' or why it counts as silent
    health: str = ''                # '' or its numerical problems
    level: int = -1                 # as last published on /diagnostics
    indexed: int = 0                # last step whose indices follow from its own estimate
    late_count: int = 0             # estimates that came after their step was handed out
    forged: int = 0                 # messages on its estimate topic that failed authentication
    late: dict = field(default_factory=dict)    # step -> such an estimate, kept for catch-up
    step: int = 0                   # step of `indices`
    indices: tuple = None           # (sigma, sigma_f, sigma_t) of `step`
    overconfident: bool = False
    sigma_f_rel_err: float = None
    max_sigma_f_rel_err: float = float('nan')


@dataclass(frozen=True)
class StepResult:
    """One handed-out step: the indices (N, n, n), statistics (N,) per name, record row."""

    k: int
    sigma: np.ndarray
    sigma_f: np.ndarray
    sigma_t: np.ndarray
    stats: dict                     # name of codec.STATS_NAMES -> (N,) array
    present: tuple                  # ids that reported the step
    row: dict = None                # the record line, when recording
    worse: bool = False             # some sensor's level rose: publish /diagnostics now
    identified: object = None       # a protocol.datacheck.Identified due at this step


@dataclass(frozen=True)
class Status:
    """One sensor's /diagnostics entry; `level` None means STALE (no step yet)."""

    id: int
    level: int
    message: str
    values: dict


class SensorReports:
    """
    What the monitor says of each sensor: its level and message, and its /diagnostics values.

    A part of protocol.monitoring.MonitorCore, which keeps the state read here: ``ids``,
    ``sensors`` ({id: `SensorState`}), ``stats`` (`ErrorStats`), ``check`` (a DataCheck or
    None), ``fault_hold`` and ``sigma_f_rtol``.
    """

    def relations(self, ids):
        """
        Return {i: the Loewner relation text of sensor i's indices} for `ids`.

        Every sensor of `ids` must have all three indices (Sigma, Sigma^f, Sigma^t).

        One stacked core.relations.relation_texts call for them all (the same text as
        relation of each; N = 100 sensors: 6 eigen-decompositions of stacks, not 900).
        """
        if not ids:
            return {}
        stacks = [np.stack([self.sensors[i].indices[m] for i in ids]) for m in range(3)]
        return dict(zip(ids, relation_texts(*stacks)[0]))

    def recent_faults(self, s, now):
        """Return a sensor's non-zero fault counters if they moved within fault_hold s."""
        if self.fault_hold and now - s.fault_moved > self.fault_hold:
            return {}
        forged = {'forged_estimates': s.forged} if s.forged else {}
        return {**fault_counts(s.counters), **forged}

    def _verdict(self, s, now, relation=''):
        return verdict(silent=s.silent, sigma_f_error=s.sigma_f_rel_err,
                       sigma_f_rtol=self.sigma_f_rtol, overconfident=s.overconfident,
                       faults=self.recent_faults(s, now), relation=relation, health=s.health,
                       consistency=self.check.warning(s.id) if self.check else '')

    def statuses(self, now, started=True):
        """Return every sensor's `Status` for /diagnostics, and note the levels published."""
        out = []
        texts = self.relations([i for i, s in self.sensors.items() if s.indices is not None
                                and all(m is not None for m in s.indices)])
        for i in self.ids:
            s = self.sensors[i]
            if s.indices is not None:
                level, message = self._verdict(s, now, texts.get(i, ''))
                s.level = level
            else:
                level = None
                message = 'waiting for the first step' if started else \
                    'waiting for the start barrier'
            values = {'step': s.step, 'rate_steps_per_s': s.rate.rate(now),
                      'late_estimates': s.late_count, 'forged_estimates': s.forged,
                      'sigma_f_rel_err': (float('nan') if s.sigma_f_rel_err is None
                                          else s.sigma_f_rel_err),
                      'max_sigma_f_rel_err': float(s.max_sigma_f_rel_err),
                      'mse': self.stats.mse[i - 1], 'nees': self.stats.nees[i - 1],
                      'nees_t': self.stats.nees_t[i - 1]}
            for key, mat in zip(INDEX_KEYS, s.indices or (None,) * 3):
                values[f'trace_{key}'] = float('nan') if mat is None else float(np.trace(mat))
            values.update(s.counters)
            v = self.check.verdicts.get(i) if self.check else None
            if v is not None:
                values.update(nis_window=v.nis, nis_expected=v.nis_expected, p_nis=v.p_nis,
                              p_autocorr=v.p_autocorr,
                              windows_rejected=self.check.rejections[i])
            out.append(Status(i, level, message, values))
        return out
