"""
Numerical health of a covariance: finite, symmetric, positive definite, bounded.

A filter that is fed a nominal model that is not detectable, or that loses symmetry through
rounding, keeps producing numbers; this module says what went wrong before those numbers
turn into NaN downstream.
"""

from dataclasses import dataclass

import numpy as np

SYMMETRY_TOL = 1e-8
"""Relative asymmetry ||P - P^T||_max / ||P||_max above which P is reported."""

GROWTH_LIMIT = 1e8
"""Tr(P) / Tr(P0) above which a covariance counts as growing without bound."""

CODES = ('not_square', 'not_finite', 'asymmetric', 'not_positive_definite', 'unbounded')
"""
Every problem code `check_covariance` reports (``Health.codes``), in the order it checks.

The codes are stable names for programs (codec.health_bits maps them to the health bits an
estimate carries); the texts in ``Health.problems`` are for people and may change.
"""


@dataclass(frozen=True)
class Health:
    """Verdict on one covariance: ok, the problems found and their codes (empty when ok)."""

    ok: bool
    problems: tuple
    codes: tuple = ()

    def __str__(self):
        """Return 'ok' or the problems joined by '; '."""
        return 'ok' if self.ok else '; '.join(self.problems)


def check_covariance(P, reference_trace=None, name='P'):
    """
    Check a covariance matrix and return its `Health`.

    `reference_trace` (e.g. Tr(P0) or the steady-state trace) scales the growth test; without
    it only finiteness, symmetry and definiteness are checked. ``codes[i]`` (one of `CODES`)
    is the code of ``problems[i]``.
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        return Health(False, (f'{name}: not a square matrix, shape {P.shape}',), ('not_square',))
    if not np.all(np.isfinite(P)):
        return Health(False, (f'{name}: contains NaN or Inf',), ('not_finite',))
    found = []
    scale = max(np.abs(P).max(), np.finfo(float).tiny)
    asym = np.abs(P - P.T).max() / scale
    if asym > SYMMETRY_TOL:
        found.append(('asymmetric', f'{name}: lost symmetry (relative asymmetry {asym:.2e})'))
    ev = np.linalg.eigvalsh(0.5 * (P + P.T))
    if ev.min() <= 0.0:
        found.append(('not_positive_definite',
                      f'{name}: not positive definite (smallest eigenvalue {ev.min():.3e})'))
    if reference_trace is not None and reference_trace > 0:
        ratio = np.trace(P) / reference_trace
        if ratio > GROWTH_LIMIT:
            found.append(('unbounded', f'{name}: growing without bound (trace {ratio:.2e} times '
                          'the reference; is the nominal model detectable?)'))
    return Health(not found, tuple(text for _, text in found), tuple(code for code, _ in found))


def healthy(P, reference_trace=None):
    """
    Return, per matrix of the stack P (K, n, n), whether `check_covariance` finds nothing.

    The same tests with the same bounds, each one numpy call for the whole stack (a monitor
    checks N matrices a step); `reference_trace` is one number or one per matrix.
    """
    P = np.asarray(P, dtype=float)
    ok = np.isfinite(P).all(axis=(-2, -1))
    if not ok.any():
        return ok
    # Zeros in place of the non-finite ones (already False): eigvalsh must not see NaN.
    A = np.where(ok[:, None, None], P, 0.0)
    At = np.swapaxes(A, -1, -2)
    scale = np.maximum(np.abs(A).max(axis=(-2, -1)), np.finfo(float).tiny)
    ok &= np.abs(A - At).max(axis=(-2, -1)) / scale <= SYMMETRY_TOL
    ok &= np.linalg.eigvalsh(0.5 * (A + At)).min(axis=-1) > 0.0
    if reference_trace is not None:
        ref = np.broadcast_to(np.asarray(reference_trace, dtype=float), ok.shape)
        ratio = np.trace(A, axis1=-2, axis2=-1) / np.where(ref > 0, ref, 1.0)
        ok &= (ref <= 0) | (ratio <= GROWTH_LIMIT)
    return ok
