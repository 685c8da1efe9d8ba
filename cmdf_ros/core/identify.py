"""
The actual covariances identified from one run's innovations (autocovariance least squares).

For a fixed L the steady-state CMDF of all sensors is one LTI system (core.lti), so the sample
auto- and cross-covariances of every sensor's innovations at lags 0..M, stacked into one
vector b (Lambda_0 by its entries a <= b, Lambda_1..Lambda_M by all entries), satisfy

    E[b] = A theta,

theta the free entries of Q and every R_i under a structure (`Parametrisation`). This is the
ALS method of Odelson, Rajamani and Rawlings (2006) for the whole network. Here:

- identifiability: the rank of A (columns scaled to unit norm, relative tolerance 1e-8); when
  deficient, `Unidentifiable` names the entries spanned by its null space and the nearest
  structure or number of lags that would do;
- weighting: 'optimal' (Rajamani and Rawlings 2009) weights by the inverse of the covariance
  of b, computed from the model at the current estimate (Gaussian fourth moments,
  core.lti.sample_vector_cov), starting from the unweighted estimate, two iterations;
  'unweighted' is plain least squares;
- constraints: when the weighted least squares solution leaves Q or some R_i indefinite, the
  same objective is minimised over Cholesky factors (scipy.optimize.least_squares), so Q and
  every R_i are positive semidefinite;
- intervals: batch means. The run is cut into `blocks` contiguous blocks, the same linear
  estimator (the final weighting) is applied to each block's sample covariances (they
  average exactly to the whole run's), and the 95% interval is the estimate +- t_{B-1} times
  the standard error of the block mean. Tr Sigma^t_i is linear in theta for the fixed
  nominal gains, so its interval comes from the same block estimates.

The data must be complete (every sensor's measurement at every step used): a step in which a
sensor has none changes every gain, and the model is then not time invariant.
"""

from dataclasses import dataclass

import numpy as np
from scipy import linalg, optimize, stats

from . import lti
from .lti import design, Parametrisation, Q_STRUCTURES, R_STRUCTURES, trace_map
from .lti import with_covariances
from .indices import phi_terms
from .linalg import sym
from .steady import steady_state

WEIGHTINGS = ('optimal', 'unweighted')
RANK_TOL = 1e-8
LEVEL = 0.95
MAX_WEIGHTED = 4000


class Unidentifiable(ValueError):
    """
    The innovations cannot determine the entries `names` (the null space of A spans them).

    `suggestion` says what would identify them, `sensors` whose Tr Sigma^t changes along it.
    """

    def __init__(self, names, suggestion, lags, sensors=(), N=None):
        """Build the one-line message from the entries and the suggestion."""
        self.names = tuple(names)
        self.suggestion = suggestion
        self.sensors = tuple(sensors)
        verb = 'cannot be told apart' if len(self.names) > 1 else 'cannot be determined'
        if self.sensors:
            who = ('every sensor' if len(self.sensors) == N
                   else 'sensor(s) ' + ', '.join(map(str, self.sensors)))
            effect = f'; Tr Sigma^t of {who} depends on them, so the structure chosen decides it'
        else:
            effect = '; no Tr Sigma^t depends on them'
        super().__init__(f'{_alternatives(self.names, "and")} {verb} from the innovations '
                         f'(lags 0..{lags}){effect}; {suggestion}')


def _null(par, A):
    """Return (the null space of A in theta units (p, r), the names of the entries it spans)."""
    norms = np.linalg.norm(A, axis=0)
    if (norms == 0.0).any():
        null = np.eye(par.size)[:, norms == 0.0]
    else:
        _, sv, Vt = np.linalg.svd(A / norms, full_matrices=False)
        null = (Vt[int(np.sum(sv > RANK_TOL * sv[0])):] / norms).T
    unit = null / np.maximum(np.linalg.norm(null, axis=0), 1e-300)
    return null, [par.names[p] for p in range(par.size) if np.linalg.norm(unit[p]) > 1e-3]


def check_identifiable(loop, par, lags):
    """Raise `Unidentifiable` unless A has full column rank at these lags and structures."""
    null, names = _null(par, design(loop, par, lags))
    if not names:
        return
    g = trace_map(loop, par)
    along = np.abs(g.T @ null) / (np.linalg.norm(g, axis=0)[:, None]
                                  * np.linalg.norm(null, axis=0)[None, :])
    sensors = [i + 1 for i in range(loop.N) if along[i].max() > 1e-6]

    def refuse(suggestion):
        raise Unidentifiable(names, suggestion, lags, sensors, loop.N)

    # More lags add rows only up to Nn + 1 (Cayley-Hamilton); the design at fewer lags is a
    # prefix of the design at more.
    most = min(60, loop.A.shape[0] + 1)
    if most > lags:
        big = design(loop, par, most)
        for more in range(lags + 1, most + 1):
            if not _null(par, big[:lti.vector_index(loop.m, more)[0].size])[1]:
                refuse(f'use --lags {more}')
    # Fewer parameters: the identifiable structures that change the fewest flags, the
    # freest first.
    found = []
    for q in Q_STRUCTURES:
        for r in R_STRUCTURES:
            if par.nominal is None and 'scaled' in (q, r):
                continue
            other = par.other(q, r)
            if other.size < par.size and not _null(other, design(loop, other, lags))[1]:
                found.append(((q != par.Q_structure) + (r != par.R_structure), -other.size,
                              q, r))
    if found:
        fewest = min(f[0] for f in found)
        found = sorted(f for f in found if f[0] == fewest)
        if all(r == par.R_structure for _, _, _, r in found):
            text = '--Q-structure ' + _alternatives([q for _, _, q, _ in found])
        elif all(q == par.Q_structure for _, _, q, _ in found):
            text = '--R-structure ' + _alternatives([r for _, _, _, r in found])
        else:
            text = _alternatives([f'--Q-structure {q} --R-structure {r}'
                                  for _, _, q, r in found])
        refuse(f'use {text}')
    refuse('no structure of Q and R_i (--Q-structure, --R-structure) makes them '
           'identifiable: fix them from elsewhere')


def _alternatives(words, conjunction='or'):
    words = list(dict.fromkeys(words))
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} {conjunction} {words[-1]}"


def default_burn_in(scenario, loop, steps=None):
    """
    Return the steps to drop: until the nominal gains and the initial error have settled.

    The Sigma^f recursion from P0 within 1e-9 of its steady state, and rho(G F)^k < 1e-4; at
    least 20, at most a quarter of `steps`.
    """
    s = scenario.with_L(loop.L)
    terms, target = phi_terms(s), steady_state(s).sigma_f
    P, settle = np.broadcast_to(s.P0, (s.N, s.n, s.n)).copy(), 0
    while settle < 5000 and np.abs(P - target).max() > 1e-9 * np.abs(target).max():
        prior = sym(np.einsum('ab,ibc,dc->iad', s.F, P, s.F) + s.Q_nominal)
        P, settle = sym(np.linalg.inv(np.linalg.inv(prior) + terms.phi_f)), settle + 1
    rho = loop.spectral_radius
    decay = 0 if rho < 1e-9 else int(np.ceil(np.log(1e-4) / np.log(rho)))
    out = max(20, settle, decay)
    return out if steps is None else int(min(out, steps // 4))


@dataclass(frozen=True, eq=False)
class Identification:
    """What `identify` found; matrices posteriors (k|k); intervals [lower, upper] at 95%."""

    Q: np.ndarray
    R: tuple
    theta: np.ndarray
    names: tuple
    theta_ci95: np.ndarray        # (p, 2)
    theta_se_model: np.ndarray    # (p,) asymptotic standard errors from the model
    Q_ci95: np.ndarray            # (2, n, n): lower, upper
    R_ci95: tuple                 # (2, m_i, m_i) per sensor
    sigma_t: np.ndarray           # (N, n, n) steady Sigma^t under the identified covariances
    sigma: np.ndarray             # (N, n, n) steady standard index, or None
    sigma_f: np.ndarray           # (N, n, n) what the filters believe
    sigma_t_trace_ci95: np.ndarray  # (N, 2)
    recommended_Q: np.ndarray
    recommended_R: tuple
    recommended_sigma_f: np.ndarray   # steady Sigma^f (= Sigma^t's nominal part) if adopted
    recommended_sigma_t: np.ndarray
    steps_used: int
    burn_in: int
    lags: int
    blocks: int
    weighting: str
    Q_structure: str
    R_structure: str
    constrained: bool
    condition: float
    fit_chi2: float               # r^T cov(b)^-1 r of the residual
    fit_dof: int
    fit_p: float                  # small: the structure or the model does not fit
    notes: tuple = ()


def identify(scenario, measurements, estimates, lags=10, burn_in=None, Q_structure='full',
             R_structure='full', weighting='optimal', blocks=20, x0=None):
    """
    Identify Q and every R_i from one complete run of CMDF at the scenario's L.

    `measurements[k-1][i-1]` is y_{i,k}, `estimates` (K, N, n) the posteriors x_{i,k|k}.
    Raises Unidentifiable (checked before the data are looked at), ValueError on missing
    data or too few steps, NotStabilisableError when no steady state exists.
    """
    loop = lti.closed_loop(scenario)
    par = Parametrisation.of(scenario, Q_structure, R_structure)
    check_identifiable(loop, par, lags)
    K = len(measurements)
    burn = default_burn_in(scenario, loop, K) if burn_in is None else int(burn_in)
    if burn >= K:
        raise ValueError(f'too few steps: {K} in the run, burn-in {burn}')
    e = lti.innovations(scenario, measurements, estimates, x0)[burn:]
    return identify_innovations(scenario, e, lags, Q_structure, R_structure, weighting,
                                blocks, burn_in=burn, loop=loop, check=False)


def min_steps(lags, blocks=5):
    """Return the fewest innovations `identify` accepts: `blocks` blocks of 10 (lags + 1)."""
    return blocks * max(50, 10 * (lags + 1))


def identify_innovations(scenario, e, lags=10, Q_structure='full', R_structure='full',
                         weighting='optimal', blocks=20, burn_in=0, loop=None, check=True):
    """
    Run `identify` on stationary stacked innovations e (T, m_tot) of the steady CMDF.

    'optimal' falls back to 'unweighted' when the covariance vector is longer than
    MAX_WEIGHTED (its covariance would not fit in memory); `notes` says so.
    """
    if weighting not in WEIGHTINGS:
        raise ValueError(f'weighting: expected one of {WEIGHTINGS}, got {weighting!r}')
    loop = lti.closed_loop(scenario) if loop is None else loop
    par = Parametrisation.of(scenario, Q_structure, R_structure)
    if check:
        check_identifiable(loop, par, lags)
    T = e.shape[0]
    if T < min_steps(lags):
        raise ValueError(f'too few steps: {T} usable after the burn-in, need at least '
                         f'{min_steps(lags)} for {lags} lags')
    blocks = int(max(5, min(blocks, T // max(50, 10 * (lags + 1)))))
    index = lti.vector_index(loop.m, lags)
    notes = []
    small = index[0].size <= MAX_WEIGHTED
    if weighting == 'optimal' and not small:
        weighting = 'unweighted'
        notes.append(f'unweighted: {index[0].size} covariances are too many for the optimal '
                     f'weighting (at most {MAX_WEIGHTED}; use fewer --lags)')
    A = design(loop, par, lags, index)
    b = lti.vectorise(lti.sample_covariances(e, lags), index)
    per_block = lti.vectorise(lti.lag_products(e, lags, blocks), index)   # (B, D)
    chol = None
    theta = _solve(A, b, None)
    if weighting == 'optimal':
        for _ in range(2):
            chol = _weight(loop, par, theta, lags, T, index)[1]
            theta = _solve(A, b, chol)
    Aw, bw, Bw = (A, b, per_block.T) if chol is None else (
        linalg.solve_triangular(chol, A, lower=True), linalg.solve_triangular(chol, b, lower=True),
        linalg.solve_triangular(chol, per_block.T, lower=True))
    pinv = np.linalg.pinv(Aw)
    theta_blocks = (pinv @ Bw).T                                           # (B, p)
    constrained = not _is_psd(par, theta)
    if constrained:
        theta = _constrained(par, Aw, bw, theta)
        notes.append('the least squares solution was indefinite: Q and R_i are kept positive '
                     'semidefinite (the intervals are those of the unconstrained estimator)')
    se_model, fit = (_model_check(loop, par, theta, lags, T, index, chol, pinv, A, b)
                     if small else (np.full(par.size, np.nan), np.nan))
    cond = np.linalg.cond(A / np.linalg.norm(A, axis=0))
    return _result(scenario, loop, par, theta, theta_blocks, se_model, fit, T, burn_in, lags,
                   blocks, weighting, constrained, cond, notes)


def _weight(loop, par, theta, lags, T, index):
    """Return cov(b) from the model at theta (a 1e-12 ridge) and its Cholesky factor."""
    S = lti.sample_vector_cov(loop, _definite(par, theta, loop), lags, T, index)
    S += 1e-12 * np.trace(S) / S.shape[0] * np.eye(S.shape[0])
    return S, linalg.cholesky(S, lower=True)


def _solve(A, b, chol):
    if chol is not None:
        A = linalg.solve_triangular(chol, A, lower=True)
        b = linalg.solve_triangular(chol, b, lower=True)
    return np.linalg.lstsq(A, b, rcond=None)[0]


def _project(M, floor):
    lam, V = np.linalg.eigh(sym(M))
    top = max(float(lam.max(initial=0.0)), 1e-300)
    return sym(V @ np.diag(np.maximum(lam, floor * top)) @ V.T)


def _definite(par, theta, loop):
    """Return Omega of theta with every block projected to positive definite (for weights)."""
    Q, R = par.matrices(theta)
    scale = max(np.abs(np.diag(Q)).max(), max(np.abs(np.diag(r)).max() for r in R), 1e-300)
    Q = _project(Q, 1e-6) if Q.max() > 0 else 1e-6 * scale * np.eye(Q.shape[0])
    R = [_project(r, 1e-3) if r.max() > 0 else 1e-3 * scale * np.eye(r.shape[0]) for r in R]
    return loop.omega(Q, R)


def _is_psd(par, theta, tol=1e-12):
    Q, R = par.matrices(theta)
    return all(np.linalg.eigvalsh(M).min() >= -tol * max(1.0, np.abs(M).max())
               for M in [Q] + list(R))


def _constrained(par, Aw, bw, theta0):
    """Minimise ||Aw theta - bw|| over Q, R_i >= 0 through their Cholesky factors."""
    qr_q, qr_r = np.linalg.qr(Aw)
    target = qr_q.T @ bw
    owner = np.array(par.owner)
    parts = [(np.flatnonzero(owner == blk), d, kind)
             for blk, (_, d, kind) in enumerate(par.blocks)]

    def unpack(phi):
        theta, pos = np.empty(par.size), 0
        for idx, d, kind in parts:
            if kind == 'full':
                Lf = np.zeros((d, d))
                Lf[np.tril_indices(d)] = phi[pos:pos + idx.size]
                theta[idx] = (Lf @ Lf.T)[np.triu_indices(d)]
            else:
                theta[idx] = phi[pos:pos + idx.size] ** 2
            pos += idx.size
        return theta

    start = []   # the projection of theta0, as factors
    for idx, d, kind in parts:
        if kind == 'full':
            M = np.zeros((d, d))
            M[np.triu_indices(d)] = theta0[idx]
            P = _project(M + np.triu(M, 1).T, 1e-4)
            start.extend(np.linalg.cholesky(P + 1e-12 * np.trace(P) * np.eye(d))[
                np.tril_indices(d)])
        else:
            start.extend(np.sqrt(np.maximum(theta0[idx], 1e-4 * np.abs(theta0).max())))
    fit = optimize.least_squares(lambda phi: qr_r @ unpack(phi) - target, np.array(start),
                                 xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    return unpack(fit.x)


def _model_check(loop, par, theta, lags, T, index, chol, pinv, A, b):
    """
    Return (standard errors of theta, fit statistic) from the model's cov(b) at theta.

    theta = G b with G = pinv (unweighted) or pinv L^-1 (weighted), so cov = G S G^T. The fit
    statistic is min_theta (b - A theta)^T S^-1 (b - A theta), about chi-square with
    len(b) - p degrees of freedom when the structure and the model are right.
    """
    S, Lf = _weight(loop, par, theta, lags, T, index)
    Gt = pinv.T if chol is None else linalg.solve_triangular(chol, pinv.T, lower=True,
                                                             trans='T')
    se = np.sqrt(np.maximum(np.einsum('dp,de,ep->p', Gt, S, Gt), 0.0))
    Aw, bw = linalg.solve_triangular(Lf, A, lower=True), linalg.solve_triangular(Lf, b, lower=True)
    resid = bw - Aw @ np.linalg.lstsq(Aw, bw, rcond=None)[0]
    return se, float(resid @ resid)


def recommend(Q, R, floor=1e-6):
    """Return nominal covariances to adopt: the identified ones, made positive definite."""
    return _project(Q, floor), tuple(_project(r, floor) for r in R)


def _result(scenario, loop, par, theta, theta_blocks, se_model, fit, T, burn_in, lags, blocks,
            weighting, constrained, condition, notes):
    t = stats.t.ppf(0.5 + LEVEL / 2, blocks - 1)
    half = t * theta_blocks.std(axis=0, ddof=1) / np.sqrt(blocks)
    Q, R = par.matrices(theta)
    Qm, Rm = par.entry_map()

    def interval(center, mapping):
        h = t * (theta_blocks @ mapping.reshape(-1, par.size).T).std(axis=0, ddof=1)
        return np.stack([center - h.reshape(center.shape) / np.sqrt(blocks),
                         center + h.reshape(center.shape) / np.sqrt(blocks)])

    try:
        ss = steady_state(with_covariances(scenario, Q, R))
        sigma_t, sigma = ss.sigma_t, ss.sigma
    except (np.linalg.LinAlgError, ValueError):
        sigma_t, sigma = loop.posteriors(loop.omega(Q, R)), None
    g = trace_map(loop, par)                                               # (p, N)
    tr = np.trace(sigma_t, axis1=1, axis2=2)
    h_tr = t * (theta_blocks @ g).std(axis=0, ddof=1) / np.sqrt(blocks)
    dof = len(lti.vector_index(loop.m, lags)[0]) - par.size
    rQ, rR = recommend(Q, R)
    rec = steady_state(with_covariances(scenario, rQ, rR, nominal=True))
    return Identification(
        Q=Q, R=tuple(R), theta=theta, names=tuple(par.names),
        theta_ci95=np.stack([theta - half, theta + half], axis=1), theta_se_model=se_model,
        Q_ci95=interval(Q, Qm), R_ci95=tuple(interval(r, m) for r, m in zip(R, Rm)),
        sigma_t=sigma_t, sigma=sigma, sigma_f=steady_state(scenario).sigma_f,
        sigma_t_trace_ci95=np.stack([tr - h_tr, tr + h_tr], axis=1),
        recommended_Q=rQ, recommended_R=rR, recommended_sigma_f=rec.sigma_f,
        recommended_sigma_t=rec.sigma_t, steps_used=T, burn_in=burn_in, lags=lags,
        blocks=blocks, weighting=weighting, Q_structure=par.Q_structure,
        R_structure=par.R_structure, constrained=constrained, condition=float(condition),
        fit_chi2=fit, fit_dof=dof, fit_p=float(stats.chi2.sf(fit, dof)), notes=tuple(notes))
