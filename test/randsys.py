"""
Seeded random systems and graphs for the math tests, and the paper's stacked forms.

Generators (all take a ``np.random.Generator`` and return plain data):

- ``random_connected_edges``: a random connected undirected graph (random spanning tree plus
  random extra links), 1-based edges.
- ``random_spd`` / ``mismatched``: random positive definite covariances and nominal versions
  with a deviation of a chosen sign ('pos', 'neg', 'zero', 'mixed').
- ``random_system``: a scenario dict for ``parse_scenario`` (n = 2..4, N = 3..7, m_i in 1..n,
  Metropolis weights on a random connected graph, random PD covariances).

Reference forms (``stacked``), built from the paper's definitions and not from the core: for
sensor i and fusion step L, with l_ij = [W^L]_ij and h_ij = 1 / (N l_ij),

    H~      = (sign(l_i1) H_1^T, ..., sign(l_iN) H_N^T)^T
    R~      = diag(h_ij sign(l_ij) R_j),     R~^u = diag(h_ij sign(l_ij) R^u_j)
    R-bar   = diag(sign(l_ij) R_j),          Delta R-bar = diag(sign(l_ij) Delta R_j)

Blocks with sign(l_ij) = 0 are zero rows of H~ and contribute nothing, so they are left out
(the paper's R~ would otherwise be singular).
"""

import numpy as np

SIGNS = ('pos', 'neg', 'zero', 'mixed')


def sym(A):
    """Return the symmetric part of A (batched over leading axes)."""
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def random_orthogonal(rng, n):
    """Return a Haar-distributed random orthogonal n x n matrix."""
    Z = rng.standard_normal((n, n))
    Qm, Rm = np.linalg.qr(Z)
    return Qm * np.sign(np.diag(Rm))


def random_spd(rng, n, low=0.3, high=3.0):
    """Return a random symmetric positive definite matrix with eigenvalues in [low, high]."""
    U = random_orthogonal(rng, n)
    lam = np.exp(rng.uniform(np.log(low), np.log(high), n))
    return sym(U @ np.diag(lam) @ U.T)


def sqrtm_spd(C):
    """Return the symmetric square root of a positive definite C."""
    lam, V = np.linalg.eigh(sym(C))
    return sym(V @ np.diag(np.sqrt(lam)) @ V.T)


def deviation_eigs(rng, d, sign, low=0.1, high=1.0):
    """
    Return d relative deviation eigenvalues of the given sign.

    'pos' in [low, high], 'neg' in [-min(0.8, high), -low] (so > -1), 'zero' all 0, 'mixed' both
    signs when d >= 2 (a random sign when d = 1).
    """
    if sign == 'zero':
        return np.zeros(d)
    mag_pos = rng.uniform(low, high, d)
    mag_neg = -rng.uniform(low, min(0.8, high), d)
    if sign == 'pos':
        return mag_pos
    if sign == 'neg':
        return mag_neg
    if sign != 'mixed':
        raise ValueError(f'unknown sign {sign!r}')
    if d == 1:
        return mag_pos if rng.random() < 0.5 else mag_neg
    choose = rng.random(d) < 0.5
    choose[0], choose[1] = True, False
    rng.shuffle(choose)
    return np.where(choose, mag_pos, mag_neg)


def mismatched(rng, C, sign, low=0.1, high=1.0):
    """
    Return a nominal covariance C^u = C + Delta with Delta of the given sign.

    C^u = C^(1/2) (I + V E V^T) C^(1/2) with E from ``deviation_eigs`` (all > -1), so C^u is
    positive definite and Delta = C^(1/2) V E V^T C^(1/2) has the signs of E.
    """
    d = C.shape[0]
    E = deviation_eigs(rng, d, sign, low, high)
    V = random_orthogonal(rng, d)
    S = sqrtm_spd(C)
    return sym(S @ (np.eye(d) + V @ np.diag(E) @ V.T) @ S)


def random_tree_edges(rng, N):
    """Return the 1-based edges of a random spanning tree on N nodes."""
    order = rng.permutation(N) + 1
    return [tuple(sorted((int(order[k]), int(order[rng.integers(k)])))) for k in range(1, N)]


def random_connected_edges(rng, N, p_extra=0.3):
    """Return a random connected graph: a spanning tree plus each other pair with p_extra."""
    edges = set(random_tree_edges(rng, N))
    for i in range(1, N + 1):
        for j in range(i + 1, N + 1):
            if (i, j) not in edges and rng.random() < p_extra:
                edges.add((i, j))
    return sorted(edges)


def random_F(rng, n, radius=None):
    """Return a random n x n transition matrix with spectral radius `radius` (random 0.6-1.3)."""
    radius = rng.uniform(0.6, 1.3) if radius is None else radius
    A = rng.standard_normal((n, n))
    return A * (radius / max(abs(np.linalg.eigvals(A))))


def _sign_list(rng, sign, N):
    """Return one deviation sign per sensor (a single sign is repeated)."""
    if isinstance(sign, str):
        return [sign] * N
    return list(sign)


def random_system(rng, n=None, N=None, L=None, dq='mixed', dr='mixed', p_extra=0.3,
                  dq_range=(0.1, 1.0), dr_range=(0.1, 1.0), edges=None, m=None, F=None):
    """
    Return a random scenario dict for ``parse_scenario``.

    n in 2..4 and N in 3..7 unless given, m_i in 1..n, dense random H_i, random PD Q, R_i,
    P0, nominal Q^u and R^u_i whose deviations have the signs `dq` and `dr` (a sign or one per
    sensor), Metropolis weights on a random connected graph, L in 0..4 unless given; `F`, `m`
    (one measurement size for all) and `edges` override the random choices.
    """
    if F is not None:
        F = np.asarray(F, dtype=float)
        n = F.shape[0]
    n = int(rng.integers(2, 5)) if n is None else n
    N = int(rng.integers(3, 8)) if N is None else N
    L = int(rng.integers(0, 5)) if L is None else L
    F = random_F(rng, n) if F is None else F
    Q = random_spd(rng, n)
    Qu = mismatched(rng, Q, dq, *dq_range)
    sensors = []
    for j, sign in enumerate(_sign_list(rng, dr, N)):
        mj = int(rng.integers(1, n + 1)) if m is None else m
        H = rng.standard_normal((mj, n))
        R = random_spd(rng, mj)
        Ru = mismatched(rng, R, sign, *dr_range)
        sensors.append({'H': H.tolist(), 'R': R.tolist(), 'R_nominal': Ru.tolist()})
    edges = random_connected_edges(rng, N, p_extra) if edges is None else edges
    return {
        'name': 'random',
        'model': {'F': F.tolist(), 'Q': Q.tolist(), 'Q_nominal': Qu.tolist()},
        'initial': {'x0': rng.standard_normal(n).tolist(), 'P0': random_spd(rng, n).tolist()},
        'sensors': sensors,
        'topology': {'edges': [list(e) for e in edges], 'weights': 'metropolis'},
        'consensus_rounds': L,
    }


def equal_c_system(rng, n=None, N=None, L=None):
    """
    Return a scenario dict whose H_j^T (R^u_j)^-1 R_j (R^u_j)^-1 H_j are all equal.

    H_j = A_j H0 with random invertible A_j, random R^u_j, and R_j = R^u_j A_j^-T M A_j^-1 R^u_j
    for one random PD M, so each term equals H0^T M H0 while Delta R_j has any sign.
    """
    data = random_system(rng, n=n, N=N, L=L)
    n = len(data['model']['F'])
    N = len(data['sensors'])
    mdim = int(rng.integers(1, n + 1))
    H0 = rng.standard_normal((mdim, n))
    M = random_spd(rng, mdim)
    sensors = []
    for _ in range(N):
        A = random_orthogonal(rng, mdim) @ np.diag(rng.uniform(0.5, 2.0, mdim))
        Ru = random_spd(rng, mdim)
        Ainv = np.linalg.inv(A)
        R = sym(Ru @ Ainv.T @ M @ Ainv @ Ru)
        sensors.append({'H': (A @ H0).tolist(), 'R': R.tolist(), 'R_nominal': Ru.tolist()})
    data['sensors'] = sensors
    return data


def block_diagonal(blocks):
    """Return the block-diagonal matrix of square blocks."""
    size = sum(b.shape[0] for b in blocks)
    out = np.zeros((size, size))
    pos = 0
    for b in blocks:
        out[pos:pos + b.shape[0], pos:pos + b.shape[0]] = b
        pos += b.shape[0]
    return out


def stacked(scenario, i, L):
    """
    Return the paper's stacked matrices of sensor i (0-based) at fusion step L, as a dict.

    Keys: 'WL' (W^L), 'NL' (row N l_ij), 'active' (j with sign(l_ij) = 1), 'H' (H~), 'R_t'
    (R~), 'R_u' (R~^u), 'R_bar' (R-bar), 'dR_bar' (Delta R-bar), and the information terms
    'phi_f' = H~^T R~u^-1 H~, 'phi' = H~^T R~^-1 H~, 'phi_t' = H~^T R~u^-1 R-bar R~u^-1 H~,
    'phi_ts' = H~^T R~u^-1 (R-bar - R~) R~u^-1 H~ (the proof of Proposition 1).
    """
    W = np.array(scenario.W, dtype=float)
    N = scenario.N
    WL = np.eye(N)
    for _ in range(L):
        WL = WL @ W
    NL = N * WL[i]
    active = [j for j in range(N) if np.sign(WL[i, j]) != 0]
    sens = [scenario.sensors[j] for j in active]
    h = [1.0 / NL[j] for j in active]
    H = np.vstack([s.H for s in sens])

    R_t = block_diagonal([hj * s.R for hj, s in zip(h, sens)])
    R_u = block_diagonal([hj * s.R_nominal for hj, s in zip(h, sens)])
    R_bar = block_diagonal([np.array(s.R) for s in sens])
    dR_bar = block_diagonal([s.R_nominal - s.R for s in sens])
    Ruinv_H = np.linalg.solve(R_u, H)
    return {
        'WL': WL, 'NL': NL, 'active': active, 'H': H, 'R_t': R_t, 'R_u': R_u,
        'R_bar': R_bar, 'dR_bar': dR_bar,
        'phi_f': sym(H.T @ Ruinv_H),
        'phi': sym(H.T @ np.linalg.solve(R_t, H)),
        'phi_t': sym(Ruinv_H.T @ R_bar @ Ruinv_H),
        'phi_ts': sym(Ruinv_H.T @ (R_bar - R_t) @ Ruinv_H),
    }


def gain_update(P_prior, H, R):
    """
    Return (K, P_post) of a Kalman update in covariance (gain) form.

    K = P H^T (R + H P H^T)^-1, P_post = P - P H^T (R + H P H^T)^-1 H P (eq. std sigma 22).
    """
    S = R + H @ P_prior @ H.T
    K = np.linalg.solve(S, H @ P_prior).T
    return K, sym(P_prior - K @ H @ P_prior)


def joseph(P_prior, K, H, R):
    """Return (I - K H) P (I - K H)^T + K R K^T."""
    G = np.eye(P_prior.shape[0]) - K @ H
    return sym(G @ P_prior @ G.T + K @ R @ K.T)


def reference_step(scenario, i, L, S_prev, Sf_prev, St_prev):
    """
    Return one step of the three indices of sensor i from the stacked gain/Joseph forms.

    Sigma by eq. (std sigma 22) with R~; Sigma^f by eq. (cal sigmaf2) with the gain K~^f of
    eq. (cal identi k); Sigma^t by eq. (actual sigma2) with R-bar; also Sigma~^t of eq.
    (lemma sigmat-sigma 1), R^ts = K~^f (R-bar - R~) K~^f^T, the gain and the stacked dict.
    """
    F = np.array(scenario.F)
    st = stacked(scenario, i, L)
    H = st['H']
    sp = sym(F @ S_prev @ F.T + scenario.Q)
    sfp = sym(F @ Sf_prev @ F.T + scenario.Q_nominal)
    stp = sym(F @ St_prev @ F.T + scenario.Q)
    _, s_post = gain_update(sp, H, st['R_t'])
    K, sf_gain = gain_update(sfp, H, st['R_u'])
    return {
        'sigma_prior': sp, 'sigma_f_prior': sfp, 'sigma_t_prior': stp,
        'sigma': s_post, 'sigma_f': joseph(sfp, K, H, st['R_u']), 'sigma_f_gain': sf_gain,
        'sigma_t': joseph(stp, K, H, st['R_bar']),
        'sigma_t_tilde': joseph(stp, K, H, st['R_t']),
        'r_ts': sym(K @ (st['R_bar'] - st['R_t']) @ K.T),
        'K': K, 'stacked': st,
    }


def loewner_min_eig(A, B):
    """Return min eig(B - A) / scale: >= -tol means A <= B (scale: the larger norm, >= tiny)."""
    scale = max(np.linalg.norm(A, 2), np.linalg.norm(B, 2), 1e-300)
    return float(np.linalg.eigvalsh(sym(B - A)).min()) / scale


def leq(A, B, tol=1e-9):
    """Tell whether A <= B in the Loewner order, relative to the matrix scale."""
    return loewner_min_eig(A, B) >= -tol


def lt(A, B, tol=1e-9):
    """Tell whether A < B strictly (B - A positive definite beyond the relative tolerance)."""
    return loewner_min_eig(A, B) > tol


def rel_err(A, B):
    """Return ||A - B|| / max(||A||, ||B||, tiny) in the Frobenius norm."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    return float(np.linalg.norm(A - B) / max(np.linalg.norm(A), np.linalg.norm(B), 1e-300))
