"""Tests of cmdf-launch without a network: options, their validation, the report, the entry."""

import dataclasses
import os
import pathlib
import subprocess
import sys

from cmdf_ros.tools import launch
from cmdf_ros.tools.cli import CliError
from cmdf_ros.tools.launch import cli, report
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
CASE5 = str(ROOT / 'config' / 'scenarios' / 'case5.yaml')     # N = 5, L = 5, 30 steps


def checked(*options):
    """Parse and validate a command line on case5; return the Checked and the args."""
    args = launch.build_parser().parse_args([CASE5, *options])
    return launch.validate(args), args


def refused(*options):
    """Return the CliError that validating case5 with `options` raises."""
    with pytest.raises(CliError) as info:
        checked(*options)
    return info.value


@pytest.mark.parametrize('options, steps, timeout', [
    ((), 30, 300.0),                            # the scenario's steps, the default timeout
    (('--steps', '5'), 5, 300.0),
    (('--steps', '0'), 0, 0.0),                 # until Ctrl-C: no timeout
    (('--steps', '0', '--timeout', '7'), 0, 7.0),
    (('--timeout', '0'), 30, 0.0),
    (('--steps', '3', '--timeout', '12.5'), 3, 12.5),
    (('--mode', 'rate', '--rate', '0', '--steps', '10000'), 10000, 300.0),   # the most at once
])
def test_validation_derives_steps_and_timeout(options, steps, timeout):
    """Steps default to the scenario's, the timeout to 300 s unless the run is unbounded."""
    res, args = checked(*options)
    assert (res.steps, res.timeout) == (steps, timeout)
    assert res.scenario.name == 'case5' and res.scenario.L == 5


def test_validation_leaves_args_alone_and_is_frozen():
    """The result is a frozen value; the parsed options are not written into."""
    res, args = checked('--L', '2')
    assert args.timeout is None and not hasattr(args, 'fault_events')
    assert res.scenario.L == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.timeout = 1.0


@pytest.mark.parametrize('text, spec', [
    ('3@10', (3, 10, None)), ('3@10:1', (3, 10, 1)), ('1@1:0', (1, 1, 0)),
])
def test_kill_spec(text, spec):
    """--kill I@K and I@K:R parse into (sensor, step, round or None)."""
    assert cli._kill_spec(text) == spec


@pytest.mark.parametrize('text', ['3', '@10', '3@', 'x@1', '0@1', '3@0', '3@1:-1', '3@1:x'])
def test_kill_spec_refused(text):
    """Malformed --kill values are usage errors naming the expected form."""
    with pytest.raises(CliError) as info:
        launch.build_parser().parse_args([CASE5, '--kill', text])
    assert 'expected SENSOR@STEP or SENSOR@STEP:ROUND' in str(info.value)
    assert info.value.status == 2


@pytest.mark.parametrize('options, message', [
    (('--kill', '9@1'), '--kill: sensor 9 is not in 1..5'),
    (('--kill', '1@31'), '--kill: step 31 is after the last step 30'),
    (('--steps', '5', '--kill', '1@6'), '--kill: step 6 is after the last step 5'),
    (('--kill', '1@3:5'), '--kill: round 5 is not in 0..4 (L = 5)'),
    (('--L', '2', '--kill', '1@3:2'), '--kill: round 2 is not in 0..1 (L = 2)'),
    (('--kill', '1@3:0', '--kill', '1@4'), '--kill: sensor 1@3:0 must be its only kill'),
    (('--kill', '1@3', '--sensors-per-process', '2'),
     '--kill: needs one process per sensor (--sensors-per-process 1)'),
    (('--restart-after', '1', '--sensors-per-process', '2'),
     '--restart-after: needs one process per sensor (--sensors-per-process 1)'),
    (('--mode', 'rate', '--rate', '0', '--steps', '0'),
     '--rate 0 (all steps at once) needs --steps > 0'),
    (('--mode', 'rate', '--rate', '0', '--steps', '10001'),
     '--rate 0 (all steps at once) needs --steps <= 10000, not 10001: a sensor drops'),
    (('--plot', 'out.jpg'), "--plot: expected a file name ending in .png, got 'out.jpg'"),
    (('--namespace', 'cmdf'), '--namespace: expected an absolute ROS namespace'),
    (('--params-file', '/nonexistent/p.yaml'), '--params-file: no such file'),
    (('--record', '/nonexistent/r.jsonl'), '--record: no such directory: /nonexistent'),
])
def test_validation_refuses(options, message):
    """Every inconsistent option is one usage error (exit 2) before anything starts."""
    err = refused(*options)
    assert str(err).startswith(message), str(err)
    assert err.status == 2


def test_kills_that_fit_are_accepted():
    """Kills inside the run: any step up to the last, rounds below L, unbounded runs."""
    res, args = checked('--kill', '5@30', '--kill', '2@3:4', '--restart-after', '0.5')
    assert args.kill == [(5, 30, None), (2, 3, 4)]
    res, _ = checked('--steps', '0', '--kill', '1@1000')
    assert res.steps == 0


def test_invalid_scenario_is_one_line(tmp_path):
    """A scenario the loader refuses is a usage error with its message."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: x\n')
    with pytest.raises(CliError) as info:
        launch.validate(launch.build_parser().parse_args([str(bad)]))
    assert info.value.status == 2 and '\n' not in str(info.value)


def test_main_reports_an_unwritable_record(tmp_path, capsys):
    """A record path that is a directory fails before any child starts (exit 2)."""
    rc = launch.main([CASE5, '--record', str(tmp_path), '--domain-id', '0'])
    err = capsys.readouterr().err
    assert rc == 2
    last = err.splitlines()[-1]
    assert last.startswith(f'cmdf-launch: error: --record: cannot write {tmp_path}'), err


def _record_line():
    """Return a last record line of three sensors: one silent, one killed, one in error."""
    ind = {'sigma': [[1.0, 0.0], [0.0, 2.0]], 'sigma_f': [[2.0, 0.0], [0.0, 2.0]],
           'sigma_t': [[3.0, 0.0], [0.0, 3.0]]}
    return {'k': 9, 'indices': {'1': ind, '2': ind, '10': ind},
            'stats': {'1': {'mse': 0.5, 'nees': 1.0, 'nees_t': 2.0, 'level': 0},
                      '10': {'mse': None, 'nees': None, 'nees_t': None, 'level': 2}}}


def test_summary_rows():
    """One row per sensor in id order; level names from the codec; faults after the status."""
    rows = report.summary_rows(_record_line(), {2: ['killed@4', 'restarted']})
    assert [r['id'] for r in rows] == [1, 2, 10]
    assert [r['status'] for r in rows] == ['OK', 'silent (killed@4, restarted)', 'ERROR']
    assert [r['faults'] for r in rows] == ['', 'killed@4, restarted', '']
    assert rows[0]['trace_sigma'] == 3.0 and rows[0]['trace_sigma_t'] == 6.0
    assert rows[0]['relation'] == 'Sigma <= Sigma^f <= Sigma^t'
    assert list(rows[0]) == ['id', 'trace_sigma', 'trace_sigma_f', 'trace_sigma_t', 'mse',
                             'nees', 'nees_t', 'nees_expected', 'status', 'relation', 'faults',
                             'reason']
    text = report.render(rows, 9)
    assert text.startswith('indices at k = 9 (posteriors)')
    assert 'silent (killed@4, restarted)' in text


def test_steps_per_s():
    """Steps per second from the slowest sensor's stamps, step 1 excluded."""
    records = [{'estimates': {'1': {'stamp': 10.0 + k}, '2': {'stamp': 10.0 + 2 * k}}}
               for k in range(5)]
    assert report.steps_per_s(records) == pytest.approx(4 / 8)
    assert report.steps_per_s(records[:1]) is None
    assert report.steps_per_s([{}, {}]) is None


def test_python_m_launch_help():
    """`python -m cmdf_ros.tools.launch --help` prints the usage and exits 0."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, '-m', 'cmdf_ros.tools.launch', '--help'],
                          capture_output=True, text=True, env=env, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith('usage: cmdf-launch ')
    assert '--kill I@K[:R]' in proc.stdout and proc.stderr == ''
