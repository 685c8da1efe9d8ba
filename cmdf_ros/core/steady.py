"""
Steady states of the three indices and the trace bounds of the paper's Section V.

For constant covariances and a fixed L, sensor i's nominal index converges (Theorem
`eq therotem convergence`, under Assumption 4) to the stabilising solution of the DARE
(eq. riccatic t 2), in information form

    Sigma^f-bar = F Sigma^f F^T + Q^u,    Sigma^f = ((Sigma^f-bar)^-1 + Phi^f)^-1,

the standard index to the same equation with (Q, Phi), and the error covariance to the Lyapunov
equation (eq. riccatic t 1)

    Sigma^t-bar = F-bar Sigma^t-bar F-bar^T + F Sigma^f Phi^t Sigma^f F^T + Q,
    F-bar = F (I - K^f H~) = F Sigma^f (Sigma^f-bar)^-1.

Bars are priors (k|k-1), plain names posteriors (k|k), as in the paper.

Trace bound (Theorem `theorem sigmaf sigmat bound`). Exactly,

    Tr(Sigma^t-bar) - Tr(Sigma^f-bar) = <S, Phi^t - Phi^f> - <P, Delta Q>,
    S = Sigma^f F^T P F Sigma^f,   P = F-bar^T P F-bar + I,
    Phi^t - Phi^f = sum_j lbar_ij A_j - sum_j (N l_ij)^2 D_j,

with A_j = H_j^T (R^u_j)^-1 H_j, D_j = H_j^T (R^u_j)^-1 Delta R_j (R^u_j)^-1 H_j and
lbar_ij = (N l_ij)^2 - N l_ij. Cauchy-Schwarz then gives |difference| <= rho with

    rho = sum_j |lbar_ij| ||S||_F ||A_j||_F + ||M||_F ||Delta R-bar||_F + ||P||_F ||Delta Q||_F,
    M   = (R~^u(L))^-1 H~^(L) S (H~^(L))^T (R~^u(L))^-1     (blocks N l_ij (R^u_j)^-1 H_j S ...).

The printed theorem differs in three places (see `rho_printed`, kept for comparison): (1) it
uses S = F Sigma^f P Sigma^f F^T, a transposition slip in vec(ABC) = (C^T kron A) vec(B)
(equal only when the matrices commute, e.g. for scalar states); (2) it weights the first sum
with lbar_ij, which is negative for 0 < N l_ij < 1, where a bound on a sum of terms of either
sign needs |lbar_ij|; (3) read literally, with R~^u_i, H~_i as written, its Delta R term lacks
the consensus factors N l_ij. (3) is a matter of reading: Section III defines only
R~^u(L)_i (blocks R^u_j / (N l_ij)), and the proof needs those factors; read so, the printed
Delta R term is the one used here. `rho_printed` keeps the literal reading, which fails on
random multi-dimensional systems; with the (L) reading the printed bound fails only where
the signed lbar makes rho negative (docs/PAPER_CHECKS.md).

rho's Delta R term needs ||M||_F of a block matrix with N_i^2 blocks; it is computed from the
n x n matrix B_i = sum_j c_ij^2 H_j^T (R^u_j)^-2 H_j as ||Lam^(1/2) V^T S V Lam^(1/2)||_F
(B_i = V Lam V^T), without forming M.

Without the actual covariances (``Scenario.has_actual`` False) `steady_state` returns the
nominal part only, what the filters converge to: Sigma^f (prior and posterior), F-bar and P;
Sigma, Sigma^t and the bounds (which need Q and R_j) are None.
"""

from dataclasses import dataclass

import numpy as np

from .errors import NotStabilisableError
from .indices import phi_terms, sensor_terms
from .linalg import sym
from .riccati import information_dare, stein


def unobservable_modes(F, Phi, unstable_only=True, tol=1e-9):
    """
    Return the eigenvalues of F not seen through the information matrix Phi (PBH test).

    (F, H) is detectable iff no eigenvalue with |lambda| >= 1 leaves rank [lambda I - F; H] < n;
    Phi = H^T R^-1 H has the null space of H, so the test runs on Phi itself.
    """
    n = F.shape[0]
    scale = max(1.0, np.abs(F).max(), np.abs(Phi).max())
    modes = []
    for lam in np.linalg.eigvals(F):
        if unstable_only and abs(lam) < 1.0 - 1e-12:
            continue
        M = np.vstack([lam * np.eye(n) - F, Phi.astype(complex)])
        sv = np.linalg.svd(M, compute_uv=False)
        lam = complex(lam)
        # A repeated eigenvalue is one mode of the message, not one per multiplicity.
        if sv.min() <= tol * scale and all(abs(lam - m) > 1e-9 * scale for m in modes):
            modes.append(lam)
    return modes


def observability_rank(F, H):
    """Return the rank of the observability matrix [H; H F; ...; H F^(n-1)]."""
    n = F.shape[0]
    blocks, M = [], np.asarray(H, dtype=float)
    for _ in range(n):
        blocks.append(M)
        M = M @ F
    return int(np.linalg.matrix_rank(np.vstack(blocks)))


@dataclass(frozen=True)
class SteadyState:
    """
    Steady states and bounds of every sensor; arrays (N, ...), traces of the priors.

    Without the actual covariances sigma_prior, sigma, sigma_t_prior, sigma_t and the four
    bound fields are None (`has_actual` False).
    """

    L: int
    sigma_prior: np.ndarray
    sigma: np.ndarray
    sigma_f_prior: np.ndarray
    sigma_f: np.ndarray
    sigma_t_prior: np.ndarray
    sigma_t: np.ndarray
    F_bar: np.ndarray            # F (I - K^f H~), Schur stable
    P: np.ndarray                # P = F_bar^T P F_bar + I
    rho: np.ndarray              # (N,) corrected bound radius
    trace_bound: np.ndarray      # (N, 2) [lower, upper] on Tr(sigma_t_prior)
    rho_printed: np.ndarray      # (N,) the theorem as printed, for comparison
    trace_bound_printed: np.ndarray
    trace_gap: np.ndarray = None  # (N,) Tr(sigma_t_prior) - Tr(sigma_f_prior), within +-rho

    @property
    def has_actual(self):
        """Tell whether the quantities that need the actual covariances were computed."""
        return self.sigma is not None


def assumption4_problems(scenario, L=None):
    """Return one message per sensor whose nominal fused model breaks Assumption 4."""
    terms = phi_terms(scenario, L)
    problems = []
    for i in range(scenario.N):
        modes = unobservable_modes(scenario.F, terms.phi_f[i])
        if modes:
            shown = ', '.join(f'{m.real:g}' if abs(m.imag) < 1e-12 else f'{m:g}' for m in modes)
            problems.append(f'sensor {i + 1} at L={terms.L}: mode {shown} of F unseen')
    return problems


def steady_state(scenario, L=None):
    """
    Return the `SteadyState` of every sensor at L (default: the scenario's L).

    Raises NotStabilisableError when Assumption 4 fails for some sensor: then the nominal DARE
    has no stabilising solution and no steady state exists. Without the actual covariances
    only the nominal part is computed (see the module docstring). All sensors are solved at
    once (core.riccati: batched doubling, scipy as the fallback).
    """
    problems = assumption4_problems(scenario, L)
    if problems:
        raise NotStabilisableError(
            'no stabilising solution (Assumption 4 fails: (F, H~) is not detectable, a mode of F '
            'with |lambda| >= 1 is not seen by the measurements a sensor fuses): '
            + '; '.join(problems))
    terms = phi_terms(scenario, L)
    out = nominal_steady(scenario.F, scenario.Q_nominal, terms.phi_f, terms.L)
    out['P'] = stein(np.swapaxes(out['F_bar'], -1, -2), np.eye(scenario.n))
    if scenario.Q is None or terms.phi is None:
        out.update(dict.fromkeys(('sigma_prior', 'sigma', 'sigma_t_prior', 'sigma_t')))
        return SteadyState(L=terms.L, rho=None, trace_bound=None, rho_printed=None,
                           trace_bound_printed=None, **_without(out, 'G'))
    return _with_actual(scenario, terms, out)


def _without(d, *keys):
    return {k: v for k, v in d.items() if k not in keys}


def nominal_steady(F, Q_nominal, phi_f, L=None):
    """
    Return the nominal steady state of stacked Phi^f (N, n, n) as a dict of (N, n, n) arrays.

    Keys sigma_f_prior, sigma_f, G (= I - K^f H~) and F_bar (= F G). Raises
    NotStabilisableError naming the first sensor whose F_bar is not Schur stable (`L` only
    labels the message).
    """
    sfp = information_dare(F, Q_nominal, phi_f)
    sf = sym(np.linalg.inv(np.linalg.inv(sfp) + phi_f))
    G = sf @ np.linalg.inv(sfp)
    Fb = F @ G
    radius = np.abs(np.linalg.eigvals(Fb)).max(axis=-1)
    for i in np.flatnonzero(radius >= 1.0)[:1]:
        raise NotStabilisableError(
            f'sensor {i + 1} at L={L}: the steady-state filter F(I - K H~) is not '
            'Schur stable; the error covariance has no steady state')
    return {'sigma_f_prior': sfp, 'sigma_f': sf, 'G': G, 'F_bar': Fb}


def error_steady(F, Q, nominal, phi_t):
    """
    Return (Sigma^t prior, Sigma^t) (N, n, n) of a `nominal_steady` under the actual Q.

    Sigma^t-bar = F-bar Sigma^t-bar F-bar^T + F Sigma^f Phi^t Sigma^f F^T + Q and
    Sigma^t = G Sigma^t-bar G^T + Sigma^f Phi^t Sigma^f, with Phi^t (N, n, n).
    """
    sf, G = nominal['sigma_f'], nominal['G']
    noise = sf @ phi_t @ sf
    stp = stein(nominal['F_bar'], sym(F @ noise @ F.T + Q))
    return stp, sym(G @ stp @ np.swapaxes(G, -1, -2) + noise)


def _with_actual(scenario, terms, out):
    """Fill in Sigma, Sigma^t and the bounds of a steady state whose nominal part is done."""
    F, Q = scenario.F, scenario.Q
    sp = information_dare(F, Q, terms.phi)
    out['sigma_prior'] = sp
    out['sigma'] = sym(np.linalg.inv(np.linalg.inv(sp) + terms.phi))
    out['sigma_t_prior'], out['sigma_t'] = error_steady(F, Q, out, terms.phi_t)
    rho, rho_printed = _rho(scenario, terms, out['sigma_f'], out['P'])
    tf = np.trace(out['sigma_f_prior'], axis1=1, axis2=2)
    bound = np.stack([np.maximum(0.0, tf - rho), tf + rho], axis=1)
    bound_printed = np.stack([np.maximum(0.0, tf - rho_printed), tf + rho_printed], axis=1)
    gap = np.trace(out['sigma_t_prior'], axis1=1, axis2=2) - tf
    return SteadyState(L=terms.L, rho=rho, trace_bound=bound, rho_printed=rho_printed,
                       trace_bound_printed=bound_printed, trace_gap=gap, **_without(out, 'G'))


def _weighted_norm(B, S):
    """
    Return ||M||_F for M = Gs S Gs^T with Gs^T Gs = B (batched), without forming M.

    ||Gs S Gs^T||_F^2 = Tr(S B S B) = ||Lam^(1/2) V^T S V Lam^(1/2)||_F^2 for B = V Lam V^T.
    """
    lam, V = np.linalg.eigh(sym(B))
    root = np.sqrt(np.maximum(lam, 0.0))
    C = np.swapaxes(V, -1, -2) @ S @ V
    return np.linalg.norm(root[..., :, None] * C * root[..., None, :], axis=(-2, -1))


def _rho(scenario, terms, sf, P):
    """
    Return (corrected rho, printed rho) (N,) of every sensor; see the module docstring.

    The Delta R term needs ||M||_F of the block matrix M with blocks
    c_ij c_ik (R^u_j)^-1 H_j S H_k^T (R^u_k)^-1 over the fused j, k (c = N l_ij corrected,
    1 printed): that is `_weighted_norm` of B_i = sum_j c_ij^2 H_j^T (R^u_j)^-2 H_j.
    """
    F = scenario.F
    fro = np.linalg.norm
    NL = scenario.N * terms.WL
    active = NL != 0.0
    lbar = NL ** 2 - NL
    A, _, _, _ = sensor_terms(scenario)
    E, dR2 = [], []
    for s in scenario.sensors:
        G0 = np.linalg.solve(s.R_nominal, s.H)
        E.append(G0.T @ G0)
        dR2.append(fro(s.R_nominal - s.R) ** 2)
    E = np.array(E)
    S = sf @ F.T @ P @ F @ sf
    S_printed = F @ sf @ P @ sf @ F.T
    dR_norm = np.sqrt(np.where(active, np.array(dR2)[None, :], 0.0).sum(axis=1))
    tail_q = fro(P, axis=(1, 2)) * fro(scenario.Q_nominal - scenario.Q)
    norm_A = fro(A, axis=(1, 2))
    B_L = np.einsum('ij,jab->iab', np.where(active, NL ** 2, 0.0), E)
    B_0 = np.einsum('ij,jab->iab', active.astype(float), E)
    rho = (np.abs(lbar) @ norm_A * fro(S, axis=(1, 2))
           + _weighted_norm(B_L, S) * dR_norm + tail_q)
    rho_printed = (np.where(active, lbar, 0.0) @ norm_A * fro(S_printed, axis=(1, 2))
                   + _weighted_norm(B_0, S_printed) * dR_norm + tail_q)
    return rho, rho_printed
