"""
Monte Carlo: the empirical error covariance of CMDF is Sigma^t, not Sigma^f.

core.simulate.monte_carlo runs the plant under the actual Q, R_i and the filter with the
nominal Q^u, R^u_i. The empirical covariance of the errors must agree with Sigma^t (computed
here again from the stacked Joseph form, eq. actual sigma2) by a chi-square test written here
and elementwise within a few standard errors, and must be rejected as Sigma^f. The vectorised
filter inside monte_carlo is compared with run_network on the very noise it drew.
"""

import os

from cmdf_ros.core import simulate as sim
from cmdf_ros.core.cmdf import run_network
from cmdf_ros.core.scenario import load_scenario, parse_scenario
import numpy as np
import pytest
import randsys as rs
from scipy import stats

SCENARIOS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                         'config', 'scenarios')


def _reference_sigmas(sc, steps):
    """Return (Sigma^t, Sigma^f) (K, N, n, n) iterated with the stacked Joseph forms."""
    St = np.empty((steps, sc.N, sc.n, sc.n))
    Sf = np.empty_like(St)
    for i in range(sc.N):
        s = sf = st = np.array(sc.P0)
        for k in range(steps):
            ref = rs.reference_step(sc, i, sc.L, s, sf, st)
            s, sf, st = ref['sigma'], ref['sigma_f'], ref['sigma_t']
            St[k, i], Sf[k, i] = st, sf
    return St, Sf


def _p_values(errors, C):
    """Two-sided chi-square p-values (K, N): runs * NEES ~ chi2(runs * n) under cov C."""
    runs, n = errors.shape[0], errors.shape[-1]
    sol = np.linalg.solve(C[None], errors[..., None])[..., 0]
    t = np.einsum('rkia,rkia->ki', errors, sol)
    lower = stats.chi2.cdf(t, runs * n)
    return 2.0 * np.minimum(lower, stats.chi2.sf(t, runs * n))


def _z_scores(empirical, C, runs):
    """Return (empirical - C) / se, se^2 = (C_aa C_bb + C_ab^2) / runs (Gaussian moments)."""
    d = np.diagonal(C, axis1=-2, axis2=-1)
    se = np.sqrt((d[..., :, None] * d[..., None, :] + C ** 2) / runs)
    return (empirical - C) / se


def _check(sc, runs, steps, seed, settle):
    """Run monte_carlo and assert it matches Sigma^t and rejects Sigma^f from step `settle`."""
    res = sim.monte_carlo(sc, runs, steps, seed)
    St, Sf = _reference_sigmas(sc, steps)
    assert rs.rel_err(res.recursion.sigma_t, St) < 1e-9
    errors = res.errors
    empirical = np.einsum('rkia,rkib->kiab', errors, errors) / runs
    assert np.allclose(res.empirical, empirical, rtol=1e-12, atol=0)
    # agreement with Sigma^t
    p_t = _p_values(errors, St)
    assert np.allclose(res.p_values('sigma_t'), p_t, rtol=1e-6, atol=1e-12)
    assert p_t.min() > 1e-4, p_t.min()
    assert (p_t < 0.05).mean() <= 0.15
    z_t = _z_scores(empirical, St, runs)
    assert np.abs(z_t).max() < 5.0, np.abs(z_t).max()
    # rejection of Sigma^f once the mismatch has built up
    p_f = _p_values(errors, Sf)
    assert p_f[settle:].max() < 1e-6, p_f[settle:].max()
    assert np.abs(_z_scores(empirical, Sf, runs)).max() > 10.0
    return res


def test_cv2d_error_covariance_is_sigma_t():
    """cv2d (n = 4, six sensors, Q^u = Q / 2, R^u wrong on five sensors): 2000 runs x 30."""
    sc = load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml'))
    _check(sc, 2000, 30, 301, settle=5)


def test_random_scenario_error_covariance_is_sigma_t():
    """A random system (n = 3, N = 5, mixed deviations) where Sigma^t and Sigma^f differ."""
    rng = np.random.default_rng(302)
    sc = parse_scenario(rs.random_system(rng, n=3, N=5, L=2, dq='neg', dr='mixed',
                                         dq_range=(0.5, 0.8), dr_range=(0.5, 2.0),
                                         F=rs.random_F(rng, 3, 0.95)))
    St, Sf = _reference_sigmas(sc, 20)
    ratio = np.trace(np.linalg.solve(Sf[-1], St[-1]), axis1=1, axis2=2) / sc.n
    assert ratio.min() > 1.2 or ratio.max() < 0.8     # the indices clearly differ
    _check(sc, 2000, 20, 303, settle=3)


def test_vectorised_filter_equals_run_network(monkeypatch):
    """
    monte_carlo's vectorised filter equals run_network on the noise it drew.

    The draws are not arranged like simulate()'s (they are vectorised over runs), so the noise
    samples are recorded at core.simulate._gaussian, in the documented order (x_0; then per
    step w, v_1..v_N), the truth and measurements are rebuilt from them, and run_network's
    errors are compared with monte_carlo's for every run.
    """
    sc = load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml'))
    draws = []
    original = sim._gaussian

    def recording(rng, cov_chol, size=None):
        """Draw as core does, and keep a copy of the sample."""
        out = original(rng, cov_chol, size)
        draws.append(np.array(out))
        return out

    monkeypatch.setattr(sim, '_gaussian', recording)
    runs, steps = 4, 12
    res = sim.monte_carlo(sc, runs, steps, 304)
    assert len(draws) == 1 + steps * (1 + sc.N)
    assert draws[0].shape == (runs, sc.n)
    x = sc.x0 + draws[0]
    pos = 1
    truth, ys = [], []
    for _ in range(steps):
        assert draws[pos].shape == (runs, sc.n)
        x = x @ sc.F.T + draws[pos]
        step_y = []
        for j, s in enumerate(sc.sensors):
            v = draws[pos + 1 + j]
            assert v.shape == (runs, s.m)
            step_y.append(x @ s.H.T + v)
        pos += 1 + sc.N
        truth.append(x)
        ys.append(step_y)
    for r in range(runs):
        measurements = [[y[r] for y in step_y] for step_y in ys]
        x_hat, _ = run_network(sc, measurements)
        expected = np.array([t[r] for t in truth])[:, None, :] - x_hat
        scale = np.abs(expected).max()
        assert np.abs(res.errors[r] - expected).max() <= 1e-9 * scale


def test_plant_uses_actual_covariances():
    """simulate(): w = x_k - F x_{k-1} has covariance Q (not Q^u), v_i = y_i - H_i x_k has R_i."""
    sc = load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml'))
    steps = 4000
    truth, measurements = sim.simulate(sc, steps, 305)
    w = truth[1:] - truth[:-1] @ sc.F.T
    z = _z_scores(w.T @ w / steps, np.array(sc.Q), steps)
    assert np.abs(z).max() < 5.0
    assert np.abs(_z_scores(w.T @ w / steps, np.array(sc.Q_nominal), steps)).max() > 10.0
    for j, s in enumerate(sc.sensors):
        v = np.array([measurements[k][j] for k in range(steps)]) - truth[1:] @ s.H.T
        zj = _z_scores(v.T @ v / steps, np.array(s.R), steps)
        assert np.abs(zj).max() < 5.0
    again, _ = sim.simulate(sc, 3, 305)
    assert np.array_equal(again, truth[:4])


def test_monte_carlo_rejects_bad_sizes():
    """monte_carlo needs at least two runs and one step."""
    sc = load_scenario(os.path.join(SCENARIOS, 'example1.yaml'))
    with pytest.raises(ValueError):
        sim.monte_carlo(sc, 1, 5, 0)
    with pytest.raises(ValueError):
        sim.monte_carlo(sc, 10, 0, 0)


def _recorded_run(monkeypatch, sc, runs, steps, seed):
    """Run monte_carlo recording its draws; return (result, truth (K, runs, n), measurements)."""
    draws = []
    original = sim._gaussian

    def recording(rng, cov_chol, size=None):
        """Draw as core does, and keep a copy of the sample."""
        out = original(rng, cov_chol, size)
        draws.append(np.array(out))
        return out

    monkeypatch.setattr(sim, '_gaussian', recording)
    res = sim.monte_carlo(sc, runs, steps, seed)
    monkeypatch.setattr(sim, '_gaussian', original)
    x = sc.x0 + draws[0]
    pos, truth, ys = 1, [], []
    for _ in range(steps):
        x = x @ sc.F.T + draws[pos]
        ys.append([x @ s.H.T + draws[pos + 1 + j] for j, s in enumerate(sc.sensors)])
        truth.append(x)
        pos += 1 + sc.N
    return res, np.array(truth), ys


def test_error_recursion_is_truth_minus_estimate_while_rounding_is_harmless(monkeypatch):
    """
    case5 (F = 2): for 15 steps truth minus run_network's estimate is the simulated error.

    Over 60 steps the truth (about 2^60 times the noise) has lost every digit of the error:
    truth minus estimate is then off by the size of the error itself.
    """
    sc = load_scenario(os.path.join(SCENARIOS, 'case5.yaml'))
    res, truth, ys = _recorded_run(monkeypatch, sc, 4, 15, 306)
    for r in range(4):
        x_hat, _ = run_network(sc, [[y[r] for y in step] for step in ys])
        expected = truth[:, r][:, None, :] - x_hat
        assert np.abs(res.errors[r] - expected).max() <= 1e-8 * np.abs(expected).max()
    res, truth, ys = _recorded_run(monkeypatch, sc, 2, 60, 307)
    x_hat, _ = run_network(sc, [[y[0] for y in step] for step in ys])
    naive = truth[:, 0][:, None, :] - x_hat
    error = res.errors[0, -1]
    assert np.abs(naive[-1] - error).max() > 0.1 * np.abs(error).max()
    assert res.problems == []


def test_case5_over_300_steps_agrees_with_sigma_t():
    """case5 (F = 2), 2000 runs x 300 steps: the empirical covariance is Sigma^t throughout."""
    sc = load_scenario(os.path.join(SCENARIOS, 'case5.yaml'))
    runs, steps = 2000, 300
    res = sim.monte_carlo(sc, runs, steps, 308)
    assert res.problems == []
    St, Sf = _reference_sigmas(sc, steps)
    assert rs.rel_err(res.recursion.sigma_t, St) < 1e-9
    empirical = np.einsum('rkia,rkib->kiab', res.errors, res.errors) / runs
    p_t = _p_values(res.errors, St)
    assert p_t[-1].min() > 0.01, p_t[-1]
    assert p_t.min() > 1e-5 and (p_t < 0.01).mean() < 0.03
    assert np.abs(_z_scores(empirical, St, runs)).max() < 5.0
    # The 95% interval of the last step's variance (chi-square, runs dof) contains Sigma^t.
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], runs) / runs
    assert np.all((empirical[-1, :, 0, 0] / St[-1, :, 0, 0] > lo)
                  & (empirical[-1, :, 0, 0] / St[-1, :, 0, 0] < hi))
    assert _p_values(res.errors, Sf)[-1].max() < 1e-3


def test_range_check_says_when_the_filter_diverges():
    """Sensors that see nothing of F = 1.5: the errors leave the float64 range; it says so."""
    sc = parse_scenario({
        'name': 'blind', 'model': {'F': [[1.5]], 'Q': 1.0, 'Q_nominal': 1.0},
        'initial': {'x0': [0.0], 'P0': 1.0},
        'sensors': [{'H': [[0.0]], 'R': 1.0, 'R_nominal': 1.0}] * 2,
        'topology': {'edges': [[1, 2]], 'weights': 'metropolis'}, 'consensus_rounds': 1})
    with np.errstate(over='ignore', invalid='ignore'):    # Sigma^t overflows too, near k = 875
        res = sim.monte_carlo(sc, 3, 900, 309)
    assert res.problems and all('from step k=' in p for p in res.problems)
    first = int(res.problems[0].split('k=')[1].split(' ')[0])
    # |e_k| grows like 1.5^k: the limit 1e150 is passed near k = log(1e150) / log(1.5) = 852.
    assert 780 <= first <= 880
    assert sim.monte_carlo(sc, 3, 100, 309).problems == []
