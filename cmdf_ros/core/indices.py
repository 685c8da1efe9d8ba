"""
The three performance indices of CMDF under mismatched covariances (Section III of the paper).

With l^(L)_ij = [W^L]_ij and, per sensor j, A_j = H_j^T (R^u_j)^-1 H_j,
B_j = H_j^T R_j^-1 H_j, C_j = H_j^T (R^u_j)^-1 R_j (R^u_j)^-1 H_j, D_j = H_j^T (R^u_j)^-1
Delta R_j (R^u_j)^-1 H_j (Delta R_j = R^u_j - R_j):

    Phi^f_i   = sum_j N l_ij A_j                      eq. (phif)
    Phi_i     = sum_j N l_ij B_j                      eq. (phis)
    Phi^t_i   = sum_j (N l_ij)^2 C_j                  eq. (phit)
    Phi^ts_i  = sum_j ((N l_ij)^2 - N l_ij) C_j       eq. (lemma sigmat-sigma 4)
    Phibar^tf = sum_j N l_ij D_j                      Lemma (phits phit-phif)

and the recursions, all sensors at once (arrays (N, n, n)):

    Sigma_{k|k-1}   = F Sigma_{k-1|k-1} F^T + Q,   Sigma_{k|k} = (Sigma_{k|k-1}^-1 + Phi)^-1
    Sigma^f_{k|k-1} = F Sigma^f F^T + Q^u,
    Sigma^f_{k|k}   = ((Sigma^f_{k|k-1})^-1 + Phi^f)^-1
    Sigma^t_{k|k-1} = F Sigma^t F^T + Q,
    Sigma^t_{k|k}   = G Sigma^t_{k|k-1} G^T + Sigma^f_{k|k} Phi^t Sigma^f_{k|k}   (actual sigma1)
    with G = Sigma^f_{k|k} (Sigma^f_{k|k-1})^-1 = I - K^f H~.

The covariances are constant in a scenario, so the Phi terms are constant over k for a given L.

Without the actual covariances (``Scenario.has_actual`` False) only what the filters know is
computed: A_j, Phi^f and Sigma^f (with G); every quantity that needs Q or R_j (B, C, D, Phi,
Phi^t, Phi^ts, Phibar^tf, Phi~, Sigma, Sigma^t, R^ts, Sigma~^t) is None.
"""

from dataclasses import dataclass
from itertools import permutations

import numpy as np

from .actual import ActualCovariancesUnknown
from .linalg import sym


def _inv(A):
    return sym(np.linalg.inv(A))


def sensor_terms(scenario):
    """
    Return the per-sensor matrices (A, B, C, D), each (N, n, n), defined in the module doc.

    B, C and D are None when the scenario does not give the actual covariances.
    """
    if not scenario.has_actual:
        A = [s.H.T @ np.linalg.solve(s.R_nominal, s.H) for s in scenario.sensors]
        return sym(np.array(A)), None, None, None
    A, B, C, D = [], [], [], []
    for s in scenario.sensors:
        Ru_inv_H = np.linalg.solve(s.R_nominal, s.H)
        A.append(s.H.T @ Ru_inv_H)
        B.append(s.H.T @ np.linalg.solve(s.R, s.H))
        C.append(Ru_inv_H.T @ s.R @ Ru_inv_H)
        D.append(Ru_inv_H.T @ (s.R_nominal - s.R) @ Ru_inv_H)
    return tuple(sym(np.array(X)) for X in (A, B, C, D))


@dataclass(frozen=True)
class PhiTerms:
    """
    The Phi terms of every sensor for one L; arrays (N, n, n), WL = W^L (N, N).

    WL are the coefficients used, with the columns of sensors not `available` zeroed;
    `available` is the (N,) mask given (None: every sensor). Without the actual covariances
    every term but phi_f is None.
    """

    L: int
    WL: np.ndarray
    phi: np.ndarray
    phi_f: np.ndarray
    phi_t: np.ndarray
    phi_ts: np.ndarray
    phi_tf_bar: np.ndarray
    phi_tilde: np.ndarray      # sum_j N l_ij C_j, so that K R~ K^T = Sigma^f Phi~ Sigma^f
    available: np.ndarray = None


def phi_terms(scenario, L=None):
    """Return the `PhiTerms` of the scenario at L (default: the scenario's L)."""
    L = scenario.L if L is None else int(L)
    if L < 0:
        raise ValueError(f'L: must be >= 0, got {L}')
    return phi_terms_from_coefficients(scenario, np.linalg.matrix_power(scenario.W, L), L)


def phi_terms_from_coefficients(scenario, WL, L=-1, available=None):
    """
    Return the `PhiTerms` for fusion coefficients WL (N, N) in place of W^L.

    After L rounds sensor i holds U^(L)_i = sum_j [WL]_ij U^(0)_j (and the same for V), whatever
    weights produced WL: W^L in normal operation, or the product of the weights the sensors
    actually used round by round when some pairs were missing. Every index then follows with
    l^(L)_ij = [WL]_ij; `L` is only a label (-1: not a power of W).

    `available` (N,) bool marks the sensors whose measurement was used in this step; a sensor
    without one started with U^(0)_j = 0, so its terms leave every Phi, exactly as if column j
    of WL were zero.
    """
    N = scenario.N
    WL = np.asarray(WL, dtype=float)
    if WL.shape != (N, N):
        raise ValueError(f'coefficients: expected shape ({N}, {N}), got {WL.shape}')
    if not np.all(np.isfinite(WL)):
        raise ValueError('coefficients: not finite')
    if available is not None:
        available = np.array(available)
        if available.shape != (N,) or available.dtype != bool:
            raise ValueError(f'available: expected {N} booleans, got {available!r}')
        available.setflags(write=False)
        WL = np.where(available[None, :], WL, 0.0)
    A, B, C, D = sensor_terms(scenario)
    NL = N * WL

    def wsum(weights, X):
        return None if X is None else sym(np.einsum('ij,jab->iab', weights, X))

    return PhiTerms(L=L, WL=WL,
                    phi=wsum(NL, B), phi_f=wsum(NL, A), phi_t=wsum(NL ** 2, C),
                    phi_ts=wsum(NL ** 2 - NL, C), phi_tf_bar=wsum(NL, D),
                    phi_tilde=wsum(NL, C), available=available)


def _prior(F, P, Q):
    return sym(np.einsum('ab,ibc,dc->iad', F, P, F) + Q)


def index_step(scenario, terms, sigma, sigma_f, sigma_t):
    """
    Advance the three indices one step from posteriors (N, n, n); return a dict of arrays.

    Keys: sigma_prior, sigma, sigma_f_prior, sigma_f, sigma_t_prior, sigma_t, gain_factor
    (G = I - K^f H~), r_ts and sigma_t_tilde (Proposition 1: Sigma^t = Sigma~^t + R^ts).
    Without the actual covariances only sigma_f_prior, sigma_f and gain_factor are computed
    (sigma and sigma_t may then be None) and the other values are None.
    """
    F = scenario.F
    sfp = _prior(F, sigma_f, scenario.Q_nominal)
    sf_post = _inv(_inv(sfp) + terms.phi_f)
    G = sf_post @ np.linalg.inv(sfp)
    if scenario.Q is None or terms.phi is None:
        out = dict.fromkeys(_KEYS)
        out.update(sigma_f_prior=sfp, sigma_f=sf_post, gain_factor=G)
        return out
    sp = _prior(F, sigma, scenario.Q)
    stp = _prior(F, sigma_t, scenario.Q)
    s_post = _inv(_inv(sp) + terms.phi)
    propagated = G @ stp @ np.swapaxes(G, -1, -2)
    st_post = sym(propagated + sf_post @ terms.phi_t @ sf_post)
    # R^ts = K^f (R-bar - R~) K^f^T = Sigma^f Phi^ts Sigma^f: the paper's
    # eq. (lemma sigmat-sigma 2) after Sigma^f_{k|k-1} C-bar = Sigma^f_{k|k}.
    r_ts = sym(sf_post @ terms.phi_ts @ sf_post)
    st_tilde = sym(propagated + sf_post @ terms.phi_tilde @ sf_post)
    return {'sigma_prior': sp, 'sigma': s_post, 'sigma_f_prior': sfp, 'sigma_f': sf_post,
            'sigma_t_prior': stp, 'sigma_t': st_post, 'gain_factor': G, 'r_ts': r_ts,
            'sigma_t_tilde': st_tilde}


@dataclass(frozen=True)
class Recursion:
    """
    The indices over steps k = 1..K; every array is (K, N, n, n), posteriors unless 'prior'.

    Without the actual covariances only sigma_f_prior and sigma_f are arrays, the rest None.
    """

    terms: PhiTerms
    sigma_prior: np.ndarray
    sigma: np.ndarray
    sigma_f_prior: np.ndarray
    sigma_f: np.ndarray
    sigma_t_prior: np.ndarray
    sigma_t: np.ndarray
    r_ts: np.ndarray
    sigma_t_tilde: np.ndarray

    @property
    def steps(self):
        """Return K, the number of steps."""
        return self.sigma_f.shape[0]


_KEYS = ('sigma_prior', 'sigma', 'sigma_f_prior', 'sigma_f', 'sigma_t_prior', 'sigma_t',
         'r_ts', 'sigma_t_tilde')
_NOMINAL_KEYS = ('sigma_f_prior', 'sigma_f')


def index_recursion(scenario, steps, L=None, P0=None):
    """
    Run the three index recursions for `steps` steps from Sigma_{0|0} (default P0 for all).

    `P0` may be (n, n) (shared, as in Assumption 1) or (N, n, n) per sensor.
    """
    if steps < 0:
        raise ValueError(f'steps: must be >= 0, got {steps}')
    terms = phi_terms(scenario, L)
    N, n = scenario.N, scenario.n
    start = scenario.P0 if P0 is None else np.asarray(P0, dtype=float)
    start = np.broadcast_to(start, (N, n, n)).copy()
    sigma, sigma_f, sigma_t = start, start.copy(), start.copy()
    keys = _KEYS if terms.phi is not None and scenario.Q is not None else _NOMINAL_KEYS
    out = dict.fromkeys(_KEYS)
    out.update((key, np.empty((steps, N, n, n))) for key in keys)
    for k in range(steps):
        res = index_step(scenario, terms, sigma, sigma_f, sigma_t)
        for key in keys:
            out[key][k] = res[key]
        sigma, sigma_f, sigma_t = res['sigma'], res['sigma_f'], res['sigma_t']
    return Recursion(terms=terms, **out)


def one_step(scenario, L=None, P_prev=None):
    """Return the one-step indices under Assumption 1 (all three equal at k-1): a Recursion K=1."""
    return index_recursion(scenario, 1, L=L, P0=P_prev)


# Loewner order ------------------------------------------------------------------------------

RELATION_TOL = 1e-9
"""Relative tolerance of the Loewner comparisons: A <= B when eig(B - A) >= -tol * scale."""


def loewner(A, B, tol=RELATION_TOL):
    """
    Compare symmetric A and B (batched over leading axes) in the Loewner order.

    Returns an array of strings: '=' (A - B is zero within tolerance), '<=' (B - A >= 0),
    '>=' (A - B >= 0) or 'incomparable'. The tolerance is relative to the larger of the two
    spectral norms, so the verdict does not depend on the units of the state.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    ev = np.linalg.eigvalsh(sym(B - A))
    scale = np.maximum(np.abs(np.linalg.eigvalsh(sym(A))).max(axis=-1),
                       np.abs(np.linalg.eigvalsh(sym(B))).max(axis=-1))
    eps = tol * np.maximum(scale, np.finfo(float).tiny)
    ge = ev.min(axis=-1) >= -eps          # B - A >= 0  <=>  A <= B
    le = ev.max(axis=-1) <= eps           # B - A <= 0  <=>  A >= B
    out = np.where(ge & le, '=', np.where(ge, '<=', np.where(le, '>=', 'incomparable')))
    return out if out.ndim else str(out)


_NAMES = ('Sigma', 'Sigma^f', 'Sigma^t')


def relation(sigma, sigma_f, sigma_t, tol=RELATION_TOL):
    """
    Return the Loewner relation of one sensor's three posteriors as text.

    A chain such as 'Sigma <= Sigma^t <= Sigma^f' when the three are totally ordered, else the
    pairwise facts joined by ', ' with the incomparable pairs named, e.g.
    'Sigma <= Sigma^f, Sigma^t incomparable Sigma, Sigma^t incomparable Sigma^f'.
    """
    mats = (sigma, sigma_f, sigma_t)
    rel = {}
    for a in range(3):
        for b in range(a + 1, 3):
            rel[(a, b)] = loewner(mats[a], mats[b], tol)
    # a <= b for every consecutive pair of a permutation means a chain exists.
    for order in permutations(range(3)):
        ok = True
        for p in range(2):
            a, b = order[p], order[p + 1]
            r = rel[(a, b)] if a < b else _flip(rel[(b, a)])
            if r not in ('<=', '='):
                ok = False
        if ok:
            a, b, c = order
            r1 = _chain_op(rel, a, b)
            r2 = _chain_op(rel, b, c)
            return f'{_NAMES[a]} {r1} {_NAMES[b]} {r2} {_NAMES[c]}'
    parts = []
    for (a, b), r in rel.items():
        parts.append(f'{_NAMES[a]} {r} {_NAMES[b]}')
    return ', '.join(parts)


def _flip(r):
    return {'<=': '>=', '>=': '<=', '=': '=', 'incomparable': 'incomparable'}[str(r)]


def _chain_op(rel, a, b):
    r = rel[(a, b)] if a < b else _flip(rel[(b, a)])
    return '=' if r == '=' else '<='


def relations(rec, k=None, tol=RELATION_TOL):
    """Return the relation text of every sensor at step index k (0-based; default: last)."""
    if rec.sigma is None:
        raise ActualCovariancesUnknown('relations (Sigma and Sigma^t)', ())
    k = rec.steps - 1 if k is None else k
    return [relation(rec.sigma[k, i], rec.sigma_f[k, i], rec.sigma_t[k, i], tol)
            for i in range(rec.sigma.shape[1])]
