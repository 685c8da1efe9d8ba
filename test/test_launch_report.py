"""
cmdf-launch's end of a run without a network: the table, the reasons, the figure, the folder.

The records are built here by hand, so every expected text and number is written out or
computed independently (plain loops), not taken from the code under test.
"""

import io
import json
import math
import os

from cmdf_ros.codec import COUNTER_NAMES
from cmdf_ros.protocol.record import RecordTail
from cmdf_ros.tools import analyze
from cmdf_ros.tools import launch
from cmdf_ros.tools import plots
from cmdf_ros.tools.cli import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from cmdf_ros.tools.launch import cli, report
from cmdf_ros.tools.launch.runner import finish_run_dir, RunResult
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CASE5 = os.path.join(ROOT, 'config', 'scenarios', 'case5.yaml')

EYE = np.eye(2).tolist()
HONEST = {'sigma': EYE, 'sigma_f': (3 * np.eye(2)).tolist(), 'sigma_t': (2 * np.eye(2)).tolist()}
# Sigma^t not <= Sigma^f: an overconfident filter.
PROUD = {'sigma': EYE, 'sigma_f': (2 * np.eye(2)).tolist(), 'sigma_t': (3 * np.eye(2)).tolist()}
ZERO = dict.fromkeys(COUNTER_NAMES, 0)


def _estimate(k=1, missed=(0, 0, 0, 0, 0, 0), **faults):
    return {'x': [0.0, 0.0], 'stamp': 0.1 * k, 'counters': dict(ZERO, rounds=3 * k, **faults),
            'missed': list(missed)}


def _records(steps=6):
    """
    Return a record of six 2-state sensors whose last step has one of each verdict.

    1 OK; 2 WARN degraded (its counters moved at step 5 only); 3 ERROR silent from step 5 on, where
    sensor 2 says it went without it; 4 WARN overconfident; 5 ERROR numerical (health text);
    6 WARN with nothing in the record that explains it.
    """
    out = []
    for k in range(1, steps + 1):
        ests = {str(i): _estimate(k) for i in (1, 2, 4, 5, 6)}
        if k < 5:
            ests['3'] = _estimate(k)
        if k >= 5:
            ests['2'] = _estimate(k, missed=(0, 0, 1, 0, 0, 0), degraded=2, dropped=1)
        indices = {str(i): HONEST for i in range(1, 7)}
        indices['4'] = PROUD
        level = [0, 1 if k >= 5 else 0, 2 if k >= 5 else 0, 1, 2 if k == steps else 0, 1]
        stats = {str(i): {'sigma_f_rel_err': 0.0, 'sq_err': 1.0, 'mse': 1.0, 'nees': 1.5,
                          'nees_t': 2.1, 'level': level[i - 1]} for i in range(1, 7)}
        row = {'k': k, 'stamp': 100.0 + 0.1 * k, 'estimates': ests, 'indices': indices,
               'stats': stats}
        if k == steps:
            row['health'] = {'5': 'Sigma^f not positive definite'}
        out.append(row)
    return out


def test_reasons_rebuild_the_monitor_messages():
    """Each WARN and ERROR gets the monitor's /diagnostics wording, from the record alone."""
    got = report.reasons(_records())
    assert got[1] == (0, 'ok (Sigma <= Sigma^t <= Sigma^f)')
    assert got[2] == (1, 'degraded: degraded=2, dropped=1')
    assert got[3] == (2, 'silent: no estimate of step 5; its neighbours went on without it '
                         '(round deadline)')
    assert got[4] == (1, 'overconfident: Sigma^t is not <= Sigma^f '
                         '(Sigma <= Sigma^f <= Sigma^t)')
    assert got[5] == (2, 'numerical: Sigma^f not positive definite')
    assert got[6] == (1, report.UNEXPLAINED)


def test_silence_without_a_neighbour_saying_so_is_the_timeout():
    """No estimate of the step names the absent sensor in `missed`: the silence timeout."""
    records = _records()
    for r in records[4:]:
        r['estimates']['2']['missed'] = [0] * 6
    assert report.reasons(records)[3] == (
        2, 'silent: no estimate of step 5 within the timeout')


@pytest.mark.parametrize('hold, level, reason', [
    (10.0, 1, 'degraded: degraded=2, dropped=1'),       # moved 0.1 s before the end: WARN
    (0.05, 1, report.UNEXPLAINED),                      # the hold ran out: not why it is WARN
    (0.05, 0, ''),                                      # ... and the monitor said OK: no reason
    (0.0, 1, 'degraded: degraded=2, dropped=1'),        # 0 = for the rest of the run
])
def test_fault_hold_decides_whether_faults_are_the_reason(hold, level, reason):
    """Fault counters are the reason only while they moved within fault_hold of the end."""
    records = _records()
    records[-1]['stats']['2']['level'] = level
    rows = report.summary_rows(records[-1], None, records, {'fault_hold': hold})
    assert rows[1]['reason'] == reason


def test_sigma_f_mismatch_is_inconsistent_with_the_monitor_tolerance():
    """sigma_f_rel_err above sigma_f_rtol (from the params file) is the ERROR's reason."""
    records = _records()
    records[-1]['stats']['1'].update(sigma_f_rel_err=1e-3, level=2)
    got = report.reasons(records, {'sigma_f_rtol': 1e-6})[1]
    assert got == (2, 'inconsistent: reported Sigma^f differs from the analytic one by 0.001 '
                      '(relative, tolerance 1e-06)')
    assert report.reasons(records, {'sigma_f_rtol': 1e-2})[1] == (2, report.UNEXPLAINED)


def _with_windows(findings):
    """Return _records() with sensor 6's consistency windows ending at steps 1..len(findings)."""
    records = _records()
    for r, finding in zip(records, findings):
        text = 'consistent' if finding == 'consistent' else f'innovations {finding} than S'
        r['consistency'] = {'6': {'finding': finding, 'window': 20, 'text': text}}
    return records


@pytest.mark.parametrize('findings, confirm, reason', [
    (['larger'] * 3, 3, 'innovations larger than S (3 windows of 20 steps in a row)'),
    (['consistent', 'larger', 'larger', 'larger', 'larger'], 3,
     'innovations larger than S (4 windows of 20 steps in a row)'),
    (['larger'] * 2, 3, report.UNEXPLAINED),                # not confirmed yet
    (['larger'] * 2, 2, 'innovations larger than S (2 windows of 20 steps in a row)'),
    (['larger', 'smaller', 'larger'], 2, report.UNEXPLAINED),   # not the same way twice
    (['larger'] * 3 + ['consistent'] * 2, 3,                # not cleared yet
     'innovations larger than S (3 windows of 20 steps in a row)'),
    (['larger'] * 3 + ['consistent'] * 3, 3, report.UNEXPLAINED),   # cleared
])
def test_consistency_warning_replays_the_monitor_debounce(findings, confirm, reason):
    """Sensor 6's WARN is the truth-free consistency warning once confirmed windows say so."""
    records = _with_windows(findings)
    assert report.reasons(records, {'consistency_confirm': confirm})[6] == (1, reason)


def test_rows_carry_the_expected_nees_and_the_table_shows_reasons():
    """'expected' is n (here 2) next to NEES and NEES^t; one line per WARN/ERROR says why."""
    records = _records()
    rows = report.summary_rows(records[-1], {3: ['killed@5']}, records)
    assert [r['nees_expected'] for r in rows] == [2] * 6
    assert [r['reason'] != '' for r in rows] == [False, True, True, True, True, True]
    text = report.render(rows, 6)
    lines = text.splitlines()
    head = next(line for line in lines if line.startswith('sensor '))
    assert head.split()[:9] == ['sensor', 'Tr', 'Sigma', 'Tr', 'Sigma^f', 'Tr', 'Sigma^t',
                                'MSE', 'NEES']
    assert 'NEES^t  expected' in head
    row1 = lines[lines.index(head) + 2].split()
    assert row1[:9] == ['1', '2', '6', '4', '1', '1.5', '2.1', '2', 'OK'], row1
    assert 'sensor 3: ERROR: silent: no estimate of step 5; its neighbours went on' in text
    assert 'sensor 6: WARN: ' + report.UNEXPLAINED in text
    assert 'sensor 1:' not in text


def test_expected_nees_follows_the_state_size():
    """A 3-state record says 3."""
    ind = {'sigma': None, 'sigma_f': np.eye(3).tolist(), 'sigma_t': None}
    last = {'k': 1, 'estimates': {'1': _estimate()}, 'indices': {'1': ind},
            'stats': {'1': {'nees': 2.5, 'nees_t': None, 'level': 0}}}
    assert report.summary_rows(last)[0]['nees_expected'] == 3


def test_monitor_settings_from_a_params_file(tmp_path):
    """'/**' first, then the monitor's own entries (any namespace); a bad file: defaults."""
    assert report.monitor_settings(None) == report.MONITOR_DEFAULTS
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    sigma_f_rtol: 0.5\n    fault_hold: 2.0\n'
                    '/cmdf/monitor:\n  ros__parameters:\n    fault_hold: 3\n'
                    'plant:\n  ros__parameters:\n    fault_hold: 9.0\n')
    assert report.monitor_settings(str(path)) == {'sigma_f_rtol': 0.5, 'fault_hold': 3.0,
                                                  'consistency_confirm': 3}
    path.write_text('monitor:\n  ros__parameters:\n    consistency_confirm: 2\n')
    assert report.monitor_settings(str(path))['consistency_confirm'] == 2
    path.write_text('[not, a, mapping')
    assert report.monitor_settings(str(path)) == report.MONITOR_DEFAULTS
    assert report.monitor_settings(str(tmp_path / 'none.yaml')) == report.MONITOR_DEFAULTS


# The figure ----------------------------------------------------------------------------------

def _window_reference(values, window):
    """Return the centred window means by plain loops: finite values of k-w//2..k+w//2."""
    half = window // 2
    out = []
    for k in range(len(values)):
        got = [v for v in values[max(0, k - half):k + half + 1]
               if v is not None and math.isfinite(v)]
        out.append(sum(got) / len(got) if got else math.nan)
    return out


@pytest.mark.parametrize('window', [1, 3, 7, 11, 99])
def test_windowed_mean_equals_a_plain_loop(window):
    """windowed_mean against the loop above, with gaps (NaN) and windows past the ends."""
    rng = np.random.default_rng(window)
    values = rng.chisquare(2, size=40)
    values[[0, 5, 6, 7, 30]] = np.nan
    np.testing.assert_allclose(plots.windowed_mean(values, window),
                               _window_reference(list(values), window), rtol=1e-12)
    assert np.isnan(plots.windowed_mean([np.nan, np.nan], 3)).all()


def _run_records(steps, errors):
    """Two sensors; e_k = errors[k] * (1, 1) for sensor 1, sensor 2 absent at steps 3..5."""
    out = []
    for k in range(1, steps + 1):
        truth = np.array([1.0, -2.0])
        e = errors[k - 1] * np.ones(2)
        ests = {'1': {'x': (truth - e).tolist()}}
        if not 3 <= k <= 5:
            ests['2'] = {'x': (truth - 0.5 * e).tolist()}
        stats = {key: {'sq_err': (float(np.sum((truth - np.array(est['x'])) ** 2))
                                  if key in ests else None)}
                 for key, est in (('1', ests['1']), ('2', ests.get('2')))}
        out.append({'k': k, 'truth': truth.tolist(), 'estimates': ests,
                    'indices': {'1': HONEST, '2': HONEST}, 'stats': stats})
    return out


def test_plot_mse_is_windowed_per_step_not_a_running_mean(tmp_path):
    """
    The drawn MSE is the window mean of |truth - x|^2 at each k, computed here from the truth.

    The error drops from 10 to 1 halfway: the windowed MSE follows within a window (a running
    mean since k = 1 would still be near 50 at the end).
    """
    steps = 60
    errors = [10.0] * 30 + [1.0] * 30
    records = _run_records(steps, errors)
    ks, window, series = plots.record_series(records)
    assert ks == list(range(1, steps + 1)) and window == 7
    for key, scale in (('1', 1.0), ('2', 0.5)):
        sq = [sum((t - x) ** 2 for t, x in zip(r['truth'], r['estimates'][key]['x']))
              if key in r['estimates'] else None for r in records]
        np.testing.assert_allclose(series[key]['mse'], _window_reference(sq, window),
                                   rtol=1e-12)
        assert series[key]['mse'][-1] == pytest.approx(2 * scale ** 2)
        assert np.trace(np.array(HONEST['sigma_t'])) == series[key]['sigma_t'][0]
    assert plots.record_series(records, window=1)[2]['1']['mse'][0] == pytest.approx(200.0)


def test_plot_legend_covers_no_axes(tmp_path):
    """One figure legend (4 entries) outside every panel's axes, for 1 to 7 sensors."""
    for count in (1, 2, 4, 7):
        records = _run_records(20, [1.0] * 20)
        for r in records:
            r['indices'] = {str(i): HONEST for i in range(1, count + 1)}
        fig = plots.plot_record(records, str(tmp_path / f'f{count}.png'), 'test')
        renderer = fig.canvas.get_renderer()
        assert len(fig.legends) == 1
        legend = fig.legends[0]
        assert len(legend.get_texts()) == 4
        box = legend.get_window_extent(renderer)
        visible = [ax for ax in fig.axes if ax.get_visible()]
        assert len(visible) == count
        for ax in visible:
            assert ax.get_legend() is None
            assert not ax.get_tightbbox(renderer).overlaps(box), (count, ax.get_title())
        assert os.path.getsize(tmp_path / f'f{count}.png') > 0


def test_a_second_plot_to_the_same_file_says_so(tmp_path, capsys):
    """cmdf-analyze plot-k twice to one file: the second run notes that it replaces it."""
    path = tmp_path / 'k.png'
    argv = ['plot-k', CASE5, '--steps', '5', '--plot', str(path)]
    assert analyze.main(argv) == 0
    assert 'replacing' not in capsys.readouterr().err
    first = path.stat().st_mtime_ns
    assert analyze.main(argv) == 0
    err = capsys.readouterr().err
    assert f'cmdf-analyze: note: replacing the existing {path}' in err
    assert path.stat().st_mtime_ns >= first


# The run folder ------------------------------------------------------------------------------

def _result(tmp_path, status, lines=()):
    """Return a RunResult with a run folder holding a child's output and a record."""
    run_dir = tmp_path / 'cmdf_launch_x'
    run_dir.mkdir()
    (run_dir / 'monitor.stderr').write_text('monitor said something\n')
    record = run_dir / 'record.jsonl'
    record.write_text(''.join(json.dumps(r) + '\n' for r in lines))
    tail = RecordTail(str(record))
    tail.poll()
    return RunResult(status, str(record), tail, 7, {}, str(run_dir))


def test_finish_run_dir_removes_or_keeps_and_names(tmp_path):
    """Removed without keep; kept with it, and the one line names it."""
    stream = io.StringIO()
    res = _result(tmp_path, EXIT_OK)
    assert finish_run_dir(res, keep=False, stream=stream) is None
    assert not os.path.exists(res.run_dir) and stream.getvalue() == ''
    res = _result(tmp_path, EXIT_OK)
    assert finish_run_dir(res, keep=True, stream=stream) == res.run_dir
    assert os.path.isdir(res.run_dir)
    assert stream.getvalue() == (f"cmdf-launch: the children's output and logs are kept in "
                                 f'{res.run_dir}\n')


@pytest.mark.parametrize('status, keep_logs, lines, kept, rc', [
    (EXIT_OK, False, 2, False, EXIT_OK),              # a normal run: nothing left behind
    (EXIT_OK, True, 2, True, EXIT_OK),                # --keep-logs
    (EXIT_INTERRUPTED, False, 2, False, EXIT_INTERRUPTED),    # Ctrl-C ends --steps 0 runs
    (EXIT_FAILED, False, 2, True, EXIT_FAILED),       # a child failed: its output explains it
    (EXIT_FAILED, False, 0, True, EXIT_FAILED),
    (EXIT_OK, False, 0, True, EXIT_FAILED),           # the monitor wrote no step: a failure
])
def test_after_run_tidies_the_run_folder(tmp_path, capsys, status, keep_logs, lines, kept, rc):
    """The folder is removed after a normal or interrupted run, kept (and named) otherwise."""
    records = _records()[:lines]
    argv = [CASE5, '--json'] + (['--keep-logs'] if keep_logs else [])
    args = launch.build_parser().parse_args(argv)
    res = _result(tmp_path, status, records)
    assert cli._after_run(args, launch.validate(args), res) == rc
    out, err = capsys.readouterr()
    assert os.path.isdir(res.run_dir) == kept
    assert (f'kept in {res.run_dir}' in err) == kept, err
    if lines:
        assert json.loads(out)['logs'] == (res.run_dir if kept else None)
    else:
        assert out == ''
    if not lines and status == EXIT_OK:
        assert 'cmdf-launch: error: the monitor wrote no step' in err


def test_the_slim_record_gives_the_same_table(tmp_path):
    """read_record_slim (what cmdf-launch reads without --plot): the same rows and reasons."""
    from cmdf_ros.protocol.record import read_record
    from cmdf_ros.protocol.record import read_record_slim

    path = tmp_path / 'rec.jsonl'
    path.write_text(''.join(json.dumps(r) + '\n' for r in _records(40)))
    full, slim = read_record(path), read_record_slim(path)
    assert len(slim) == len(full) == 40
    assert slim[0] == full[0] and slim[-1] == full[-1]
    assert 'indices' not in slim[5] and 'x' not in next(iter(slim[5]['estimates'].values()))
    events = {3: ['killed@5']}
    assert (report.summary_rows(slim[-1], events, slim)
            == report.summary_rows(full[-1], events, full))
    assert report.reasons(slim) == report.reasons(full)
    assert report.steps_per_s(slim) == report.steps_per_s(full)
