"""
Identifying the actual covariances from innovations (core.lti, core.identify, the CLI).

Against known truth only: seeded random systems simulated under known actual Q, R_i
(core.simulate.simulate, core.cmdf.run_network) with nominal covariances off by factors 0.3
to 4; the identified Q, R_i and the steady Sigma^t they imply are compared with the actual
ones and with core.steady under the actual covariances. The closed-loop model is checked
against run_network step by step (its innovation covariances against a long run, and the
covariance of sample covariances, in test_consistency).
"""

import json

from cmdf_ros.core import identify as idf
from cmdf_ros.core import lti
from cmdf_ros.core.cmdf import run_network
from cmdf_ros.core.scenario import load_scenario, parse_scenario
from cmdf_ros.core.simulate import simulate
from cmdf_ros.core.steady import steady_state
from cmdf_ros.tools import analyze
import numpy as np
import pytest
import randsys as rs
import yaml

STEPS = 5000


def _off(rng, C, low=0.3, high=4.0):
    """Return C^(1/2) V diag(f) V^T C^(1/2) with factors f log-uniform in [low, high]."""
    f = np.exp(rng.uniform(np.log(low), np.log(high), C.shape[0]))
    V = rs.random_orthogonal(rng, C.shape[0])
    S = rs.sqrtm_spd(C)
    return rs.sym(S @ V @ np.diag(f) @ V.T @ S)


def system(seed, n, N, L, radius=0.9, edges=None):
    """Return a random scenario whose nominal covariances are off by factors 0.3 to 4."""
    rng = np.random.default_rng(seed)
    data = rs.random_system(rng, n=n, N=N, L=L, F=rs.random_F(rng, n, radius), edges=edges)
    data['model']['Q_nominal'] = _off(rng, np.array(data['model']['Q'])).tolist()
    for sen in data['sensors']:
        sen['R_nominal'] = _off(rng, np.array(sen['R'])).tolist()
    return data


def rel(A, B):
    """Return the relative Frobenius error of A against B."""
    return float(np.linalg.norm(np.asarray(A) - B) / np.linalg.norm(B))


def traces(M):
    """Return the traces of a stack of matrices."""
    return np.trace(M, axis1=-2, axis2=-1)


@pytest.fixture(scope='module')
def runs():
    """Three seeded systems (n, N, topology, L vary) and 5000 steps of each."""
    out = []
    for seed, n, N, L, edges in [(1, 2, 4, 2, None), (2, 3, 3, 1, [[1, 2], [2, 3]]),
                                 (3, 2, 5, 0, [[1, 2], [1, 3], [1, 4], [1, 5]])]:
        s = parse_scenario(system(seed, n, N, L, edges=edges))
        _, ys = simulate(s, STEPS, seed)
        x, _ = run_network(s, ys)
        out.append((s, ys, x))
    return out


# The closed-loop model -----------------------------------------------------------------------

def test_steady_recursion_reproduces_run_network(runs):
    """After the gains settle, x_{i,k} = G_i F x_{i,k-1} + sum_j K_ij y_j is run_network's x."""
    for s, ys, x in runs:
        loop = lti.closed_loop(s)
        xs = x[199].copy()
        for k in range(200, 400):
            y = np.concatenate(ys[k])
            xs = np.einsum('iab,ib->ia', loop.G, xs @ s.F.T) + np.einsum('iam,m->ia', loop.K, y)
        assert np.abs(xs - x[399]).max() <= 1e-9 * np.abs(x[399]).max()
        # and G_i = I - sum_j K_ij H_j (the correction's two forms)
        H = np.vstack([sen.H for sen in s.sensors])
        assert np.allclose(loop.G, np.eye(s.n) - loop.K @ H, atol=1e-12)


def test_error_system_and_stationary_blocks():
    """z_k = A z_{k-1} + B u_k on the plant's noise; P's diagonal blocks are steady Sigma^t."""
    s = parse_scenario(system(4, 3, 4, 2))
    truth, ys = simulate(s, 300, 4)
    x, _ = run_network(s, ys)
    loop = lti.closed_loop(s)
    z = (truth[101][None] - x[100]).ravel()
    for k in range(101, 300):
        w = truth[k + 1] - s.F @ truth[k]
        v = np.concatenate([ys[k][i] - sen.H @ truth[k + 1] for i, sen in enumerate(s.sensors)])
        z = loop.A @ z + loop.B @ np.concatenate([w, v])
    assert np.abs(z - (truth[300][None] - x[299]).ravel()).max() < 1e-9
    omega = loop.omega(s.Q, [sen.R for sen in s.sensors])
    assert np.allclose(loop.posteriors(omega), steady_state(s).sigma_t, rtol=1e-9, atol=1e-12)


def test_parametrisation_round_trip():
    """Parametrisation.theta and .matrices invert each other; 'scaled' keeps the shape."""
    s = parse_scenario(system(6, 3, 3, 1))
    R = [sen.R for sen in s.sensors]
    full = idf.Parametrisation.of(s)
    Q2, R2 = full.matrices(full.theta(s.Q, R))
    assert np.allclose(Q2, s.Q) and all(np.allclose(a, b) for a, b in zip(R2, R))
    assert full.size == 6 + sum(sen.m * (sen.m + 1) // 2 for sen in s.sensors)
    diag = idf.Parametrisation.of(s, 'diagonal', 'diagonal')
    Qd, _ = diag.matrices(diag.theta(s.Q, R))
    assert np.allclose(Qd, np.diag(np.diag(s.Q)))
    scaled = idf.Parametrisation.of(s, 'scaled', 'scaled')
    Qs, Rs = scaled.matrices(scaled.theta(3 * s.Q_nominal, [2 * sen.R_nominal
                                                            for sen in s.sensors]))
    assert np.allclose(Qs, 3 * s.Q_nominal) and np.allclose(Rs[0], 2 * s.sensors[0].R_nominal)
    assert scaled.names[0] == 'Q (scale of Q^u)'


# Identification (a) -------------------------------------------------------------------------

@pytest.mark.parametrize('which', [0, 1, 2])
def test_identifies_random_systems(runs, which):
    """Q-hat, every R-hat within 20% and Tr Sigma^t within 8% of the truth, every sensor."""
    s, ys, x = runs[which]
    out = idf.identify(s, ys, x)
    assert rel(out.Q, s.Q) <= 0.2
    for r, sen in zip(out.R, s.sensors):
        assert rel(r, sen.R) <= 0.2
    truth = traces(steady_state(s).sigma_t)
    assert np.all(np.abs(traces(out.sigma_t) / truth - 1) <= 0.08), (traces(out.sigma_t), truth)
    # the intervals are intervals around the estimate, and the filter's own belief is kept
    assert np.all(out.theta_ci95[:, 0] < out.theta) and np.all(out.theta < out.theta_ci95[:, 1])
    lo, hi = out.sigma_t_trace_ci95.T
    assert np.all(lo < traces(out.sigma_t)) and np.all(traces(out.sigma_t) < hi)
    assert np.allclose(out.sigma_f, steady_state(s).sigma_f)
    assert out.weighting == 'optimal' and out.fit_p > 1e-4


def test_unweighted_is_offered(runs):
    """Plain least squares too: same criteria on one system."""
    s, ys, x = runs[0]
    out = idf.identify(s, ys, x, weighting='unweighted')
    assert out.weighting == 'unweighted'
    assert rel(out.Q, s.Q) <= 0.2
    assert all(rel(r, sen.R) <= 0.2 for r, sen in zip(out.R, s.sensors))
    truth = traces(steady_state(s).sigma_t)
    assert np.all(np.abs(traces(out.sigma_t) / truth - 1) <= 0.08)


def test_psd_constraint_on_a_singular_Q():
    """A rank-one actual Q: Q-hat and every R-hat stay positive semidefinite."""
    data = system(7, 2, 3, 1)
    s = parse_scenario(data)
    u = np.array([1.0, 0.5])
    s = idf.with_covariances(s, np.outer(u, u), [sen.R for sen in s.sensors])
    _, ys = simulate(s, 3000, 7)
    x, _ = run_network(s, ys)
    out = idf.identify(s, ys, x)
    for M in (out.Q,) + out.R:
        assert np.linalg.eigvalsh(M).min() >= -1e-9 * np.abs(M).max()
    assert rel(out.Q, s.Q) <= 0.25
    assert np.all(np.linalg.eigvalsh(out.recommended_Q) > 0)


def test_missing_measurement_is_refused(runs):
    """Complete data only: a None names the sensor and the step."""
    s, ys, x = runs[0]
    ys = [list(row) for row in ys[:1000]]
    ys[700][2] = None
    with pytest.raises(ValueError, match='sensor 3 has no measurement at step 701'):
        idf.identify(s, ys, x[:1000])


# Unidentifiable (d) -------------------------------------------------------------------------

HALF = {'name': 'half', 'model': {'F': [[0.0, 0.0], [0.0, 0.9]], 'Q': [[1.0, 0.3], [0.3, 1.0]],
                                  'Q_nominal': [[2.0, 0.5], [0.5, 1.0]]},
        'initial': {'x0': [0.0, 0.0], 'P0': 1.0},
        'sensors': [{'H': [[1.0, 0.0]], 'R': 1.0, 'R_nominal': 1.0},
                    {'H': [[0.0, 1.0]], 'R': 1.0, 'R_nominal': 2.0}],
        'topology': {'edges': [[1, 2]], 'weights': 'metropolis'}, 'consensus_rounds': 1}
"""x_1 is white (F's first column is 0) and only sensor 1 sees it: y_1 = w_1 + v_1."""


def test_unidentifiable_is_refused_with_the_entries_named():
    """Q[1,1] and R_1 enter only as their sum: refused, and the structure that does named."""
    s = parse_scenario(HALF)
    _, ys = simulate(s, 1000, 1)
    x, _ = run_network(s, ys)
    with pytest.raises(idf.Unidentifiable) as info:
        idf.identify(s, ys, x)
    err = info.value
    assert set(err.names) == {'Q[1,1]', 'R_1[1,1]'}
    assert str(err).startswith('Q[1,1] and R_1[1,1] cannot be told apart from the innovations')
    assert '--Q-structure scalar' in str(err) and err.sensors
    # what it suggests does identify them
    out = idf.identify(s, ys, x, Q_structure='scalar')
    assert out.Q_structure == 'scalar'


def test_nothing_helps_a_white_scalar_system():
    """With x = w (F = 0) and one sensor no structure separates Q from R_1."""
    data = dict(HALF, model={'F': [[0.0]], 'Q': 1.0, 'Q_nominal': 2.0},
                initial={'x0': [0.0], 'P0': 1.0},
                sensors=[{'H': [[1.0]], 'R': 1.0, 'R_nominal': 1.0}],
                topology={'edges': [], 'weights': 'metropolis'})
    s = parse_scenario(data)
    loop = lti.closed_loop(s)
    with pytest.raises(idf.Unidentifiable, match='no structure of Q and R_i'):
        idf.check_identifiable(loop, idf.Parametrisation.of(s, 'scalar'), 10)


def test_constant_velocity_needs_a_structure():
    """cv2d: a full Q is not identifiable from position measurements; 'scaled' is."""
    s = load_scenario('config/scenarios/cv2d.yaml')
    loop = lti.closed_loop(s)
    with pytest.raises(idf.Unidentifiable) as info:
        idf.check_identifiable(loop, idf.Parametrisation.of(s), 10)
    assert 'Q[1,2]' in info.value.names and 'scaled' in info.value.suggestion
    assert not any(name.startswith('R_') for name in info.value.names)
    idf.check_identifiable(loop, idf.Parametrisation.of(s, 'scaled'), 10)


# The command line -----------------------------------------------------------------------------

def write_record(path, s, ys, x, plant_mode=False, run=None):
    """Write a record in the monitor's format (no truth): estimates x, y or measurements."""
    with open(path, 'w', encoding='utf-8') as f:
        for k, (row_y, row_x) in enumerate(zip(ys, x)):
            est = {str(i + 1): {'x': row_x[i].tolist(), 'sigma_f': np.eye(s.n).tolist(),
                                'y': None if plant_mode else row_y[i].tolist()}
                   for i in range(s.N)}
            line = {'k': k + 1, 'stamp': float(k), 'truth': None, 'estimates': est}
            if plant_mode:
                line['measurements'] = {str(i + 1): y.tolist() for i, y in enumerate(row_y)}
            if k == 0:
                line['run'] = run or {'scenario': 'sys.yaml', 'name': s.name, 'N': s.N,
                                      'n': s.n, 'L': s.L, 'steps': len(ys)}
            f.write(json.dumps(line) + '\n')


@pytest.fixture(scope='module')
def cli_case(tmp_path_factory):
    """Write a scenario file and a 3000-step record of it."""
    root = tmp_path_factory.mktemp('identify')
    data = system(8, 2, 3, 1)
    scen = root / 'sys.yaml'
    scen.write_text(yaml.safe_dump(data))
    s = parse_scenario(data)
    _, ys = simulate(s, 3000, 8)
    x, _ = run_network(s, ys)
    rec = root / 'run.jsonl'
    write_record(rec, s, ys, x)
    return root, str(scen), str(rec), s, ys, x


def run_cli(capsys, *args):
    """Return (exit status, stdout, stderr) of cmdf-analyze in-process."""
    rc = analyze.main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_json(capsys, cli_case):
    """The JSON document: identified covariances near the truth, Sigma^t, Sigma^f, intervals."""
    _, scen, rec, s, _, _ = cli_case
    rc, out, err = run_cli(capsys, 'identify', scen, rec, '--json')
    assert rc == 0, err
    res = json.loads(out)
    for key in ('scenario', 'steps_used', 'lags', 'identifiable', 'Q', 'R', 'Q_ci95', 'R_ci95',
                'sigma_t', 'sigma_f'):
        assert key in res
    assert res['identifiable'] is True and res['lags'] == 10
    assert sorted(res['R']) == ['1', '2', '3']
    assert rel(res['Q'], s.Q) <= 0.25
    truth = steady_state(s)
    for i in range(s.N):
        got = np.trace(np.array(res['sigma_t'][str(i + 1)]))
        assert abs(got / np.trace(truth.sigma_t[i]) - 1) <= 0.1
        assert np.allclose(res['sigma_f'][str(i + 1)], truth.sigma_f[i])
        lo, hi = np.array(res['Q_ci95']['lower']), np.array(res['Q_ci95']['upper'])
        assert np.all(lo <= np.array(res['Q']) + 1e-12) and np.all(np.array(res['Q']) <= hi)
    assert res['steps_used'] + res['burn_in'] == 3000
    # the CLI's choices (kept free of numpy) are the core's
    from cmdf_ros.tools.analyze import identify as tool
    assert (tool.Q_STRUCTURES, tool.R_STRUCTURES, tool.WEIGHTINGS) == (
        idf.Q_STRUCTURES, idf.R_STRUCTURES, idf.WEIGHTINGS)


def test_cli_text_and_plant_mode(capsys, cli_case):
    """The table names every sensor's belief and actual error; plant-mode records work."""
    root, scen, _, s, ys, x = cli_case
    rec = root / 'plant.jsonl'
    write_record(rec, s, ys, x, plant_mode=True)
    rc, out, err = run_cli(capsys, 'identify', scen, str(rec), '--lags', '6', '--R-structure',
                           'diagonal', '--weighting', 'unweighted')
    assert rc == 0, err
    assert 'sensor 2: believes Tr Sigma^f = ' in out and 'its error is about Tr Sigma^t = ' in out
    assert 'Q-hat' in out and 'R-hat_3' in out and 'recommendation' in out
    assert 'warning' not in out
    # a model that is not the run's (F 20% smaller): the residual test says so
    data = system(8, 2, 3, 1)
    data['model']['F'] = (0.8 * np.array(data['model']['F'])).tolist()
    wrong = root / 'wrong_F.yaml'
    wrong.write_text(yaml.safe_dump(data))
    rc, out, err = run_cli(capsys, 'identify', str(wrong), str(rec))
    assert rc == 0 and 'warning: the model does not fit the innovations' in out


def _one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('cmdf-analyze: error: '), err
    return lines[0]


def test_cli_errors(capsys, cli_case):
    """Unreadable, not JSON, another scenario, another L, too few steps: one line, exit 2."""
    root, scen, rec, s, ys, x = cli_case
    rc, out, err = run_cli(capsys, 'identify', scen, str(root / 'nope.jsonl'))
    assert rc == 2 and out == '' and 'cannot read the record' in _one_line(err)
    bad = root / 'bad.jsonl'
    bad.write_text('{"k": 1}\nnot json\n')
    rc, _, err = run_cli(capsys, 'identify', scen, str(bad))
    assert rc == 2 and 'not a JSON Lines record' in _one_line(err)
    other = root / 'other.jsonl'
    write_record(other, s, ys[:600], x[:600], run={'name': 'x', 'N': 5, 'n': 1, 'L': 5})
    rc, _, err = run_cli(capsys, 'identify', scen, str(other))
    assert rc == 2 and 'a record of another scenario' in _one_line(err) and 'N=5' in err
    rc, _, err = run_cli(capsys, 'identify', scen, rec, '--L', '3')
    assert rc == 2 and 'L=1' in _one_line(err) and 'L=3' in err
    short = root / 'short.jsonl'
    write_record(short, s, ys[:300], x[:300])
    rc, _, err = run_cli(capsys, 'identify', scen, str(short))
    assert rc == 2 and 'too few steps' in _one_line(err)
    gap = root / 'gap.jsonl'
    write_record(gap, s, ys[:800], x[:800])
    lines = gap.read_text().splitlines()
    row = json.loads(lines[400])
    del row['estimates']['2']
    gap.write_text('\n'.join(lines[:400] + [json.dumps(row)] + lines[401:]) + '\n')
    rc, _, err = run_cli(capsys, 'identify', scen, str(gap))
    assert rc == 2 and 'sensor 2 has no estimate at step 401' in _one_line(err)


def test_cli_unidentifiable(capsys, tmp_path):
    """An unidentifiable case: exit 3, the entries and the structure named."""
    scen = tmp_path / 'half.yaml'
    scen.write_text(yaml.safe_dump(HALF))
    s = parse_scenario(HALF)
    _, ys = simulate(s, 700, 2)
    x, _ = run_network(s, ys)
    rec = tmp_path / 'half.jsonl'
    write_record(rec, s, ys, x)
    rc, out, err = run_cli(capsys, 'identify', str(scen), str(rec), '--json')
    line = _one_line(err)
    assert rc == 3 and out == ''
    assert 'Q[1,1] and R_1[1,1] cannot be told apart' in line and '--Q-structure scalar' in line
    rc, out, err = run_cli(capsys, 'identify', str(scen), str(rec), '--Q-structure', 'scalar')
    assert rc == 0, err


def test_cli_without_actual_covariances(capsys, cli_case):
    """A deployment's scenario has no actual Q, R_i: identify needs none of them."""
    root, _, rec, s, _, _ = cli_case
    data = system(8, 2, 3, 1)
    del data['model']['Q']
    for sen in data['sensors']:
        del sen['R']
    scen = root / 'deployed.yaml'
    scen.write_text(yaml.safe_dump(data))
    rc, out, err = run_cli(capsys, 'identify', str(scen), rec, '--json')
    assert rc == 0, err
    res = json.loads(out)
    assert rel(res['Q'], s.Q) <= 0.25 and res['sigma'] is not None
    truth = steady_state(s)
    for i in range(s.N):
        got = np.trace(np.array(res['sigma_t'][str(i + 1)]))
        assert abs(got / np.trace(truth.sigma_t[i]) - 1) <= 0.1
