"""
Bad input: malformed traffic into a running network, broken scenarios and parameters.

- A hostile participant (test/injector.py) publishes thousands of bad consensus and
  measurement messages into a running cv2d network: the estimates stay identical to an
  undisturbed run with the same seed, the drop counters move and every node exits 0.
- Every file of test/scenarios_broken, given to the plant, a sensor, the monitor and
  cmdf-launch, gives a non-zero status and exactly one line on stderr naming the field
  (the mapping of test_scenario.py), with no traceback; so do broken parameters.
"""

from concurrent.futures import ThreadPoolExecutor
import json
import os
import subprocess
import sys
import time

from cmdf_ros.core.scenario import load_scenario
import netutil
import pytest
from test_scenario import BROKEN
from test_scenario import BROKEN_EXPECTED

pytestmark = pytest.mark.network

HERE = os.path.dirname(os.path.abspath(__file__))
INJECTOR = os.path.join(HERE, 'injector.py')
RUN_TIMEOUT = 150.0
# Rate mode for the forged run: dropping forged traffic costs the sensors next to nothing, and
# a lockstep run of 60 steps can be over before the injector's readers have matched (it
# creates them once every sensor is ready); the estimates of the two modes are the same.
RATE = ['--mode', 'rate', '--rate', '15']
HOLD_STEP = 3
"""The step the plant holds before until the injector sees the traffic (its resume file)."""

MODULES = {
    'plant': ['cmdf_ros.nodes.plant'],
    'sensor': ['cmdf_ros.nodes.sensor'],
    'monitor': ['cmdf_ros.nodes.monitor'],
    'sensor_group': ['cmdf_ros.nodes.sensor_group', '--ids', '1-2'],
}


# Injected traffic -----------------------------------------------------------------------------

def _launch(tmp_path, tag, dom, steps, seed, injector_count=0, auth=False, extra=()):
    """Run cv2d under cmdf-launch (with the injector beside it); return (records, report)."""
    record = tmp_path / f'{tag}.jsonl'
    env = netutil.ros_env(dom, tmp_path / f'log_{tag}')
    argv = netutil.launch_argv('cv2d', steps, record, dom, seed=seed, timeout=RUN_TIMEOUT,
                               extra=([] if auth else ['--no-auth']) + list(extra))
    procs = []
    try:
        if injector_count:
            # The plant holds before step HOLD_STEP until the injector's spies have matched:
            # the network (forks of a preloaded server) starts sooner than the injector (a
            # new interpreter) and could otherwise run every step before it sees one (seen).
            params = tmp_path / f'hold_{tag}.yaml'
            params.write_text(f"plant:\n  ros__parameters:\n    hold_steps: '{HOLD_STEP}'\n"
                              f"    hold_dir: '{tmp_path}'\n")
            argv += ['--params-file', str(params)]
            procs.append(netutil.start(
                [sys.executable, INJECTOR, netutil.scenario_path('cv2d'), '--count',
                 str(injector_count), '--per-step', str(2 * injector_count // steps),
                 '--seed', str(seed), '--timeout', str(RUN_TIMEOUT),
                 '--resume', str(tmp_path / f'resume_{HOLD_STEP}')]
                + (['--forge'] if auth else []), env))
        procs.append(netutil.start(argv, env))
        rc, out, err = netutil.finish(procs[-1], RUN_TIMEOUT + 30)
        report = None
        if injector_count:
            irc, iout, ierr = netutil.finish(procs[0], 60)
            assert irc == 0, f'injector failed ({irc}):\n{ierr}'
            report = json.loads(iout.strip().splitlines()[-1])
    finally:
        for p in procs:
            netutil.stop(p)
    assert rc == 0, f'cmdf-launch {tag} failed ({rc}):\n{out}\n{err}'
    return netutil.read_record(record), report


def test_injected_bad_traffic_changes_no_estimate(tmp_path):
    """
    Thousands of bad messages during a run: estimates equal the undisturbed run bit for bit.

    The network runs without authentication (--no-auth): every message reaches the codec,
    whose checks are what this test is about.

    The injector sends stale steps, replays of real messages, rounds >= L, steps far ahead,
    senders that do not match the topic, NaN/Inf, wrong dims and labels, cut, padded and
    garbage bytes, absurd sizes, and traffic on topics of sensors that do not exist. Not
    sent: well-formed messages of current or future steps on a real sensor's topic, which
    nothing can tell from the real ones without authentication (the next test).
    """
    # Lockstep: every sensor is within a step of the traffic the injector sees, so what it
    # sends as stale is stale for all (in rate mode a lagging sensor may still be at that
    # step: then it is a well-formed forged message, the next test's case). 200 steps: the
    # injector sends 2 * count / steps a step, so its count is out by about step 100.
    steps, seed, count = 200, 21, 3000
    scenario = load_scenario(netutil.scenario_path('cv2d'))
    with netutil.domain() as dom:
        clean, _ = _launch(tmp_path, 'clean', dom, steps, seed)
    with netutil.domain() as dom:
        began = time.monotonic()
        dirty, report = _launch(tmp_path, 'dirty', dom, steps, seed, injector_count=count)
        seconds = time.monotonic() - began
    assert report['total'] >= 2000, report
    netutil.check_against_core(dirty, scenario, steps)
    assert [r['measurements'] for r in dirty] == [r['measurements'] for r in clean]
    for a, b in zip(dirty, clean):
        for key in b['estimates']:
            # JSON floats are written with repr precision: equality is bit for bit.
            assert a['estimates'][key]['x'] == b['estimates'][key]['x'], (a['k'], key)
            assert a['estimates'][key]['sigma_f'] == b['estimates'][key]['sigma_f']
    totals = dict.fromkeys(('malformed', 'foreign', 'stale', 'duplicate'), 0)
    for key, est in dirty[-1]['estimates'].items():
        c = est['counters']
        for name in totals:
            totals[name] += c[name]
        # Nothing was lost or replaced: the bad traffic never stood in for a real pair.
        assert c['dropped'] == 0 and c['degraded'] == 0 and c['mixed'] == 0, (key, c)
        assert c['rounds'] == steps * scenario.L
    print(f'injected {report["total"]} messages ({len(report["kinds"])} kinds) in '
          f'{seconds:.1f} s; counted by the sensors: {totals}')
    # A replay is a duplicate only if it reaches a sensor still collecting that round, and
    # stale otherwise: which one is a race (under load, always stale), so the network test
    # asks only that replays and stale steps were counted; test_protocol counts duplicates.
    for name in ('malformed', 'foreign', 'stale'):
        assert totals[name] > 0, (name, totals, report)


def test_forged_traffic_changes_no_estimate(tmp_path):
    """
    Well-formed forged messages into an authenticated run: estimates equal the undisturbed run.

    cmdf-launch gives each run its own key and run id. The injector sends consensus
    messages of the current and next steps with plausible U, V (untagged, with a zero tag,
    tagged with another key, and real messages moved to another sensor's topic), forged
    measurements and forged estimates. Without authentication such traffic moved a case5
    run's estimates by 99% (NOTES); here every sensor counts them forged and uses none.
    """
    steps, seed, count = 60, 23, 2000
    scenario = load_scenario(netutil.scenario_path('cv2d'))
    with netutil.domain() as dom:
        clean, _ = _launch(tmp_path, 'clean', dom, steps, seed, auth=True, extra=RATE)
    with netutil.domain() as dom:
        dirty, report = _launch(tmp_path, 'forged', dom, steps, seed, injector_count=count,
                                auth=True, extra=RATE)
    assert report['total'] >= 1000, report
    assert {'forged_untagged', 'forged_zero_tag', 'forged_other_key', 'forged_measurement',
            'forged_estimate', 'forged_moved'} <= set(report['kinds']), report
    netutil.check_against_core(dirty, scenario, steps)
    for a, b in zip(dirty, clean):
        for key in b['estimates']:
            assert a['estimates'][key]['x'] == b['estimates'][key]['x'], (a['k'], key)
            assert a['estimates'][key]['sigma_f'] == b['estimates'][key]['sigma_f']
    forged = 0
    for key, est in dirty[-1]['estimates'].items():
        c = est['counters']
        forged += c['forged']
        assert c['dropped'] == 0 and c['degraded'] == 0 and c['mixed'] == 0, (key, c)
        assert c['rounds'] == steps * scenario.L
    assert all(r['estimates'][k]['counters']['forged'] == 0 for r in clean
               for k in r['estimates'])
    print(f'forged {report["total"]} messages ({len(report["kinds"])} kinds); counted forged '
          f'by the sensors: {forged}')
    assert forged > 0, report
    # Every sensor that counted forged messages said so in its log, throttled (nodes.
    # logthrottle): a line at most every 5 s of the run, not one a message.
    said = {}
    for path in (tmp_path / 'log_forged').iterdir():
        text = path.read_text(errors='replace')
        for key in dirty[-1]['estimates']:
            if f'[sensor_{key}]' in text:
                said[key] = said.get(key, 0) + text.count('without a valid authentication tag')
    seconds = dirty[-1]['estimates']['1']['stamp'] - dirty[0]['estimates']['1']['stamp']
    for key, est in dirty[-1]['estimates'].items():
        if est['counters']['forged']:
            assert 1 <= said.get(key, 0) <= seconds / 5 + 2, (key, said, seconds)


# Broken scenarios and parameters ------------------------------------------------------------

def _run_one(argv, env):
    began = time.monotonic()
    res = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    return res, time.monotonic() - began


def _check_one_line(res, prog, field):
    assert res.returncode not in (0, None), (prog, res.returncode, res.stderr)
    assert 'Traceback' not in res.stderr, res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) == 1, (prog, res.stderr)
    assert lines[0].startswith(f'{prog}: error: '), lines
    assert field in lines[0], (field, lines[0])


def test_every_broken_scenario_through_every_executable(tmp_path):
    """44 broken files x (plant, sensor, monitor, cmdf-launch): status != 0, one line."""
    jobs = []
    for name, (field, _) in sorted(BROKEN_EXPECTED.items()):
        path = str(BROKEN / f'{name}.yaml')
        field = path if field is None else field
        for prog, module in MODULES.items():
            if prog == 'sensor_group':
                continue
            argv = [sys.executable, '-m'] + module + ['--ros-args', '-p', f'scenario:={path}',
                                                      '-p', 'sensor_id:=1']
            jobs.append((prog, field, argv))
        jobs.append(('cmdf-launch', field,
                     [sys.executable, '-m', 'cmdf_ros.tools.launch', path]))
    began = time.monotonic()
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        with ThreadPoolExecutor(max_workers=3) as pool:
            results = list(pool.map(lambda job: _run_one(job[2], env), jobs))
    seconds = time.monotonic() - began
    for (prog, field, argv), (res, _) in zip(jobs, results):
        _check_one_line(res, prog, field)
    slowest = max(t for _, t in results)
    print(f'{len(jobs)} runs in {seconds:.1f} s (3 at a time; slowest {slowest:.2f} s)')


@pytest.mark.parametrize('prog, args, field', [
    ('sensor', ['-p', 'sensor_id:=0'], 'sensor_id'),
    ('sensor', ['-p', 'sensor_id:=-3'], 'sensor_id'),
    ('sensor', ['-p', 'sensor_id:=7'], 'sensor_id'),
    ('sensor', ['-p', 'sensor_id:=abc'], 'sensor_id'),
    ('sensor', ['-p', 'sensor_id:=1', '-p', 'round_deadline:=-2.0'],
     'round_deadline: must be -1 (auto) or >= 0'),
    ('sensor', ['-p', 'sensor_id:=1', '-p', 'round_deadline:=soon'], 'round_deadline'),
    ('sensor', ['-p', 'sensor_id:=1.0'], 'sensor_id'),
    ('sensor', ['-p', 'sensor_id:=1', '-p', 'consensus_rounds:=-2'], 'consensus_rounds'),
    ('sensor', ['-p', 'sensor_id:=1', '-p', 'steps:=1.5'], 'steps'),
    ('sensor', ['-p', 'sensor_id:=1', '-p', "kill_at:='10'"], 'kill_at'),
    ('sensor', ['-p', 'sensor_id:=1', '-p', "kill_at:='10:3'"], 'kill_at: round 3'),
    ('plant', ['-p', 'mode:=fast'], 'mode'),
    ('plant', ['-p', 'mode:=3'], 'mode'),
    ('plant', ['-p', 'seed:=-5'], 'seed'),
    ('plant', ['-p', 'rate:=-1.0'], 'rate'),
    ('plant', ['-p', 'mode:=rate', '-p', 'rate:=0.0', '-p', 'steps:=10001'],
     'rate: 0 (all steps at once) needs steps <= 10000, not 10001'),
    ('plant', ['-p', 'wait_for_monitor:=maybe'], 'wait_for_monitor'),
    ('plant', ['-p', 'ready_timeout:=-1.0'], 'ready_timeout'),
    ('monitor', ['-p', 'sigma_f_rtol:=-1.0'], 'sigma_f_rtol'),
    ('monitor', ['-p', 'diagnostics_period:=0.0'], 'diagnostics_period'),
    ('monitor', ['-p', 'record:=/nonexistent/dir/r.jsonl'], 'record'),
    # Within the largest lag (2) of core.consistency.ConsistencyMonitor: refused at the start,
    # not when the monitor makes its checks after its ready flag (test_datacheck: the same).
    ('monitor', ['-p', 'consistency_window:=2'], 'consistency_window: must be 0 (none) or >= 3'),
    ('sensor_group', ['-p', 'round_deadline:=-2.0'], 'round_deadline: must be -1 (auto)'),
    ('sensor_group', ['-p', 'steps:=x'], 'steps'),
    ('sensor', ['-p', 'sensor_id:=1', '-p', 'auth_key_file:=/nonexistent/key'],
     'auth_key_file: /nonexistent/key: cannot read the key file'),
    ('plant', ['-p', 'auth_key_file:={world_readable}'], 'readable by others'),
    ('monitor', ['-p', 'auth_key_file:={short}'], 'the key file has 4 bytes'),
])
def test_broken_parameters(tmp_path, prog, args, field):
    """A bad -p value: status != 0 and one line on stderr naming the parameter."""
    case = netutil.scenario_path('cv2d')
    keys = {'world_readable': tmp_path / 'open.key', 'short': tmp_path / 'short.key'}
    keys['world_readable'].write_bytes(bytes(32))
    keys['world_readable'].chmod(0o644)
    keys['short'].write_bytes(b'1234')
    keys['short'].chmod(0o600)
    args = [a.format(**keys) for a in args]
    argv = ([sys.executable, '-m'] + MODULES[prog] + ['--ros-args', '-p', f'scenario:={case}']
            + args)
    with netutil.domain() as dom:
        res, _ = _run_one(argv, netutil.ros_env(dom, tmp_path / 'log'))
    _check_one_line(res, prog, field)


@pytest.mark.parametrize('ids, problem', [('0-3', 'bad range'), ('x', 'expected ids'),
                                          ('5-2', 'bad range'), ('1-9', '--ids: sensor 9')])
def test_sensor_group_rejects_bad_ids(tmp_path, ids, problem):
    """sensor_group --ids: one line, status 2 (ids beyond N are caught by the sensor check)."""
    argv = [sys.executable, '-m', 'cmdf_ros.nodes.sensor_group', '--ids', ids, '--ros-args',
            '-p', f'scenario:={netutil.scenario_path("cv2d")}']
    with netutil.domain() as dom:
        res, _ = _run_one(argv, netutil.ros_env(dom, tmp_path / 'log'))
    _check_one_line(res, 'sensor_group', problem)
    assert res.returncode == 2


def test_a_node_that_is_done_exits_even_if_shutdown_hangs():
    """The exit watchdog: done, then stuck (here: sleeping) -> exits with its status anyway."""
    code = ('import time, types\n'
            'from cmdf_ros.nodes import common\n'
            'common.EXIT_GRACE = 0.2\n'
            "common._exit_watchdog('sensor', types.SimpleNamespace(exit_code=3))\n"
            'time.sleep(30)\n')
    began = time.monotonic()
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=20, cwd=netutil.REPO)
    assert res.returncode == 3 and time.monotonic() - began < 15
    assert 'sensor: warning: shutdown did not finish within 0.2 s' in res.stderr


def test_a_float_parameter_takes_an_integer_and_a_wrong_type_is_named():
    """`-p round_deadline:=5` is 5.0; a string or a float for an integer is refused by name."""
    from cmdf_ros.nodes.params import _typed
    from cmdf_ros.nodes.params import ParamError

    assert _typed('round_deadline', 5, float) == 5.0
    assert isinstance(_typed('round_deadline', 5, float), float)
    assert _typed('steps', 7, int) == 7
    for name, value, kind, shown in (('round_deadline', 'soon', float, 'a number'),
                                     ('steps', 1.5, int, 'an integer'),
                                     ('wait_for_monitor', 1, bool, 'true or false'),
                                     ('round_deadline', True, float, 'a number')):
        with pytest.raises(ParamError, match=f'^{name}: expected {shown}, got'):
            _typed(name, value, kind)
