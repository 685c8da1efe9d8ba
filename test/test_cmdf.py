"""
Algorithm 1 (core.cmdf) against independent filters written here.

The information-form correction equals the covariance (gain) form with the paper's stacked
H~ and R~^u(L); SensorFilter / run_network on a complete graph (Metropolis weights on K_N are
l_ij = 1/N, so W^L = 11^T/N) equal a centralised Kalman filter with stacked H and block-diagonal
R^u; run_network's covariance equals indices.index_recursion's Sigma^f, and its estimate equals
eq. (cal xf) computed from the stacked matrices.
"""

from cmdf_ros.core.cmdf import correct, local_information, mix, run_network, SensorFilter
from cmdf_ros.core.indices import index_recursion
from cmdf_ros.core.scenario import parse_scenario
from cmdf_ros.core.simulate import simulate
import numpy as np
import pytest
import randsys as rs


def _close(A, B, tol=1e-9, scale=None):
    """Assert A == B relative to `scale` (default: the larger Frobenius norm)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    if scale is None:
        scale = max(np.linalg.norm(A), np.linalg.norm(B))
    err = np.linalg.norm(A - B) / max(scale, 1e-300)
    assert err <= tol, f'relative error {err:.3g} > {tol:g}'


def _random_measurements(rng, sc, steps):
    """Return random measurements[k][j] of the right sizes (no plant needed for identities)."""
    return [[rng.standard_normal(s.m) * 3.0 for s in sc.sensors] for _ in range(steps)]


def test_local_information_and_mix():
    """U = N H^T Ru^-1 H (symmetric), V = N H^T Ru^-1 y; mix is sum_j l_ij X_j."""
    rng = np.random.default_rng(201)
    for _ in range(20):
        n, m, N = int(rng.integers(2, 5)), int(rng.integers(1, 5)), int(rng.integers(1, 8))
        H, Ru, y = rng.standard_normal((m, n)), rs.random_spd(rng, m), rng.standard_normal(m)
        U, V = local_information(H, Ru, y, N)
        Ri = np.linalg.inv(Ru)
        _close(U, N * H.T @ Ri @ H, 1e-12)
        _close(V, N * H.T @ Ri @ y, 1e-12)
        assert np.array_equal(U, U.T)
        weights = {j: float(w) for j, w in enumerate(rng.dirichlet(np.ones(4)), start=1)}
        values = {j: rng.standard_normal((n, n)) for j in weights}
        _close(mix(weights, values), sum(w * values[j] for j, w in weights.items()), 1e-14)
        with pytest.raises(KeyError):
            mix(weights, {1: values[1]})


def test_correct_equals_gain_form():
    """
    core.cmdf.correct (information form) equals the covariance form of a Kalman update.

    With U^(L), V^(L) from W^L, the update x = x_prior + K (y~ - H~ x_prior),
    K = P H~^T (R~^u(L) + H~ P H~^T)^-1 and P_post = (I - K H~) P (I - K H~)^T + K R~^u K^T.
    """
    rng = np.random.default_rng(202)
    for _ in range(40):
        sc = parse_scenario(rs.random_system(rng))
        N, n = sc.N, sc.n
        ys = [rng.standard_normal(s.m) for s in sc.sensors]
        pairs = [local_information(s.H, s.R_nominal, y, N) for s, y in zip(sc.sensors, ys)]
        WL = np.linalg.matrix_power(np.array(sc.W), sc.L)
        for i in range(N):
            U = sum(WL[i, j] * pairs[j][0] for j in range(N))
            V = sum(WL[i, j] * pairs[j][1] for j in range(N))
            P_prior = rs.random_spd(rng, n, 0.1, 10.0)
            x_prior = rng.standard_normal(n)
            x_post, P_post = correct(x_prior, P_prior, U, V)
            st = rs.stacked(sc, i, sc.L)
            H = st['H']
            y_t = np.concatenate([ys[j] for j in st['active']])
            K, _ = rs.gain_update(P_prior, H, st['R_u'])
            _close(P_post, rs.joseph(P_prior, K, H, st['R_u']))
            _close(x_post, x_prior + K @ (y_t - H @ x_prior),
                   scale=np.linalg.norm(x_prior) + np.linalg.norm(K @ y_t))


def test_sensor_filter_rounds_are_weight_powers():
    """After m rounds a SensorFilter holds sum_j [W^m]_ij U^(0)_j (and V), for m = 0..L."""
    rng = np.random.default_rng(203)
    sc = parse_scenario(rs.random_system(rng, n=3, N=6, L=4))
    filters = [SensorFilter(sc, i + 1) for i in range(sc.N)]
    ys = [rng.standard_normal(s.m) for s in sc.sensors]
    pairs = {f.sensor_id: f.begin_step(ys[f.sensor_id - 1]) for f in filters}
    zero = dict(pairs)
    for m in range(1, sc.L + 1):
        pairs = {f.sensor_id: f.mix_round({j: pairs[j] for j in f.weights}) for f in filters}
        Wm = np.linalg.matrix_power(np.array(sc.W), m)
        for i in range(sc.N):
            U = sum(Wm[i, j] * zero[j + 1][0] for j in range(sc.N))
            V = sum(Wm[i, j] * zero[j + 1][1] for j in range(sc.N))
            _close(pairs[i + 1][0], U, 1e-12)
            _close(pairs[i + 1][1], V, 1e-12)
    for f in filters:
        assert set(f.weights) == {f.sensor_id, *sc.in_neighbours(f.sensor_id)}


def _centralised_kf(sc, measurements):
    """Return (x (K, n), P (K, n, n)) of a centralised Kalman filter with Q^u and stacked R^u."""
    F = np.array(sc.F)
    H = np.vstack([s.H for s in sc.sensors])
    R = rs.block_diagonal([np.array(s.R_nominal) for s in sc.sensors])
    x, P = np.array(sc.x0), np.array(sc.P0)
    xs, Ps = [], []
    for ys in measurements:
        x, P = F @ x, F @ P @ F.T + sc.Q_nominal
        K, _ = rs.gain_update(P, H, R)
        x = x + K @ (np.concatenate(ys) - H @ x)
        P = rs.joseph(P, K, H, R)
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps)


@pytest.mark.parametrize('seed', [204, 205, 206, 207])
def test_complete_graph_equals_centralised_kalman_filter(seed):
    """On K_N with L >= 1 every sensor's CMDF estimate and covariance equal the centralised KF."""
    rng = np.random.default_rng(seed)
    N = int(rng.integers(3, 8))
    edges = [(i, j) for i in range(1, N + 1) for j in range(i + 1, N + 1)]
    sc = parse_scenario(rs.random_system(rng, N=N, edges=edges, L=int(rng.integers(1, 4)),
                                         F=rs.random_F(rng, int(rng.integers(2, 5)), 0.98)))
    assert np.allclose(sc.W, 1.0 / N, rtol=0, atol=1e-15)
    _, measurements = simulate(sc, 25, seed)
    x_c, P_c = _centralised_kf(sc, measurements)
    x_d, P_d = run_network(sc, measurements)
    for i in range(N):
        _close(P_d[:, i], P_c)
        _close(x_d[:, i], x_c)


def test_run_network_matches_index_recursion_and_cal_xf():
    """
    On random graphs run_network agrees with index_recursion and with eq. (cal xf).

    Its P is Sigma^f, and its estimate is x_{k|k} = Sf ((Sf_prior)^-1 F x_{k-1|k-1} +
    H~^T (R~^u)^-1 y~), iterated here with the stacked matrices (equivalently
    x_prior + K~^f (y~ - H~ x_prior)).
    """
    rng = np.random.default_rng(208)
    inv = np.linalg.inv
    for _ in range(12):
        sc = parse_scenario(rs.random_system(rng, L=int(rng.integers(0, 5))))
        steps = 12
        measurements = _random_measurements(rng, sc, steps)
        x_d, P_d = run_network(sc, measurements)
        rec = index_recursion(sc, steps)
        _close(P_d, rec.sigma_f)
        F = np.array(sc.F)
        for i in range(sc.N):
            st = rs.stacked(sc, i, sc.L)
            H, Ru = st['H'], st['R_u']
            x, P = np.array(sc.x0), np.array(sc.P0)
            for k in range(steps):
                x_prior, P_prior = F @ x, F @ P @ F.T + sc.Q_nominal
                K, P = rs.gain_update(P_prior, H, Ru)
                y_t = np.concatenate([measurements[k][j] for j in st['active']])
                x = P @ (inv(P_prior) @ x_prior + H.T @ inv(Ru) @ y_t)
                _close(x, x_prior + K @ (y_t - H @ x_prior), 1e-8)
                _close(x_d[k, i], x, 1e-8, scale=np.linalg.norm(x) + np.linalg.norm(x_prior))
                _close(P_d[k, i], P)


def test_explicit_non_symmetric_weights():
    """
    With explicit, non-symmetric doubly stochastic weights, sensor i weighs l_ij (row i).

    run_network must equal eq. (cal xf) with W^L (not its transpose) and index_recursion.
    """
    rng = np.random.default_rng(210)
    for _ in range(6):
        N = int(rng.integers(3, 7))
        while True:
            mix_w = rng.dirichlet(np.ones(3))
            W = mix_w[0] * np.eye(N)
            for w in mix_w[1:]:
                W = W + w * np.eye(N)[rng.permutation(N)]
            if not np.allclose(W, W.T) and np.all(
                    np.linalg.matrix_power(np.eye(N) + (W > 0), N) > 0):
                break
        edges = sorted({(min(i, j) + 1, max(i, j) + 1) for i in range(N) for j in range(N)
                        if i != j and W[i, j] > 0})
        data = rs.random_system(rng, N=N, edges=edges, L=int(rng.integers(1, 4)))
        data['topology']['weights'] = W.tolist()
        sc = parse_scenario(data)
        assert np.array_equal(sc.W, W)
        steps = 6
        measurements = _random_measurements(rng, sc, steps)
        x_d, P_d = run_network(sc, measurements)
        _close(P_d, index_recursion(sc, steps).sigma_f)
        F = np.array(sc.F)
        for i in range(N):
            st = rs.stacked(sc, i, sc.L)
            x, P = np.array(sc.x0), np.array(sc.P0)
            for k in range(steps):
                x_prior, P_prior = F @ x, F @ P @ F.T + sc.Q_nominal
                K, P = rs.gain_update(P_prior, st['H'], st['R_u'])
                y_t = np.concatenate([measurements[k][j] for j in st['active']])
                x = x_prior + K @ (y_t - st['H'] @ x_prior)
                _close(x_d[k, i], x, 1e-8, scale=np.linalg.norm(x) + np.linalg.norm(x_prior))
                _close(P_d[k, i], P)


def test_sensor_filter_guards():
    """Bad ids, negative L and finish() before begin_step() are rejected."""
    rng = np.random.default_rng(209)
    sc = parse_scenario(rs.random_system(rng, N=3))
    with pytest.raises(ValueError):
        SensorFilter(sc, 0)
    with pytest.raises(ValueError):
        SensorFilter(sc, 4)
    with pytest.raises(ValueError):
        SensorFilter(sc, 1, L=-1)
    f = SensorFilter(sc, 1)
    with pytest.raises(RuntimeError):
        f.finish(np.zeros((sc.n, sc.n)), np.zeros(sc.n))
    with pytest.raises(ValueError):
        run_network(sc, [[np.zeros(sc.sensors[0].m)]])
