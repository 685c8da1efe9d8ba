"""
Truth-free consistency of every sensor's filter: windowed NIS and innovation autocorrelation.

The hypothesis H0 is "the nominal covariances are the actual ones". It needs no actual
covariances: under H0 the stacked steady-state CMDF (core.lti) is driven by
Omega^u = blkdiag(Q^u, R^u_1, ..., R^u_N), so every innovation covariance
Lambda_tau = E[e_{k+tau} e_k^T] follows from the nominal model. CMDF's innovations are not
white, and E[e e^T] is not the filter's S = H Sigma^f_{k|k-1} H^T + R^u, at any finite L
(Sigma^t != Sigma^f even under H0), so the chi-square bound of a Kalman filter is wrong here.

Per sensor i and window of W steps, with the filter's S and e = (e_1, ..., e_W) ~ N(0, X)
under H0 (X built from the Lambda_tau blocks of sensor i):

    NIS_W = (1/W) sum_k e_k^T S^-1 e_k,
    r_tau = c_tau / NIS_W,   c_tau = (1/(W - tau)) sum_k e_{k+tau}^T S^-1 e_k.

Both NIS_W and c_tau are quadratic forms e^T M e, so exactly E = tr(M X) and
cov(e^T M e, e^T M' e) = 2 tr(M X M' X). NIS_W is compared with a moment-matched (Satterthwaite)
g chi-square_h (g h = mean, 2 g^2 h = variance), two-sided at `alpha_nis`; the vector
(r_tau) with a Gaussian (delta method) Wald chi-square with one degree of freedom per lag at
`alpha_corr`. The verdict rejects when either does: about alpha_nis + alpha_corr of the
windows under H0 (0.04 + 0.01 by default).

Only windows in steady state count: steps up to `burn_in` (until Sigma^f and Sigma^t under
H0 are within 1% of their steady states, from P0) are skipped, and a step in which any sensor
has no measurement (the gains of all change) discards the open windows and waits `burn_in`
steps again.
"""

from dataclasses import dataclass

import numpy as np
# scipy.special, not scipy.stats: the same functions scipy.stats.chi2 evaluates (bit for bit),
# for a quarter of the import time (the monitor imports this at start).
from scipy import special

from .indices import index_recursion
from .lti import closed_loop, with_covariances
from .steady import steady_state


@dataclass(frozen=True)
class Verdict:
    """One sensor's verdict on one window (k_end the window's last step)."""

    sensor: int
    k_end: int
    window: int
    consistent: bool
    finding: str                 # 'consistent', 'larger', 'smaller' or 'correlated'
    nis: float                   # NIS_W
    nis_expected: float          # its mean under H0
    nis_bounds: tuple            # (lower, upper) at alpha_nis
    p_nis: float
    autocorr: tuple              # r_tau observed, one per lag
    autocorr_expected: tuple
    p_autocorr: float
    text: str

    @property
    def level(self):
        """Return the diagnostic level: 0 (OK) when consistent, else 1 (WARN)."""
        return 0 if self.consistent else 1

    @property
    def ratio(self):
        """Return NIS_W over its expected value: how much larger the innovations are."""
        return self.nis / self.nis_expected


class _SensorModel:
    """Mean and covariance of one sensor's window statistics under H0."""

    def __init__(self, lam, S, window, lags, alpha):
        m = S.shape[0]
        W = window
        X = np.empty((W * m, W * m))
        for a in range(W):
            for b in range(W):
                block = lam[a - b] if a >= b else lam[b - a].T
                X[a * m:(a + 1) * m, b * m:(b + 1) * m] = block
        Sinv = np.linalg.inv(S)
        mats = [np.kron(np.eye(W), Sinv) / W]
        for tau in lags:
            J = np.eye(W, k=-tau)                  # ones at (k + tau, k)
            mats.append(np.kron(J + J.T, Sinv) / (2.0 * (W - tau)))
        MX = [M @ X for M in mats]
        self.mean = np.array([np.trace(a) for a in MX])
        self.cov = np.array([[2.0 * np.sum(a * b.T) for b in MX] for a in MX])
        mu, var = self.mean[0], self.cov[0, 0]
        self.g, self.h = var / (2.0 * mu), 2.0 * mu ** 2 / var
        self.bounds = tuple(float(self.g * 2.0 * special.gammaincinv(self.h / 2.0, q))
                            for q in (alpha / 2, 1 - alpha / 2))
        # r = c / NIS, delta method about the means.
        r0 = self.mean[1:] / mu
        grad = np.hstack([-r0[:, None] / mu, np.eye(len(lags)) / mu])   # d r / d (nis, c)
        self.r_expected = r0
        self.r_cov = grad @ self.cov @ grad.T


class ConsistencyMonitor:
    """
    Feed one step at a time; get every sensor's `Verdict` when a window completes.

    `update(k, innovations, S)` with {id: nu_{i,k} or None} and {id: S_{i,k}} (what
    `SensorFilter.innovation` returns) returns {} or {id: Verdict}.
    """

    def __init__(self, scenario, window=20, lags=(1, 2), alpha_nis=0.04, alpha_corr=0.01,
                 burn_in=None, L=None):
        """Precompute the H0 moments of every sensor's window statistics (nominal model)."""
        s = scenario if L is None else scenario.with_L(L)
        self.lags = tuple(int(t) for t in lags)
        if window < 2 or any(t < 1 or t >= window for t in self.lags):
            raise ValueError(f'window {window} and lags {self.lags}: need 1 <= lag < window')
        self.scenario, self.window = s, int(window)
        self.alpha_nis, self.alpha_corr = alpha_nis, alpha_corr
        loop = closed_loop(s)
        h0 = with_covariances(s, s.Q_nominal, [sen.R_nominal for sen in s.sensors])
        omega = loop.omega(s.Q_nominal, [sen.R_nominal for sen in s.sensors])
        lam = loop.covariances(omega, self.window)
        ss = steady_state(h0)
        self.burn_in = settling_steps(h0, ss) if burn_in is None else int(burn_in)
        self.models = {}
        for i, (sen, off) in enumerate(zip(s.sensors, loop.offsets)):
            S = sen.H @ ss.sigma_f_prior[i] @ sen.H.T + sen.R_nominal
            block = lam[:, off:off + sen.m, off:off + sen.m]
            self.models[i + 1] = _SensorModel(block, S, self.window, self.lags, alpha_nis)
        self.reset(0)

    def reset(self, k=0):
        """Start afresh: discard the open windows; windows start after `burn_in` steps from k."""
        self._buf = {i: [] for i in self.models}
        self._resume = k + self.burn_in + 1
        self._last = None

    def update(self, k, innovations, S):
        """Add step k (ids are the 1-based ints); return {id: Verdict} when a window completes."""
        gap = self._last is not None and k != self._last + 1
        missing = any(innovations.get(i) is None or S.get(i) is None for i in self.models)
        if gap or missing:
            self.reset(k if missing else k - 1)
        self._last = k
        if missing or k < self._resume:
            return {}
        for i, buf in self._buf.items():
            nu = np.asarray(innovations[i], dtype=float)
            buf.append((nu, np.linalg.solve(np.asarray(S[i], dtype=float), nu)))
        if len(next(iter(self._buf.values()))) < self.window:
            return {}
        out = {i: self._verdict(i, k, buf) for i, buf in self._buf.items()}
        self._buf = {i: [] for i in self.models}
        return out

    def _verdict(self, i, k, buf):
        model = self.models[i]
        W = self.window
        nus = np.array([b[0] for b in buf])
        sol = np.array([b[1] for b in buf])
        nis = float(np.einsum('ka,ka->', nus, sol) / W)
        c = np.array([np.einsum('ka,ka->', nus[t:], sol[:W - t]) / (W - t) for t in self.lags])
        r = c / nis if nis > 0 else np.zeros_like(c)
        F = special.chdtr(model.h, max(nis / model.g, 0.0))
        p_nis = float(min(1.0, 2.0 * min(F, 1.0 - F)))
        d = r - model.r_expected
        wald = float(d @ np.linalg.solve(model.r_cov, d))
        # A Wald statistic a rounding below 0 (ill-conditioned r_cov): p = 1, as
        # scipy.stats gives, not the NaN of chdtrc.
        p_corr = float(special.chdtrc(len(self.lags), max(wald, 0.0)))
        ratio = nis / model.mean[0]
        if p_nis < self.alpha_nis:
            finding = 'larger' if ratio > 1 else 'smaller'
        elif p_corr < self.alpha_corr:
            finding = 'correlated'
        else:
            finding = 'consistent'
        text = _text(finding, ratio, r, model.r_expected, self.lags, p_nis, p_corr)
        return Verdict(sensor=i, k_end=k, window=W, consistent=finding == 'consistent',
                       finding=finding, nis=nis, nis_expected=float(model.mean[0]),
                       nis_bounds=model.bounds, p_nis=p_nis,
                       autocorr=tuple(float(v) for v in r),
                       autocorr_expected=tuple(float(v) for v in model.r_expected),
                       p_autocorr=p_corr, text=text)


def _text(finding, ratio, r, r0, lags, p_nis, p_corr):
    if finding == 'larger':
        return (f'innovations {ratio:.2g}x larger than predicted (p={p_nis:.2g}): '
                'R^u or Q^u too small')
    if finding == 'smaller':
        return (f'innovations {ratio:.2g}x the predicted size (p={p_nis:.2g}): '
                'R^u or Q^u too large')
    if finding == 'correlated':
        t = int(np.argmax(np.abs(r - r0)))
        if r[t] > r0[t]:
            why = 'the filter reacts too slowly: Q^u too small relative to R^u'
        else:
            why = 'the filter reacts too strongly: Q^u too large relative to R^u'
        return (f'innovation autocorrelation at lag {lags[t]} is {r[t]:.2f}, predicted '
                f'{r0[t]:.2f} (p={p_corr:.2g}): {why}')
    return f'consistent with the nominal covariances (size {ratio:.2f}x predicted)'


def settling_steps(h0, ss=None, tol=0.01, most=500):
    """
    Return the steps until Sigma^f and Sigma^t under H0 stay within `tol` of steady (from P0).

    `h0` is the scenario with actual = nominal covariances; relative Frobenius distance, per
    sensor, over the first `most` steps.
    """
    ss = steady_state(h0) if ss is None else ss
    rec = index_recursion(h0, most)
    far = np.zeros(most, dtype=bool)
    for got, want in ((rec.sigma_f, ss.sigma_f), (rec.sigma_t, ss.sigma_t)):
        dist = np.linalg.norm(got - want[None], axis=(2, 3)) / np.linalg.norm(want, axis=(1, 2))
        far |= (dist > tol).any(axis=1)
    idx = np.flatnonzero(far)
    return int(idx[-1] + 1) if idx.size else 0


def simulate_innovations(scenario, runs, steps, rng):
    """
    Return CMDF's innovations of `runs` seeded realisations from P0, and the filters' S.

    e (runs, K, m_tot), stacked over the sensors (sensor i's block starts at the sum of the
    earlier m_j), and S: per sensor (K, m_i, m_i). The exact time-varying filter (gains from
    the Sigma^f recursion, as core.cmdf computes them), simulated through its errors
    eps_{i,k} = G_{i,k} (F eps_{i,k-1} + w_k) - Sigma^f_{i,k} sum_j N l_ij H_j^T (R^u_j)^-1
    v_{j,k}, so that no truth is subtracted: e_{i,k} = H_i (F eps_{i,k-1} + w_k) + v_{i,k}.
    Needs the actual covariances (the plant's Q, R_i).
    """
    from .simulate import factor

    s = scenario
    N, n = s.N, s.n
    NL = N * np.linalg.matrix_power(s.W, s.L)
    rec = index_recursion(s, steps)
    gains = np.linalg.solve(rec.sigma_f_prior, rec.sigma_f).swapaxes(-1, -2)   # G_k
    cq = factor(s.Q)
    cr = [factor(sen.R) for sen in s.sensors]
    info = [N * np.linalg.solve(sen.R_nominal, sen.H).T for sen in s.sensors]    # (n, m_j)
    eps = np.broadcast_to((rng.standard_normal((runs, n)) @ np.linalg.cholesky(s.P0).T)[
        :, None, :], (runs, N, n))
    m = sum(sen.m for sen in s.sensors)
    e = np.empty((runs, steps, m))
    for k in range(steps):
        w = rng.standard_normal((runs, n)) @ cq.T
        v = [rng.standard_normal((runs, sen.m)) @ c.T for sen, c in zip(s.sensors, cr)]
        pred = eps @ s.F.T + w[:, None, :]                                  # (runs, N, n)
        pos = 0
        for i, sen in enumerate(s.sensors):
            e[:, k, pos:pos + sen.m] = pred[:, i] @ sen.H.T + v[i]
            pos += sen.m
        V0 = np.stack([vj @ b.T for vj, b in zip(v, info)], axis=1) / N    # (runs, N, n)
        VL = np.einsum('ij,rjn->rin', NL, V0)
        eps = (np.einsum('iab,rib->ria', gains[k], pred)
               - np.einsum('iab,rib->ria', rec.sigma_f[k], VL))
    S = [np.array([sen.H @ rec.sigma_f_prior[k, i] @ sen.H.T + sen.R_nominal
                   for k in range(steps)]) for i, sen in enumerate(s.sensors)]
    return e, S
