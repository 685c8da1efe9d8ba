"""
The steady-state CMDF of all sensors as one linear time-invariant system, and its innovations.

At a fixed L, once the nominal index has converged (Sigma^f_i, Sigma^f-bar_i steady), sensor
i's correction (core.cmdf.correct with U^(L)_i = Phi^f_i, V^(L)_i = sum_j N l_ij H_j^T
(R^u_j)^-1 y_j) is the Kalman-like update

    x_{i,k|k} = F x_{i,k-1|k-1} + sum_j K_ij (y_{j,k} - H_j F x_{i,k-1|k-1}),
    K_ij = Sigma^f_i N l_ij H_j^T (R^u_j)^-1,
    G_i  = I - sum_j K_ij H_j = Sigma^f_i (Sigma^f-bar_i)^-1.

With x_k = F x_{k-1} + w_k, y_{j,k} = H_j x_k + v_{j,k}, the posterior errors
eps_{i,k} = x_k - x_{i,k|k} and the local innovations e_{i,k} = y_{i,k} - H_i F x_{i,k-1|k-1}
(what `SensorFilter.innovation` returns) obey

    eps_{i,k} = G_i F eps_{i,k-1} + G_i w_k - sum_j K_ij v_{j,k}
    e_{i,k}   = H_i F eps_{i,k-1} + H_i w_k + v_{i,k}.

Stacked over the sensors, z = (eps_1, ..., eps_N), u = (w, v_1, ..., v_N) with covariance
Omega = blkdiag(Q, R_1, ..., R_N) (the actual covariances):

    z_k = A z_{k-1} + B u_k,   e_k = C z_{k-1} + D u_k.

Consensus is on measurements, not on estimates, so A = blkdiag(G_i F) is block diagonal: the
sensors are coupled only through the common noise. Its stationary covariance
P = A P A^T + B Omega B^T has the posteriors Sigma^t_i as diagonal blocks, and the innovation
covariances Lambda_tau = E[e_{k+tau} e_k^T] are

    Lambda_0 = C P C^T + D Omega D^T,   Lambda_tau = C A^(tau-1) (A P C^T + B Omega D^T),

all linear in Omega. The gains need only the nominal covariances.
"""

from dataclasses import dataclass, replace

import numpy as np
from scipy import linalg

from .linalg import sym
from .steady import steady_state


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """
    The stacked steady-state error system of every sensor (see the module docstring).

    `sizes` are the m_i, `offsets` where e_i starts in the stacked innovation vector (and v_i
    in u after w), `K` the (N, n, m_tot) gains [K_i1 ... K_iN], `G` (N, n, n).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    K: np.ndarray
    G: np.ndarray
    n: int
    sizes: tuple
    L: int

    @property
    def N(self):
        """Return the number of sensors."""
        return len(self.sizes)

    @property
    def m(self):
        """Return the size of the stacked innovation (sum of m_i)."""
        return int(sum(self.sizes))

    @property
    def offsets(self):
        """Return the start of each sensor's block in the stacked innovation."""
        return tuple(int(v) for v in np.concatenate([[0], np.cumsum(self.sizes)[:-1]]))

    @property
    def spectral_radius(self):
        """Return max_i rho(G_i F), the decay rate of the innovation covariances."""
        return float(max(abs(np.linalg.eigvals(self.A))))

    def omega(self, Q, R):
        """Return blkdiag(Q, R_1, ..., R_N)."""
        blocks = [np.asarray(Q, dtype=float)] + [np.asarray(r, dtype=float) for r in R]
        return linalg.block_diag(*blocks)

    def stationary(self, omega):
        """Return P = A P A^T + B Omega B^T (linear in Omega; Omega need not be definite)."""
        return sym(linalg.solve_discrete_lyapunov(self.A, sym(self.B @ omega @ self.B.T)))

    def posteriors(self, omega):
        """Return the (N, n, n) diagonal blocks of `stationary`: Sigma^t_i under Omega."""
        P = self.stationary(omega)
        n = self.n
        return np.array([P[i * n:(i + 1) * n, i * n:(i + 1) * n] for i in range(self.N)])

    def covariances(self, omega, lags):
        """Return Lambda_0..Lambda_lags, (lags + 1, m, m), of the stacked innovations."""
        P = self.stationary(omega)
        out = np.empty((lags + 1, self.m, self.m))
        out[0] = sym(self.C @ P @ self.C.T + self.D @ omega @ self.D.T)
        Y = self.A @ P @ self.C.T + self.B @ omega @ self.D.T      # E[z_k e_k^T]
        for tau in range(1, lags + 1):
            out[tau] = self.C @ Y
            Y = self.A @ Y
        return out


def closed_loop(scenario, L=None):
    """
    Return the `ClosedLoop` of the scenario's steady-state CMDF at L (default its L).

    Needs only the nominal covariances; raises NotStabilisableError like core.steady.
    """
    s = scenario if L is None else scenario.with_L(L)
    ss = steady_state(s)
    N, n = s.N, s.n
    sizes = tuple(sen.m for sen in s.sensors)
    m = int(sum(sizes))
    offs = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    NL = N * np.linalg.matrix_power(s.W, s.L)
    K = np.zeros((N, n, m))
    G = np.empty((N, n, n))
    for i in range(N):
        for j, sen in enumerate(s.sensors):
            K[i, :, offs[j]:offs[j + 1]] = NL[i, j] * ss.sigma_f[i] @ np.linalg.solve(
                sen.R_nominal, sen.H).T
        G[i] = ss.sigma_f[i] @ np.linalg.inv(ss.sigma_f_prior[i])
    H = np.vstack([sen.H for sen in s.sensors])                      # (m, n)
    A = linalg.block_diag(*[G[i] @ s.F for i in range(N)])
    B = np.hstack([np.vstack(list(G)), -np.vstack(list(K))])          # (Nn, n + m)
    C = linalg.block_diag(*[sen.H @ s.F for sen in s.sensors])         # (m, Nn)
    D = np.hstack([H, np.eye(m)])                                      # (m, n + m)
    return ClosedLoop(A=A, B=B, C=C, D=D, K=K, G=G, n=n, sizes=sizes, L=s.L)


def innovations(scenario, measurements, estimates, x0=None):
    """
    Return the stacked innovations e_k = (y_{i,k} - H_i F x_{i,k-1|k-1})_i, (K, m_tot).

    `measurements[k-1][i-1]` is y_{i,k}; `estimates` (K, N, n) the posteriors x_{i,k|k};
    x_{i,0|0} is `x0` (default the scenario's). Complete data only: a missing measurement
    (None) raises ValueError naming the sensor and the step, because the gains of every
    sensor change in a step where one sensor has none.
    """
    x = np.asarray(estimates, dtype=float)
    K = len(measurements)
    if x.shape != (K, scenario.N, scenario.n):
        raise ValueError(f'estimates: expected shape ({K}, {scenario.N}, {scenario.n}), '
                         f'got {x.shape}')
    start = scenario.x0 if x0 is None else np.asarray(x0, dtype=float)
    prev = np.concatenate([np.broadcast_to(start, (1, scenario.N, scenario.n)), x[:-1]])
    out = []
    for i, sen in enumerate(scenario.sensors):
        ys = []
        for k, row in enumerate(measurements):
            y = row[i]
            if y is None:
                raise ValueError(f'sensor {i + 1} has no measurement at step {k + 1}: '
                                 'complete data is needed (every sensor at every step used)')
            ys.append(np.asarray(y, dtype=float).reshape(sen.m))
        out.append(np.array(ys) - prev[:, i] @ (sen.H @ scenario.F).T)
    return np.hstack(out)


def sample_covariances(e, lags):
    """Return the sample Lambda_0..Lambda_lags, (lags + 1, m, m), of zero-mean innovations."""
    T, m = e.shape
    if T <= lags:
        raise ValueError(f'{T} innovations are too few for {lags} lags')
    out = np.empty((lags + 1, m, m))
    for tau in range(lags + 1):
        out[tau] = e[tau:].T @ e[:T - tau] / (T - tau)
    out[0] = sym(out[0])
    return out


def lag_products(e, lags, blocks):
    """
    Return per-block sample covariances (blocks, lags + 1, m, m) that average to the whole.

    The product e_{k+tau} e_k^T belongs to the block of k; every block is scaled by the whole
    count, times `blocks`, so the mean over blocks is `sample_covariances(e, lags)` exactly.
    """
    T, m = e.shape
    edges = np.linspace(0, T, blocks + 1).astype(int)
    out = np.zeros((blocks, lags + 1, m, m))
    for tau in range(lags + 1):
        prod_count = T - tau
        for b in range(blocks):
            lo, hi = edges[b], min(edges[b + 1], prod_count)
            if hi > lo:
                out[b, tau] = e[lo + tau:hi + tau].T @ e[lo:hi] * (blocks / prod_count)
    out[:, 0] = sym(out[:, 0])
    return out


def with_covariances(scenario, Q, R, nominal=False):
    """Return a scenario copy whose actual (and, if `nominal`, nominal) covariances are Q, R."""
    sensors = tuple(replace(s, R=np.asarray(r, dtype=float),
                            **({'R_nominal': np.asarray(r, dtype=float)} if nominal else {}))
                    for s, r in zip(scenario.sensors, R))
    extra = {'Q_nominal': np.asarray(Q, dtype=float)} if nominal else {}
    return replace(scenario, Q=np.asarray(Q, dtype=float), sensors=sensors, **extra)


# Linear in the parameters of Q and every R_i ---------------------------------------------

Q_STRUCTURES = ('full', 'diagonal', 'scalar', 'scaled')
R_STRUCTURES = ('full', 'diagonal', 'scaled')


class Parametrisation:
    """
    The free parameters theta of Q and every R_i under a structure, in that order.

    'full': the entries a <= b; 'diagonal': the diagonal; 'scalar': s I; 'scaled': s times the
    nominal matrix (Q^u or R^u_i: the nominal shape is right, its size is not). Every block is
    sum_p theta_p E_p with fixed basis matrices E_p.
    """

    def __init__(self, n, sizes, Q_structure='full', R_structure='full', nominal=None):
        """`sizes` are the m_i; `nominal` (Q^u, [R^u_i]) is needed for 'scaled'."""
        if Q_structure not in Q_STRUCTURES:
            raise ValueError(f'Q_structure: expected one of {Q_STRUCTURES}, got {Q_structure!r}')
        if R_structure not in R_STRUCTURES:
            raise ValueError(f'R_structure: expected one of {R_STRUCTURES}, got {R_structure!r}')
        if nominal is None and 'scaled' in (Q_structure, R_structure):
            raise ValueError("the 'scaled' structure needs the nominal covariances")
        self.n, self.sizes, self.nominal = n, tuple(sizes), nominal
        self.Q_structure, self.R_structure = Q_structure, R_structure
        noms = [None] * (1 + len(self.sizes)) if nominal is None else (
            [nominal[0]] + list(nominal[1]))
        self.blocks = [('Q', n, Q_structure)] + [
            (f'R_{i + 1}', m, R_structure) for i, m in enumerate(self.sizes)]
        self.names, self.basis, self.owner = [], [], []
        for blk, ((label, d, kind), nom) in enumerate(zip(self.blocks, noms)):
            for name, E in _basis(label, d, kind, nom):
                self.names.append(name)
                self.basis.append(E)
                self.owner.append(blk)
        self.size = len(self.names)

    @classmethod
    def of(cls, scenario, Q_structure='full', R_structure='full'):
        """Return the parametrisation of a scenario's sizes, with its nominal covariances."""
        return cls(scenario.n, [s.m for s in scenario.sensors], Q_structure, R_structure,
                   (scenario.Q_nominal, [s.R_nominal for s in scenario.sensors]))

    def matrices(self, theta):
        """Return (Q, [R_1, ..., R_N]) of theta."""
        mats = [np.zeros((d, d)) for _, d, _ in self.blocks]
        for t, E, blk in zip(theta, self.basis, self.owner):
            mats[blk] = mats[blk] + t * E
        return mats[0], mats[1:]

    def theta(self, Q, R):
        """Return the theta closest to (Q, R) in the Frobenius norm of every block."""
        mats = [np.asarray(Q, dtype=float)] + [np.asarray(r, dtype=float) for r in R]
        out = np.empty(self.size)
        for blk, M in enumerate(mats):
            idx = [p for p in range(self.size) if self.owner[p] == blk]
            E = np.array([self.basis[p].ravel() for p in idx]).T
            out[idx] = np.linalg.lstsq(E, M.ravel(), rcond=None)[0]
        return out

    def omega(self, theta, loop):
        """Return Omega = blkdiag(Q, R_1..R_N) of theta."""
        Q, R = self.matrices(theta)
        return loop.omega(Q, R)

    def entry_map(self):
        """Return (Q map (n, n, p), [R_i map (m, m, p)]): each entry as a linear form in theta."""
        eye = np.eye(self.size)
        cols = [self.matrices(eye[p]) for p in range(self.size)]
        Qm = np.stack([c[0] for c in cols], axis=-1)
        Rm = [np.stack([c[1][i] for c in cols], axis=-1) for i in range(len(self.sizes))]
        return Qm, Rm

    def other(self, Q_structure, R_structure):
        """Return the same sizes under other structures."""
        return Parametrisation(self.n, self.sizes, Q_structure, R_structure, self.nominal)


def _basis(label, d, kind, nominal):
    """Yield (name, E) of one block's basis matrices."""
    if kind == 'scalar':
        yield f'{label} (scalar)', np.eye(d)
        return
    if kind == 'scaled':
        nom = '^u' if label == 'Q' else '^u' + label[1:]
        yield f'{label} (scale of {label[0]}{nom})', np.asarray(nominal, dtype=float)
        return
    for a in range(d):
        for b in range(a, d) if kind == 'full' else (a,):
            E = np.zeros((d, d))
            E[a, b] = E[b, a] = 1.0
            yield f'{label}[{a + 1},{b + 1}]', E


def design(loop, par, lags, index=None):
    """Return A (len(b), p): column p is the covariance vector of Omega(e_p)."""
    index = vector_index(loop.m, lags) if index is None else index
    eye = np.eye(par.size)
    return np.stack([vectorise(loop.covariances(par.omega(eye[p], loop), lags), index)
                     for p in range(par.size)], axis=1)


def trace_map(loop, par):
    """Return g (p, N): Tr Sigma^t_i = g[:, i] . theta (linear, the gains being fixed)."""
    eye = np.eye(par.size)
    return np.array([np.trace(loop.posteriors(par.omega(eye[p], loop)), axis1=1, axis2=2)
                     for p in range(par.size)])


# The vector of covariances and the covariance of its sample version -----------------------

def vector_index(m, lags):
    """
    Return (tau, a, b) index arrays of the covariance vector.

    Lambda_0 enters once per pair a <= b (it is symmetric), Lambda_tau (tau >= 1) by every
    entry, row-major.
    """
    a0, b0 = np.triu_indices(m)
    aa, bb = np.meshgrid(np.arange(m), np.arange(m), indexing='ij')
    taus = [np.zeros(a0.size, dtype=int)] + [np.full(m * m, t) for t in range(1, lags + 1)]
    avec = [a0] + [aa.ravel()] * lags
    bvec = [b0] + [bb.ravel()] * lags
    return np.concatenate(taus), np.concatenate(avec), np.concatenate(bvec)


def vectorise(lams, index):
    """Return the covariance vector of Lambda_0..Lambda_M (..., M + 1, m, m) at `index`."""
    tau, a, b = index
    return lams[..., tau, a, b]


def covariance_sequence(loop, omega, span):
    """Return Lambda_tau for tau = -span..span, (2 span + 1, m, m), Lambda_-tau = Lambda_tau^T."""
    lams = loop.covariances(omega, span)
    back = np.swapaxes(lams[:0:-1], -1, -2)
    return np.concatenate([back, lams])


def decay_span(loop, tol=1e-8, cap=4000):
    """Return the lag beyond which Lambda_tau is below tol relative to Lambda_0 (<= cap)."""
    rho = loop.spectral_radius
    if rho <= 1e-12:
        return 2
    return int(min(cap, max(2, np.ceil(np.log(tol) / np.log(rho)))))


def sample_vector_cov(loop, omega, lags, steps, index=None):
    """
    Return the covariance of the sample covariance vector of `steps` Gaussian innovations.

    Isserlis' theorem for zero-mean Gaussian e with Lambda_tau (Bartlett's formula):

        cov(L^_j[a,b], L^_l[c,d]) ~ (1/T) sum_u (Lambda_{u+j-l}[a,c] Lambda_u[b,d]
                                                 + Lambda_{u+j+l}[a,d] Lambda_u[b,c]),

    summed over every u where Lambda has not decayed (`decay_span`). This is the weight of
    the optimal (Rajamani and Rawlings 2009) least squares, computed from the model at a
    given Omega rather than from the data.
    """
    m = loop.m
    index = vector_index(m, lags) if index is None else index
    span = decay_span(loop) + 2 * lags
    seq = covariance_sequence(loop, omega, span)                # index tau + span
    size = seq.shape[0]
    flat = seq.reshape(size, m * m)
    gam = {}
    for p in range(-lags, 2 * lags + 1):
        X, Y = (flat[p:], flat[:size - p]) if p >= 0 else (flat[:size + p], flat[-p:])
        # sum_u Lambda_{u+p}[a,c] Lambda_u[b,d], as [a, b, c, d]
        gam[p] = (X.T @ Y).reshape(m, m, m, m).transpose(0, 2, 1, 3)
    tau, a, b = index
    size = tau.size
    S = np.empty((size, size))
    for j in range(lags + 1):
        rows = np.flatnonzero(tau == j)
        for h in range(lags + 1):
            cols = np.flatnonzero(tau == h)
            ar, br = a[rows][:, None], b[rows][:, None]
            ac, bc = a[cols][None, :], b[cols][None, :]
            S[np.ix_(rows, cols)] = gam[j - h][ar, br, ac, bc] + gam[j + h][ar, br, bc, ac]
    return sym(S) / steps
