"""
The numbered results of the paper, checked against the core on seeded random systems.

Every check compares the core (cmdf_ros.core.indices / steady / topology) with an independent
computation: the paper's stacked block-matrix forms (test/randsys.py: H~, R~, R~^u, R-bar built
from h_ij = 1 / (N l_ij) and sign(l_ij)), the paper's sum forms written out here, the gain and
Joseph forms, or residuals. Where a result's hypotheses hold only on some systems, many systems
are generated, filtered on the hypotheses, and the test asserts both that enough cases
satisfied them and that the conclusion held in all of them. docs/PAPER_CHECKS.md maps each
test to its result.
"""

from fractions import Fraction
import os

from cmdf_ros.core import topology
from cmdf_ros.core.errors import NotStabilisableError
from cmdf_ros.core.indices import index_recursion, one_step, phi_f_of, phi_terms
from cmdf_ros.core.scenario import load_scenario, parse_scenario
from cmdf_ros.core.steady import steady_state
import numpy as np
import pytest
import randsys as rs

SCENARIOS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                         'config', 'scenarios')
TOL = 1e-9          # relative tolerance of identities and Loewner conclusions
HYP = 1e-12         # relative tolerance with which a hypothesis counts as satisfied
L_INF = 600         # "L -> infinity": checked below that W^L = 11^T / N to 1e-12


# Helpers -----------------------------------------------------------------------------------

def _random_scenarios(seed, count, **kw):
    """Yield `count` parsed random scenarios; kw values may be callables of the rng."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        args = {key: (val(rng) if callable(val) else val) for key, val in kw.items()}
        yield parse_scenario(rs.random_system(rng, **args))


def _signs(choices, at_least=None):
    """Return a callable drawing one deviation sign per sensor from `choices`."""
    def draw(rng):
        """Return the signs of N = 3..7 sensors, `at_least` (if given) at a random one."""
        N = int(rng.integers(3, 8))
        signs = [choices[int(rng.integers(len(choices)))] for _ in range(N)]
        if at_least is not None:
            signs[int(rng.integers(N))] = at_least
        return signs
    return draw


def _sum_forms(sc, i, L):
    """
    Return the paper's sum forms for sensor i (0-based) at L, written out term by term.

    phi_f (phif), phi (phis), phi_t (phit), phi_ts (lemma sigmat-sigma 4), dphi_tf
    (lemma sigmat -sigmaf 1), dphi_fs (lamma sigmaf-sigmas 1, the Lemma 3 form),
    phibar_tf (Lemma phits phit-phif 1), vec8 (secalg vecsigmat 8), C (the terms
    H^T Ru^-1 R Ru^-1 H) and lbar (the row (N l)^2 - N l).
    """
    N, n = sc.N, sc.n
    WL = np.linalg.matrix_power(np.array(sc.W), L)
    NL = N * WL[i]
    out = {key: np.zeros((n, n)) for key in
           ('phi_f', 'phi', 'phi_t', 'phi_ts', 'dphi_tf', 'dphi_fs', 'phibar_tf', 'vec8')}
    out['C'] = []
    for j, s in enumerate(sc.sensors):
        H, R, Ru = np.array(s.H), np.array(s.R), np.array(s.R_nominal)
        Ruinv, Rinv = np.linalg.inv(Ru), np.linalg.inv(R)
        dR = Ru - R
        a = NL[j]
        C = H.T @ Ruinv @ R @ Ruinv @ H
        out['C'].append(C)
        out['phi_f'] += a * H.T @ Ruinv @ H
        out['phi'] += a * H.T @ Rinv @ H
        out['phi_t'] += a ** 2 * C
        out['phi_ts'] += (a ** 2 - a) * C
        out['dphi_tf'] += a * H.T @ Ruinv @ ((a - 1) * np.eye(s.m) - a * dR @ Ruinv) @ H
        out['dphi_fs'] += a * H.T @ (-Rinv @ dR @ Ruinv) @ H
        out['phibar_tf'] += a * H.T @ Ruinv @ dR @ Ruinv @ H
        out['vec8'] += ((a ** 2 - a) * H.T @ Ruinv @ H
                        - a ** 2 * H.T @ Ruinv @ dR @ Ruinv @ H)
    out['lbar'] = NL ** 2 - NL
    return out


def _close(A, B, tol=TOL, scale=None):
    """Assert A == B to a tolerance relative to `scale` (default: the larger norm)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    if scale is None:
        scale = max(np.linalg.norm(A), np.linalg.norm(B))
    err = np.linalg.norm(A - B) / max(scale, 1e-300)
    assert err <= tol, f'relative error {err:.3g} > {tol:g}'


def _psd(A, scale, tol=TOL):
    """Tell whether A >= 0 relative to `scale`."""
    return np.linalg.eigvalsh(rs.sym(A)).min() >= -tol * scale


def _norm(A):
    """Return the spectral norm of A."""
    return float(np.linalg.norm(A, 2))


def _zero(n):
    """Return the n x n zero matrix."""
    return np.zeros((n, n))


def _check_l_inf(sc):
    """Assert that L_INF rounds reach the consensus limit 11^T / N (the 'L -> infinity')."""
    WL = np.linalg.matrix_power(np.array(sc.W), L_INF)
    assert np.abs(WL - 1.0 / sc.N).max() < 1e-12


def _kron_solve(A, B):
    """Return X solving X = A X A^T + B through the Kronecker (vec) form."""
    n = A.shape[0]
    x = np.linalg.solve(np.eye(n * n) - np.kron(A, A), B.reshape(-1))
    return rs.sym(x.reshape(n, n))


# Preliminaries (Lemmas 1-7) ----------------------------------------------------------------

def test_lemmas_1_to_3_matrix_identities():
    """Lemmas 1 (matrix inversion), 2 (lemma a+baa+b) and 3 (lemma a+b-a) on random matrices."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        n = int(rng.integers(2, 6))
        k = int(rng.integers(1, 5))
        A, B = rs.random_spd(rng, n), rs.random_spd(rng, n)
        C = rs.random_spd(rng, k)
        U, V = rng.standard_normal((n, k)), rng.standard_normal((k, n))
        inv = np.linalg.inv
        Ai = inv(A)
        _close(inv(A + U @ C @ V), Ai - Ai @ U @ inv(inv(C) + V @ Ai @ U) @ V @ Ai, 1e-8)
        a = rng.uniform(-3, 3)
        S = inv(A + B)
        _close(a * S @ A @ S - S, S @ ((a - 1) * np.eye(n) - a * B @ S), 1e-8)
        _close(S - Ai, -Ai @ B @ S, 1e-8)


def test_lemma_4_weights_converge_exponentially():
    """Lemma 4 (lemma lapalacian metrix): W^m -> 11^T/N exponentially (Metropolis weights)."""
    rng = np.random.default_rng(12)
    for _ in range(40):
        N = int(rng.integers(3, 8))
        edges = rs.random_connected_edges(rng, N)
        W = topology.metropolis_weights(N, edges)
        J = np.full((N, N), 1.0 / N)
        lam2 = np.sort(np.abs(np.linalg.eigvalsh(W)))[-2]
        assert lam2 < 1.0
        for m in (1, 5, 20, 80):
            err = np.linalg.norm(topology.weight_power(W, m) - J, 2)
            assert err <= lam2 ** m * (1 + 1e-9) + 1e-13


def test_lemma_5_optimal_gain():
    """Lemma 5 (lemma k min): psi(K_min) <= psi(K) for random gains K."""
    rng = np.random.default_rng(13)
    for _ in range(40):
        n, m = int(rng.integers(2, 5)), int(rng.integers(1, 5))
        S, R, H = rs.random_spd(rng, n), rs.random_spd(rng, m), rng.standard_normal((m, n))
        Kmin = S @ H.T @ np.linalg.inv(H @ S @ H.T + R)
        best = rs.joseph(S, Kmin, H, R)
        for _ in range(5):
            K = Kmin + rng.standard_normal((n, m)) * rng.uniform(0.01, 1)
            assert rs.leq(best, rs.joseph(S, K, H, R))


def test_lemmas_6_7_hadamard_and_karamata():
    """Lemma 6 (sigma(A o B) <= sigma(A) sigma(B)) and Lemma 7 (Karamata, y = D x majorised)."""
    rng = np.random.default_rng(14)
    for _ in range(40):
        m, n = int(rng.integers(2, 6)), int(rng.integers(2, 6))
        A, B = rng.standard_normal((m, n)), rng.standard_normal((m, n))
        assert _norm(A * B) <= _norm(A) * _norm(B) * (1 + 1e-12)
        N = int(rng.integers(3, 8))
        D = topology.metropolis_weights(N, rs.random_connected_edges(rng, N))
        x = rng.standard_normal(N)
        y = D @ x            # a doubly stochastic image of x is majorised by x
        for f in (np.square, np.exp, lambda v: np.abs(v - 0.3)):
            assert f(x).sum() >= f(y).sum() - 1e-12


# Section III: the alternative forms agree --------------------------------------------------

def test_section3_information_covariance_joseph_forms_agree():
    """
    Section III: the information forms (core) equal the stacked covariance and Joseph forms.

    Sigma: eq. (std sigma post1) and (std sigma 22); Sigma^f: (cal sigmaf post1), the gain form
    and the Joseph form (cal sigmaf2) with K~^f of (cal identi k); Sigma^t: (actual sigma1) and
    (actual sigma2); the Phi terms (phif), (phis), (phit) both as stacked products and as sums.
    Checked over four steps, so beyond Assumption 1 (the indices differ after step 1).
    """
    inv = np.linalg.inv
    for sc in _random_scenarios(21, 50, dq=lambda r: rs.SIGNS[r.integers(4)]):
        steps = 4
        rec = index_recursion(sc, steps)
        T = rec.terms
        N, n = sc.N, sc.n
        prev = [(sc.P0, sc.P0, sc.P0)] * N
        for i in range(N):
            st = rs.stacked(sc, i, sc.L)
            sums = _sum_forms(sc, i, sc.L)
            scale = np.linalg.norm(st['phi_t']) + np.linalg.norm(st['phi_f'])
            for key in ('phi', 'phi_f', 'phi_t', 'phi_ts'):
                _close(getattr(T, key)[i], st[key], scale=scale)
                _close(st[key], sums[key], scale=scale)
            _close(T.phi_tf_bar[i], sums['phibar_tf'], scale=scale)
        for k in range(steps):
            for i in range(N):
                ref = rs.reference_step(sc, i, sc.L, *prev[i])
                st, H, K = ref['stacked'], ref['stacked']['H'], ref['K']
                for key in ('sigma_prior', 'sigma_f_prior', 'sigma_t_prior', 'sigma',
                            'sigma_f', 'sigma_t', 'sigma_t_tilde', 'r_ts'):
                    _close(getattr(rec, key)[k, i], ref[key],
                           scale=np.linalg.norm(ref['sigma_t']))
                sp, sfp, stp = ref['sigma_prior'], ref['sigma_f_prior'], ref['sigma_t_prior']
                sf = ref['sigma_f']
                # Information forms written from the stacked matrices.
                _close(inv(inv(sp) + H.T @ inv(st['R_t']) @ H), ref['sigma'])
                _close(inv(inv(sfp) + H.T @ inv(st['R_u']) @ H), sf)
                _close(ref['sigma_f_gain'], sf)
                # (cal identi k) and (cal identi i-kh).
                _close(sf @ H.T @ inv(st['R_u']), K)
                G = sf @ inv(sfp)
                _close(np.eye(n) - K @ H, G)
                # (actual sigma1).
                Ru_inv_H = inv(st['R_u']) @ H
                _close(G @ stp @ G.T + sf @ Ru_inv_H.T @ st['R_bar'] @ Ru_inv_H @ sf,
                       ref['sigma_t'])
            prev = [(rec.sigma[k, i], rec.sigma_f[k, i], rec.sigma_t[k, i]) for i in range(N)]


# Section IV-A: the difference expressions (Propositions 1-3) -------------------------------

def test_proposition_1_sigma_t_minus_sigma():
    """
    Proposition 1 (lemma sigmat-sigma) under Assumption 1.

    Sigma^t - Sigma = (Sigma~^t - Sigma) + R^ts, Sigma~^t - Sigma >= 0 (it equals
    (K~^f - K~) (H~ Sigma_prior H~^T + R~) (K~^f - K~)^T, Lemma 5's completion of squares), and
    R^ts = Sigma^f_prior C-bar Phi^ts C-bar^T Sigma^f_prior with C-bar of eq. (3) and Phi^ts of
    eq. (4), which equals K~^f (R-bar - R~) K~^f^T.
    """
    inv = np.linalg.inv
    count = 0
    for sc in _random_scenarios(31, 80, dq=lambda r: rs.SIGNS[r.integers(4)]):
        r = one_step(sc)
        for i in range(sc.N):
            ref = rs.reference_step(sc, i, sc.L, sc.P0, sc.P0, sc.P0)
            st, H = ref['stacked'], ref['stacked']['H']
            sp, sfp = ref['sigma_prior'], ref['sigma_f_prior']
            phi_f = H.T @ inv(st['R_u']) @ H
            C_bar = np.eye(sc.n) - phi_f @ inv(inv(sfp) + phi_f)
            phi_ts = _sum_forms(sc, i, sc.L)['phi_ts']
            r_ts = sfp @ C_bar @ phi_ts @ C_bar.T @ sfp.T
            scale = np.linalg.norm(ref['sigma_t'])
            _close(r_ts, ref['r_ts'], scale=scale)
            _close(r.r_ts[0, i], r_ts, scale=scale)
            St, S, Stt = r.sigma_t[0, i], r.sigma[0, i], r.sigma_t_tilde[0, i]
            scale = np.linalg.norm(St)
            _close(St - S, (Stt - S) + r_ts, 1e-8, scale)
            _close(Stt, ref['sigma_t_tilde'])
            M = H @ sp @ H.T + st['R_t']
            dK = ref['K'] - sp @ H.T @ inv(M)
            _close(Stt - S, dK @ M @ dK.T, 1e-8, scale)
            assert rs.leq(S, Stt)
            count += 1
    assert count >= 200


def test_proposition_2_sigma_t_minus_sigma_f():
    """
    Proposition 2 (lemma sigmat-sigmaf): Sigma^t - Sigma^f = Sf (Phi^t - Phi^f) Sf + Psi^tf.

    Phi^t - Phi^f by eq. (lemma sigmat -sigmaf 1); Psi^tf = -(I - K~^f H~) Delta Q
    (I - K~^f H~)^T. The printed (lemma sigmat -sigmaf 1-1-1) lacks the transpose on the last
    factor; that reading is not even symmetric and fails on multi-dimensional systems.
    """
    printed_fails = checked = 0
    for sc in _random_scenarios(32, 80, dq=lambda r: ('pos', 'neg', 'mixed')[r.integers(3)]):
        r = one_step(sc)
        dQ = sc.Q_nominal - sc.Q
        for i in range(sc.N):
            ref = rs.reference_step(sc, i, sc.L, sc.P0, sc.P0, sc.P0)
            sums = _sum_forms(sc, i, sc.L)
            _close(r.terms.phi_t[i] - r.terms.phi_f[i], sums['dphi_tf'], 1e-8)
            sf = ref['sigma_f']
            G = np.eye(sc.n) - ref['K'] @ ref['stacked']['H']
            diff = r.sigma_t[0, i] - r.sigma_f[0, i]
            _close(diff, sf @ sums['dphi_tf'] @ sf - G @ dQ @ G.T, 1e-8)
            printed = sf @ sums['dphi_tf'] @ sf - G @ dQ @ G
            scale = max(np.linalg.norm(diff), np.linalg.norm(G @ dQ @ G.T))
            printed_fails += np.linalg.norm(diff - printed) > 1e-3 * scale
            checked += 1
    assert checked >= 200
    assert printed_fails >= checked // 2


def test_proposition_3_sigma_f_inverse_minus_sigma_inverse():
    """
    Proposition 3 (lemma sigmaf-sigma): Sf^-1 - S^-1 = Phi^f - Phi + Psi^fs.

    Phi^f - Phi in the Lemma-3 form sum_j N l_ij H_j^T (-R_j^-1 Delta R_j R^u_j^-1) H_j and
    Psi^fs = (Sigma^f_prior)^-1 - Sigma_prior^-1.
    """
    inv = np.linalg.inv
    count = 0
    for sc in _random_scenarios(33, 80, dq=lambda r: rs.SIGNS[r.integers(4)]):
        r = one_step(sc)
        for i in range(sc.N):
            sums = _sum_forms(sc, i, sc.L)
            _close(r.terms.phi_f[i] - r.terms.phi[i], sums['dphi_fs'], 1e-8)
            sp = sc.F @ sc.P0 @ sc.F.T + sc.Q
            sfp = sc.F @ sc.P0 @ sc.F.T + sc.Q_nominal
            lhs = inv(r.sigma_f[0, i]) - inv(r.sigma[0, i])
            rhs = sums['dphi_fs'] + inv(sfp) - inv(sp)
            scale = max(_norm(inv(r.sigma_f[0, i])), _norm(inv(r.sigma[0, i])))
            assert np.linalg.norm(lhs - rhs) <= 1e-8 * scale
            count += 1
    assert count >= 200


def test_proposition_4_single_sensor():
    """Proposition 4 (lemma single sigmat-sigma 0): N = 1 gives Sigma^t >= Sigma, any mismatch."""
    rng = np.random.default_rng(34)
    for t in range(150):
        data = rs.random_system(rng, N=1, dq=rs.SIGNS[t % 4], dr=rs.SIGNS[(t // 4) % 4],
                                dr_range=(0.1, 3.0), edges=[])
        sc = parse_scenario(data)
        r = one_step(sc)
        assert np.all(r.terms.phi_ts == 0.0)
        assert rs.leq(r.sigma[0, 0], r.sigma_t[0, 0])


def test_proposition_5_lbar_vanishes_exponentially():
    """
    Proposition 5 (lemma barl approach 0): lbar^(m)_ij = (N l^(m)_ij)^2 - N l^(m)_ij -> 0.

    For symmetric doubly stochastic W with positive diagonal (Metropolis weights on random
    connected graphs) |lbar^(m)_ij| <= N^2 |lambda_2|^m, an exponential envelope.
    """
    rng = np.random.default_rng(35)
    for _ in range(60):
        N = int(rng.integers(3, 8))
        W = topology.metropolis_weights(N, rs.random_connected_edges(rng, N))
        assert np.allclose(W, W.T) and np.all(np.diag(W) > 0)
        assert topology.is_doubly_stochastic(W)
        lam2 = np.sort(np.abs(np.linalg.eigvalsh(W)))[-2]
        assert lam2 < 1.0
        for m in range(0, 400, 7):
            NL = N * topology.weight_power(W, m)
            lbar = NL ** 2 - NL
            assert np.abs(lbar).max() <= N ** 2 * lam2 ** m * (1 + 1e-9) + 1e-12
        assert np.abs(lbar).max() < 1e-8


# Section IV-B: consensus terms (Theorem 1, Lemma 8, Theorem 2, Corollary 1) ----------------

def _random_doubly_stochastic(rng, N):
    """Return a random, generally non-symmetric, doubly stochastic W with positive diagonal."""
    while True:
        weights = rng.dirichlet(np.ones(4))
        W = weights[0] * np.eye(N)
        for w in weights[1:]:
            W = W + w * np.eye(N)[rng.permutation(N)]
        reach = np.linalg.matrix_power(np.eye(N) + (W > 0), N - 1)
        if np.all(reach > 0):
            return W


def test_theorem_1_karamata_sums_and_bounds():
    """
    Theorem 1 (lemma katamata inequality), items 1-3, for gamma = 0 and 1 and m >= d.

    1) the row sums of (N l^(m))^2 - gamma N l^(m) are non-increasing in m and >= (1-gamma) N;
    2) min(W^d) <= [W^m]_ij <= max(W^d), 1/N <= max <= 1, 0 <= min <= 1/N, both -> 1/N;
    3) min{-gamma/4, f(min)} <= lbar^(m)_ij <= f(max), f(x) = (N x)^2 - gamma N x, and
       lbar^(m) -> 1 - gamma. Metropolis (symmetric) and random non-symmetric doubly stochastic W.
    """
    rng = np.random.default_rng(41)
    for t in range(40):
        N = int(rng.integers(3, 8))
        if t % 2:
            W = topology.metropolis_weights(N, rs.random_connected_edges(rng, N))
        else:
            W = _random_doubly_stochastic(rng, N)
        powers = [topology.weight_power(W, m) for m in range(41)]
        for gamma in (0, 1):
            f = lambda x: (N * x) ** 2 - gamma * N * x    # noqa: E731
            sums = np.array([f(P).sum(axis=1) for P in powers])
            assert np.all(np.diff(sums, axis=0) <= 1e-12 * N ** 2)
            assert np.all(sums >= (1 - gamma) * N - 1e-9)
            for d in (0, 1, 2, 5, 10):
                lo, hi = powers[d].min(), powers[d].max()
                assert 1.0 / N - 1e-15 <= hi <= 1.0 + 1e-15
                assert -1e-15 <= lo <= 1.0 / N + 1e-15
                for m in range(d, 41):
                    P = powers[m]
                    assert lo - 1e-15 <= P.min() and P.max() <= hi + 1e-15
                    assert np.all(f(P) >= min(-gamma / 4, f(lo)) - 1e-12)
                    assert np.all(f(P) <= f(hi) + 1e-12)
            far = topology.weight_power(W, 20000)
            assert abs(far.max() - 1.0 / N) < 1e-9 and abs(far.min() - 1.0 / N) < 1e-9
            assert np.abs(f(far) - (1 - gamma)).max() < 1e-8


def test_lemma_8_phi_ts_and_r_ts_vanish():
    """
    Lemma 8 (lemma phito0): Phi^ts -> 0 and R^ts -> 0 as L grows.

    ||Phi^ts(L)|| <= sum_j |lbar^(L)_ij| ||C_j|| at every L (which vanishes by Proposition 5),
    and at L = L_INF both are zero relative to Phi^t and Sigma^f.
    """
    for sc in _random_scenarios(42, 40):
        _check_l_inf(sc)
        for L in list(range(0, 25, 3)) + [L_INF]:
            r = one_step(sc, L)
            for i in range(sc.N):
                sums = _sum_forms(sc, i, L)
                env = sum(abs(lb) * np.linalg.norm(C) for lb, C in zip(sums['lbar'], sums['C']))
                assert np.linalg.norm(r.terms.phi_ts[i]) <= env * (1 + 1e-9) + 1e-14
                if L == L_INF:
                    assert np.linalg.norm(r.terms.phi_ts[i]) <= TOL * _norm(r.terms.phi_t[i])
                    assert _norm(r.r_ts[0, i]) <= TOL * _norm(r.sigma_f[0, i])


def test_theorem_2_sigma_t_versus_sigma():
    """
    Theorem 2 (theorem Sigmat-sigma).

    1) Phi^ts >= 0 (from the sum form) implies Sigma^t >= Sigma; 2) Sigma^t - Sigma >=
    eps^(L) I with the non-positive witness eps^(L) = min(0, lambda_min(R^ts)), and
    min(0, lambda_min(Sigma^t - Sigma)) -> 0 at L = L_INF.
    """
    held = held_consensus = 0
    for sc in _random_scenarios(43, 60, dq=lambda r: rs.SIGNS[r.integers(4)]):
        _check_l_inf(sc)
        for L in (0, 1, 2, 3, 5, L_INF):
            r = one_step(sc, L)
            for i in range(sc.N):
                S, St = r.sigma[0, i], r.sigma_t[0, i]
                scale = max(_norm(S), _norm(St))
                ev = np.linalg.eigvalsh(St - S).min()
                eps = min(0.0, np.linalg.eigvalsh(r.r_ts[0, i]).min())
                assert ev >= eps - TOL * scale
                if L == L_INF:
                    assert min(0.0, ev) >= -TOL * scale
                phi_ts = _sum_forms(sc, i, L)['phi_ts']
                if _psd(phi_ts, _norm(r.terms.phi_t[i]), HYP):
                    assert rs.leq(S, St)
                    held += 1
                    held_consensus += 0 < L < L_INF
    assert held >= 300 and held_consensus >= 100


def test_corollary_1_equal_terms():
    """
    Corollary 1 (corollary sigmt sigma): all H^T Ru^-1 R Ru^-1 H equal.

    Then 0 <= Phi^ts(m) <= Phi^ts(d) for m >= d and Sigma^t >= Sigma at every L, although the
    deviations Delta R_j have arbitrary signs.
    """
    rng = np.random.default_rng(44)
    for _ in range(40):
        sc = parse_scenario(rs.equal_c_system(rng))
        C = _sum_forms(sc, 0, 0)['C']
        for Cj in C[1:]:
            _close(Cj, C[0], 1e-8)
        phis = [phi_terms(sc, L).phi_ts for L in range(13)]
        scale = _norm(phis[0][0])
        for d in range(13):
            for m in range(d, 13):
                for i in range(sc.N):
                    assert _psd(phis[m][i], scale)
                    assert _psd(phis[d][i] - phis[m][i], scale)
        for L in range(6):
            r = one_step(sc, L)
            for i in range(sc.N):
                assert rs.leq(r.sigma[0, i], r.sigma_t[0, i])


def test_example_1_printed_values():
    """Example 1: L = 2 from Sigma_{k-1|k-1} = 4; the six printed values to four digits."""
    sc = load_scenario(os.path.join(SCENARIOS, 'example1.yaml'))
    assert sc.L == 2
    r = one_step(sc)
    assert np.allclose(r.sigma_t[0, :, 0, 0], [0.1406, 0.0821, 0.0873], atol=5e-5, rtol=0)
    assert np.allclose(r.sigma[0, :, 0, 0], [0.1613, 0.0820, 0.0549], atol=5e-5, rtol=0)
    St, S = r.sigma_t[0, :, 0, 0], r.sigma[0, :, 0, 0]
    assert St[0] < S[0] and St[1] > S[1] and St[2] > S[2]
    # the independent stacked forms give the same numbers
    for i in range(3):
        ref = rs.reference_step(sc, i, 2, sc.P0, sc.P0, sc.P0)
        assert abs(ref['sigma_t'][0, 0] - St[i]) < 1e-12
        assert abs(ref['sigma'][0, 0] - S[i]) < 1e-12


# Section IV-C: relations (Lemmas 9-10, Theorems 3-7) ---------------------------------------

def test_lemma_9_phi_ts_phi_t_minus_phi_f():
    """
    Lemma 9 (lemma phits phit-phif 1).

    Phi^ts - (Phi^t - Phi^f) = Phibar^tf at every L; Phi^ts -> 0 and Phi^t - Phi^f ->
    -Phibar^tf (its limit sum_j H_j^T Ru_j^-1 Delta R_j Ru_j^-1 H_j) as L -> infinity; and for
    Delta R = 0, Phi^ts = Phi^t - Phi^f. The Case 3 text's reading Phi^t = Phi^ts - Phi^f is
    false (it is off by 2 Phi^f).
    """
    rng = np.random.default_rng(51)
    for t in range(60):
        dr = 'zero' if t % 3 == 0 else 'mixed'
        sc = parse_scenario(rs.random_system(rng, dr=dr))
        _check_l_inf(sc)
        limit = sum(np.array(s.H).T @ np.linalg.solve(s.R_nominal, s.R_nominal - s.R)
                    @ np.linalg.solve(s.R_nominal, s.H) for s in sc.sensors)
        for L in (0, 1, 2, 4, 7, L_INF):
            T = phi_terms(sc, L)
            for i in range(sc.N):
                sums = _sum_forms(sc, i, L)
                scale = _norm(T.phi_t[i]) + _norm(T.phi_f[i])
                lhs = T.phi_ts[i] - (T.phi_t[i] - T.phi_f[i])
                assert np.linalg.norm(lhs - sums['phibar_tf']) <= TOL * scale
                if dr == 'zero':
                    assert np.linalg.norm(T.phi_ts[i] - (T.phi_t[i] - T.phi_f[i])) <= TOL * scale
                    printed = T.phi_ts[i] - T.phi_f[i]
                    assert np.linalg.norm(T.phi_t[i] - printed) > 0.5 * _norm(T.phi_f[i])
                if L == L_INF:
                    assert np.linalg.norm(T.phi_ts[i]) <= TOL * scale
                    diff = T.phi_t[i] - T.phi_f[i]
                    assert np.linalg.norm(diff + limit) <= TOL * scale + 1e-9 * _norm(limit)


def test_lemma_10_phi_f_equals_phi():
    """Lemma 10 (lemma phif=phi): Delta R = 0 gives Phi^f = Phi, and Phi^t -> Phi as L grows."""
    for sc in _random_scenarios(52, 40, dr='zero'):
        _check_l_inf(sc)
        for L in (0, 1, 3, 6, L_INF):
            T = phi_terms(sc, L)
            for i in range(sc.N):
                _close(T.phi_f[i], T.phi[i])
                if L == L_INF:
                    _close(T.phi_t[i], T.phi[i])


def test_phi_f_of_one_sensor_is_the_stacked_form():
    """Phi^f_i = H~^T (R~^u)^-1 H~ (proof of Proposition 1), what a sensor checks itself by."""
    rng = np.random.default_rng(54)
    directed = rs.random_system(rng, N=3, edges=[(1, 2), (2, 3), (1, 3)])
    # A directed cycle (1 listens to 2, 2 to 3, 3 to 1): row i of W^L is not its column.
    directed['topology']['weights'] = [[0.6, 0.4, 0.0], [0.0, 0.7, 0.3], [0.2, 0.0, 0.8]]
    for sc in [parse_scenario(directed)] + list(_random_scenarios(53, 30)):
        for L in (0, 1, 2, 5):
            for i in range(sc.N):
                _close(phi_f_of(sc, i + 1, L), rs.stacked(sc, i, L)['phi_f'])
        _close(phi_f_of(sc, sc.N), phi_terms(sc).phi_f[sc.N - 1])
    with pytest.raises(ValueError, match='^L: '):
        phi_f_of(sc, 1, -1)
    for bad in (0, sc.N + 1, True):
        with pytest.raises(ValueError, match='^sensor id must be in 1'):
            phi_f_of(sc, bad)


_THM3_ITEMS = {
    # item: (hypothesis on (Phi, Phi^f, Phi^t), conclusion on (Sigma, Sigma^f, Sigma^t))
    1: (lambda p, pf, pt: rs.leq(p, pf, HYP) and rs.leq(pf, pt, HYP),
        lambda s, sf, st: rs.leq(sf, s) and rs.leq(s, st)),
    2: (lambda p, pf, pt: rs.leq(pf, p, HYP) and rs.leq(pf, pt, HYP),
        lambda s, sf, st: rs.leq(s, sf) and rs.leq(sf, st)),
    3: (lambda p, pf, pt: rs.leq(pt, pf, HYP) and rs.leq(pf, p, HYP),
        lambda s, sf, st: rs.leq(s, st) and rs.leq(st, sf)),
}


def _mixed_deviation_systems(seed, count, dq):
    """Yield random systems with Delta Q of sign dq and Delta R of one sign, small or large."""
    rng = np.random.default_rng(seed)
    settings = [('neg', (0.1, 0.7)), ('pos', (0.05, 0.4)), ('pos', (0.5, 3.0))]
    for t in range(count):
        dr, dr_range = settings[t % 3]
        yield parse_scenario(rs.random_system(rng, dq=dq, dr=dr, dr_range=dr_range,
                                              L=int(rng.integers(0, 4))))


def _hypothesis_sweep(seed, count, dq, items, steps=1):
    """
    Count, per item, the sensors whose hypotheses hold, asserting the conclusion at each step.

    The hypotheses (Loewner orders among the Phi terms, from the independent sum forms, and
    Phi^ts >= 0) do not depend on k, so they hold at every step once they hold at the first.
    """
    held = {item: [0, 0] for item in items}
    for sc in _mixed_deviation_systems(seed, count, dq):
        rec = index_recursion(sc, steps)
        for i in range(sc.N):
            sums = _sum_forms(sc, i, sc.L)
            p, pf, pt = sums['phi'], sums['phi_f'], sums['phi_t']
            if not rs.leq(_zero(sc.n), sums['phi_ts'], HYP):
                continue
            for item, (hyp, concl) in items.items():
                if hyp(p, pf, pt):
                    held[item][0] += 1
                    held[item][1] += sc.L > 0
                    for k in range(steps):
                        assert concl(rec.sigma[k, i], rec.sigma_f[k, i], rec.sigma_t[k, i]), \
                            f'item {item} fails at step {k + 1}, sensor {i + 1}, L={sc.L}'
    return held


def test_theorem_3_delta_q_zero():
    """Theorem 3 (theorem phi q=0), items 1-3, Delta Q = 0, filtered on the hypotheses."""
    held = _hypothesis_sweep(61, 160, 'zero', _THM3_ITEMS)
    for item, (total, with_consensus) in held.items():
        assert total >= 60 and with_consensus >= 20, (item, total, with_consensus)


def test_theorem_6_q_and_r():
    """
    Theorem 6 (theorem q r), items 1-2.

    1) Phi <= Phi^f <= Phi^t, Phi^ts >= 0, Delta Q < 0 give Sigma^f <= Sigma <= Sigma^t;
    2) Phi^t <= Phi^f <= Phi, Phi^ts >= 0, Delta Q > 0 give Sigma <= Sigma^t <= Sigma^f.
    """
    held = _hypothesis_sweep(62, 100, 'neg', {1: _THM3_ITEMS[1]})
    held.update({2: _hypothesis_sweep(63, 100, 'pos', {3: _THM3_ITEMS[3]})[3]})
    for item, (total, with_consensus) in held.items():
        assert total >= 40 and with_consensus >= 15, (item, total, with_consensus)


def test_theorem_7_recursive_relations():
    """
    Theorem 7 (theorem recurse), items 1-2, over eight steps from Assumption 1.

    The covariances are constant, so the hypotheses of Theorem 6 hold at every step j in
    [k, m] once they hold at one; the conclusions must then hold at every step.
    """
    held = _hypothesis_sweep(64, 100, 'neg', {1: _THM3_ITEMS[1]}, steps=8)
    held.update({2: _hypothesis_sweep(65, 100, 'pos', {3: _THM3_ITEMS[3]}, steps=8)[3]})
    for item, (total, with_consensus) in held.items():
        assert total >= 40 and with_consensus >= 15, (item, total, with_consensus)


def _rank(M, rtol=1e-8):
    """Return the numerical rank of M (singular values above rtol times the largest)."""
    sv = np.linalg.svd(M, compute_uv=False)
    return int((sv > rtol * sv.max()).sum()) if sv.size else 0


def _gain_difference(sc, i, L):
    """Return K~^f - K~ (nominal minus standard gain) at L under Assumption 1, stacked forms."""
    ref = rs.reference_step(sc, i, L, sc.P0, sc.P0, sc.P0)
    st, H, sp = ref['stacked'], ref['stacked']['H'], ref['sigma_prior']
    K = sp @ H.T @ np.linalg.inv(H @ sp @ H.T + st['R_t'])
    return ref['K'] - K


def test_theorem_4_delta_r_signs_large_l():
    """
    Theorem 4 (theorem deltar q=0), items 1-3, Delta Q = 0, at L = L_INF.

    1) Delta R_j >= 0 (one > 0): Sigma <= Sigma^t <= Sigma^f; 2) Delta R_j <= 0 (one < 0):
    Sigma^f <= Sigma <= Sigma^t; 3) Delta R = 0: Sigma^f = Sigma, Sigma^t -> Sigma.
    The printed strict '<' holds only under a rank condition: in the limit Sigma^f - Sigma^t =
    Sf Phibar^tf Sf (item 1) and Sigma^f^-1 - Sigma^-1 = Phi^f - Phi, which are definite iff the
    sensors with Delta R_j != 0 jointly observe every direction; Sigma^t - Sigma =
    (K~^f - K~) M (K~^f - K~)^T is definite iff rank(K~^f - K~) = n.
    """
    rng = np.random.default_rng(71)
    strict_seen = {True: 0, False: 0}
    for t in range(90):
        item = 1 + t % 3
        choice = {1: (('pos', 'zero'), 'pos'), 2: (('neg', 'zero'), 'neg'),
                  3: (('zero',), None)}[item]
        signs = _signs(*choice)(rng)
        if t % 2 and item != 3:       # a single erring sensor: rank-deficient when m_j < n
            signs = ['zero'] * len(signs)
            signs[int(rng.integers(len(signs)))] = choice[1]
        sc = parse_scenario(rs.random_system(rng, N=len(signs), dq='zero', dr=signs,
                                             L=L_INF))
        _check_l_inf(sc)
        r = one_step(sc)
        devi = [j for j, s in enumerate(signs) if s != 'zero']
        full = item != 3 and _rank(np.vstack([sc.sensors[j].H for j in devi])) == sc.n
        for i in range(sc.N):
            S, Sf, St = r.sigma[0, i], r.sigma_f[0, i], r.sigma_t[0, i]
            dK_full = _rank(_gain_difference(sc, i, L_INF)) == sc.n
            if item == 1:
                assert rs.leq(S, St) and rs.leq(St, Sf)
                assert rs.lt(St, Sf) == full and rs.lt(S, Sf) == full
                assert rs.lt(S, St) == dK_full
            elif item == 2:
                assert rs.leq(Sf, S) and rs.leq(S, St)
                assert rs.lt(Sf, S) == full
                assert rs.lt(S, St) == dK_full
            else:
                _close(Sf, S)
                _close(St, Sf)
            if item != 3:
                strict_seen[full] += 1
    assert strict_seen[True] >= 50 and strict_seen[False] >= 20, strict_seen


def test_theorem_4_strict_order_fails_counterexample():
    """Theorem 4-1 as printed (strict Sigma^t < Sigma^f) fails when one sensor with m < n errs."""
    data = {
        'name': 'strict', 'model': {'F': [[1, 0.5, 0], [0, 1, 0.5], [0, 0, 0.9]],
                                    'Q': 1.0, 'Q_nominal': 1.0},
        'initial': {'x0': [0, 0, 0], 'P0': 2.0},
        'sensors': [{'H': [[1, 0, 0]], 'R': 1.0, 'R_nominal': 2.0},
                    {'H': [[0, 1, 0], [0, 0, 1]], 'R': 1.0, 'R_nominal': 1.0},
                    {'H': [[1, 1, 1]], 'R': 0.5, 'R_nominal': 0.5}],
        'topology': {'edges': [[1, 2], [2, 3]], 'weights': 'metropolis'},
        'consensus_rounds': L_INF}
    sc = parse_scenario(data)
    r = one_step(sc)
    for i in range(3):
        S, Sf, St = r.sigma[0, i], r.sigma_f[0, i], r.sigma_t[0, i]
        assert rs.leq(S, St) and rs.leq(St, Sf)
        assert rs.rel_err(St, Sf) > 1e-3          # they differ ...
        assert not rs.lt(St, Sf)                  # ... but Sigma^f - Sigma^t is singular
        assert not rs.lt(S, Sf)


def test_theorem_5_delta_r_zero():
    """
    Theorem 5 (theorem r=0), items 1-2, Delta R = 0.

    1) Delta Q > 0: Sigma < Sigma^f (strict, every L); at L_INF Sigma <= Sigma^t < Sigma^f;
    2) Delta Q < 0: Sigma > Sigma^f (strict, every L); at L_INF Sigma^f <= Sigma <= Sigma^t.
    The printed strict Sigma < Sigma^t in item 1 holds iff rank(K~^f - K~) = n: it fails, for
    example, when the fused measurement size sum_j m_j is below n.
    """
    rng = np.random.default_rng(72)
    seen = {True: 0, False: 0}
    for t in range(80):
        dq = ('pos', 'neg')[t % 2]
        small = t % 4 < 2
        data = rs.random_system(rng, n=4 if small else None, N=3 if small else None,
                                m=1 if small else None, dq=dq, dr='zero', L=L_INF)
        sc = parse_scenario(data)
        _check_l_inf(sc)
        r_inf = one_step(sc)
        r_L = one_step(sc, int(rng.integers(0, 5)))
        for i in range(sc.N):
            S, Sf = r_L.sigma[0, i], r_L.sigma_f[0, i]
            assert rs.lt(S, Sf) if dq == 'pos' else rs.lt(Sf, S)
            S, Sf, St = r_inf.sigma[0, i], r_inf.sigma_f[0, i], r_inf.sigma_t[0, i]
            if dq == 'pos':
                assert rs.leq(S, St) and rs.lt(St, Sf)
                dK_full = _rank(_gain_difference(sc, i, L_INF)) == sc.n
                assert rs.lt(S, St) == dK_full
                seen[dK_full] += 1
            else:
                assert rs.leq(Sf, S) and rs.leq(S, St)
    assert seen[True] >= 40 and seen[False] >= 40, seen


# Section V: convergence and the trace bound (Theorems 8-9) ---------------------------------

def test_theorem_8_recursions_converge_to_dare_and_dle():
    """
    Theorem 8 (eq therotem convergence): Sigma^f_{k|k-1}, Sigma^t_{k|k-1} (and Sigma) converge.

    The limits are core.steady.steady_state's DARE / DLE solutions, themselves checked by
    residuals in test_steady.py; here from the scenario's P0 over 500 steps.
    """
    count = 0
    for sc in _random_scenarios(81, 25, dq=lambda r: rs.SIGNS[r.integers(4)]):
        ss = steady_state(sc)
        rec = index_recursion(sc, 500)
        for key in ('sigma_prior', 'sigma_f_prior', 'sigma_t_prior', 'sigma', 'sigma_f',
                    'sigma_t'):
            for i in range(sc.N):
                _close(getattr(rec, key)[-1, i], getattr(ss, key)[i], 1e-7)
        count += 1
    assert count == 25


def _printed_rho(sc, i, L, sf, P, dQ):
    """Return rho^(L)_i of Theorem 9 exactly as printed (S^f = F Sf P Sf F^T, lbar, no N l)."""
    F = np.array(sc.F)
    fro = np.linalg.norm
    NL = sc.N * np.linalg.matrix_power(np.array(sc.W), L)[i]
    active = [j for j in range(sc.N) if NL[j] != 0]
    S_p = F @ sf @ P @ sf @ F.T
    blocks = [np.linalg.solve(sc.sensors[j].R_nominal, sc.sensors[j].H) for j in active]
    M = np.block([[a @ S_p @ b.T for b in blocks] for a in blocks])
    first = sum((NL[j] ** 2 - NL[j]) * fro(S_p)
                * fro(np.array(sc.sensors[j].H).T @ blocks[k]) for k, j in enumerate(active))
    dR = np.sqrt(sum(fro(sc.sensors[j].R_nominal - sc.sensors[j].R) ** 2 for j in active))
    return first + fro(M) * dR + fro(P) * fro(dQ)


def test_theorem_9_trace_bound_corrected():
    """
    Theorem 9 (theorem sigmaf sigmat bound), as corrected in core.steady.

    On >= 200 random systems (n = 2..4): the DARE and DLE residuals vanish, the exact identity
    Tr(St) - Tr(Sf) = <S, Phi^t - Phi^f> - <P, Delta Q> with S = Sf F^T P F Sf holds (P and
    Sigma^t-bar solved here through the Kronecker form), Phi^t - Phi^f equals the form
    (secalg vecsigmat 8), the reported `trace_bound` contains Tr(Sigma^t-bar) with rho >=
    |difference|, while the printed bound (`trace_bound_printed`, recomputed here from the
    printed formula) fails on some systems, as does the identity with the printed S^f.
    """
    systems = cases = printed_fail = printed_s_wrong = 0
    for sc in _random_scenarios(91, 230, dq=lambda r: rs.SIGNS[r.integers(4)]):
        try:
            ss = steady_state(sc)
        except NotStabilisableError:
            continue
        systems += 1
        F, n = np.array(sc.F), sc.n
        dQ = sc.Q_nominal - sc.Q
        for i in range(sc.N):
            st = rs.stacked(sc, i, sc.L)
            H = st['H']
            sfp = ss.sigma_f_prior[i]
            K, sf = rs.gain_update(sfp, H, st['R_u'])
            _close(F @ sf @ F.T + sc.Q_nominal, sfp, 1e-8)          # DARE residual
            Fb = F @ (np.eye(n) - K @ H)
            assert max(abs(np.linalg.eigvals(Fb))) < 1
            stp = _kron_solve(Fb, F @ K @ st['R_bar'] @ K.T @ F.T + sc.Q)
            _close(ss.sigma_t_prior[i], stp, 1e-7)
            P = _kron_solve(Fb.T, np.eye(n))
            _close(ss.P[i], P, 1e-7)
            dphi = st['phi_t'] - st['phi_f']
            _close(dphi, _sum_forms(sc, i, sc.L)['vec8'], 1e-8)
            S = sf @ F.T @ P @ F @ sf
            diff = np.trace(stp) - np.trace(sfp)
            exact = np.sum(S * dphi) - np.sum(P * dQ)
            assert abs(diff - exact) <= 1e-7 * (np.trace(stp) + np.trace(sfp))
            S_printed = F @ sf @ P @ sf @ F.T
            wrong = abs(np.sum(S_printed * dphi) - np.sum(P * dQ) - diff)
            printed_s_wrong += wrong > 1e-6 * (np.trace(stp) + np.trace(sfp))
            cases += 1
            lo, hi = ss.trace_bound[i]
            tol = 1e-9 * np.trace(stp)
            assert lo - tol <= np.trace(stp) <= hi + tol
            assert ss.rho[i] >= abs(diff) - tol
            assert abs(0.5 * (lo + hi) - np.trace(sfp)) <= tol or lo == 0.0
            rho_p = _printed_rho(sc, i, sc.L, sf, P, dQ)
            assert abs(ss.rho_printed[i] - rho_p) <= 1e-8 * max(1.0, abs(rho_p))
            lo_p, hi_p = ss.trace_bound_printed[i]
            printed_fail += not (lo_p <= np.trace(stp) <= hi_p)
    assert systems >= 200
    assert printed_fail >= 1
    assert printed_s_wrong >= 0.9 * cases


def _scalar_path(R, R_nominal, L):
    """Return a scalar 3-sensor path scenario (F = 1, Q = Q^u = 1, H_i = 1)."""
    return parse_scenario({
        'name': 'scalar', 'model': {'F': [[1.0]], 'Q': 1.0, 'Q_nominal': 1.0},
        'initial': {'x0': [0.0], 'P0': 1.0},
        'sensors': [{'H': [[1.0]], 'R': r, 'R_nominal': ru} for r, ru in zip(R, R_nominal)],
        'topology': {'edges': [[1, 2], [2, 3]], 'weights': 'metropolis'},
        'consensus_rounds': L})


def test_theorem_9_printed_bound_counterexamples():
    """
    Two scalar counterexamples to the printed Theorem 9 (where S^f needs no transposition).

    a) L = 0, R^u_1 = R_1 / 2: the printed Delta R term lacks the factor (N l_11)^2 = 9 of
       the exact difference, and Tr(Sigma^t-bar_1) exceeds the printed upper bound.
    b) Delta R = Delta Q = 0, Example 1's graph at L = 2 with an accurate sensor 3: the exact
       difference is <S, Phi^ts> < 0, so the printed rho (signed lbar) is negative and its
       lower bound exceeds its upper bound. The corrected bound holds in both.
    """
    for sc in (_scalar_path([1.0, 1.0, 1.0], [0.5, 1.0, 1.0], 0),
               _scalar_path([1.0, 1.0, 0.1], [1.0, 1.0, 0.1], 2)):
        ss = steady_state(sc)
        tr = float(ss.sigma_t_prior[0, 0, 0])
        lo, hi = ss.trace_bound[0]
        assert lo - 1e-12 <= tr <= hi + 1e-12
        lo_p, hi_p = ss.trace_bound_printed[0]
        assert not lo_p <= tr <= hi_p
    assert ss.rho_printed[0] < 0 and lo_p > hi_p


# Section VI: the simulation cases, sensor 1 ------------------------------------------------

def _case(name):
    """Load a shipped scenario by name."""
    return load_scenario(os.path.join(SCENARIOS, f'{name}.yaml'))


def _sensor1(sc, L):
    """Return the scalars (Phi, Phi^f, Phi^t, Phi^ts, Sigma, Sigma^f, Sigma^t) of sensor 1."""
    r = one_step(sc, L)
    T = r.terms
    return tuple(float(a[0, 0, 0]) for a in (T.phi, T.phi_f, T.phi_t, T.phi_ts)) + tuple(
        float(a[0, 0, 0, 0]) for a in (r.sigma, r.sigma_f, r.sigma_t))


LS = range(1, 301)


def test_case_1_transition_at_l5():
    """
    Case 1, sensor 1, L = 1..300: the ordering changes at L = 5.

    L < 5: Phi^t > Phi > Phi^f and Sigma^t > Sigma^f > Sigma; L >= 5: Phi^t > Phi^f > Phi and
    Sigma^t > Sigma > Sigma^f. (At L = 0, Phi = Phi^f for sensor 1, whose R^u is right.)
    """
    sc = _case('case1')
    for L in LS:
        p, pf, pt, _, s, sf, st = _sensor1(sc, L)
        if L < 5:
            assert pt > p > pf and st > sf > s, L
        else:
            assert pt > pf > p and st > s > sf, L


def test_case_2_transition_at_l9():
    """
    Case 2, sensor 1, L = 1..300: the ordering changes at L = 9.

    L < 9: Phi > Phi^f, Phi^t > Phi^f, Sigma^t > Sigma^f > Sigma; Phi^t > Phi at L = 5 and
    Phi^t < Phi at L = 6; Sigma^t > Sigma for all L; L >= 9: Phi > Phi^f > Phi^t and
    Sigma^f > Sigma^t > Sigma.
    """
    sc = _case('case2')
    for L in LS:
        p, pf, pt, _, s, sf, st = _sensor1(sc, L)
        assert st > s
        if L < 9:
            assert p > pf and pt > pf and st > sf > s, L
        else:
            assert p > pf > pt and sf > st > s, L
    assert _sensor1(sc, 5)[2] > _sensor1(sc, 5)[0]
    assert _sensor1(sc, 6)[2] < _sensor1(sc, 6)[0]


@pytest.mark.parametrize('name,sign', [('case3a', 1), ('case3b', -1)])
def test_case_3_delta_r_zero(name, sign):
    """
    Case 3 (case3a: Q^u = 20, case3b: Q^u = 5), sensor 1, L = 1..300 and L_INF.

    Phi = Phi^f, Phi^t -> Phi, and Phi^ts = Phi^t - Phi^f (the printed Phi^t = Phi^ts - Phi^f
    is false); Q^u = 20: Sigma^f > Sigma, and Sigma^f > Sigma^t > Sigma as L grows; Q^u = 5:
    Sigma^f < Sigma, and Sigma^t > Sigma > Sigma^f as L grows.
    """
    sc = _case(name)
    for L in LS:
        p, pf, pt, pts, s, sf, st = _sensor1(sc, L)
        assert p == pytest.approx(pf, rel=1e-12)
        assert pts == pytest.approx(pt - pf, rel=1e-9, abs=1e-15)
        assert abs(pt - (pts - pf)) > pf
        assert (sf > s) if sign > 0 else (sf < s)
    p, pf, pt, _, s, sf, st = _sensor1(sc, L_INF)
    assert pt == pytest.approx(p, rel=1e-12)
    if sign > 0:
        assert sf > st > s
    else:
        assert st > s > sf


def test_case_4_transition_at_l9():
    """
    Case 4, sensor 1, L = 0..300: the ordering changes at L = 9.

    L >= 9: Phi^t <= Phi^f <= Phi and Sigma <= Sigma^t <= Sigma^f; L < 9: Sigma <= Sigma^f <=
    Sigma^t. The text also states Phi^ts >= 0 for L >= 9: with the shipped graph
    this holds for 9 <= L <= 19 and fails for 20 <= L <= 100 at least (Phi^ts = -2.2e-5 at
    L = 20; beyond L ~ 200 it is rounding noise), where Theorem 6-2 no longer applies although
    its conclusion still holds.
    """
    sc = _case('case4')
    for L in range(0, 301):
        p, pf, pt, pts, s, sf, st = _sensor1(sc, L)
        if L >= 9:
            assert pt <= pf <= p and s <= st <= sf, L
            if L <= 100:
                assert (pts >= 0) == (L <= 19), L
        else:
            assert s <= sf <= st, L


def test_case_5_recursive_relation_and_convergence():
    """
    Case 5 (L = 5), sensor 1, k = 1..50.

    For all k > 0: Phi > Phi^f > Phi^t and Sigma^f >= Sigma^t >= Sigma; the indices converge
    to the DARE / DLE steady states.
    """
    sc = _case('case5')
    assert sc.L == 5
    rec = index_recursion(sc, sc.steps)
    T = rec.terms
    assert T.phi[0, 0, 0] > T.phi_f[0, 0, 0] > T.phi_t[0, 0, 0]
    s, sf, st = (a[:, 0, 0, 0] for a in (rec.sigma, rec.sigma_f, rec.sigma_t))
    assert np.all(sf >= st) and np.all(st >= s)
    ss = steady_state(sc)
    for key in ('sigma', 'sigma_f', 'sigma_t', 'sigma_f_prior', 'sigma_t_prior'):
        want = getattr(ss, key)[0, 0, 0]
        assert getattr(rec, key)[-1, 0, 0, 0] == pytest.approx(want, rel=1e-9)


# Section VI by hand, in exact rational arithmetic ---------------------------------------------

# Metropolis weights of the tree 1-2, 2-4, 3-4, 4-5 (|N_i| = degree + 1), by hand.
W_TREE = [[Fraction(2, 3), Fraction(1, 3), 0, 0, 0],
          [Fraction(1, 3), Fraction(5, 12), 0, Fraction(1, 4), 0],
          [0, 0, Fraction(3, 4), Fraction(1, 4), 0],
          [0, Fraction(1, 4), Fraction(1, 4), Fraction(1, 4), Fraction(1, 4)],
          [0, 0, 0, Fraction(1, 4), Fraction(3, 4)]]


def _rows(sensor, L_max):
    """Yield (L, row `sensor` of W^L) exactly, for L = 0..L_max."""
    row = [Fraction(int(j == sensor)) for j in range(5)]
    for L in range(L_max + 1):
        yield L, row
        row = [sum(row[k] * W_TREE[k][j] for k in range(5)) for j in range(5)]


def _hand_case(Ru, Qu, row):
    """
    Return (phi_ts, sigma, sigma_f, sigma_t) of one sensor, one step from 20, as Fractions.

    F = 2, Q = 10, H = 1, R = 10 (Section VI); the scalar forms of eqs. (phis), (phif),
    (phit), (lemma sigmat-sigma 4) and of the three recursions, with N l_ij = 5 row[j].
    """
    NL = [5 * w for w in row]
    phi = sum(v / 10 for v in NL)
    phi_f = sum(v / Fraction(r) for v, r in zip(NL, Ru))
    phi_t = sum(v * v * Fraction(10, r * r) for v, r in zip(NL, Ru))
    phi_ts = sum((v * v - v) * Fraction(10, r * r) for v, r in zip(NL, Ru))
    prior, prior_f = Fraction(4 * 20 + 10), 4 * 20 + Fraction(Qu)
    sigma = 1 / (1 / prior + phi)
    sigma_f = 1 / (1 / prior_f + phi_f)
    sigma_t = (sigma_f / prior_f) ** 2 * prior + sigma_f ** 2 * phi_t
    return phi_ts, sigma, sigma_f, sigma_t


CASE1_RU = (10, 12, 10, 10, 5)


def test_case_1_phi_ts_negative_although_sigma_t_above_sigma():
    """
    Case 1, sensor 1: Phi^ts < 0 exactly for every L >= 9, yet Sigma^t > Sigma.

    Checked to L = 300 (least -0.0329 at L = 13), against the text's "tendency Phi^ts >= 0":
    Theorem 2's conclusion holds without its hypothesis. In float64 the core's Phi^ts is negative
    for L = 9..219 and beyond that below rounding (|Phi^ts| < 1e-14).
    """
    sc = _case('case1')
    values = {}
    for L, row in _rows(0, 300):
        pts, s, _, st = _hand_case(CASE1_RU, 10, row)
        values[L] = pts
        assert (pts < 0) == (L >= 9), L
        assert st > s, L
        core = phi_terms(sc, L).phi_ts[0, 0, 0]
        assert abs(core - float(pts)) <= 1e-14
        if 9 <= L <= 219:
            assert core < 0, L
    worst = min(range(9, 60), key=values.get)
    assert worst == 13 and float(values[13]) == pytest.approx(-0.0328932, abs=1e-7)


def _first_switch(Ru, Qu, sensor, before, after, L_max=60):
    """Return the first L from which `after(s, sf, st)` holds to L_max (`before` until then)."""
    first = None
    for L, row in _rows(sensor, L_max):
        _, s, sf, st = _hand_case(Ru, Qu, row)
        if after(s, sf, st):
            first = L if first is None else first
        else:
            assert first is None and (L == 0 or before(s, sf, st)), (sensor, L)
    return first


def test_case_1_thresholds_are_per_sensor():
    """
    Case 1: Sigma^f < Sigma from L = 5 for sensor 1 only.

    Sensor 2 switches at L = 2, sensor 3
    at L = 2, sensor 4 at L = 1, sensor 5 is there from L = 0 (Sigma <= Sigma^f before, with
    equality while a sensor fuses only sensors whose R^u is right: 1, 3, 4 at L = 0, 3 at 1).
    """
    switches = [_first_switch(CASE1_RU, 10, i, lambda s, sf, st: s <= sf,
                              lambda s, sf, st: sf < s) for i in range(5)]
    assert switches == [5, 2, 2, 1, 0]


def test_case_3a_limiting_regime_starts_at_l24():
    """
    Case 3a (Q^u = 20): the limiting regime starts for sensor 1 at L = 24.

    Sigma < Sigma^t < Sigma^f, the L -> infinity regime of the text, holds
    for sensor 1 from L = 24 on (before: Sigma < Sigma^f < Sigma^t), beyond sweep-L's default
    L-max of 20; sensors 2..5 from L = 20, 21, 16, 21.
    """
    switches = [_first_switch((10,) * 5, 20, i, lambda s, sf, st: s < sf < st,
                              lambda s, sf, st: s < st < sf) for i in range(5)]
    assert switches == [24, 20, 21, 16, 21]


def test_case_4_phi_ts_stays_negative():
    """Case 4, sensor 1: Phi^ts >= 0 for L <= 19 and < 0 for every L >= 20 (exact, to 300)."""
    for L, row in _rows(0, 300):
        assert (_hand_case((10, 20, 10, 20, 10), 20, row)[0] >= 0) == (L <= 19), L


def _rho_reading(sc, ss, i):
    """
    Return Theorem 9's rho as printed, reading R~^u_i as R~^u(L)_i (blocks h_ij R^u_j).

    S^f = F Sf P Sf F^T and the signed lbar as printed; the Delta R term then carries the
    factors N l_ij, as the proof's step from (secalg vecsigmat 8) needs.
    """
    fro = np.linalg.norm
    F, sf, P = np.array(sc.F), ss.sigma_f[i], ss.P[i]
    NL = sc.N * np.linalg.matrix_power(np.array(sc.W), sc.L)[i]
    active = [j for j in range(sc.N) if NL[j] != 0]
    S = F @ sf @ P @ sf @ F.T
    G = [NL[j] * np.linalg.solve(sc.sensors[j].R_nominal, sc.sensors[j].H) for j in active]
    M = np.block([[a @ S @ b.T for b in G] for a in G])
    first = sum((NL[j] ** 2 - NL[j]) * fro(S) * fro(sc.sensors[j].H.T @ G[k] / NL[j])
                for k, j in enumerate(active))
    dR = np.sqrt(sum(fro(sc.sensors[j].R_nominal - sc.sensors[j].R) ** 2 for j in active))
    return first + fro(M) * dR + fro(P) * fro(sc.Q_nominal - sc.Q)


def _within(ss, i, rho):
    tr, tf = np.trace(ss.sigma_t_prior[i]), np.trace(ss.sigma_f_prior[i])
    tol = 1e-9 * tr
    return max(0.0, tf - rho) - tol <= tr <= tf + rho + tol


def test_theorem_9_with_r_tilde_read_with_the_consensus_factors():
    """
    Theorem 9 with R~^u read as R~^u(L): only the signed lbar still fails.

    Read with R~^u(L) (the reading the proof needs), the printed bound holds on case1 sensor
    5 and on scalar counterexample a), which fail only without the factors N l_ij; it still
    fails where the signed lbar makes rho negative (example1 sensor 1, counterexample b);
    on 80 random systems it holds for every sensor.
    """
    for sc, i, holds in ((_case('case1'), 4, True), (_case('example1'), 0, False),
                         (_scalar_path([1.0, 1.0, 1.0], [0.5, 1.0, 1.0], 0), 0, True),
                         (_scalar_path([1.0, 1.0, 0.1], [1.0, 1.0, 0.1], 2), 0, False)):
        ss = steady_state(sc)
        assert bool(_within(ss, i, _rho_reading(sc, ss, i))) is holds
        lo, hi = ss.trace_bound_printed[i]
        assert not lo <= np.trace(ss.sigma_t_prior[i]) <= hi      # as the code reads it
    count = 0
    for sc in _random_scenarios(91, 80, dq=lambda r: rs.SIGNS[r.integers(4)]):
        try:
            ss = steady_state(sc)
        except NotStabilisableError:
            continue
        for i in range(sc.N):
            assert bool(_within(ss, i, _rho_reading(sc, ss, i)))
            count += 1
    assert count >= 300
