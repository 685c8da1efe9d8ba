"""
Truth-free consistency (core.consistency): windowed NIS and innovation autocorrelation.

The innovations come from core.consistency.simulate_innovations (the exact time-varying CMDF,
vectorised over runs), which is first checked against core.cmdf.run_network on the plant's
own draws. Then, against known truth: with actual = nominal the verdicts reject about 5% of
the windows; R_i = 4 R^u_i in one sensor and Q = 4 Q^u are detected within 200 steps in at
least 95% of runs; the predicted mean of the windowed NIS is the sample mean. The
closed-loop model the hypothesis rests on (core.lti, also used by core.identify): its
innovation covariances against a long run_network simulation with actual != nominal, and
the covariance of sample covariances against Bartlett's formula for white noise, by hand.
"""

from cmdf_ros.core import consistency as cs
from cmdf_ros.core import lti
from cmdf_ros.core.cmdf import run_network, SensorFilter
from cmdf_ros.core.scenario import parse_scenario
from cmdf_ros.core.simulate import simulate
import numpy as np
import pytest
import randsys as rs
from scipy import stats


def system(seed, n, N, L, radius=0.9):
    """Return a random scenario whose actual covariances are the nominal ones (H0)."""
    rng = np.random.default_rng(seed)
    data = rs.random_system(rng, n=n, N=N, L=L, F=rs.random_F(rng, n, radius))
    s = parse_scenario(data)
    return lti.with_covariances(s, s.Q_nominal, [sen.R_nominal for sen in s.sensors])


def faulty(s, Q_factor=1.0, R_factor=None):
    """Return s with actual Q = Q_factor Q^u and R_j = R_factor[j] R^u_j."""
    R_factor = R_factor or [1.0] * s.N
    return lti.with_covariances(s, Q_factor * s.Q_nominal,
                                [f * sen.R_nominal for f, sen in zip(R_factor, s.sensors)])


def feed(monitor, s, e, S, steps=None):
    """Feed one run's stacked innovations to a fresh window; return every verdict."""
    monitor.reset()
    out = []
    offs = np.concatenate([[0], np.cumsum([sen.m for sen in s.sensors])])
    for k in range(e.shape[0] if steps is None else steps):
        inn = {i + 1: e[k, offs[i]:offs[i + 1]] for i in range(s.N)}
        got = monitor.update(k + 1, inn, {i + 1: S[i][k] for i in range(s.N)})
        out.extend(got.values())
    return out


def test_predicted_innovation_covariances_match_a_long_simulation():
    """The model's Lambda_0..Lambda_4 against the sample covariances of 30000 steps."""
    rng = np.random.default_rng(5)
    s = parse_scenario(rs.random_system(rng, n=2, N=3, L=1, F=rs.random_F(rng, 2, 0.9)))
    _, ys = simulate(s, 30000, 5)
    x, _ = run_network(s, ys)
    e = lti.innovations(s, ys, x)[100:]
    loop = lti.closed_loop(s)
    omega = loop.omega(s.Q, [sen.R for sen in s.sensors])
    lags = 4
    index = lti.vector_index(loop.m, lags)
    want = lti.vectorise(loop.covariances(omega, lags), index)
    got = lti.vectorise(lti.sample_covariances(e, lags), index)
    S = lti.sample_vector_cov(loop, omega, lags, e.shape[0], index)
    z = (got - want) / np.sqrt(np.diag(S))
    assert np.abs(z).max() < 4.5, z
    d = got - want
    chi2 = float(d @ np.linalg.solve(S, d))
    assert stats.chi2.sf(chi2, d.size) > 1e-3, (chi2, d.size)
    # the model is not white: some lag-1 covariance is well away from 0
    assert np.abs(want[index[0] == 1]).max() > 10 * np.sqrt(np.diag(S)).max()


def test_sample_vector_cov_of_white_noise():
    """White e with covariance C: var(L0[a,b]) = (C_aa C_bb + C_ab^2) / T, lags C_aa C_bb / T."""
    C = np.array([[2.0, 0.5], [0.5, 1.0]])
    # A loop whose innovations are u itself: A = 0, C = 0, D = I.
    loop = lti.ClosedLoop(A=np.zeros((1, 1)), B=np.zeros((1, 2)), C=np.zeros((2, 1)),
                          D=np.eye(2), K=None, G=None, n=1, sizes=(1, 1), L=0)
    T = 100
    tau, a, b = lti.vector_index(2, 2)
    S = lti.sample_vector_cov(loop, C, 2, T, (tau, a, b))
    want = np.where(tau == 0, C[a, a] * C[b, b] + C[a, b] ** 2, C[a, a] * C[b, b]) / T
    assert np.allclose(np.diag(S), want)
    # cov(L0[0,0], L0[1,1]) = 2 C_01^2 / T; distinct lags are uncorrelated
    i00 = np.flatnonzero((tau == 0) & (a == 0) & (b == 0))[0]
    i11 = np.flatnonzero((tau == 0) & (a == 1) & (b == 1))[0]
    assert S[i00, i11] == pytest.approx(2 * C[0, 1] ** 2 / T)
    assert np.allclose(S[np.ix_(tau == 1, tau == 2)], 0.0)


def test_simulated_innovations_are_run_networks():
    """One run of simulate_innovations on the plant's draws: SensorFilter's nu and S."""
    s = faulty(system(1, 2, 4, 2), 2.0, [0.5, 3.0, 1.0, 1.0])
    _, ys = simulate(s, 150, 9)
    e, S = cs.simulate_innovations(s, 1, 150, np.random.default_rng(9))
    filters = [SensorFilter(s, i + 1) for i in range(s.N)]
    offs = np.concatenate([[0], np.cumsum([sen.m for sen in s.sensors])])
    for k, row in enumerate(ys):          # run_network's loop, reading innovation()
        pairs = {f.sensor_id: f.begin_step(row[f.sensor_id - 1]) for f in filters}
        for f in filters:
            nu, S_k = f.innovation()
            i = f.sensor_id - 1
            assert np.allclose(e[0, k, offs[i]:offs[i + 1]], nu, rtol=1e-9, atol=1e-9)
            assert np.allclose(S[i][k], S_k, rtol=1e-12)
        for _ in range(s.L):
            pairs = {f.sensor_id: f.mix_round({j: pairs[j] for j in f.weights})
                     for f in filters}
        for f in filters:
            f.finish(*pairs[f.sensor_id])
    x, _ = run_network(s, ys)
    assert np.abs(e[0] - lti.innovations(s, ys, x)).max() < 1e-9


def test_false_alarms_about_five_percent():
    """Actual = nominal: 4000 sensor-windows of 20 steps, 5 +/- 2 % rejected."""
    s = system(2, 2, 4, 2)
    monitor = cs.ConsistencyMonitor(s)
    e, S = cs.simulate_innovations(s, 20, monitor.burn_in + 1000, np.random.default_rng(2))
    verdicts = [v for r in range(20) for v in feed(monitor, s, e[r], S)]
    assert len(verdicts) >= 4000
    rate = np.mean([not v.consistent for v in verdicts])
    assert 0.03 <= rate <= 0.07, rate
    # the predicted mean of NIS_W is the sample mean (Sigma^t != Sigma^f: not m_i)
    for i in range(1, s.N + 1):
        nis = np.array([v.nis for v in verdicts if v.sensor == i])
        want = verdicts[i - 1].nis_expected
        assert abs(nis.mean() - want) < 4 * nis.std() / np.sqrt(nis.size)


def test_h0_mean_is_not_the_dimension():
    """CMDF at finite L: E[e^T S^-1 e] under H0 is not m_i (the Kalman chi-square is wrong)."""
    s = system(3, 3, 5, 1)
    monitor = cs.ConsistencyMonitor(s)
    means = [monitor.models[i + 1].mean[0] / sen.m for i, sen in enumerate(s.sensors)]
    assert max(abs(m - 1) for m in means) > 0.05


def _r_share(s, monitor, j):
    """Return tr(S^-1 R^u_j) / m_j: how much of sensor j's innovation is its own noise."""
    from cmdf_ros.core.steady import steady_state
    sen = s.sensors[j]
    S = sen.H @ steady_state(s).sigma_f_prior[j] @ sen.H.T + sen.R_nominal
    return float(np.trace(np.linalg.solve(S, sen.R_nominal)) / sen.m)


@pytest.mark.parametrize('seed,n,N,L', [(4, 2, 4, 2), (5, 3, 3, 1)])
def test_detection_within_200_steps(seed, n, N, L):
    """R_j = 4 R^u_j (every sensor j whose noise is >= 25% of its S) and Q = 4 Q^u."""
    s = system(seed, n, N, L)
    monitor = cs.ConsistencyMonitor(s)
    runs = 100
    cases = [(j, faulty(s, 1.0, [4.0 if i == j else 1.0 for i in range(N)]))
             for j in range(N) if _r_share(s, monitor, j) >= 0.25]
    cases.append((None, faulty(s, 4.0)))
    assert len(cases) >= 3
    for j, actual in cases:
        e, S = cs.simulate_innovations(actual, runs, 200, np.random.default_rng(seed))
        hits = 0
        for r in range(runs):
            verdicts = feed(monitor, s, e[r], S)
            if j is None:
                hits += all(any(not v.consistent for v in verdicts if v.sensor == i)
                            for i in range(1, N + 1))
            else:
                hits += any(not v.consistent and v.finding == 'larger'
                            for v in verdicts if v.sensor == j + 1)
        assert hits >= 0.95 * runs, (j, hits)


def test_verdict_says_which_way():
    """Too large innovations name R^u or Q^u too small; too small ones the opposite."""
    s = system(6, 2, 3, 1)
    monitor = cs.ConsistencyMonitor(s, window=50)
    for factor, finding, words in ((4.0, 'larger', 'R^u or Q^u too small'),
                                   (0.2, 'smaller', 'R^u or Q^u too large')):
        # every covariance scaled: the innovations scale by sqrt(factor), the gains do not
        e, S = cs.simulate_innovations(faulty(s, factor, [factor] * 3), 1, 400,
                                       np.random.default_rng(6))
        verdicts = feed(monitor, s, e[0], S)
        assert np.mean([v.finding == finding for v in verdicts]) >= 0.9
        assert np.median([v.ratio for v in verdicts]) == pytest.approx(factor, rel=0.3)
        v = next(v for v in verdicts if v.finding == finding)
        assert words in v.text and v.level == 1 and not v.consistent


def test_missing_measurement_restarts_the_windows():
    """A step without a sensor's innovation discards open windows; burn-in waited again."""
    s = system(7, 2, 3, 1)
    monitor = cs.ConsistencyMonitor(s, window=10, burn_in=5)
    e, S = cs.simulate_innovations(s, 1, 100, np.random.default_rng(7))
    offs = np.concatenate([[0], np.cumsum([sen.m for sen in s.sensors])])
    ends = []
    for k in range(100):
        inn = {i + 1: e[0, k, offs[i]:offs[i + 1]] for i in range(s.N)}
        if k + 1 == 30:
            inn[2] = None
        got = monitor.update(k + 1, inn, {i + 1: S[i][k] for i in range(s.N)})
        if got:
            assert sorted(got) == [1, 2, 3]
            ends.append(next(iter(got.values())).k_end)
    # windows 6-15, 16-25; step 30 missing: resume at 36, windows 36-45, ...
    assert ends[:3] == [15, 25, 45]
    with pytest.raises(ValueError):
        cs.ConsistencyMonitor(s, window=5, lags=(5,))
