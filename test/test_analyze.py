"""Tests for cmdf-analyze (cmdf_ros.tools.analyze): every subcommand, its JSON and its errors."""

import io
import json
import os
import pathlib
import struct
import subprocess
import sys

from cmdf_ros.tools import analyze
from cmdf_ros.tools import tables
import numpy as np
import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / 'config' / 'scenarios'
EXAMPLE1 = str(SCENARIOS / 'example1.yaml')
CASE1 = str(SCENARIOS / 'case1.yaml')
CV2D = str(SCENARIOS / 'cv2d.yaml')
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'

# Metropolis weights of the path 1-2-3 by hand: |N_1| = |N_3| = 2 and |N_2| = 3 (degree + 1),
# so l_12 = l_23 = 1 / max(2, 3) = 1/3 and the diagonal completes each row to 1.
W_EXAMPLE1 = np.array([[2 / 3, 1 / 3, 0.0], [1 / 3, 1 / 3, 1 / 3], [0.0, 1 / 3, 2 / 3]])
# The values Example 1 of the paper prints for L = 2, one step from 4.
PAPER_SIGMA_T = (0.1406, 0.0821, 0.0873)
PAPER_SIGMA = (0.1613, 0.0820, 0.0549)


def run_cli(*args):
    """Run cmdf-analyze as a subprocess on the source tree; return the CompletedProcess."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, '-m', 'cmdf_ros.tools.analyze', *args],
                          capture_output=True, text=True, env=env, timeout=120, check=False)


def run_json(capsys, *args):
    """Run main() in-process with --json; return the parsed document (asserting exit 0)."""
    rc = analyze.main([*args, '--json'])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


def run_error(capsys, *args):
    """Run main() in-process expecting failure; return (exit status, stdout, stderr)."""
    rc = analyze.main(list(args))
    out, err = capsys.readouterr()
    assert rc != 0
    return rc, out, err


def assert_one_line_error(err):
    """Assert that stderr is one cmdf-analyze error line and no traceback."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith('cmdf-analyze: error: '), err
    assert 'Traceback' not in err


def write_yaml(path, data):
    """Write data as YAML to path; return the path as a string."""
    path.write_text(yaml.safe_dump(data))
    return str(path)


def scalar_scenario(**changes):
    """Return Example 1 as a dict, with top-level keys replaced by `changes`."""
    data = yaml.safe_load(pathlib.Path(EXAMPLE1).read_text())
    data.update(changes)
    return data


def undetectable_scenario():
    """Return a scenario whose unstable mode (1.2) no sensor sees: Assumption 4 fails."""
    sensor = {'H': [[0.0, 1.0]], 'R': 1.0, 'R_nominal': 1.0}
    return {'name': 'blind', 'model': {'F': [[1.2, 0.0], [0.0, 0.5]], 'Q': 1.0, 'Q_nominal': 1.0},
            'initial': {'x0': [0.0, 0.0], 'P0': 1.0}, 'sensors': [sensor, dict(sensor)],
            'topology': {'edges': [[1, 2]], 'weights': 'metropolis'}, 'consensus_rounds': 1}


def png_size(path):
    """Check the PNG signature and return (width, height, bytes)."""
    data = pathlib.Path(path).read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b'IHDR'
    width, height = struct.unpack('>II', data[16:24])
    return width, height, len(data)


# Subprocess: the real entry point ------------------------------------------------------------

def test_import_is_light():
    """Importing the CLI loads neither numpy nor matplotlib nor rclpy."""
    code = ('import sys, cmdf_ros.tools.analyze; '
            "print(sorted(m for m in ('numpy', 'matplotlib', 'rclpy') if m in sys.modules))")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                         timeout=60, check=True).stdout
    assert out.strip() == '[]'


def test_subprocess_check_example1():
    """The console entry point checks a shipped file with exit 0."""
    proc = run_cli('check', EXAMPLE1)
    assert proc.returncode == 0, proc.stderr
    assert 'example1' in proc.stdout
    assert 'doubly stochastic: yes' in proc.stdout
    assert proc.stderr == ''


def test_subprocess_broken_file_one_line(tmp_path):
    """An invalid file gives exit 2 and the one-line message."""
    bad = scalar_scenario()
    bad['sensors'][2]['R'] = [[-0.1]]
    path = write_yaml(tmp_path / 'notpd.yaml', bad)
    proc = run_cli('check', path)
    assert proc.returncode == 2
    assert proc.stdout == ''
    assert_one_line_error(proc.stderr)
    assert proc.stderr.strip() == (f'cmdf-analyze: error: {path}: sensors[3].R: not positive '
                                   'definite (smallest eigenvalue -0.1)')


def test_subprocess_steady_not_stabilisable_json(tmp_path):
    """No steady state: exit 3, empty stdout even with --json."""
    path = write_yaml(tmp_path / 'blind.yaml', undetectable_scenario())
    proc = run_cli('steady', path, '--json')
    assert proc.returncode == 3
    assert proc.stdout == ''
    assert_one_line_error(proc.stderr)
    assert path in proc.stderr and 'not detectable' in proc.stderr and '1.2' in proc.stderr


def test_subprocess_montecarlo_json_is_clean():
    """The stdout of montecarlo --json is one JSON document."""
    proc = run_cli('montecarlo', CV2D, '--runs', '20', '--steps', '3', '--json')
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc['runs'] == 20 and doc['steps'] == 3


# check ---------------------------------------------------------------------------------------

def test_check_example1_json(capsys):
    """The check --json of Example 1: graph, weights, observability."""
    doc = run_json(capsys, 'check', EXAMPLE1)
    assert doc['scenario'] == 'example1' and doc['valid'] is True
    assert (doc['N'], doc['n'], doc['L']) == (3, 1, 2)
    assert doc['edges'] == [[1, 2], [2, 3]]
    assert doc['degrees'] == [1, 2, 1]
    assert doc['weights']['rule'] == 'metropolis'
    assert doc['weights']['doubly_stochastic'] is True
    np.testing.assert_allclose(doc['weights']['W'], W_EXAMPLE1, atol=1e-15)
    assert [s['id'] for s in doc['sensors']] == [1, 2, 3]
    assert all(s['m'] == 1 and s['observability_rank'] == 1 and s['detectable']
               for s in doc['sensors'])
    assert doc['collectively_observable'] is True
    assert doc['assumption4'] == {'L': 2, 'holds': True, 'problems': []}
    assert doc['warnings'] == []


def test_check_cv2d_text_and_json(capsys):
    """The check of cv2d: no sensor observes alone, the network does."""
    assert analyze.main(['check', CV2D]) == 0
    text = capsys.readouterr().out
    assert 'rank 4/4 (observable)' in text
    doc = run_json(capsys, 'check', CV2D)
    assert (doc['N'], doc['n']) == (6, 4)
    # Each sensor sees one position only: rank 2 alone, but the network observes everything.
    assert [s['observability_rank'] for s in doc['sensors']] == [2] * 6
    assert not any(s['locally_observable'] for s in doc['sensors'])
    assert doc['collective_observability_rank'] == 4
    assert doc['degrees'] == [2] * 6
    assert np.asarray(doc['weights']['W']).shape == (6, 6)


def test_check_reports_assumption4_but_succeeds(capsys, tmp_path):
    """A valid file that breaks Assumption 4 still checks with exit 0."""
    path = write_yaml(tmp_path / 'blind.yaml', undetectable_scenario())
    doc = run_json(capsys, 'check', path)
    assert doc['assumption4']['holds'] is False
    assert len(doc['assumption4']['problems']) == 2
    assert doc['sensors'][0]['undetectable_modes'] == [{'re': pytest.approx(1.2), 'im': 0.0}]
    assert doc['collectively_observable'] is False


def test_check_warnings_go_to_stderr(capsys, tmp_path):
    """Scenario.warnings go to stderr and into the JSON."""
    data = scalar_scenario()
    # Row-stochastic, not column-stochastic: accepted with a warning.
    data['topology']['weights'] = [[0.5, 0.5, 0.0], [0.25, 0.5, 0.25], [0.0, 0.5, 0.5]]
    path = write_yaml(tmp_path / 'rowstoch.yaml', data)
    rc = analyze.main(['check', path, '--json'])
    out, err = capsys.readouterr()
    assert rc == 0
    assert 'cmdf-analyze: warning:' in err and 'not doubly stochastic' in err
    doc = json.loads(out)
    assert doc['weights']['doubly_stochastic'] is False
    assert len(doc['warnings']) == 1


@pytest.mark.parametrize('make', ['missing', 'directory', 'bad_yaml', 'empty', 'unknown_key'])
def test_check_invalid_files(capsys, tmp_path, make):
    """Unreadable or invalid files: exit 2, one line naming the path once."""
    path = tmp_path / 'scenario.yaml'
    if make == 'directory':
        path = tmp_path
    elif make == 'bad_yaml':
        path.write_text('name: x\nmodel: [\n')
    elif make == 'empty':
        path.write_text('')
    elif make == 'unknown_key':
        write_yaml(path, scalar_scenario(consensus_round=2))
    rc, out, err = run_error(capsys, 'check', str(path))
    assert rc == 2 and out == ''
    assert_one_line_error(err)
    assert f'cmdf-analyze: error: {path}: ' in err
    # The path is said once even for file-level problems, whose field is the path itself.
    assert err.count(str(path)) == 1


# indices -------------------------------------------------------------------------------------

def hand_example1(L):
    """Return Example 1's one-step scalar indices from P0 = 4 with the paper's formulas."""
    N = 3
    R = np.array([1.0, 1.0, 0.1])
    Ru = np.array([1.0, 1.0, 0.11])
    NL = N * np.linalg.matrix_power(W_EXAMPLE1, L)
    phi = NL @ (1 / R)                       # sum_j N l_ij R_j^-1
    phi_f = NL @ (1 / Ru)                    # sum_j N l_ij (R^u_j)^-1
    phi_t = NL ** 2 @ (R / Ru ** 2)          # sum_j (N l_ij)^2 R_j / (R^u_j)^2
    phi_ts = (NL ** 2 - NL) @ (R / Ru ** 2)
    prior = 1.0 * 4.0 * 1.0 + 1.0            # F Sigma F + Q
    prior_f = 1.0 * 4.0 * 1.0 + 2.0          # F Sigma^f F + Q^u
    sigma = 1 / (1 / prior + phi)
    sigma_f = 1 / (1 / prior_f + phi_f)
    gain_factor = sigma_f / prior_f          # 1 - K^f H~
    sigma_t = gain_factor ** 2 * prior + sigma_f ** 2 * phi_t
    return {'sigma': sigma, 'sigma_f': sigma_f, 'sigma_t': sigma_t, 'phi': phi,
            'phi_f': phi_f, 'phi_t': phi_t, 'phi_ts': phi_ts, 'r_ts': sigma_f ** 2 * phi_ts}


def test_indices_example1_by_hand(capsys):
    """The indices at L=2 equal the paper's scalar formulas and printed values."""
    doc = run_json(capsys, 'indices', EXAMPLE1, '--steps', '1', '--L', '2')
    assert doc['scenario'] == 'example1' and doc['L'] == 2
    assert [s['k'] for s in doc['steps']] == [1]
    sensors = doc['steps'][0]['sensors']
    assert [s['id'] for s in sensors] == [1, 2, 3]
    hand = hand_example1(2)
    for name in ('sigma', 'sigma_f', 'sigma_t', 'phi', 'phi_f', 'phi_t', 'phi_ts'):
        got = [s[name] for s in sensors]
        assert np.shape(got) == (3, 1, 1)
        np.testing.assert_allclose(np.ravel(got), hand[name], rtol=1e-12, err_msg=name)
    np.testing.assert_allclose([s['sigma_t_prior'][0][0] for s in sensors], 5.0)
    np.testing.assert_allclose([s['sigma_f_prior'][0][0] for s in sensors], 6.0)
    # ... and the paper's printed four digits.
    np.testing.assert_allclose(np.ravel([s['sigma_t'] for s in sensors]), PAPER_SIGMA_T,
                               atol=5e-5)
    np.testing.assert_allclose(np.ravel([s['sigma'] for s in sensors]), PAPER_SIGMA, atol=5e-5)
    # Sigma^t_1 < Sigma_1 but Sigma^t_2 > Sigma_2 and Sigma^t_3 > Sigma_3, as the paper says.
    assert sensors[0]['relation'] == 'Sigma^t <= Sigma <= Sigma^f'
    assert sensors[1]['relation'] == 'Sigma <= Sigma^t <= Sigma^f'
    assert sensors[2]['relation'] == 'Sigma <= Sigma^f <= Sigma^t'


def test_indices_example1_text(capsys):
    """The table has one row per (k, sensor)."""
    assert analyze.main(['indices', EXAMPLE1, '--steps', '2']) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line[:1] in ('1', '2')]
    assert len(rows) == 6                        # (k, sensor) for k = 1, 2 and 3 sensors
    assert rows[0][:5] == ['1', '1', '0.16129', '0.17054', '0.14062']


def test_indices_cv2d_shapes(capsys):
    """The indices --json of cv2d: k from 1, ids from 1, (n, n) matrices."""
    doc = run_json(capsys, 'indices', CV2D, '--steps', '4')
    assert doc['L'] == 3 and len(doc['steps']) == 4
    assert [s['k'] for s in doc['steps']] == [1, 2, 3, 4]
    for step in doc['steps']:
        assert [s['id'] for s in step['sensors']] == list(range(1, 7))
        for s in step['sensors']:
            for name in ('sigma', 'sigma_f', 'sigma_t', 'phi', 'phi_f', 'phi_t', 'phi_ts'):
                assert np.shape(s[name]) == (4, 4), name
            assert isinstance(s['relation'], str)


def test_indices_L_override(capsys):
    """--L replaces the consensus_rounds of the file."""
    assert run_json(capsys, 'indices', EXAMPLE1, '--steps', '1', '--L', '0')['L'] == 0


# sweep-L -------------------------------------------------------------------------------------

def test_sweep_example1_matches_hand(capsys):
    """sweep-L rows equal the hand formulas at every L."""
    doc = run_json(capsys, 'sweep-L', EXAMPLE1, '--sensor', '3', '--L-max', '4')
    assert doc['sensor'] == 3 and doc['L_max'] == 4
    assert [r['L'] for r in doc['rows']] == [0, 1, 2, 3, 4]
    for row in doc['rows']:
        hand = hand_example1(row['L'])
        for name in ('sigma', 'sigma_f', 'sigma_t', 'phi', 'phi_f', 'phi_t', 'phi_ts', 'r_ts'):
            assert row[name][0][0] == pytest.approx(hand[name][2], rel=1e-12), name
            assert row['trace'][name] == pytest.approx(hand[name][2], rel=1e-12)


def test_sweep_case1_regimes(capsys):
    """The transition at L = 5 that Section VI states for sensor 1 of Case 1."""
    doc = run_json(capsys, 'sweep-L', CASE1, '--L-max', '8')
    rel = {r['L']: r['relation'] for r in doc['rows']}
    phi_rel = {r['L']: r['phi_relation'] for r in doc['rows']}
    for L in range(1, 5):
        assert rel[L] == 'Sigma <= Sigma^f <= Sigma^t'
        assert phi_rel[L] == 'Phi^f <= Phi <= Phi^t'
    for L in range(5, 9):
        assert rel[L] == 'Sigma^f <= Sigma <= Sigma^t'
        assert phi_rel[L] == 'Phi <= Phi^f <= Phi^t'
    assert analyze.main(['sweep-L', CASE1, '--L-max', '8']) == 0
    assert 'L = 5..8: Sigma^f <= Sigma <= Sigma^t' in capsys.readouterr().out


def test_sweep_cv2d_plot(capsys, tmp_path):
    """sweep-L on cv2d writes a PNG and reports traces of (n, n) matrices."""
    png = tmp_path / 'sweep.png'
    doc = run_json(capsys, 'sweep-L', CV2D, '--sensor', '2', '--L-max', '6', '--plot', str(png))
    assert doc['plot'] == str(png)
    assert len(doc['rows']) == 7
    assert np.shape(doc['rows'][0]['sigma_t']) == (4, 4)
    row = doc['rows'][3]
    assert row['trace']['sigma_t'] == pytest.approx(np.trace(row['sigma_t']))
    width, height, size = png_size(png)
    assert width > 600 and height > 300 and size > 20000


# steady --------------------------------------------------------------------------------------

def test_steady_example1_fixed_point(capsys):
    """The steady states solve the scalar DARE and Lyapunov equations."""
    doc = run_json(capsys, 'steady', EXAMPLE1)
    assert doc['L'] == 2 and [s['id'] for s in doc['sensors']] == [1, 2, 3]
    hand = hand_example1(2)
    for i, s in enumerate(doc['sensors']):
        sfp = s['sigma_f_prior'][0][0]
        sf = 1 / (1 / sfp + hand['phi_f'][i])
        assert sfp == pytest.approx(sf + 2.0, rel=1e-10)            # F sf F + Q^u, F = 1
        assert s['sigma_f'][0][0] == pytest.approx(sf, rel=1e-10)
        stp = s['sigma_t_prior'][0][0]
        st = (sf / sfp) ** 2 * stp + sf ** 2 * hand['phi_t'][i]
        assert stp == pytest.approx(st + 1.0, rel=1e-10)            # F st F + Q, Q = 1
        lower, upper = s['trace_bound']
        assert lower <= stp <= upper and s['bound_holds'] is True
        assert len(s['trace_bound_printed']) == 2
    # The printed Theorem 6 misses sensor 1 here (its lbar sum is negative); the fix does not.
    assert doc['sensors'][0]['printed_bound_holds'] is False


def test_steady_cv2d_text(capsys):
    """The steady states of cv2d: the corrected bound holds for every sensor."""
    assert analyze.main(['steady', CV2D]) == 0
    out = capsys.readouterr().out
    assert 'corrected bound' in out and 'printed bound' in out
    doc = run_json(capsys, 'steady', CV2D, '--L', '5')
    assert doc['L'] == 5
    for s in doc['sensors']:
        assert np.shape(s['sigma_t_prior']) == (4, 4) and np.shape(s['P']) == (4, 4)
        assert s['bound_holds'] is True
        assert s['spectral_radius_F_bar'] < 1


def test_steady_not_stabilisable(capsys, tmp_path):
    """The steady command exits 3 with one line when Assumption 4 fails."""
    path = write_yaml(tmp_path / 'blind.yaml', undetectable_scenario())
    rc, out, err = run_error(capsys, 'steady', path)
    assert rc == 3 and out == ''
    assert_one_line_error(err)
    assert 'no stabilising solution' in err


# montecarlo ----------------------------------------------------------------------------------

def test_montecarlo_cv2d_verdict(capsys):
    """cv2d: errors match Sigma^t and are larger than Sigma^f."""
    doc = run_json(capsys, 'montecarlo', CV2D, '--runs', '100', '--steps', '10', '--seed', '3')
    assert (doc['runs'], doc['steps'], doc['seed'], doc['L']) == (100, 10, 3, 3)
    assert doc['alpha'] == 0.01 and doc['dof'] == 400
    assert np.shape(doc['p_values']['sigma_t']) == (10, 6)
    for s in doc['sensors']:
        assert np.shape(s['empirical']) == (4, 4)
        assert s['consistent_t'] is True and s['p_t'] >= 0.01
        # Q^u = Q / 2 and several R^u too small: the filter believes it is better than it is.
        assert s['consistent_f'] is False and s['p_f'] < 1e-6
        assert s['filter'] == 'overconfident'
        assert s['nees_f'] > 4
        assert s['verdict'].startswith('consistent with Sigma^t (p=')
        assert 'overconfident' in s['verdict']
        assert 0 <= s['rejected_fraction_t'] <= s['rejected_fraction_f'] <= 1


def test_montecarlo_example1_text(capsys):
    """The text report ends with a verdict per sensor; no bar off a tty."""
    assert analyze.main(['montecarlo', EXAMPLE1, '--runs', '50', '--steps', '5']) == 0
    out, err = capsys.readouterr()
    assert 'verdict:' in out and 'sensor 3:' in out
    assert err == ''                           # no bar: stderr is not a terminal here


def test_progress_bar_only_on_tty():
    """The progress bar draws on a terminal and nowhere else."""
    class Tty(io.StringIO):
        """A text stream that claims to be a terminal."""

        def isatty(self):
            """Say yes."""
            return True

    stream = Tty()
    bar = analyze._Progress('mc', stream=stream)
    for k in range(1, 5):
        bar(k, 4)
    bar.close()
    assert '100% (4/4)' in stream.getvalue() and stream.getvalue().endswith('\n')
    plain = io.StringIO()
    quiet = analyze._Progress('mc', stream=plain)
    quiet(1, 2)
    quiet.close()
    assert plain.getvalue() == ''


# plot-k --------------------------------------------------------------------------------------

@pytest.mark.parametrize('scenario', [EXAMPLE1, CV2D])
def test_plot_k(capsys, tmp_path, scenario):
    """plot-k writes a PNG and reports the traces and steady levels."""
    png = tmp_path / 'k.png'
    doc = run_json(capsys, 'plot-k', scenario, '--steps', '12', '--plot', str(png))
    assert doc['plot'] == str(png) and doc['steps'] == 12
    for s in doc['sensors']:
        assert len(s['trace']['sigma_t']) == 12
        assert set(s['steady_trace']) == {'sigma', 'sigma_f', 'sigma_t'}
    width, height, size = png_size(png)
    assert width > 400 and height > 300 and size > 20000


def test_plot_k_without_steady_state(capsys, tmp_path):
    """plot-k still plots when no steady state exists, with a warning."""
    path = write_yaml(tmp_path / 'blind.yaml', undetectable_scenario())
    png = tmp_path / 'blind.png'
    rc = analyze.main(['plot-k', path, '--steps', '5', '--sensor', '2', '--plot', str(png)])
    out, err = capsys.readouterr()
    assert rc == 0
    assert 'no steady-state levels drawn' in err
    png_size(png)


def test_plot_unwritable(capsys, tmp_path):
    """A plot that cannot be written gives exit 1 and one line."""
    png = tmp_path / 'missing_dir' / 'x.png'
    rc, out, err = run_error(capsys, 'sweep-L', EXAMPLE1, '--plot', str(png))
    assert rc == 1
    assert_one_line_error(err)


# argument errors -----------------------------------------------------------------------------

@pytest.mark.parametrize('args, option', [
    (['indices', EXAMPLE1, '--L', '-1'], '--L'),
    (['indices', EXAMPLE1, '--steps', '0'], '--steps'),
    (['steady', EXAMPLE1, '--L', 'two'], '--L'),
    (['sweep-L', CASE1, '--sensor', '9'], '--sensor'),
    (['sweep-L', CASE1, '--L-max', '-3'], '--L-max'),
    (['sweep-L', CASE1, '--plot', 'figure.pdf'], '--plot'),
    (['plot-k', CASE1, '--sensor', '6', '--plot', 'x.png'], '--sensor'),
    (['montecarlo', CV2D, '--runs', '1'], '--runs'),
    (['montecarlo', CV2D, '--seed', '-1'], '--seed'),
])
def test_argument_errors(capsys, args, option):
    """Bad option values give exit 2 and an argparse-style line naming the option."""
    rc, out, err = run_error(capsys, *args)
    assert rc == 2 and out == ''
    assert_one_line_error(err)
    assert f'argument {option}:' in err


def test_no_arguments_prints_help(capsys):
    """No arguments at all: the help on stderr and exit 2."""
    rc, out, err = run_error(capsys)
    assert rc == 2 and 'usage: cmdf-analyze' in err


def test_json_before_command(capsys):
    """--json is accepted before the subcommand too."""
    assert analyze.main(['--json', 'check', EXAMPLE1]) == 0
    assert json.loads(capsys.readouterr().out)['scenario'] == 'example1'


# tables --------------------------------------------------------------------------------------

def test_table_formatting():
    """Cells, p-values and column alignment of the text tables."""
    assert tables.fmt(0.140623226) == '0.14062'
    assert tables.fmt(-1e-20) == '-1e-20'
    assert tables.fmt(True) == 'yes' and tables.fmt(None) == '-'
    assert tables.p_value(0.4321) == 'p=0.43'
    assert tables.p_value(3e-15) == 'p<1e-12'
    text = tables.table(['a', 'name'], [[1.5, 'x'], [10, 'long text']])
    assert text.splitlines()[2:] == ['1.5  x', ' 10  long text']


# scenarios without the actual covariances ------------------------------------------------------

ROBOTS = str(SCENARIOS / 'robots_gps.yaml')


def nominal_only(tmp_path):
    """Write robots_gps without q_actual and without any R; return the path."""
    data = yaml.safe_load(pathlib.Path(ROBOTS).read_text())
    del data['model']['constant_velocity']['q_actual']
    for sensor in data['sensors']:
        del sensor['R']
    return write_yaml(tmp_path / 'real.yaml', data)


def test_check_robots_gps(capsys):
    """The shipped real-sensor example checks with exit 0 and says the actuals are given."""
    assert analyze.main(['check', ROBOTS]) == 0
    out, err = capsys.readouterr()
    assert err == ''
    assert 'actual covariances: given' in out
    doc = run_json(capsys, 'check', ROBOTS)
    assert doc['actual_covariances'] == {'given': True, 'missing': [], 'missing_text': ''}
    assert doc['assumption4']['holds']


def test_check_without_actual_covariances(capsys, tmp_path):
    """The check works and says that the actual covariances are unknown."""
    path = nominal_only(tmp_path)
    assert analyze.main(['check', path]) == 0
    out, err = capsys.readouterr()
    assert err == ''
    assert ('actual covariances: unknown (not given: model.Q and sensors[1..4].R)'
            in out.splitlines())
    doc = run_json(capsys, 'check', path)
    assert doc['actual_covariances']['given'] is False
    assert doc['actual_covariances']['missing'] == [
        'model.Q', 'sensors[1].R', 'sensors[2].R', 'sensors[3].R', 'sensors[4].R']


@pytest.mark.parametrize('command, extra', [
    ('indices', []), ('sweep-L', []), ('montecarlo', ['--runs', '5', '--no-progress']),
    ('plot-k', ['--plot', 'never.png']),
])
def test_commands_that_need_the_actual_covariances(capsys, tmp_path, command, extra):
    """One line naming the command and what is missing, exit 2, nothing on stdout."""
    path = nominal_only(tmp_path)
    rc, out, err = run_error(capsys, command, path, *extra)
    assert rc == 2 and out == ''
    assert_one_line_error(err)
    assert err.strip() == (f'cmdf-analyze: error: {path}: {command}: needs the actual '
                           'covariances; model.Q and sensors[1..4].R are not given')
    assert not (tmp_path / 'never.png').exists()


def test_steady_without_actual_covariances_gives_sigma_f(capsys, tmp_path):
    """The steady command reports the nominal steady state only; the rest is null in JSON."""
    path = nominal_only(tmp_path)
    doc = run_json(capsys, 'steady', path)
    full = run_json(capsys, 'steady', ROBOTS)
    assert doc['actual_covariances'] is False and full['actual_covariances'] is True
    assert doc['missing_text'] == 'model.Q and sensors[1..4].R'
    for mine, theirs in zip(doc['sensors'], full['sensors']):
        assert mine['id'] == theirs['id']
        np.testing.assert_allclose(mine['sigma_f_prior'], theirs['sigma_f_prior'], rtol=1e-12)
        np.testing.assert_allclose(mine['sigma_f'], theirs['sigma_f'], rtol=1e-12)
        assert mine['sigma_prior'] is None and mine['sigma_t_prior'] is None
        assert mine['trace_bound'] is None
    assert analyze.main(['steady', path]) == 0
    out, err = capsys.readouterr()
    assert err == ''
    assert 'nominal steady state at L=3' in out
    assert out.strip().endswith('need the actual covariances (not given: model.Q and '
                                'sensors[1..4].R)')


# quantitative relations, selections, the fast JSON ----------------------------------------------

def _eig_range(A, B):
    """Return (trace, min eig, max eig) of B - A, computed here."""
    D = np.asarray(B) - np.asarray(A)
    ev = np.linalg.eigvalsh(0.5 * (D + D.T))
    return np.trace(D), ev[0], ev[-1]


def _check_differences(entry):
    """Check an entry's differences against its own matrices (incomparable iff signs mix)."""
    pairs = (('sigma', 'sigma_f', 'sigma_f_minus_sigma'),
             ('sigma', 'sigma_t', 'sigma_t_minus_sigma'),
             ('sigma_f', 'sigma_t', 'sigma_t_minus_sigma_f'))
    for a, b, key in pairs:
        d = entry['differences'][key]
        tr, lo, hi = _eig_range(entry[a], entry[b])
        scale = max(np.abs(np.linalg.eigvalsh(entry[a])).max(),
                    np.abs(np.linalg.eigvalsh(entry[b])).max())
        assert d['trace'] == pytest.approx(tr, abs=1e-12 * scale)
        assert d['eig_min'] == pytest.approx(lo, abs=1e-12 * scale)
        assert d['eig_max'] == pytest.approx(hi, abs=1e-12 * scale)
        mixed = lo < -1e-9 * scale and hi > 1e-9 * scale
        assert d['comparable'] is (not mixed)
        assert ('incomparable' in entry['relation']) == any(
            not v['comparable'] for v in entry['differences'].values())


def test_indices_selection_and_quantitative_keys(capsys):
    """--sensor, --every, --last pick entries of the full run; traces and differences hold."""
    full = run_json(capsys, 'indices', CV2D, '--steps', '12')
    doc = run_json(capsys, 'indices', CV2D, '--steps', '12', '--sensor', '2,4-5', '--every', '3',
                   '--last', '2')
    assert [s['k'] for s in doc['steps']] == [9, 12]
    assert doc['sensors'] == [2, 4, 5] and doc['steps_run'] == 12
    for step in doc['steps']:
        assert [e['id'] for e in step['sensors']] == [2, 4, 5]
        for e in step['sensors']:
            ref = full['steps'][step['k'] - 1]['sensors'][e['id'] - 1]
            assert e == ref
            for name in ('sigma', 'sigma_f', 'sigma_t', 'sigma_prior', 'r_ts'):
                assert e['trace'][name] == pytest.approx(np.trace(e[name]), rel=1e-12)
            _check_differences(e)
            low = np.linalg.eigvalsh(e['phi_ts']).min()
            assert e['phi_ts_eig_min'] == pytest.approx(low, abs=1e-12)
            assert e['phi_ts_psd'] is bool(low >= -1e-9 * np.abs(np.linalg.eigvalsh(
                e['phi_ts'])).max())
    assert any('incomparable' in e['relation'] for s in full['steps'] for e in s['sensors'])


def test_indices_fast_json_is_the_document(capsys):
    """The --json writer gives exactly the document run_indices builds (json.dumps of it)."""
    from cmdf_ros.core.scenario import load_scenario
    from cmdf_ros.protocol.record import plain

    for path, extra in ((CV2D, ['--steps', '40']), (EXAMPLE1, ['--steps', '25', '--every', '4'])):
        doc = run_json(capsys, 'indices', path, *extra)
        sc = load_scenario(path)
        steps = int(extra[1])
        every = int(extra[3]) if len(extra) > 2 else 1
        built = analyze.run_indices(sc, steps, every=every)
        assert doc == json.loads(json.dumps(plain(built)))


def test_indices_text_names_incomparable_pairs(capsys):
    """The table says Tr(St - S) and lists how far each incomparable pair goes."""
    assert analyze.main(['indices', CV2D, '--steps', '3', '--sensor', '1']) == 0
    out = capsys.readouterr().out
    assert 'Tr(St - S)' in out and 'Phi^ts >= 0' in out
    assert 'incomparable pairs' in out and 'Sigma^f - Sigma: eig in [' in out


def test_steady_reports_width_gap_and_differences(capsys):
    """bound_width, trace_gap (within +-rho) and the differences, from the matrices in the JSON."""
    for path in (CV2D, EXAMPLE1, CASE1):
        doc = run_json(capsys, 'steady', path)
        for s in doc['sensors']:
            lo, hi = s['trace_bound']
            assert s['bound_width'] == pytest.approx(hi - lo, rel=1e-12)
            gap = np.trace(s['sigma_t_prior']) - np.trace(s['sigma_f_prior'])
            assert s['trace_gap'] == pytest.approx(gap, rel=1e-9, abs=1e-12)
            assert abs(s['trace_gap']) <= s['rho'] * (1 + 1e-9)
            _check_differences(s)
            tr, lo_p, hi_p = _eig_range(s['sigma_prior'], s['sigma_t_prior'])
            assert s['differences_prior']['sigma_t_minus_sigma']['eig_min'] == pytest.approx(
                lo_p, abs=1e-12 * max(1.0, hi_p))
    hand = hand_example1(2)
    doc = run_json(capsys, 'steady', EXAMPLE1)
    assert [s['phi_ts_psd'] for s in doc['sensors']] == [bool(v >= 0) for v in hand['phi_ts']]
    assert analyze.main(['steady', CV2D]) == 0
    out = capsys.readouterr().out
    assert 'width' in out and 'gap St-Sf' in out and 'incomparable pairs' in out


def test_sweep_reports_where_phi_ts_is_negative(capsys):
    """Case 1, sensor 1: the L with Phi^ts < 0, from the scalar formula written here."""
    doc = run_json(capsys, 'sweep-L', CASE1, '--L-max', '14')
    # Metropolis weights of the tree 1-2, 2-4, 3-4, 4-5 by hand (|N_i| = degree + 1).
    W = np.array([[2 / 3, 1 / 3, 0, 0, 0], [1 / 3, 5 / 12, 0, 1 / 4, 0], [0, 0, 3 / 4, 1 / 4, 0],
                  [0, 1 / 4, 1 / 4, 1 / 4, 1 / 4], [0, 0, 0, 1 / 4, 3 / 4]])
    Ru = np.array([10.0, 12.0, 10.0, 10.0, 5.0])
    negative = []
    for L in range(15):
        NL = 5 * np.linalg.matrix_power(W, L)[0]
        value = float((NL ** 2 - NL) @ (10.0 / Ru ** 2))
        row = doc['rows'][L]
        assert row['phi_ts_eig_min'] == pytest.approx(value, abs=1e-12)
        assert row['phi_ts_psd'] is (value >= -1e-9 * abs(value))
        if value < 0:
            negative.append(L)
    assert negative == list(range(9, 15))
    assert doc['phi_ts_not_psd'] == [[9, 14]]
    assert analyze.main(['sweep-L', CASE1, '--L-max', '14']) == 0
    assert 'Phi^ts is not >= 0 (Theorem 2 does not apply) at L = 9..14' in capsys.readouterr().out


def test_plot_k_chosen_sensors(capsys, tmp_path):
    """plot-k --sensors 1,3-4 plots those panels."""
    png = tmp_path / 'k.png'
    doc = run_json(capsys, 'plot-k', CV2D, '--steps', '5', '--sensors', '1,3-4', '--plot',
                   str(png))
    assert [s['id'] for s in doc['sensors']] == [1, 3, 4]
    png_size(png)


def test_montecarlo_reports_its_numerics(capsys):
    """The JSON says how the errors were simulated and that they stayed in range."""
    doc = run_json(capsys, 'montecarlo', EXAMPLE1, '--runs', '20', '--steps', '4')
    assert doc['numerics']['method'] == 'error recursion'
    assert doc['numerics']['in_range'] is True and doc['numerics']['problems'] == []


@pytest.mark.parametrize('args, option', [
    (['indices', EXAMPLE1, '--every', '0'], '--every'),
    (['indices', EXAMPLE1, '--last', '0'], '--last'),
    (['indices', EXAMPLE1, '--sensor', '4'], '--sensor'),
    (['indices', EXAMPLE1, '--sensor', '2-1'], '--sensor'),
    (['plot-k', CV2D, '--sensors', '1,x', '--plot', 'x.png'], '--sensors'),
    (['plot-k', CV2D, '--sensors', '3-7', '--plot', 'x.png'], '--sensors'),
    (['design', EXAMPLE1, '--eps', '-0.1'], '--eps'),
    (['design', EXAMPLE1, '--L-max', '-1'], '--L-max'),
])
def test_new_argument_errors(capsys, args, option):
    """The new options refuse bad values with one line naming the option."""
    rc, out, err = run_error(capsys, *args)
    assert rc == 2 and out == ''
    assert_one_line_error(err)
    assert f'argument {option}:' in err
