"""
Batched solvers for the steady states: the information-form DARE and the Stein equation.

Every sensor of a scenario has its own equation of the same size n, so the solvers work on
stacks (N, n, n) at once with doubling iterations (a handful of batched numpy calls per
iteration, quadratic convergence), and fall back to scipy for any member that does not
converge:

- `information_dare(F, Q, Phi)`: the stabilising X of X = F (X^-1 + Phi)^-1 F^T + Q, i.e.
  X = F X (I + Phi X)^-1 F^T + Q, by the structure-preserving doubling algorithm (SDA) for
  X = A^T X (I + G X)^-1 A + H with A = F^T, G = Phi, H = Q:

      A' = A (I + G H)^-1 A,   G' = G + A (I + G H)^-1 G A^T,   H' = H + A^T H (I + G H)^-1 A

  H converges to X at the rate rho^(2^k), rho the spectral radius of the closed loop; the
  fallback is scipy.linalg.solve_discrete_are on a factor of Phi over its range.
- `stein(A, C)`: X = A X A^T + C for Schur-stable A: for n < 10 one batched solve of the
  Kronecker form (as scipy does at these sizes), beyond by doubling (X' = X + A X A^T,
  A' = A A) with scipy.linalg.solve_discrete_lyapunov as the fallback.
"""

import numpy as np

from .linalg import sym

MAX_DOUBLINGS = 60
TOL = 1e-15
KRON_MAX = 10


def _t(A):
    return np.swapaxes(A, -1, -2)


def _stack(X, N, n):
    return np.ascontiguousarray(np.broadcast_to(np.asarray(X, dtype=float), (N, n, n)))


def scipy_information_dare(F, Q, Phi):
    """
    Return the stabilising prior X of X = F (X^-1 + Phi)^-1 F^T + Q with scipy (one sensor).

    scipy's solve_discrete_are(F^T, H^T, Q, R) solves the Kalman prior DARE for a measurement
    (H, R); Phi is factored as H^T R^-1 H over its range so rank-deficient Phi works.
    """
    from scipy import linalg    # only for the fallback: the sensors never load scipy

    lam, V = np.linalg.eigh(sym(Phi))
    keep = lam > 1e-12 * max(1.0, lam.max(initial=0.0))
    if not keep.any():
        return sym(linalg.solve_discrete_lyapunov(F, Q))
    H = V[:, keep].T
    R = np.diag(1.0 / lam[keep])
    return sym(linalg.solve_discrete_are(F.T, H.T, Q, R))


def information_dare(F, Q, Phi):
    """
    Return the stabilising priors X (N, n, n) of X = F (X^-1 + Phi_i)^-1 F^T + Q_i.

    `Phi` is (N, n, n); `Q` is (n, n) or (N, n, n). Members for which the doubling does not
    converge (or is not finite) are solved again with `scipy_information_dare`.
    """
    Phi = np.asarray(Phi, dtype=float)
    N, n = Phi.shape[0], Phi.shape[-1]
    F = np.asarray(F, dtype=float)
    A = _stack(F.T, N, n)
    G = sym(Phi).copy()
    H = sym(_stack(Q, N, n))
    eye = np.eye(n)
    done = np.zeros(N, dtype=bool)
    for _ in range(MAX_DOUBLINGS):
        W = eye + G @ H
        T = np.linalg.solve(W, np.concatenate([A, G], axis=-1))
        TA, TG = T[..., :n], T[..., n:]
        H_new = sym(H + _t(A) @ H @ TA)
        G = sym(G + A @ TG @ _t(A))
        A = A @ TA
        change = np.linalg.norm(H_new - H, axis=(1, 2))
        H = H_new
        done = change <= TOL * np.linalg.norm(H, axis=(1, 2))
        if done.all() or not np.isfinite(H).all():
            break
    bad = ~done | ~np.isfinite(H).reshape(N, -1).all(axis=1)
    for i in np.flatnonzero(bad):
        Qi = Q if np.ndim(Q) == 2 else Q[i]
        H[i] = scipy_information_dare(F, np.asarray(Qi, dtype=float), Phi[i])
    return H


def stein(A, C):
    """
    Return X (N, n, n) solving X = A_i X A_i^T + C_i for Schur-stable A_i (N, n, n).

    `C` is (n, n) or (N, n, n). For n < KRON_MAX all members are solved at once through the
    Kronecker form (I - A kron A) vec(X) = vec(C), the method scipy's solve_discrete_lyapunov
    uses at these sizes; larger n by doubling (X' = X + A X A^T, A' = A A), with scipy for any
    member that does not converge.
    """
    A = np.array(A, dtype=float)
    N, n = A.shape[0], A.shape[-1]
    C = _stack(C, N, n)
    if n < KRON_MAX:
        K = np.eye(n * n) - np.einsum('iab,icd->iacbd', A, A).reshape(N, n * n, n * n)
        return sym(np.linalg.solve(K, C.reshape(N, n * n, 1)).reshape(N, n, n))
    X = C.copy()
    Ak = A.copy()
    done = np.zeros(N, dtype=bool)
    for _ in range(MAX_DOUBLINGS):
        step = Ak @ X @ _t(Ak)
        X = X + step
        Ak = Ak @ Ak
        done = np.linalg.norm(step, axis=(1, 2)) <= TOL * np.linalg.norm(X, axis=(1, 2))
        if done.all() or not np.isfinite(X).all():
            break
    X = sym(X)
    bad = ~done | ~np.isfinite(X).reshape(N, -1).all(axis=1)
    if bad.any():
        from scipy import linalg    # only for the fallback

        for i in np.flatnonzero(bad):
            X[i] = sym(linalg.solve_discrete_lyapunov(A[i], C[i]))
    return X
