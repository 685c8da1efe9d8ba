"""
Design answers from the steady states: rounds, inflation, and the costliest mismatch.

Everything compares steady-state posteriors (k|k), including the reference, the centralised
Kalman filter under the actual covariances (stacked H = [H_1; ...; H_N], block-diagonal
R = diag(R_j), `centralised`): P_c is the smallest error covariance any linear estimator of these
measurements reaches, and the standard index Sigma tends to it as L grows (N l_ij -> 1).

- **Rounds** (`design`): per sensor and L = 0..L_max, Tr of the steady Sigma, Sigma^f and
  Sigma^t; `L_within[i]` is the smallest L from which on (every L' >= L up to L_max) the index
  is within eps of the reference in trace, |Tr X_i(L') - Tr P_c| <= eps Tr P_c (an L without a
  steady state is not within; None when L_max itself is not). Under a mismatch Sigma^t does
  not tend to P_c but to the error covariance of the centralised filter built from Q^u, R^u
  (`centralised(..., nominal=True)`, the L -> infinity limit), reported as `limit`, with the
  L from which each sensor is within eps of it.
- **Inflation**: scaling Q^u and every R^u by the same c scales Sigma^f by c and leaves the
  gains, hence Sigma^t, unchanged; so the smallest c with c Sigma^f >= Sigma^t (Loewner, every
  sensor) is the largest generalised eigenvalue of (Sigma^t_i, Sigma^f_i). Scaling Q^u alone
  or every R^u alone changes the gains: those factors are found numerically (`smallest_factor`:
  doubling, then bisection on the Loewner condition), None when none up to 2^30 works.
- **Sensitivity**: per mismatch (Q^u, each R^u_j), the change of the mean over sensors of
  Tr Sigma^t when that one nominal covariance is set to its actual value, ranked from the
  largest decrease.
"""

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from .actual import require_actual
from .errors import NotStabilisableError
from .indices import phi_terms, sensor_terms
from .linalg import sym
from .steady import assumption4_problems, error_steady, nominal_steady, steady_state

DEFAULT_EPS = 0.05
DEFAULT_L_MAX = 30
COMPARED = 'posterior (k|k)'
FACTOR_RANGE = (2.0 ** -30, 2.0 ** 30)
FACTOR_RTOL = 1e-10


def centralised(scenario, nominal=False):
    """
    Return the steady state of the centralised Kalman filter (stacked H, block-diagonal R).

    nominal=False: the optimal filter under the actual Q, R; {'prior', 'posterior', 'gain'}
    (scipy.linalg.solve_discrete_are; the posterior in Joseph form). nominal=True: the filter
    built from Q^u, R^u, and its actual error covariance under Q, R, {'prior', 'posterior'}
    (Lyapunov), the L -> infinity limit of every sensor's Sigma^t. Raises
    NotStabilisableError when the stacked model has no stabilising solution.
    """
    require_actual(scenario, 'centralised')
    F, n = scenario.F, scenario.n
    H = np.vstack([s.H for s in scenario.sensors])
    R = linalg.block_diag(*[s.R for s in scenario.sensors])
    Rf = linalg.block_diag(*[s.R_nominal for s in scenario.sensors]) if nominal else R
    Qf = scenario.Q_nominal if nominal else scenario.Q
    try:
        prior = sym(linalg.solve_discrete_are(F.T, H.T, Qf, Rf))
    except (ValueError, np.linalg.LinAlgError) as err:
        raise NotStabilisableError(
            f'centralised filter: no stabilising solution ({err})') from None
    K = np.linalg.solve(H @ prior @ H.T + Rf, H @ prior).T
    G = np.eye(n) - K @ H
    if nominal:
        prior = sym(linalg.solve_discrete_lyapunov(F @ G, F @ K @ R @ K.T @ F.T + scenario.Q))
    post = sym(G @ prior @ G.T + K @ R @ K.T)
    return {'prior': prior, 'posterior': post, 'gain': K}


def _trace(X):
    return np.trace(X, axis1=-2, axis2=-1)


def smallest_from(ok):
    """Return the smallest index from which every entry of `ok` is true (None: the last is not)."""
    if not len(ok) or not ok[-1]:
        return None
    first = len(ok) - 1
    while first > 0 and ok[first - 1]:
        first -= 1
    return first


def gen_eig_max(A, B):
    """Return the largest generalised eigenvalue of (A_i, B_i) (batched), B positive definite."""
    Li = np.linalg.inv(np.linalg.cholesky(B))
    return np.linalg.eigvalsh(sym(Li @ A @ np.swapaxes(Li, -1, -2)))[..., -1]


def _margins(scenario, terms, q_scale=1.0, r_scale=1.0):
    """
    Return lambda_max(Sigma^t_i, Sigma^f_i) (N,) for the filter run with c_q Q^u, c_r R^u_j.

    c_r R^u_j divides A_j by c_r and C_j by c_r^2, so Phi^f / c_r and Phi^t / c_r^2. The
    Loewner condition Sigma^f >= Sigma^t holds for every sensor iff the maximum is <= 1.
    """
    nom = nominal_steady(scenario.F, q_scale * scenario.Q_nominal, terms.phi_f / r_scale,
                         terms.L)
    _, st = error_steady(scenario.F, scenario.Q, nom, terms.phi_t / r_scale ** 2)
    return gen_eig_max(st, nom['sigma_f'])


def smallest_factor(g, limits=FACTOR_RANGE, rtol=FACTOR_RTOL):
    """
    Return {'factor', 'margin', 'holds_above', 'evaluations'} for the smallest c with g(c) <= 1.

    From c = 1 the search doubles (or halves, when g(1) <= 1 already) until the condition
    changes, then bisects (geometrically) to `rtol`; `holds_above` checks g <= 1 at 2c, 4c, ...
    64c. 'factor' is None when g > 1 up to limits[1] (no factor works), limits[0] when the
    condition still holds there. g may return inf (no steady state: fails).
    """
    calls = [0]

    def ok(c):
        calls[0] += 1
        return g(c) <= 1.0

    lo, hi = limits
    if ok(1.0):
        c = 1.0
        while c > lo and ok(c / 2.0):
            c /= 2.0
        if c <= lo:
            return {'factor': lo, 'margin': float(g(lo)), 'holds_above': True,
                    'evaluations': calls[0]}
        bracket = [c / 2.0, c]
    else:
        c = 1.0
        while c < hi and not ok(2.0 * c):
            c *= 2.0
        if c >= hi:
            return {'factor': None, 'margin': None, 'holds_above': False,
                    'evaluations': calls[0]}
        bracket = [c, 2.0 * c]
    while bracket[1] / bracket[0] - 1.0 > rtol:
        mid = float(np.sqrt(bracket[0] * bracket[1]))
        if ok(mid):
            bracket[1] = mid
        else:
            bracket[0] = mid
    c = bracket[1]
    above = all(ok(c * 2.0 ** j) for j in range(1, 7))
    return {'factor': float(c), 'margin': float(g(c)), 'holds_above': above,
            'evaluations': calls[0]}


def _safe(fn):
    """Return fn made total: NotStabilisableError (no steady state) gives inf."""
    def wrapped(c):
        try:
            return float(np.max(fn(c)))
        except (NotStabilisableError, np.linalg.LinAlgError):
            return np.inf
    return wrapped


def _steady_terms(scenario, L):
    """Return the Phi terms at L; NotStabilisableError when Assumption 4 fails there."""
    problems = assumption4_problems(scenario, L)
    if problems:
        raise NotStabilisableError('no steady state at this L (Assumption 4 fails): '
                                   + '; '.join(problems))
    return phi_terms(scenario, L)


def inflation(scenario, L=None):
    """
    Return the inflation factors at L (default the scenario's), as a dict.

    'joint': the smallest c with c Sigma^f_i >= Sigma^t_i for every sensor (scale Q^u and every
    R^u together): max_i lambda_max(Sigma^t_i, Sigma^f_i); 'per_sensor' the same per sensor;
    'Q_only', 'R_only': `smallest_factor` results for scaling Q^u alone, every R^u alone.
    """
    terms = _steady_terms(scenario, L)
    per = _margins(scenario, terms)
    return {'joint': float(per.max()), 'per_sensor': per,
            'Q_only': smallest_factor(_safe(lambda c: _margins(scenario, terms, q_scale=c))),
            'R_only': smallest_factor(_safe(lambda c: _margins(scenario, terms, r_scale=c)))}


def sensitivity(scenario, L=None):
    """
    Return the mismatches ranked by what setting each one to its actual value does.

    A list of {'what', 'sensor', 'mismatched', 'mean_trace_sigma_t', 'delta_trace_sigma_t',
    'relative'}, largest decrease of the mean steady Tr Sigma^t first. R^u_j = R_j changes
    A_j to B_j and C_j to B_j, i.e. Phi^f_i by N l_ij (B_j - A_j), Phi^t_i by (N l_ij)^2
    (B_j - C_j).
    """
    terms = _steady_terms(scenario, L)
    F, Q = scenario.F, scenario.Q
    A, B, C, _ = sensor_terms(scenario)
    NL = scenario.N * terms.WL

    def mean_trace(Qu, phi_f, phi_t):
        _, st = error_steady(F, Q, nominal_steady(F, Qu, phi_f, terms.L), phi_t)
        return float(_trace(st).mean())

    base = mean_trace(scenario.Q_nominal, terms.phi_f, terms.phi_t)
    cases = [('Q^u', None, not np.array_equal(scenario.Q, scenario.Q_nominal),
              mean_trace(Q, terms.phi_f, terms.phi_t))]
    for j, s in enumerate(scenario.sensors):
        phi_f = terms.phi_f + NL[:, j, None, None] * (B[j] - A[j])
        phi_t = terms.phi_t + (NL[:, j] ** 2)[:, None, None] * (B[j] - C[j])
        cases.append((f'R^u_{s.id}', s.id, not np.array_equal(s.R, s.R_nominal),
                      mean_trace(scenario.Q_nominal, phi_f, phi_t)))
    out = [{'what': what, 'sensor': sid, 'mismatched': bool(mis), 'mean_trace_sigma_t': value,
            'delta_trace_sigma_t': value - base, 'relative': (value - base) / base}
           for what, sid, mis, value in cases]
    out.sort(key=lambda e: e['delta_trace_sigma_t'])
    for rank, e in enumerate(out, start=1):
        e['rank'] = rank
    return base, out


@dataclass(frozen=True)
class Design:
    """
    The design answers of one scenario (see the module docstring); traces of posteriors.

    by_L: one dict per L = 0..L_max with 'L', 'exists', 'problem' and arrays (N,) 'sigma',
    'sigma_f', 'sigma_t' (None without a steady state). L_within: {id: {'sigma', 'sigma_t',
    'sigma_t_levels_off_at'}}. inflation / sensitivity: None (with `problem`) when the
    scenario's L has no steady state.
    """

    L: int
    L_max: int
    eps: float
    compared: str
    centralised: dict
    limit: dict
    by_L: list
    L_within: dict
    inflation: dict
    mean_trace_sigma_t: float
    sensitivity: list
    problem: str = None


def _within(values, reference, eps):
    return [v is not None and abs(v - reference) <= eps * reference for v in values]


def design(scenario, L_max=DEFAULT_L_MAX, eps=DEFAULT_EPS):
    """Return the `Design` of a scenario (it needs the actual covariances); see the module doc."""
    require_actual(scenario, 'design')
    if L_max < 0 or not eps >= 0:
        raise ValueError(f'design: need L_max >= 0 and eps >= 0, got {L_max}, {eps}')
    ref = centralised(scenario)
    ref['trace'] = float(_trace(ref['posterior']))
    ref['trace_prior'] = float(_trace(ref['prior']))
    try:
        limit = centralised(scenario, nominal=True)
        limit['trace'] = float(_trace(limit['posterior']))
    except NotStabilisableError:
        limit = None
    by_L = []
    for L in range(L_max + 1):
        try:
            ss = steady_state(scenario, L)
        except NotStabilisableError as err:
            by_L.append({'L': L, 'exists': False, 'problem': str(err), 'sigma': None,
                         'sigma_f': None, 'sigma_t': None})
            continue
        by_L.append({'L': L, 'exists': True, 'problem': None, 'sigma': _trace(ss.sigma),
                     'sigma_f': _trace(ss.sigma_f), 'sigma_t': _trace(ss.sigma_t)})
    L_within = {}
    for i, s in enumerate(scenario.sensors):
        col = {name: [None if e[name] is None else float(e[name][i]) for e in by_L]
               for name in ('sigma', 'sigma_t')}
        L_within[s.id] = {
            'sigma': smallest_from(_within(col['sigma'], ref['trace'], eps)),
            'sigma_t': smallest_from(_within(col['sigma_t'], ref['trace'], eps)),
            'sigma_t_levels_off_at': None if limit is None else smallest_from(
                _within(col['sigma_t'], limit['trace'], eps))}
    try:
        infl = inflation(scenario)
        base, sens = sensitivity(scenario)
        problem = None
    except NotStabilisableError as err:
        infl, base, sens, problem = None, None, None, str(err)
    return Design(L=scenario.L, L_max=L_max, eps=eps, compared=COMPARED, centralised=ref,
                  limit=limit, by_L=by_L, L_within=L_within, inflation=infl,
                  mean_trace_sigma_t=base, sensitivity=sens, problem=problem)
