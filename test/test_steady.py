"""
Steady states of core.steady, plugged back into their equations.

The DARE (eq. riccatic t 2) and the DLE (eq. riccatic t 1) are written here with the paper's
stacked H~, R~^u, R-bar and the gain K~^f; the closed loop F-bar = F (I - K~^f H~) must be
Schur stable and P = F-bar^T P F-bar + I. Scalar steady states are also compared with the
closed-form root of the scalar Riccati equation. Assumption 4 failures raise
NotStabilisableError naming the sensor(s).
"""

import os
import re

from cmdf_ros.core.errors import NotStabilisableError
from cmdf_ros.core.indices import index_recursion
from cmdf_ros.core.scenario import load_scenario, parse_scenario
from cmdf_ros.core.steady import steady_state
import numpy as np
import pytest
import randsys as rs

SCENARIOS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                         'config', 'scenarios')


def _close(A, B, tol=1e-8):
    """Assert A == B relative to the larger Frobenius norm."""
    err = rs.rel_err(A, B)
    assert err <= tol, f'relative error {err:.3g} > {tol:g}'


def _spectral_radius(A):
    """Return max |eig(A)|."""
    return float(max(abs(np.linalg.eigvals(A))))


def _check_residuals(sc, ss):
    """Assert every steady state of `ss` solves its equation (stacked gain/Joseph forms)."""
    F, n = np.array(sc.F), sc.n
    eye = np.eye(n)
    for i in range(sc.N):
        st = rs.stacked(sc, i, ss.L)
        H = st['H']
        # nominal DARE, eq. (riccatic t 2)
        sfp = ss.sigma_f_prior[i]
        K, sf_gain = rs.gain_update(sfp, H, st['R_u'])
        sf = rs.joseph(sfp, K, H, st['R_u'])
        _close(ss.sigma_f[i], sf)
        _close(sf_gain, sf)
        _close(F @ sf @ F.T + sc.Q_nominal, sfp)
        # standard index: the same DARE with Q and R~
        sp = ss.sigma_prior[i]
        Ks, s_post = rs.gain_update(sp, H, st['R_t'])
        _close(ss.sigma[i], s_post)
        _close(F @ s_post @ F.T + sc.Q, sp)
        # both are the stabilising solutions
        Fb = F @ (eye - K @ H)
        assert _spectral_radius(Fb) < 1.0
        assert _spectral_radius(F @ (eye - Ks @ H)) < 1.0
        _close(ss.F_bar[i], Fb)
        # error covariance DLE, eq. (riccatic t 1)
        stp = ss.sigma_t_prior[i]
        st_post = rs.joseph(stp, K, H, st['R_bar'])
        _close(ss.sigma_t[i], st_post)
        _close(F @ st_post @ F.T + sc.Q, stp)
        # P = F-bar^T P F-bar + I, positive definite
        P = ss.P[i]
        _close(Fb.T @ P @ Fb + eye, P)
        assert np.linalg.eigvalsh(P).min() >= 1.0 - 1e-9
        for X in (sfp, sp, stp):
            assert np.linalg.eigvalsh(X).min() > 0


def test_residuals_on_random_systems():
    """DARE, DLE and P residuals vanish on random multi-dimensional systems."""
    rng = np.random.default_rng(101)
    for t in range(40):
        data = rs.random_system(rng, dq=rs.SIGNS[t % 4], dr='mixed')
        sc = parse_scenario(data)
        _check_residuals(sc, steady_state(sc))


@pytest.mark.parametrize('name', ['cv2d', 'case5', 'example1', 'case1'])
def test_residuals_on_shipped_scenarios(name):
    """The shipped scenarios have steady states that solve their equations."""
    sc = load_scenario(os.path.join(SCENARIOS, f'{name}.yaml'))
    _check_residuals(sc, steady_state(sc))


def test_scalar_closed_form():
    """
    Scalar systems: the steady priors are the positive roots of the scalar DARE.

    X = F^2 X / (1 + phi X) + Q, i.e. phi X^2 + (1 - F^2 - Q phi) X - Q = 0, for (Phi^f, Q^u)
    and (Phi, Q) of every sensor of Case 5.
    """
    sc = load_scenario(os.path.join(SCENARIOS, 'case5.yaml'))
    ss = steady_state(sc)
    F2 = float(sc.F[0, 0]) ** 2
    WL = np.linalg.matrix_power(np.array(sc.W), sc.L)
    for i in range(sc.N):
        phi_f = sum(sc.N * WL[i, j] / s.R_nominal[0, 0] for j, s in enumerate(sc.sensors))
        phi = sum(sc.N * WL[i, j] / s.R[0, 0] for j, s in enumerate(sc.sensors))
        for Q, ph, got in ((sc.Q_nominal[0, 0], phi_f, ss.sigma_f_prior[i, 0, 0]),
                           (sc.Q[0, 0], phi, ss.sigma_prior[i, 0, 0])):
            b = 1.0 - F2 - Q * ph
            root = (-b + np.sqrt(b * b + 4.0 * ph * Q)) / (2.0 * ph)
            assert got == pytest.approx(root, rel=1e-10)


def test_recursions_converge_from_per_sensor_starts():
    """
    Theorem 8 on cv2d: from a different random P0 per sensor the recursions reach the limits.

    The steady states do not depend on the start.
    """
    sc = load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml'))
    ss = steady_state(sc)
    rng = np.random.default_rng(102)
    P0 = np.array([rs.random_spd(rng, sc.n, 0.1, 50.0) for _ in range(sc.N)])
    rec = index_recursion(sc, 400, P0=P0)
    for key in ('sigma_prior', 'sigma_f_prior', 'sigma_t_prior', 'sigma', 'sigma_f',
                'sigma_t'):
        for i in range(sc.N):
            _close(getattr(rec, key)[-1, i], getattr(ss, key)[i], 1e-8)


def _named(message, sensor):
    """Tell whether `message` names 'sensor <id>' as a whole word."""
    return re.search(rf'\bsensor {sensor}\b', message) is not None


def _unobservable(L=1, H=((0.0, 1.0),) * 3, F=((1.2, 0.0), (0.0, 0.5))):
    """Return a 3-sensor path scenario with the given F and one-row H_i (default: blind)."""
    return parse_scenario({
        'name': 'undetectable', 'model': {'F': [list(r) for r in F], 'Q': 1.0,
                                          'Q_nominal': 1.0},
        'initial': {'x0': [0.0, 0.0], 'P0': 1.0},
        'sensors': [{'H': [list(h)], 'R': 1.0, 'R_nominal': 1.0} for h in H],
        'topology': {'edges': [[1, 2], [2, 3]], 'weights': 'metropolis'},
        'consensus_rounds': L})


def test_not_detectable_every_sensor():
    """F = diag(1.2, 0.5) with every H = [0, 1]: no sensor sees the unstable mode."""
    sc = _unobservable()
    with pytest.raises(NotStabilisableError) as info:
        steady_state(sc)
    message = str(info.value)
    for sensor in (1, 2, 3):
        assert _named(message, sensor), message
    assert '1.2' in message


def test_not_detectable_names_only_the_failing_sensor():
    """
    Path 1-2-3, only sensor 1 sees the unstable mode: at L = 1 sensor 3 does not fuse sensor 1.

    The error must name sensor 3 and neither 1 nor 2; at L = 2 every sensor fuses sensor 1 and
    the steady state exists.
    """
    H = ((1.0, 0.0), (0.0, 1.0), (0.0, 1.0))
    with pytest.raises(NotStabilisableError) as info:
        steady_state(_unobservable(L=1, H=H))
    message = str(info.value)
    assert _named(message, 3) and not _named(message, 1) and not _named(message, 2), message
    sc = _unobservable(L=2, H=H)
    _check_residuals(sc, steady_state(sc))


def test_cv2d_without_consensus_is_not_detectable():
    """cv2d at L = 0: each sensor sees only px or only py of a marginal (lambda = 1) model."""
    sc = load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml')).with_L(0)
    with pytest.raises(NotStabilisableError) as info:
        steady_state(sc)
    message = str(info.value)
    for sensor in range(1, sc.N + 1):
        assert _named(message, sensor), message
    # one consensus round fuses both axes on the ring
    _check_residuals(sc.with_L(1), steady_state(sc.with_L(1)))


# the batched solvers and the trace bound's terms ----------------------------------------------

def test_batched_dare_and_stein_solve_their_equations():
    """core.riccati on stacks: residuals vanish, the DARE solution is stabilising; n >= 10 too."""
    from cmdf_ros.core import riccati

    rng = np.random.default_rng(103)
    for t in range(12):
        n, N = int(rng.integers(2, 5)), int(rng.integers(2, 6))
        # Unstable F with information of full rank, or stable F with rank-deficient Phi_i
        # (m_i < n): a stabilising solution exists either way.
        unstable = t % 2 == 0
        F = rs.random_F(rng, n, 1.2 if unstable else 0.9)
        Q = rs.random_spd(rng, n)
        Hs = [rng.standard_normal((n if unstable else int(rng.integers(1, n)), n))
              for _ in range(N)]
        Phi = np.array([rs.sym(H.T @ H) for H in Hs])
        X = riccati.information_dare(F, Q, Phi)
        for i in range(N):
            post = np.linalg.inv(np.linalg.inv(X[i]) + Phi[i])
            _close(F @ post @ F.T + Q, X[i], 1e-10)
            assert _spectral_radius(F @ post @ np.linalg.inv(X[i])) < 1.0
    A = np.array([rs.random_F(rng, 12, 0.9) for _ in range(3)])
    C = np.array([rs.random_spd(rng, 12) for _ in range(3)])
    X = riccati.stein(A, C)                                  # the doubling branch (n >= 10)
    for i in range(3):
        _close(A[i] @ X[i] @ A[i].T + C[i], X[i], 1e-10)


def test_trace_bound_terms_from_the_block_matrix():
    """
    The corrected and printed rho equal their definition with the block matrix formed here.

    The Delta R term is ||M||_F ||Delta R-bar||_F with M the block matrix of
    c_ij c_ik (R^u_j)^-1 H_j S H_k^T (R^u_k)^-1 (np.block), c = N l_ij corrected, 1 printed;
    trace_gap is Tr(Sigma^t prior) - Tr(Sigma^f prior).
    """
    fro = np.linalg.norm
    rng = np.random.default_rng(104)
    checked = 0
    for t in range(30):
        sc = parse_scenario(rs.random_system(rng, dq=rs.SIGNS[t % 4], dr='mixed'))
        try:
            ss = steady_state(sc)
        except NotStabilisableError:
            continue
        F = np.array(sc.F)
        NL = sc.N * np.linalg.matrix_power(np.array(sc.W), sc.L)
        for i in range(sc.N):
            sf, P = ss.sigma_f[i], ss.P[i]
            active = [j for j in range(sc.N) if NL[i, j] != 0]
            blocks = [np.linalg.solve(sc.sensors[j].R_nominal, sc.sensors[j].H) for j in active]
            dR = np.sqrt(sum(fro(sc.sensors[j].R_nominal - sc.sensors[j].R) ** 2
                             for j in active))
            tail = fro(P) * fro(sc.Q_nominal - sc.Q)
            for S, weights, signed, got in (
                    (sf @ F.T @ P @ F @ sf, [NL[i, j] for j in active], False, ss.rho[i]),
                    (F @ sf @ P @ sf @ F.T, [1.0] * len(active), True, ss.rho_printed[i])):
                M = np.block([[wa * a @ S @ (wb * b).T for wb, b in zip(weights, blocks)]
                              for wa, a in zip(weights, blocks)])
                lbar = [NL[i, j] ** 2 - NL[i, j] for j in active]
                first = sum((lb if signed else abs(lb)) * fro(S) * fro(sc.sensors[j].H.T @ b)
                            for lb, j, b in zip(lbar, active, blocks))
                rho = first + fro(M) * dR + tail
                assert abs(got - rho) <= 1e-9 * max(1.0, abs(rho))
            gap = np.trace(ss.sigma_t_prior[i]) - np.trace(ss.sigma_f_prior[i])
            assert abs(ss.trace_gap[i] - gap) <= 1e-12 * np.trace(ss.sigma_t_prior[i])
        checked += 1
    assert checked >= 15


def test_index_step_equals_index_recursion_bit_for_bit():
    """The monitor steps index_step; its indices must be index_recursion's exactly."""
    from cmdf_ros.core.indices import index_step, phi_terms

    rng = np.random.default_rng(105)
    for sc in [load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml'))] + [
            parse_scenario(rs.random_system(rng)) for _ in range(3)]:
        rec = index_recursion(sc, 6)
        terms = phi_terms(sc)
        cur = {key: np.broadcast_to(sc.P0, (sc.N, sc.n, sc.n)).copy()
               for key in ('sigma', 'sigma_f', 'sigma_t')}
        for k in range(6):
            res = index_step(sc, terms, cur['sigma'], cur['sigma_f'], cur['sigma_t'])
            for key in ('sigma', 'sigma_f', 'sigma_t', 'sigma_prior', 'sigma_f_prior',
                        'sigma_t_prior', 'r_ts', 'sigma_t_tilde'):
                assert np.array_equal(res[key], getattr(rec, key)[k]), (k, key)
            cur = {key: res[key] for key in cur}
