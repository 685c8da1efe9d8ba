"""
cmdf-analyze design and core.design, against computations written here.

Steady states per L come from the paper's stacked forms (randsys.stacked) with scipy's DARE
and Lyapunov solvers, detectability from a PBH test written here, the centralised filter from
scipy's DARE on the stacked model, inflation factors from generalised eigenvalues, and the
scalar cases from the closed-form root of the scalar Riccati equation. No expected number is
copied from the code's output.
"""

import json

from cmdf_ros.core import design as dz
from cmdf_ros.core.errors import NotStabilisableError
from cmdf_ros.core.scenario import load_scenario, parse_scenario
from cmdf_ros.core.steady import steady_state
from cmdf_ros.tools import analyze
import numpy as np
import pytest
import randsys as rs
from scipy import linalg
from test_analyze import assert_one_line_error, CASE1, CV2D, nominal_only, SCENARIOS, write_yaml

EPS = 0.05


def _detectable(F, H):
    """PBH: every eigenvalue of F with |lambda| >= 1 is seen by H."""
    n = F.shape[0]
    for lam in np.linalg.eigvals(F):
        if abs(lam) >= 1.0 - 1e-12:
            M = np.vstack([lam * np.eye(n) - F, H.astype(complex)])
            if np.linalg.svd(M, compute_uv=False).min() <= 1e-9 * max(1.0, np.abs(F).max()):
                return False
    return True


def _sensor_steady(sc, i, L, standard=True):
    """
    Return (Sigma, Sigma^f, Sigma^t) posteriors of sensor i at L, or None (no steady state).

    standard=False leaves Sigma out (None), which needs a DARE of its own.
    """
    F = np.array(sc.F)
    st = rs.stacked(sc, i, L)
    H = st['H']
    if not _detectable(F, H):
        return None
    sfp = linalg.solve_discrete_are(F.T, H.T, sc.Q_nominal, st['R_u'])
    K, sf = rs.gain_update(sfp, H, st['R_u'])
    G = np.eye(sc.n) - K @ H
    if max(abs(np.linalg.eigvals(F @ G))) >= 1.0:
        return None
    s = None
    if standard:
        sp = linalg.solve_discrete_are(F.T, H.T, sc.Q, st['R_t'])
        s = rs.gain_update(sp, H, st['R_t'])[1]
    stp = linalg.solve_discrete_lyapunov(F @ G, F @ K @ st['R_bar'] @ K.T @ F.T + sc.Q)
    return s, sf, rs.joseph(stp, K, H, st['R_bar'])


def _steady(sc, L, standard=True):
    """Return the three posteriors of every sensor at L, or None when one has none."""
    out = [_sensor_steady(sc, i, L, standard) for i in range(sc.N)]
    return None if any(o is None for o in out) else out


def _centralised(sc):
    """Return the posterior of the centralised Kalman filter under the actual Q, R."""
    H = np.vstack([s.H for s in sc.sensors])
    R = linalg.block_diag(*[s.R for s in sc.sensors])
    prior = linalg.solve_discrete_are(np.array(sc.F).T, H.T, sc.Q, R)
    return rs.gain_update(prior, H, R)[1]


def _smallest_from(flags):
    """Return the first L from which every flag up to the end is true (None if the last is not)."""
    best = None
    for L in range(len(flags) - 1, -1, -1):
        if not flags[L]:
            break
        best = L
    return best


def _margin(data, q=1.0, r=1.0):
    """Return max_i lambda_max(Sigma^t_i, Sigma^f_i) with Q^u * q and every R^u * r."""
    data = json.loads(json.dumps(data))
    data['model']['Q_nominal'] = (q * np.array(data['model']['Q_nominal'])).tolist()
    for s in data['sensors']:
        s['R_nominal'] = (r * np.array(s['R_nominal'])).tolist()
    sc = parse_scenario(data)
    out = _steady(sc, sc.L, standard=False)
    return max(linalg.eigh(st, sf, eigvals_only=True).max() for _, sf, st in out)


def _design_json(capsys, tmp_path, data, *extra):
    path = write_yaml(tmp_path / 'design.yaml', data)
    rc = analyze.main(['design', path, '--json', *extra])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


SETTINGS = (('pos', 'pos', (0.8, 1.0), 12), ('neg', 'neg', (0.05, 0.3), None),
            ('mixed', 'mixed', (0.1, 1.0), None), ('zero', 'pos', (0.02, 0.05), None))
"""Deviation signs and sizes (and L) of the random systems: factors below 1, above, none."""


def _random_cases(seed):
    rng = np.random.default_rng(seed)
    for dq, dr, size, L in SETTINGS:
        while True:
            data = rs.random_system(rng, n=int(rng.integers(2, 4)), N=int(rng.integers(3, 6)),
                                    L=int(rng.integers(1, 4)) if L is None else L, dq=dq,
                                    dr=dr, dq_range=size, dr_range=size)
            sc = parse_scenario(data)
            try:                # only picks the systems; nothing below trusts it
                steady_state(sc)
            except NotStabilisableError:
                continue
            yield data, sc
            break


def test_design_json_agrees_with_independent_computations(capsys, tmp_path):
    """L_within exactly, inflation.joint to 1e-6, the factors alone, the sensitivity ranking."""
    L_max, checked, found = 5, 0, set()
    for data, sc in _random_cases(601):
        doc = _design_json(capsys, tmp_path, data, '--L-max', str(L_max))
        Pc = _centralised(sc)
        ref = np.trace(Pc)
        assert doc['centralised']['trace'] == pytest.approx(ref, rel=1e-9)
        assert doc['compared'] == 'posterior (k|k)' and doc['eps'] == EPS
        per_L = [_steady(sc, L) for L in range(L_max + 1)]
        ratios = []
        for L, out in enumerate(per_L):
            assert doc['by_L'][L]['exists'] == (out is not None)
            if out is not None:
                for s, sf, st in out:
                    # The centralised filter is the best linear estimator: Sigma^t >= P_c.
                    assert rs.leq(Pc, st, 1e-8)
                    ratios += [abs(np.trace(s) - ref) / ref, abs(np.trace(st) - ref) / ref]
        if any(abs(r - EPS) < 1e-7 for r in ratios):
            continue            # a trace on the threshold: not decidable to rounding
        checked += 1
        for i in range(sc.N):
            for k, name in ((0, 'sigma'), (2, 'sigma_t')):
                flags = [out is not None and abs(np.trace(out[i][k]) - ref) <= EPS * ref
                         for out in per_L]
                assert doc['L_within'][str(i + 1)][name] == _smallest_from(flags), (i, name)
        at_L = _steady(sc, sc.L, standard=False)
        joint = max(linalg.eigh(st, sf, eigvals_only=True).max() for _, sf, st in at_L)
        assert doc['inflation']['joint'] == pytest.approx(joint, rel=1e-6)
        for key, scale in (('Q_only', 'q'), ('R_only', 'r')):
            c = doc['inflation'][key]
            found.add('none' if c is None else 'below 1' if c < 1 else 'above 1')
            if c is None:
                assert all(_margin(data, **{scale: 2.0 ** e}) > 1.0 for e in (0, 10, 20, 30))
            else:
                assert _margin(data, **{scale: c}) <= 1.0 + 1e-6
                assert _margin(data, **{scale: c * (1.0 - 1e-5)}) > 1.0
        base = np.mean([np.trace(st) for _, _, st in at_L])
        assert doc['mean_trace_sigma_t'] == pytest.approx(base, rel=1e-9)
        deltas = [e['delta_trace_sigma_t'] for e in doc['sensitivity']]
        assert deltas == sorted(deltas)
        for e in doc['sensitivity']:
            fixed = json.loads(json.dumps(data))
            if e['what'] == 'Q^u':
                fixed['model']['Q_nominal'] = fixed['model']['Q']
            else:
                s = fixed['sensors'][e['sensor'] - 1]
                s['R_nominal'] = s['R']
            fsc = parse_scenario(fixed)
            value = np.mean([np.trace(st) for _, _, st in _steady(fsc, fsc.L, False)])
            assert e['delta_trace_sigma_t'] == pytest.approx(value - base, abs=1e-8 * base)
    assert checked >= 3 and found == {'none', 'below 1', 'above 1'}


@pytest.mark.parametrize('c', [0.3, 4.0])
def test_scaling_every_nominal_covariance(c):
    """Q^u and every R^u times c: Sigma^t is unchanged and Sigma^f is c times larger."""
    rng = np.random.default_rng(602)
    cases = [rs.random_system(rng) for _ in range(6)]
    cases.append(load_scenario(str(SCENARIOS / 'case5.yaml')).to_dict())
    checked = 0
    for data in cases:
        sc = parse_scenario(data)
        try:
            base = steady_state(sc)
        except NotStabilisableError:
            continue
        scaled = json.loads(json.dumps(data))
        scaled['model']['Q_nominal'] = (c * np.array(scaled['model']['Q_nominal'])).tolist()
        for s in scaled['sensors']:
            s['R_nominal'] = (c * np.array(s['R_nominal'])).tolist()
        big = steady_state(parse_scenario(scaled))
        for i in range(sc.N):
            assert rs.rel_err(big.sigma_t[i], base.sigma_t[i]) < 1e-9
            assert rs.rel_err(big.sigma_f[i], c * base.sigma_f[i]) < 1e-9
        checked += 1
    assert checked >= 4


def _scalar_prior(F2, Q, phi):
    """Return the positive root of phi X^2 + (1 - F^2 - Q phi) X - Q = 0 (scalar DARE)."""
    b = 1.0 - F2 - Q * phi
    return (-b + np.sqrt(b * b + 4.0 * phi * Q)) / (2.0 * phi)


def test_case1_sigma_is_centralised_and_sigma_t_levels_off(capsys):
    """
    Case 1: H_i = 1 and R_i = 10 for all, so Phi_i = N/10 at every L and Sigma = P_c.

    Sigma^t tends to the centralised filter built from Q^u, R^u under the actual noise: with
    phi^f = sum 1/R^u_j, phi^t = sum R_j/(R^u_j)^2 (scalar closed forms), never within 5% of
    P_c here.
    """
    assert analyze.main(['design', CASE1, '--json', '--L-max', '12']) == 0
    doc = json.loads(capsys.readouterr().out)
    sc = load_scenario(CASE1)
    F2, Q = float(sc.F[0, 0]) ** 2, float(sc.Q[0, 0])
    phi = sum(1.0 / float(s.R[0, 0]) for s in sc.sensors)
    prior = _scalar_prior(F2, Q, phi)
    pc = 1.0 / (1.0 / prior + phi)
    assert doc['centralised']['trace'] == pytest.approx(pc, rel=1e-10)
    assert all(v['sigma'] == 0 for v in doc['L_within'].values())
    phi_f = sum(1.0 / float(s.R_nominal[0, 0]) for s in sc.sensors)
    phi_t = sum(float(s.R[0, 0]) / float(s.R_nominal[0, 0]) ** 2 for s in sc.sensors)
    sfp = _scalar_prior(F2, float(sc.Q_nominal[0, 0]), phi_f)
    sf = 1.0 / (1.0 / sfp + phi_f)
    g = sf / sfp
    stp = (F2 * sf * sf * phi_t + Q) / (1.0 - F2 * g * g)
    limit = g * g * stp + sf * sf * phi_t
    assert doc['sigma_t_limit']['trace'] == pytest.approx(limit, rel=1e-10)
    assert limit > (1 + EPS) * pc
    assert all(v['sigma_t'] is None for v in doc['L_within'].values())
    assert analyze.main(['design', CASE1, '--L-max', '12']) == 0
    text = capsys.readouterr().out
    assert 'Tr P_c = ' in text and 'Sigma^t levels off' in text and 'no factor' in text


def test_no_steady_state_counts_as_not_within(capsys):
    """cv2d at L = 0 has no steady state: by_L says so and no L_within is 0."""
    assert analyze.main(['design', CV2D, '--json', '--L-max', '4']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['by_L'][0]['exists'] is False and 'not detectable' in doc['by_L'][0]['problem']
    assert doc['by_L'][0]['sensors'] == []
    for v in doc['L_within'].values():
        assert v['sigma'] is None or v['sigma'] >= 1


def test_design_refuses_without_the_actual_covariances(capsys, tmp_path):
    """Without Q and R_i: the one-line message of the other commands, exit 2."""
    path = nominal_only(tmp_path)
    rc = analyze.main(['design', path])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ''
    assert_one_line_error(err)
    assert err.strip() == (f'cmdf-analyze: error: {path}: design: needs the actual '
                           'covariances; model.Q and sensors[1..4].R are not given')


def test_smallest_factor_search():
    """Doubling and bisection find crossings up and down, and say when there is none."""
    up = dz.smallest_factor(lambda c: 3.0 / c)
    assert up['factor'] == pytest.approx(3.0, rel=1e-9) and up['holds_above']
    down = dz.smallest_factor(lambda c: 0.2 / c)
    assert down['factor'] == pytest.approx(0.2, rel=1e-9)
    assert dz.smallest_factor(lambda c: 2.0)['factor'] is None
    assert dz.smallest_factor(lambda c: np.inf)['factor'] is None
    # Fails again above the crossing: said so.
    assert not dz.smallest_factor(lambda c: 0.5 if 3.0 <= c <= 5.0 else 2.0)['holds_above']
