"""The numerical health of a covariance sequence, for the sensors and the monitor."""

import numpy as np

from ..codec import health_bits
from ..core.health import check_covariance
from ..core.health import healthy
from ..core.repeat import key_of
from ..core.repeat import Repeats
from ..core.steady import unobservable_modes


GROWTH_FACTOR = 2.0
"""
With an undetectable nominal model, Tr(P) above this factor times its smallest value so far
counts as growing without bound (the model says it will never stop).
"""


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
        self._repeats = Repeats()

    def check(self, P):
        """Return (bits, text) for P: 0 and '' when healthy."""
        if self.unseen:
            return self._check(P)
        # Without the growth test the verdict is a function of P alone: a converged P, the
        # same bytes every step (core.repeat), gets the verdict it got before.
        return self._repeats.get(key_of(P), lambda: self._check(P))

    def _check(self, P):
        h = check_covariance(P, reference_trace=self.reference_trace, name=self.name)
        bits = health_bits(h.codes)
        problems = list(h.problems)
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


def check_all(watches, P, skip=()):
    """
    Return ``[w.check(P[a]) for a, w in enumerate(watches)]``, the healthy ones at once.

    core.health.healthy tests the whole stack; only a matrix with a problem, or watched for
    growth (`unseen`), goes through its watch one by one. The watches of `skip` (indices:
    sensors that did not report, whose P is carried over) are not checked: (0, '').
    """
    fine = healthy(P, [w.reference_trace for w in watches])
    traces = np.trace(P, axis1=-2, axis2=-1).tolist()
    skip = set(skip)
    out = []
    for a, w in enumerate(watches):
        if a in skip:
            out.append((0, ''))
        elif fine[a] and not w.unseen:
            w.min_trace = min(w.min_trace, traces[a])
            out.append((0, ''))
        else:
            out.append(w.check(P[a]))
    return out


def covariance_watch(scenario, phi_f, name):
    """
    Return the `CovarianceWatch` of a sensor whose fused information matrix is `phi_f`.

    Its scale is Tr(P0); the unstable modes of F that `phi_f` does not see (Assumption 4)
    make growth show at once.
    """
    try:
        unseen = unobservable_modes(scenario.F, phi_f)
    except (ValueError, np.linalg.LinAlgError):
        unseen = ()
    return CovarianceWatch(float(np.trace(scenario.P0)), unseen, name=name)
