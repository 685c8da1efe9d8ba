"""What the monitor reports: error statistics, rates, verdicts, numerical health."""

from collections import deque

import numpy as np

from ..codec import ERROR
from ..codec import OK
from ..codec import WARN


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
        """
        index = np.asarray(index, dtype=int)
        e = np.asarray(errors, dtype=float)
        sq = np.einsum('ma,ma->m', e, e)
        nees = np.einsum('ma,ma->m', e, np.linalg.solve(sigma_f, e[..., None])[..., 0])
        nees_t = np.einsum('ma,ma->m', e, np.linalg.solve(sigma_t, e[..., None])[..., 0])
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


def verdict(silent, sigma_f_error, sigma_f_rtol, overconfident, faults, relation='',
            health=''):
    """
    Return (level, message) of one sensor for /diagnostics.

    ERROR when silent (`silent` True, or a string saying why), numerically unhealthy
    (`health`: the problems found in its covariance or its indices) or when its reported
    Sigma^f differs from the analytic one by more than `sigma_f_rtol` (a consensus fault);
    WARN when the filter is overconfident (Sigma^t is not <= Sigma^f) or degraded (protocol
    fault counters not zero); else OK.
    """
    if silent:
        return ERROR, 'silent: ' + (silent if isinstance(silent, str)
                                    else 'no estimate within the timeout')
    if health:
        return ERROR, f'numerical: {health}'
    if sigma_f_error is not None and not sigma_f_error <= sigma_f_rtol:
        return ERROR, (f'inconsistent: reported Sigma^f differs from the analytic one by '
                       f'{sigma_f_error:.3g} (relative, tolerance {sigma_f_rtol:g})')
    if faults:
        shown = ', '.join(f'{k}={v}' for k, v in sorted(faults.items()))
        return WARN, f'degraded: {shown}'
    if overconfident:
        return WARN, f'overconfident: Sigma^t is not <= Sigma^f ({relation})'
    return OK, f'ok ({relation})' if relation else 'ok'


GROWTH_FACTOR = 2.0
"""
With an undetectable nominal model, Tr(P) above this factor times its smallest value so far
counts as growing without bound (the model says it will never stop).
"""


_HEALTH_KEYS = (('NaN', 1), ('square', 1), ('symmetry', 2), ('positive definite', 4),
                ('without bound', 8))


class CovarianceWatch:
    """
    The numerical health of one covariance sequence (a sensor's P, or one analytic index).

    Each step `check` runs core.health.check_covariance (finite, symmetric, positive
    definite, Tr(P) / `reference_trace` below core.health.GROWTH_LIMIT) and, when the nominal
    model is known to be undetectable (`unseen`: the unseen unstable modes of F, from
    core.steady.unobservable_modes), reports growth as soon as Tr(P) exceeds `GROWTH_FACTOR`
    times its minimum so far: such a covariance never stops growing, and waiting for the
    absolute limit would take thousands of steps.
    """

    def __init__(self, reference_trace, unseen=(), name='P'):
        """Watch a covariance whose scale is `reference_trace` (e.g. Tr(P0))."""
        self.reference_trace = float(reference_trace)
        self.unseen = tuple(unseen)
        self.name = name
        self.min_trace = float('inf')

    def check(self, P):
        """Return (bits, text) for P: 0 and '' when healthy."""
        from ..core.health import check_covariance

        h = check_covariance(P, reference_trace=self.reference_trace, name=self.name)
        bits = 0
        problems = list(h.problems)
        for text in problems:
            for key, bit in _HEALTH_KEYS:
                if key in text:
                    bits |= bit
        if bits & 1:
            return bits, '; '.join(problems)
        trace = float(np.trace(P))
        self.min_trace = min(self.min_trace, trace)
        if (self.unseen and not bits & 8 and trace > GROWTH_FACTOR * self.min_trace):
            shown = ', '.join(f'{m.real:g}' if abs(m.imag) < 1e-12 else f'{m:g}'
                              for m in self.unseen)
            problems.append(f'{self.name}: growing without bound (trace {trace:.4g}, '
                            f'{trace / self.min_trace:.3g} times its minimum; mode {shown} '
                            'of F is not seen by the fused measurements: Assumption 4 fails)')
            bits |= 8
        return bits, '; '.join(problems)
