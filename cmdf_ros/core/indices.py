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

The Loewner order (`loewner`, `relation`, `RELATION_TOL`) lives in core.relations and is
re-exported here, where it always was.
"""

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .actual import ActualCovariancesUnknown
from .linalg import sym
from .relations import difference, loewner, relation, RELATION_TOL, relation_texts
from .relations import semidefinite

__all__ = ['difference', 'index_recursion', 'index_step', 'loewner', 'one_step', 'phi_f_of',
           'phi_terms', 'phi_terms_from_coefficients', 'PhiTerms', 'Recursion', 'relation',
           'RELATION_TOL', 'relation_texts', 'relations', 'semidefinite', 'sensor_terms']


def _inv(A):
    return sym(np.linalg.inv(A))


def _nominal_information(s):
    """Return A_j = H_j^T (R^u_j)^-1 H_j of sensor `s` (what its filter believes)."""
    return s.H.T @ np.linalg.solve(s.R_nominal, s.H)


def sensor_terms(scenario):
    """
    Return the per-sensor matrices (A, B, C, D), each (N, n, n), defined in the module doc.

    B, C and D are None when the scenario does not give the actual covariances.
    """
    if not scenario.has_actual:
        A = [_nominal_information(s) for s in scenario.sensors]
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


def phi_f_of(scenario, i, L=None):
    """
    Return Phi^f_i = sum_j N l_ij A_j of sensor i alone (row i of `phi_terms`' phi_f).

    The row e_i^T W^L as L vector products and A_j only where l_ij > 0: what a sensor
    needs for its own covariance check, without the N x N power and the N sensors' terms
    (at N = 100 a tenth of a sensor_group's start, ten times per process).
    """
    row = np.eye(scenario.N)[scenario.sensor_index(i)]
    L = scenario.L if L is None else int(L)
    if L < 0:
        raise ValueError(f'L: must be >= 0, got {L}')
    for _ in range(L):
        row = row @ scenario.W
    out = np.zeros((scenario.n, scenario.n))
    for j in np.flatnonzero(row):
        out += scenario.N * row[j] * _nominal_information(scenario.sensors[j])
    return sym(out)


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


class _Stepper:
    """
    One step of the recursions of every sensor, with what does not change precomputed.

    The posteriors are stacked as (Sigma^f, Sigma, Sigma^t) (nominal only: Sigma^f). Priors
    come from products with kron(F, F) on the flattened posteriors (vec(F X F^T) =
    (F kron F) vec(X)), upper triangle only, so they are exactly symmetric; Sigma^f has a
    product of its own, so that it is computed the same way, bit for bit, with or without the
    actual covariances. The two posteriors of the information form come from one batched
    inverse, (P^-1 + Phi)^-1 = (I + P Phi)^-1 P, symmetrised as (X + X^T) / 2, and the
    inverse for Sigma^f is the gain factor G = Sigma^f_{k|k} (Sigma^f_{k|k-1})^-1 =
    (I + Sigma^f_{k|k-1} Phi^f)^-1 = I - K^f H~. `index_step` and `index_recursion` run this
    very arithmetic, so the monitor's indices equal the recursion's bit for bit.
    """

    ORDER = ('sigma_f', 'sigma', 'sigma_t')

    def __init__(self, scenario, terms):
        F = np.asarray(scenario.F, dtype=float)
        N, n = scenario.N, scenario.n
        self.N, self.n = N, n
        rows, cols = np.triu_indices(n)
        upper = rows * n + cols
        index = np.empty((n, n), dtype=int)
        index[rows, cols] = index[cols, rows] = np.arange(len(upper))
        self.upper_to_full = index.ravel()
        self.FF = np.ascontiguousarray(np.kron(F, F).T[:, upper])
        self.eye = np.eye(n)
        self.terms = terms
        self.actual = scenario.Q is not None and terms.phi is not None
        if self.actual:
            Q = np.stack([scenario.Q_nominal, scenario.Q, scenario.Q])
            self.phi = np.stack([terms.phi_f, terms.phi])          # (2, N, n, n)
            self.groups = (slice(0, 1), slice(1, 3))
        else:
            Q = np.asarray(scenario.Q_nominal)[None]
            self.phi = terms.phi_f[None]
            self.groups = (slice(0, 1),)
        self.Q = Q.reshape(len(Q), 1, n * n)[..., upper]

    @staticmethod
    def symmetric(X, out):
        """Write (X + X^T) / 2 (batched) into out; return out."""
        np.add(X, np.swapaxes(X, -1, -2), out=out)
        out *= 0.5
        return out

    def priors(self, post, out=None):
        """Return F X F^T + Q of stacked posteriors (m, N, n, n) (into out when given)."""
        N, n = self.N, self.n
        out = np.empty_like(post) if out is None else out
        for group in self.groups:
            block = post[group]
            count = block.shape[0]
            upper = (block.reshape(count * N, n * n) @ self.FF).reshape(count, N, -1)
            upper += self.Q[group]
            np.take(upper, self.upper_to_full, axis=-1, out=out[group].reshape(count, N, n * n),
                    mode='clip')
        return out

    def step(self, post, prior_out=None, post_out=None, prop_out=None):
        """
        Advance stacked posteriors (3, N, n, n) in the order ORDER (nominal only: 1).

        Returns (priors, posteriors, G, propagated): G = I - K^f H~ (N, n, n) and
        propagated = G Sigma^t_{k|k-1} G^T (None without the actual covariances). The
        results go into the contiguous arrays *_out when given.
        """
        prior = self.priors(post, prior_out)
        m = len(self.phi)
        info = np.linalg.inv(self.eye + prior[:m] @ self.phi)
        out = np.empty_like(prior) if post_out is None else post_out
        self.symmetric(info @ prior[:m], out[:m])
        G = info[0]
        if not self.actual:
            return prior, out, G, None
        sf = out[0]
        propagated = np.matmul(G @ prior[2], np.swapaxes(G, -1, -2), out=prop_out)
        self.symmetric(propagated + sf @ self.terms.phi_t @ sf, out[2])
        return prior, out, G, propagated


def _r_ts(terms, sigma_f):
    """Return R^ts = Sf Phi^ts Sf (batched)."""
    return sym(sigma_f @ terms.phi_ts @ sigma_f)


def _st_tilde(terms, sigma_f, propagated):
    """Return Sigma~^t = G St_prior G^T + Sf Phi~ Sf (batched)."""
    return sym(propagated + sigma_f @ terms.phi_tilde @ sigma_f)


def _stepper(scenario, terms):
    """Return the `_Stepper` of (scenario, terms), kept on `terms` for the next call."""
    cached = terms.__dict__.get('_stepper')
    if cached is not None and cached[0] is scenario:
        return cached[1]
    stepper = _Stepper(scenario, terms)
    object.__setattr__(terms, '_stepper', (scenario, stepper))
    return stepper


def index_step(scenario, terms, sigma, sigma_f, sigma_t):
    """
    Advance the three indices one step from posteriors (N, n, n); return a dict of arrays.

    Keys: sigma_prior, sigma, sigma_f_prior, sigma_f, sigma_t_prior, sigma_t, gain_factor
    (G = I - K^f H~), r_ts and sigma_t_tilde (Proposition 1: Sigma^t = Sigma~^t + R^ts).
    Without the actual covariances only sigma_f_prior, sigma_f and gain_factor are computed
    (sigma and sigma_t may then be None) and the other values are None.
    """
    stepper = _stepper(scenario, terms)
    if not stepper.actual:
        prior, post, G, _ = stepper.step(np.asarray(sigma_f, dtype=float)[None])
        out = dict.fromkeys(_KEYS)
        out.update(sigma_f_prior=prior[0], sigma_f=post[0], gain_factor=G)
        return out
    prior, post, G, propagated = stepper.step(np.stack([sigma_f, sigma, sigma_t]))
    r_ts, st_tilde = _r_ts(terms, post[0]), _st_tilde(terms, post[0], propagated)
    return {'sigma_prior': prior[1], 'sigma': post[1], 'sigma_f_prior': prior[0],
            'sigma_f': post[0], 'sigma_t_prior': prior[2], 'sigma_t': post[2],
            'gain_factor': G, 'r_ts': r_ts, 'sigma_t_tilde': st_tilde}


@dataclass(frozen=True)
class Recursion:
    """
    The indices over steps k = 1..K; every array is (K, N, n, n), posteriors unless 'prior'.

    The arrays are views into the stacked (K, 3, N, n, n) storage the recursion writes.
    Without the actual covariances only sigma_f_prior and sigma_f are arrays, the rest None.
    `r_ts` and `sigma_t_tilde` (Proposition 1), which feed no later step, are computed for all
    steps at once, each when first asked for (from `propagated` = G Sigma^t_{k|k-1} G^T).
    """

    terms: PhiTerms
    sigma_prior: np.ndarray
    sigma: np.ndarray
    sigma_f_prior: np.ndarray
    sigma_f: np.ndarray
    sigma_t_prior: np.ndarray
    sigma_t: np.ndarray
    propagated: np.ndarray = field(default=None, repr=False)

    @property
    def steps(self):
        """Return K, the number of steps."""
        return self.sigma_f.shape[0]

    @cached_property
    def r_ts(self):
        """Return R^ts = Sigma^f Phi^ts Sigma^f (K, N, n, n), or None."""
        return None if self.propagated is None else _r_ts(self.terms, self.sigma_f)

    @cached_property
    def sigma_t_tilde(self):
        """Return Sigma~^t = G Sigma^t_{k|k-1} G^T + Sigma^f Phi~ Sigma^f (K, N, n, n), or None."""
        if self.propagated is None:
            return None
        return _st_tilde(self.terms, self.sigma_f, self.propagated)


_KEYS = ('sigma_prior', 'sigma', 'sigma_f_prior', 'sigma_f', 'sigma_t_prior', 'sigma_t',
         'r_ts', 'sigma_t_tilde')


def index_recursion(scenario, steps, L=None, P0=None):
    """
    Run the three index recursions for `steps` steps from Sigma_{0|0} (default P0 for all).

    `P0` may be (n, n) (shared, as in Assumption 1) or (N, n, n) per sensor. The steps run
    through `_Stepper`, the arithmetic of `index_step`.
    """
    if steps < 0:
        raise ValueError(f'steps: must be >= 0, got {steps}')
    terms = phi_terms(scenario, L)
    N, n = scenario.N, scenario.n
    stepper = _stepper(scenario, terms)
    names = _Stepper.ORDER if stepper.actual else ('sigma_f',)
    start = scenario.P0 if P0 is None else np.asarray(P0, dtype=float)
    post = np.broadcast_to(start, (len(names), N, n, n)).copy()
    # Each step writes straight into its slots; the fields are views of these arrays.
    priors = np.empty((steps, len(names), N, n, n))
    posts = np.empty((steps, len(names), N, n, n))
    propagated = np.empty((steps, N, n, n)) if stepper.actual else None
    for k in range(steps):
        stepper.step(post, priors[k], posts[k], None if propagated is None else propagated[k])
        post = posts[k]
    out = dict.fromkeys(_KEYS[:6])
    for j, name in enumerate(names):
        out[name + '_prior'] = priors[:, j]
        out[name] = posts[:, j]
    return Recursion(terms=terms, propagated=propagated, **out)


def one_step(scenario, L=None, P_prev=None):
    """Return the one-step indices under Assumption 1 (all three equal at k-1): a Recursion K=1."""
    return index_recursion(scenario, 1, L=L, P0=P_prev)


def relations(rec, k=None, tol=RELATION_TOL):
    """Return the relation text of every sensor at step index k (0-based; default: last)."""
    if rec.sigma is None:
        raise ActualCovariancesUnknown('relations (Sigma and Sigma^t)', ())
    k = rec.steps - 1 if k is None else k
    return [relation(rec.sigma[k, i], rec.sigma_f[k, i], rec.sigma_t[k, i], tol)
            for i in range(rec.sigma.shape[1])]
