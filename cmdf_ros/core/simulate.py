"""
Seeded simulation of the plant under the actual covariances, and Monte Carlo checks.

    x_{k+1} = F x_k + w_k,   w_k ~ N(0, Q)        (actual Q, not Q^u)
    y_{i,k} = H_i x_k + v_{i,k},   v_{i,k} ~ N(0, R_i)

The initial truth is drawn as x_0 ~ N(x0, P0), so that the filter's initial estimate x0 has
error covariance P0 = Sigma^t_{0|0}. The draw order is fixed (x_0; then per step w, v_1..v_N
from one Generator), so the ROS plant node and the offline tools produce the same numbers
from the same seed. Nothing can be simulated without the actual covariances: `Plant`,
`simulate` and `monte_carlo` then raise core.actual.ActualCovariancesUnknown.

`monte_carlo` simulates the estimation errors directly (the error recursion of `_mc_errors`
needs only w and v), never truth minus estimate, so unstable models (F = 2) work for any
number of steps; `MonteCarloResult.problems` says when something still leaves the float64
range (a diverging filter).
"""

import numpy as np

from .actual import require_actual
from .indices import index_recursion


def _gaussian(rng, cov_chol, size=None):
    """Return N(0, C) draws from the Cholesky factor of C."""
    m = cov_chol.shape[0]
    shape = (m,) if size is None else (size, m)
    return rng.standard_normal(shape) @ cov_chol.T


def factor(C):
    """
    Return a lower-triangular L with L L^T = C, for C positive semidefinite.

    numpy's Cholesky factor when C is positive definite (so the draws of every scenario with
    definite covariances are what they always were); otherwise the same elimination with the
    columns of zero pivots left zero, e.g. for the rank-1 blocks of a constant-velocity Q.
    """
    try:
        return np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        pass
    C = np.array(C, dtype=float)
    n = C.shape[0]
    tol = 1e-12 * max(1.0, float(np.abs(C).max()))
    L = np.zeros((n, n))
    for j in range(n):
        pivot = C[j, j] - L[j, :j] @ L[j, :j]
        if pivot < -tol:
            raise np.linalg.LinAlgError(f'not positive semidefinite (pivot {pivot:.3g})')
        if pivot <= tol:
            continue
        L[j, j] = np.sqrt(pivot)
        L[j + 1:, j] = (C[j + 1:, j] - L[j + 1:, :j] @ L[j, :j]) / L[j, j]
    return L


class Plant:
    """The true target and its sensors under the actual noise covariances."""

    def __init__(self, scenario, rng):
        """
        Draw x_0 ~ N(x0, P0) from `rng` (a numpy Generator, seeded by the caller).

        Raises ActualCovariancesUnknown when the scenario lacks Q or some R_i.
        """
        require_actual(scenario, 'simulate')
        self.scenario = scenario
        self.rng = rng
        self._chol_Q = factor(scenario.Q)
        self._chol_R = [factor(s.R) for s in scenario.sensors]
        self.x = scenario.x0 + _gaussian(rng, np.linalg.cholesky(scenario.P0))
        self.k = 0

    def step(self):
        """Advance one step; return (x_k, [y_{1,k}, ..., y_{N,k}])."""
        s = self.scenario
        self.x = s.F @ self.x + _gaussian(self.rng, self._chol_Q)
        ys = [sen.H @ self.x + _gaussian(self.rng, c) for sen, c in zip(s.sensors, self._chol_R)]
        self.k += 1
        return self.x.copy(), ys


def simulate(scenario, steps, seed):
    """Return (truth (K+1, n) with truth[0] = x_0, measurements[k-1][i-1] = y_{i,k})."""
    plant = Plant(scenario, np.random.default_rng(seed))
    truth = [plant.x.copy()]
    measurements = []
    for _ in range(steps):
        x, ys = plant.step()
        truth.append(x)
        measurements.append(ys)
    return np.array(truth), measurements


ERROR_LIMIT = 1e150
"""Largest |error| the Monte Carlo trusts: beyond it e e^T, summed over runs, overflows."""


def _mc_errors(scenario, runs, steps, rng, L, progress=None):
    """
    Return the estimation errors e_{i,k|k} (runs, K, N, n) of CMDF over `runs` realisations.

    The filter is linear and its gains do not depend on the data (Sigma^f is deterministic),
    so the error is simulated directly, with no truth to subtract: from the estimate of eq.
    (cal xf), x_{k|k} = Sigma^f_{k|k} ((Sigma^f_{k|k-1})^-1 F x_{k-1|k-1}
    + sum_j N l^(L)_ij H_j^T (R^u_j)^-1 y_j), with y_j = H_j x_k + v_j, x_k = F x_{k-1} + w
    and Sigma^f_{k|k} ((Sigma^f_{k|k-1})^-1 + Phi^f) = I,

        e_{k|k} = G_k (F e_{k-1|k-1} + w_{k-1}) - Sigma^f_{k|k} sum_j l_ij N H_j^T (R^u_j)^-1 v_j

    with G_k = Sigma^f_{k|k} (Sigma^f_{k|k-1})^-1 = I - K^f H~ and e_{0|0} = x_0 - x0. The draws
    are those of the plant, in its order (x_0; per step w, v_1..v_N), so the errors equal
    truth minus estimate wherever the truth can be represented (F = 2 makes x_k grow like
    2^k, whose float64 rounding swamps the noise after about 40 steps; the errors do not grow).
    """
    s = scenario.with_L(L) if L is not None else scenario
    N, n = s.N, s.n
    WL = np.linalg.matrix_power(s.W, s.L)
    rec = index_recursion(s, steps)
    # G^T = (Sigma^f_{k|k-1})^-1 Sigma^f_{k|k}, both symmetric.
    gains = np.swapaxes(np.linalg.solve(rec.sigma_f_prior, rec.sigma_f), -1, -2)
    chol_Q = factor(s.Q)
    chol_R = [factor(sen.R) for sen in s.sensors]
    # B_j = N H_j^T (R^u_j)^-1 maps v_j to its part of the round-0 V_j.
    B = [N * np.linalg.solve(sen.R_nominal, sen.H).T for sen in s.sensors]
    e = np.broadcast_to(_gaussian(rng, np.linalg.cholesky(s.P0), runs)[:, None, :],
                        (runs, N, n))
    errors = np.empty((runs, steps, N, n))
    for k in range(steps):
        w = _gaussian(rng, chol_Q, runs)                                   # (runs, n)
        V0 = np.stack([_gaussian(rng, c, runs) @ b.T for c, b in zip(chol_R, B)], axis=1)
        VL = np.einsum('ij,rjn->rin', WL, V0)                              # (runs, N, n)
        pred = e @ s.F.T + w[:, None, :]
        e = (np.einsum('iab,rib->ria', gains[k], pred)
             - np.einsum('iab,rib->ria', rec.sigma_f[k], VL))
        errors[:, k] = e
        if progress is not None:
            progress(k + 1, steps)
    return errors, rec


def range_problems(errors, recursion, limit=ERROR_LIMIT):
    """
    Return what is out of the range float64 can represent here, as messages (empty: none).

    The errors and the analytic Sigma^t and Sigma^f must be finite and below `limit` in
    magnitude (a stable filter keeps them bounded; an unstable one, e.g. without a steady
    state, grows them until they overflow); each message names the first bad step.
    """
    out = []
    checks = [('estimation errors', np.abs(errors).max(axis=(0, 2, 3)))]
    for name in ('sigma_t', 'sigma_f'):
        C = getattr(recursion, name)
        checks.append((f'analytic {name}', np.abs(C).max(axis=(1, 2, 3))))
    for what, per_step in checks:
        bad = ~np.isfinite(per_step) | (per_step > limit)
        if bad.any():
            k = int(np.flatnonzero(bad)[0]) + 1
            out.append(f'{what} out of the float64 range from step k={k} (|value| > '
                       f'{limit:g} or not finite): the filter diverges; shorten the run')
    return out


class MonteCarloResult:
    """Empirical error covariance of every sensor and step, and its consistency tests."""

    def __init__(self, errors, recursion):
        """Keep the errors (runs, K, N, n) and the analytic recursion they are compared with."""
        self.errors = errors
        self.recursion = recursion
        self.runs = errors.shape[0]
        self.problems = range_problems(errors, recursion)
        """Messages when something is out of the float64 range (`range_problems`)."""
        # E{e e^T} about the known mean 0 (the filter is unbiased from an unbiased start).
        self.empirical = np.einsum('rkia,rkib->kiab', errors, errors) / self.runs

    def nees(self, which):
        """Return the average NEES e^T C^-1 e over runs, (K, N), for C = sigma_t or sigma_f."""
        C = getattr(self.recursion, which)
        sol = np.linalg.solve(C[None], self.errors[..., None])[..., 0]
        return np.einsum('rkia,rkia->ki', self.errors, sol) / self.runs

    def p_values(self, which):
        """
        Two-sided p-values (K, N) of H0: the errors have covariance C (`which`).

        Under H0 and Gaussian noise, runs * NEES is chi-square with runs * n degrees of freedom
        (the runs are independent), so the test is exact for every sensor and step.
        """
        from scipy import stats     # here only: the plant, which simulates, never needs it

        n = self.errors.shape[-1]
        dof = self.runs * n
        t = self.runs * self.nees(which)
        lower = stats.chi2.cdf(t, dof)
        return np.clip(2.0 * np.minimum(lower, 1.0 - lower), 0.0, 1.0)


def monte_carlo(scenario, runs, steps, seed, L=None, progress=None):
    """Run `runs` seeded realisations of plant and CMDF; return a `MonteCarloResult`."""
    require_actual(scenario, 'monte_carlo')
    if runs < 2:
        raise ValueError(f'runs: need at least 2, got {runs}')
    if steps < 1:
        raise ValueError(f'steps: need at least 1, got {steps}')
    s = scenario.with_L(L) if L is not None else scenario
    rng = np.random.default_rng(seed)
    errors, rec = _mc_errors(s, runs, steps, rng, None, progress)
    return MonteCarloResult(errors, rec)
