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

The printed theorem differs in three places, and fails on random multi-dimensional systems
(see `rho_printed`, kept for comparison): (1) it uses S = F Sigma^f P Sigma^f F^T, a
transposition slip in vec(ABC) = (C^T kron A) vec(B) (equal only when the matrices commute,
e.g. for scalar states); (2) it weights the first sum with lbar_ij, which is negative for
0 < N l_ij < 1, where a bound on a sum of terms of either sign needs |lbar_ij|; (3) its Delta R
term drops the consensus factors N l_ij of R~^u(L), H~^(L).

Without the actual covariances (``Scenario.has_actual`` False) `steady_state` returns the
nominal part only, what the filters converge to: Sigma^f (prior and posterior), F-bar and P;
Sigma, Sigma^t and the bounds (which need Q and R_j) are None.
"""

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from .errors import NotStabilisableError
from .indices import phi_terms, sensor_terms
from .linalg import sym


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


def _information_dare(F, Q, Phi):
    """
    Return the stabilising prior X of X = F (X^-1 + Phi)^-1 F^T + Q.

    scipy's solve_discrete_are(F^T, H^T, Q, R) solves the Kalman prior DARE for a measurement
    (H, R); Phi is factored as H^T R^-1 H over its range so rank-deficient Phi works.
    """
    lam, V = np.linalg.eigh(sym(Phi))
    keep = lam > 1e-12 * max(1.0, lam.max(initial=0.0))
    if not keep.any():
        return sym(linalg.solve_discrete_lyapunov(F, Q))
    H = V[:, keep].T
    R = np.diag(1.0 / lam[keep])
    return sym(linalg.solve_discrete_are(F.T, H.T, Q, R))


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
    only the nominal part is computed (see the module docstring).
    """
    problems = assumption4_problems(scenario, L)
    if problems:
        raise NotStabilisableError(
            'no stabilising solution (Assumption 4 fails: (F, H~) is not detectable, a mode of F '
            'with |lambda| >= 1 is not seen by the measurements a sensor fuses): '
            + '; '.join(problems))
    terms = phi_terms(scenario, L)
    F, Q, Qu = scenario.F, scenario.Q, scenario.Q_nominal
    N, n = scenario.N, scenario.n
    actual = Q is not None and terms.phi is not None
    out = {key: np.empty((N, n, n)) for key in
           ('sigma_prior', 'sigma', 'sigma_f_prior', 'sigma_f', 'sigma_t_prior', 'sigma_t',
            'F_bar', 'P')}
    eye = np.eye(n)
    for i in range(N):
        sfp = _information_dare(F, Qu, terms.phi_f[i])
        sf = sym(np.linalg.inv(np.linalg.inv(sfp) + terms.phi_f[i]))
        G = sf @ np.linalg.inv(sfp)
        Fb = F @ G
        if max(abs(np.linalg.eigvals(Fb))) >= 1.0:
            raise NotStabilisableError(
                f'sensor {i + 1} at L={terms.L}: the steady-state filter F(I - K H~) is not '
                'Schur stable; the error covariance has no steady state')
        out['sigma_f_prior'][i] = sfp
        out['sigma_f'][i] = sf
        out['F_bar'][i] = Fb
        out['P'][i] = sym(linalg.solve_discrete_lyapunov(Fb.T, eye))
    if not actual:
        for key in ('sigma_prior', 'sigma', 'sigma_t_prior', 'sigma_t'):
            out[key] = None
        return SteadyState(L=terms.L, rho=None, trace_bound=None, rho_printed=None,
                           trace_bound_printed=None, **out)
    return _with_actual(scenario, terms, out)


def _with_actual(scenario, terms, out):
    """Fill in Sigma, Sigma^t and the bounds of a steady state whose nominal part is done."""
    F, Q = scenario.F, scenario.Q
    N = scenario.N
    A, _, _, _ = sensor_terms(scenario)
    NL = N * terms.WL
    lbar = NL ** 2 - NL
    dQ = scenario.Q_nominal - Q
    rho = np.empty(N)
    rho_printed = np.empty(N)
    for i in range(N):
        sf, Fb = out['sigma_f'][i], out['F_bar'][i]
        G = sf @ np.linalg.inv(out['sigma_f_prior'][i])
        sp = _information_dare(F, Q, terms.phi[i])
        stp = sym(linalg.solve_discrete_lyapunov(Fb, F @ sf @ terms.phi_t[i] @ sf @ F.T + Q))
        out['sigma_prior'][i] = sp
        out['sigma'][i] = sym(np.linalg.inv(np.linalg.inv(sp) + terms.phi[i]))
        out['sigma_t_prior'][i] = stp
        out['sigma_t'][i] = sym(G @ stp @ G.T + sf @ terms.phi_t[i] @ sf)
        rho[i], rho_printed[i] = _rho(scenario, i, NL[i], lbar[i], A, sf, out['P'][i], dQ)
    tf = np.trace(out['sigma_f_prior'], axis1=1, axis2=2)
    bound = np.stack([np.maximum(0.0, tf - rho), tf + rho], axis=1)
    bound_printed = np.stack([np.maximum(0.0, tf - rho_printed), tf + rho_printed], axis=1)
    return SteadyState(L=terms.L, rho=rho, trace_bound=bound, rho_printed=rho_printed,
                       trace_bound_printed=bound_printed, **out)


def _rho(scenario, i, NLi, lbari, A, sf, P, dQ):
    """Return (corrected rho, printed rho) of sensor i; see the module docstring."""
    F = scenario.F
    fro = np.linalg.norm
    S = sf @ F.T @ P @ F @ sf
    S_printed = F @ sf @ P @ sf @ F.T
    active = [j for j in range(scenario.N) if NLi[j] != 0.0]
    # Blocks of (R~^u)^-1 H~ (one per fused sensor j), with and without the consensus factors.
    G_L = [NLi[j] * np.linalg.solve(scenario.sensors[j].R_nominal, scenario.sensors[j].H)
           for j in active]
    G_0 = [np.linalg.solve(scenario.sensors[j].R_nominal, scenario.sensors[j].H) for j in active]
    dR_norm = np.sqrt(sum(fro(scenario.sensors[j].R_nominal - scenario.sensors[j].R) ** 2
                          for j in active))
    M_L = np.block([[a @ S @ b.T for b in G_L] for a in G_L])
    M_0 = np.block([[a @ S_printed @ b.T for b in G_0] for a in G_0])
    tail_q = fro(P) * fro(dQ)
    rho = (sum(abs(lbari[j]) * fro(S) * fro(A[j]) for j in active)
           + fro(M_L) * dR_norm + tail_q)
    rho_printed = (sum(lbari[j] * fro(S_printed) * fro(A[j]) for j in active)
                   + fro(M_0) * dR_norm + tail_q)
    return rho, rho_printed
