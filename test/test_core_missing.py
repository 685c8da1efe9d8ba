"""
Core math for real sensors: missing measurements, the innovation and the availability mask.

Also what the core does without the actual covariances. Every check is against an independent
computation written here (sums over sensors, a plain information filter, the covariance form of
the innovation), not against the core itself.
"""

import copy

from cmdf_ros.core.actual import ActualCovariancesUnknown
from cmdf_ros.core.cmdf import run_network, SensorFilter
from cmdf_ros.core.indices import index_recursion, index_step, phi_terms
from cmdf_ros.core.indices import phi_terms_from_coefficients, relations, sensor_terms
from cmdf_ros.core.scenario import parse_scenario
from cmdf_ros.core.simulate import factor, monte_carlo, Plant, simulate
from cmdf_ros.core.steady import steady_state
import numpy as np
import pytest
import randsys as rs


def _close(A, B, tol=1e-9):
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    scale = max(np.linalg.norm(A), np.linalg.norm(B), 1e-300)
    err = np.linalg.norm(A - B) / scale
    assert err <= tol, f'relative error {err:.3g} > {tol:g}'


def _systems(seed, count):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng, parse_scenario(rs.random_system(rng))


def _measurements(rng, sc, steps, p_missing=0.35):
    """Random measurements with each one missing (None) with probability p_missing."""
    out = []
    for _ in range(steps):
        out.append([None if rng.random() < p_missing else rng.standard_normal(s.m) * 2.0
                    for s in sc.sensors])
    return out


def _without_actual(sc):
    data = sc.to_dict()
    del data['model']['Q']
    for sensor in data['sensors']:
        del sensor['R']
    return parse_scenario(data)


# missing measurements ------------------------------------------------------------------------

def test_begin_step_without_a_measurement():
    for _, sc in _systems(301, 10):
        i = sc.N
        f = SensorFilter(sc, i)
        terms = f.begin_step(None)
        np.testing.assert_array_equal(terms.U, np.zeros((sc.n, sc.n)))
        np.testing.assert_array_equal(terms.V, np.zeros(sc.n))
        np.testing.assert_array_equal(terms.c, np.eye(sc.N)[i - 1])
        # With no information anywhere the correction leaves the prediction as it is.
        x, P = f.finish(terms.U, terms.V)
        _close(x, sc.F @ sc.x0)
        _close(P, sc.F @ sc.P0 @ sc.F.T + sc.Q_nominal)


def test_run_network_with_missing_measurements():
    """Against an information filter fusing N [W^L]_ij A_j and N [W^L]_ij b_j over available j."""
    for rng, sc in _systems(302, 12):
        N, n, steps = sc.N, sc.n, 6
        ys = _measurements(rng, sc, steps)
        x_hat, P_hat = run_network(sc, ys)
        WL = np.linalg.matrix_power(np.array(sc.W), sc.L)
        for i in range(N):
            x, P = np.array(sc.x0), np.array(sc.P0)
            for k in range(steps):
                xp, Pp = sc.F @ x, sc.F @ P @ sc.F.T + sc.Q_nominal
                U, V = np.zeros((n, n)), np.zeros(n)
                for j, s in enumerate(sc.sensors):
                    if ys[k][j] is not None:
                        Ri = np.linalg.inv(s.R_nominal)
                        U += N * WL[i, j] * s.H.T @ Ri @ s.H
                        V += N * WL[i, j] * s.H.T @ Ri @ ys[k][j]
                P = np.linalg.inv(np.linalg.inv(Pp) + U)
                x = P @ (np.linalg.solve(Pp, xp) + V)
                _close(P_hat[k, i], P)
                _close(x_hat[k, i], x, 1e-8)


def test_fused_information_with_missing_measurements():
    """After L rounds U^(L)_i = N sum_{j available} [W^L]_ij A_j, and c_i is row i of W^L."""
    for rng, sc in _systems(303, 12):
        N = sc.N
        filters = [SensorFilter(sc, i + 1) for i in range(N)]
        available = rng.random(N) < 0.6
        ys = [rng.standard_normal(s.m) if a else None for s, a in zip(sc.sensors, available)]
        pairs = {f.sensor_id: f.begin_step(ys[f.sensor_id - 1]) for f in filters}
        for _ in range(sc.L):
            pairs = {f.sensor_id: f.mix_round({j: pairs[j] for j in f.weights}) for f in filters}
        WL = np.linalg.matrix_power(np.array(sc.W), sc.L)
        terms = phi_terms_from_coefficients(sc, WL, sc.L, available)
        for i in range(N):
            A = sum((N * WL[i, j] * s.H.T @ np.linalg.solve(s.R_nominal, s.H)
                     for j, s in enumerate(sc.sensors) if available[j]), np.zeros((sc.n, sc.n)))
            _close(pairs[i + 1].U, A, 1e-10)
            _close(terms.phi_f[i], A, 1e-10)
            _close(pairs[i + 1].c, WL[i], 1e-12)


# the innovation ------------------------------------------------------------------------------

def test_innovation_against_the_covariance_form():
    for rng, sc in _systems(304, 10):
        f = SensorFilter(sc, 1)
        s = sc.sensors[0]
        with pytest.raises(RuntimeError):
            f.innovation()
        x, P = np.array(sc.x0), np.array(sc.P0)
        for k in range(5):
            y = None if k == 2 else rng.standard_normal(s.m)
            f.begin_step(y)
            nu, S = f.innovation()
            x_prior = sc.F @ x
            P_prior = sc.F @ P @ sc.F.T + sc.Q_nominal
            if y is None:
                assert (nu, S) == (None, None)
            else:
                _close(nu, y - s.H @ x_prior, 1e-12)
                _close(S, s.H @ P_prior @ s.H.T + s.R_nominal, 1e-12)
                assert np.array_equal(S, S.T)
            # Correct with sensor 1's own round-0 terms (what L = 0 would give).
            x, P = f.finish(*_own_terms(sc, y))
            x, P = np.array(x), np.array(P)
            after = f.innovation()          # still the innovation of the finished step
            if y is None:
                assert after == (None, None)
            else:
                np.testing.assert_array_equal(after[0], nu)
                np.testing.assert_array_equal(after[1], S)
        f.reset(sc.x0, sc.P0, 0)
        with pytest.raises(RuntimeError):
            f.innovation()


def _own_terms(sc, y):
    """Round-0 terms of sensor 1 alone (what finish gets at L = 0)."""
    n = sc.n
    if y is None:
        return np.zeros((n, n)), np.zeros(n)
    s = sc.sensors[0]
    Ri = np.linalg.inv(s.R_nominal)
    return sc.N * s.H.T @ Ri @ s.H, sc.N * s.H.T @ Ri @ y


# the availability mask ----------------------------------------------------------------------

def test_phi_terms_with_an_availability_mask():
    """Every Phi term against its sum over the available sensors, written out here."""
    for rng, sc in _systems(305, 15):
        N = sc.N
        C = rng.dirichlet(np.ones(N), size=N)
        available = rng.random(N) < 0.5
        t = phi_terms_from_coefficients(sc, C, 7, available)
        zeroed = phi_terms_from_coefficients(sc, C * available[None, :], 7)
        for i in range(N):
            sums = {name: np.zeros((sc.n, sc.n)) for name in
                    ('phi', 'phi_f', 'phi_t', 'phi_ts', 'phi_tf_bar', 'phi_tilde')}
            for j, s in enumerate(sc.sensors):
                if not available[j]:
                    continue
                a = N * C[i, j]
                Ru, R = s.R_nominal, s.R
                G = np.linalg.inv(Ru) @ s.H
                sums['phi'] += a * s.H.T @ np.linalg.inv(R) @ s.H
                sums['phi_f'] += a * s.H.T @ G
                sums['phi_t'] += a ** 2 * G.T @ R @ G
                sums['phi_ts'] += (a ** 2 - a) * G.T @ R @ G
                sums['phi_tf_bar'] += a * G.T @ (Ru - R) @ G
                sums['phi_tilde'] += a * G.T @ R @ G
            for name, value in sums.items():
                got = getattr(t, name)[i]
                if np.linalg.norm(value) == 0.0:
                    np.testing.assert_array_equal(got, value)
                else:
                    _close(got, value, 1e-10)
                np.testing.assert_array_equal(got, getattr(zeroed, name)[i])
        np.testing.assert_array_equal(t.WL, np.where(available[None, :], C, 0.0))
        np.testing.assert_array_equal(t.available, available)
        assert t.L == 7
    full = phi_terms_from_coefficients(sc, C, available=np.ones(N, dtype=bool))
    np.testing.assert_array_equal(full.phi_f, phi_terms_from_coefficients(sc, C).phi_f)


def test_availability_mask_is_checked():
    sc = parse_scenario(rs.random_system(np.random.default_rng(306), N=4))
    C = np.eye(4)
    for bad in ([True, False], [1, 0, 1, 1], np.ones((4, 1), dtype=bool), 'yes'):
        with pytest.raises(ValueError, match='^available: '):
            phi_terms_from_coefficients(sc, C, available=bad)


def test_sigma_f_with_missing_measurements_equals_the_filter():
    """index_step with the mask of each step reproduces the P of run_network with None."""
    for rng, sc in _systems(307, 10):
        N, steps = sc.N, 8
        ys = _measurements(rng, sc, steps, 0.4)
        _, P_hat = run_network(sc, ys)
        WL = np.linalg.matrix_power(np.array(sc.W), sc.L)
        sf = np.broadcast_to(sc.P0, (N, sc.n, sc.n)).copy()
        sigma, sigma_t = sf.copy(), sf.copy()
        for k in range(steps):
            available = np.array([y is not None for y in ys[k]])
            terms = phi_terms_from_coefficients(sc, WL, sc.L, available)
            res = index_step(sc, terms, sigma, sf, sigma_t)
            sf, sigma, sigma_t = res['sigma_f'], res['sigma'], res['sigma_t']
            for i in range(N):
                _close(sf[i], P_hat[k, i], 1e-9)


# without the actual covariances ------------------------------------------------------------

def test_indices_without_the_actual_covariances():
    for _, sc in _systems(308, 8):
        nominal = _without_actual(sc)
        A, B, C, D = sensor_terms(nominal)
        assert (B, C, D) == (None, None, None)
        np.testing.assert_array_equal(A, sensor_terms(sc)[0])
        t, t_full = phi_terms(nominal), phi_terms(sc)
        np.testing.assert_array_equal(t.phi_f, t_full.phi_f)
        for name in ('phi', 'phi_t', 'phi_ts', 'phi_tf_bar', 'phi_tilde'):
            assert getattr(t, name) is None
        rec, rec_full = index_recursion(nominal, 5), index_recursion(sc, 5)
        assert rec.steps == 5
        np.testing.assert_array_equal(rec.sigma_f, rec_full.sigma_f)
        np.testing.assert_array_equal(rec.sigma_f_prior, rec_full.sigma_f_prior)
        for name in ('sigma', 'sigma_prior', 'sigma_t', 'sigma_t_prior', 'r_ts',
                     'sigma_t_tilde'):
            assert getattr(rec, name) is None
        res = index_step(nominal, t, None, np.array(rec.sigma_f[0]), None)
        _close(res['sigma_f'], rec.sigma_f[1], 1e-14)
        assert res['sigma'] is None and res['sigma_t'] is None and res['r_ts'] is None
        assert res['gain_factor'] is not None
        with pytest.raises(ActualCovariancesUnknown, match='needs the actual covariances'):
            relations(rec)
        ys = [[np.ones(s.m) for s in sc.sensors]] * 3
        np.testing.assert_array_equal(run_network(nominal, ys)[1], run_network(sc, ys)[1])


def test_steady_state_without_the_actual_covariances_is_the_nominal_part():
    sc = parse_scenario(rs.random_system(np.random.default_rng(309), n=2, N=3, L=3))
    full = steady_state(sc)
    nominal = steady_state(_without_actual(sc))
    assert full.has_actual and not nominal.has_actual
    for name in ('sigma_f_prior', 'sigma_f', 'F_bar', 'P'):
        np.testing.assert_array_equal(getattr(nominal, name), getattr(full, name))
    for name in ('sigma_prior', 'sigma', 'sigma_t_prior', 'sigma_t', 'rho', 'trace_bound',
                 'rho_printed', 'trace_bound_printed'):
        assert getattr(nominal, name) is None
    # The nominal steady state is a fixed point of the Sigma^f recursion.
    t = phi_terms(sc)
    for i in range(sc.N):
        prior = sc.F @ nominal.sigma_f[i] @ sc.F.T + sc.Q_nominal
        _close(prior, nominal.sigma_f_prior[i], 1e-9)
        _close(np.linalg.inv(np.linalg.inv(prior) + t.phi_f[i]), nominal.sigma_f[i], 1e-9)


def test_nothing_is_simulated_without_the_actual_covariances():
    sc = _without_actual(parse_scenario(rs.random_system(np.random.default_rng(310), N=3)))
    message = ('needs the actual covariances; model.Q and sensors[1..3].R are not given')
    with pytest.raises(ActualCovariancesUnknown, match=r'^simulate: ' + message.replace(
            '[', r'\[').replace(']', r'\]').replace('.', r'\.')):
        simulate(sc, 3, 0)
    with pytest.raises(ActualCovariancesUnknown, match='^simulate: '):
        Plant(sc, np.random.default_rng(0))
    with pytest.raises(ActualCovariancesUnknown, match='^monte_carlo: '):
        monte_carlo(sc, 10, 3, 0)


# a constant-velocity plant -------------------------------------------------------------------

def test_factor_of_semidefinite_covariances():
    rng = np.random.default_rng(311)
    for _ in range(20):
        C = rs.random_spd(rng, 4)
        np.testing.assert_array_equal(factor(C), np.linalg.cholesky(C))
    for dt, q in ((0.1, 1.0), (0.5, 3.0), (1.0, 0.2)):
        G = np.array([[dt ** 2 / 2], [dt]])
        Q = np.kron(np.eye(3), q * G @ G.T)
        L = factor(Q)
        assert np.allclose(np.triu(L, 1), 0.0)
        _close(L @ L.T, Q, 1e-14)
    with pytest.raises(np.linalg.LinAlgError):
        factor(np.diag([1.0, -1.0]))


def test_constant_velocity_plant_draws_the_actual_noise():
    H = [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    sc = parse_scenario({
        'name': 'cv', 'model': {'constant_velocity': {'dims': 2, 'dt': 0.5, 'q': 1.0,
                                                      'q_actual': 4.0}},
        'initial': {'x0': [0.0] * 4, 'P0': 1.0},
        'sensors': [{'H': H, 'R': 0.5, 'R_nominal': 1.0}],
        'topology': {'edges': [], 'weights': 'metropolis'}, 'consensus_rounds': 0})
    truth, _ = simulate(sc, 4000, 3)
    w = truth[1:] - truth[:-1] @ sc.F.T
    emp = w.T @ w / len(w)
    # The noise lives on G = [dt^2/2, dt] per axis: 4 * [[1/64, 1/8], [1/8, 1/4]].
    _close(emp, sc.Q, 0.08)
    for axis in (0, 2):
        ratio = w[:, axis] / w[:, axis + 1]
        np.testing.assert_allclose(ratio, 0.25, rtol=1e-6)
    data = copy.deepcopy(sc.to_dict())
    assert data['model']['constant_velocity']['q_actual'] == 4.0
