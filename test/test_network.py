"""
The CMDF network over real DDS: separate processes started by cmdf-launch, no mock transport.

Every run has its own ROS domain (held with the launcher's lock), host-only discovery and its
logs under the test's tmp directory; every child has a timeout and is stopped in `finally`.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

from cmdf_ros.core.indices import index_recursion
from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.core.simulate import simulate
from cmdf_ros.core.steady import steady_state
import netutil
from netutil import assert_close
import pytest

pytestmark = pytest.mark.network

STEPS = 25
RUN_TIMEOUT = 150.0
BROKEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'scenarios_broken')
FAULTS = ('dropped', 'duplicate', 'stale', 'mixed', 'foreign', 'malformed', 'degraded',
          'forged')
NODES = ('plant', 'sensor', 'sensor_group', 'monitor', 'drivers', 'recorder')
PREFIXED = ('cmdf-plant', 'cmdf-sensor', 'cmdf-sensor-group', 'cmdf-monitor', 'cmdf-drivers',
            'cmdf-recorder', 'cmdf-launch', 'cmdf-echo', 'cmdf-analyze', 'cmdf-replay')


def _check_run(rc, out, err, record, name, L, seed, steps):
    """Check one finished cmdf-launch run against the core; return its records."""
    assert rc == 0, f'cmdf-launch {name} L={L} failed ({rc}):\n{out}\n{err}'
    scenario = load_scenario(netutil.scenario_path(name)).with_L(L)
    records = netutil.read_record(record)
    netutil.check_against_core(records, scenario, steps)
    # The plant draws exactly what the offline simulation draws from the same seed.
    truth, meas = simulate(scenario, steps, seed)
    assert_close([r['truth'] for r in records], truth[1:], 'truth')
    for r, ys in zip(records, meas):
        for i, y in enumerate(ys, start=1):
            assert_close(r['measurements'][str(i)], y, f'y_{i}')
    for key, est in records[-1]['estimates'].items():
        faults = {c: est['counters'][c] for c in FAULTS if est['counters'][c]}
        assert not faults, f'sensor {key}: {faults}'
        assert est['counters']['rounds'] == steps * L
    return records


@pytest.mark.parametrize('L, preload', [(1, True), (3, False), (5, True)],
                         ids=['L1', 'L3-no-preload', 'L5'])
def test_two_networks_at_once_equal_the_core_runner(tmp_path, L, preload):
    """
    case5 and cv2d run at the same time, each in its own domain, with the same topic names.

    The nodes are forks of the launcher's preload server, or (--no-preload) new interpreters.

    At every step every sensor's x_hat and Sigma^f equal core.cmdf.run_network on the recorded
    measurements to 1e-9 relative, and no protocol counter moved: the other network's traffic
    (n = 1 against n = 4) never reached this one.
    """
    runs = {'case5': 11, 'cv2d': 12}
    procs = {}
    with netutil.domain() as dom_a, netutil.domain() as dom_b:
        try:
            for (name, seed), dom in zip(runs.items(), (dom_a, dom_b)):
                record = tmp_path / f'{name}.jsonl'
                argv = netutil.launch_argv(name, STEPS, record, dom, seed=seed, L=L,
                                           timeout=RUN_TIMEOUT,
                                           extra=[] if preload else ['--no-preload'])
                env = netutil.ros_env(dom, tmp_path / f'log_{name}')
                procs[name] = (netutil.start(argv, env), record)
            results = {name: netutil.finish(p, RUN_TIMEOUT + 30) + (record,)
                       for name, (p, record) in procs.items()}
        finally:
            for p, _ in procs.values():
                netutil.stop(p)
    for name, (rc, out, err, record) in results.items():
        _check_run(rc, out, err, record, name, L, runs[name], STEPS)
        # Each node's ROS log file (ROS_LOG_DIR) ends with its last line, though the run is
        # shorter than the 5 s after which rcl's logging flushes it (nodes.logfile).
        logged = netutil.ros_log_lines(tmp_path / f'log_{name}')
        N = load_scenario(netutil.scenario_path(name)).N
        last = {'plant': f'done: {STEPS} steps', 'monitor': f'done: {STEPS} steps'}
        last.update({f'sensor_{i}': f'done after step {STEPS}' for i in range(1, N + 1)})
        for node, text in last.items():
            assert any(line.startswith(text) for line in logged.get(node, ())), (
                name, node, logged.get(node, [])[-3:], sorted(logged))


def test_monitor_publishes_the_offline_indices(tmp_path):
    """
    monitor/indices (read with cmdf-echo) equal core.indices.index_recursion; also steady.

    The network runs in the namespace /cmdf_test, so this also checks that every topic name
    is relative (monitor/indices becomes /cmdf_test/monitor/indices).
    """
    name, steps, ns = 'cv2d', 20, '/cmdf_test'
    scenario = load_scenario(netutil.scenario_path(name))
    N = scenario.N
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        echo = [sys.executable, '-m', 'cmdf_ros.tools.echo', '--domain-id', str(dom),
                '--timeout', str(RUN_TIMEOUT)]
        procs = []
        try:
            procs.append(netutil.start(echo + [f'{ns}/monitor/indices', '--count',
                                               str(N * steps)], env))
            procs.append(netutil.start(echo + [f'{ns}/monitor/steady', '--count', '1'], env))
            procs.append(netutil.start(echo + ['/diagnostics', '--count', '1'], env))
            # The monitor waits for the /diagnostics and monitor/steady readers too (the
            # network may be done before a new interpreter has matched them: seen in CI for
            # both, latched or not), and publishes no periodic status meanwhile, which the
            # reader, --count 1, would leave after.
            params = tmp_path / 'diag.yaml'
            # Fully qualified: a bare 'monitor:' matches a monitor in / only (seen in CI).
            params.write_text(f'{ns}/monitor:\n  ros__parameters:\n'
                              '    diagnostics_period: 600.0\n    steady_subscribers: 1\n')
            argv = netutil.launch_argv(name, steps, record, dom, timeout=RUN_TIMEOUT,
                                       extra=['--namespace', ns, '--indices-subscribers', '1',
                                              '--diagnostics-subscribers', '1',
                                              '--params-file', str(params)])
            procs.append(netutil.start(argv, env))
            rc, out, err = netutil.finish(procs[3], RUN_TIMEOUT + 30)
            assert rc == 0, f'cmdf-launch failed ({rc}):\n{out}\n{err}'
            echoed = [netutil.finish(p, 30) for p in procs[:3]]
        finally:
            for p in procs:
                netutil.stop(p)
    topics = ('monitor/indices', 'monitor/steady', '/diagnostics')
    for topic, (erc, eout, eerr) in zip(topics, echoed):
        got = len(netutil.yaml_docs(eout))
        assert erc == 0, f'cmdf-echo of {topic} failed ({erc}), {got} messages: {eerr}'
    msgs = netutil.yaml_docs(echoed[0][1])
    assert len(msgs) == N * steps
    rec = index_recursion(scenario, steps)
    seen = set()
    for m in msgs:
        assert m['layout'] == 'indices'
        k, i = m['step'], m['sender']
        seen.add((k, i))
        for key in ('sigma', 'sigma_f', 'sigma_t'):
            assert_close(m[key], getattr(rec, key)[k - 1, i - 1], f'{key} k={k} sensor {i}')
        assert m['stats']['sigma_f_rel_err'] < 1e-12
    assert seen == {(k, i) for k in range(1, steps + 1) for i in range(1, N + 1)}
    records = netutil.read_record(record)
    for r in records:
        for key, ind in r['indices'].items():
            assert_close(ind['sigma_t'], rec.sigma_t[r['k'] - 1, int(key) - 1], 'record sigma_t')
    steady = netutil.yaml_docs(echoed[1][1])[0]
    ss = steady_state(scenario)
    assert steady['available'] == 1
    for key in ('sigma', 'sigma_f', 'sigma_t', 'sigma_t_prior'):
        assert_close(steady[key], getattr(ss, key), f'steady {key}')
    assert_close(steady['trace_bound'], ss.trace_bound, 'trace_bound')
    # /diagnostics is global: the statuses name the network's namespace.
    diag = netutil.yaml_docs(echoed[2][1])[0]
    assert [s['name'] for s in diag['status']] == [f'cmdf_test/cmdf/sensor_{i}'
                                                   for i in range(1, N + 1)]


def test_300_steps_lose_no_round_and_mix_none(tmp_path):
    """A 300-step case5 run: every counter in the final /diagnostics is zero, all OK."""
    name, steps = 'case5', 300
    scenario = load_scenario(netutil.scenario_path(name))
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        echo = netutil.start([sys.executable, '-m', 'cmdf_ros.tools.echo', '/diagnostics',
                              '--domain-id', str(dom), '--timeout', str(RUN_TIMEOUT)], env)
        try:
            # The echo listens before step 1: a fast run can be over before it matches.
            argv = netutil.launch_argv(name, steps, record, dom, seed=5, timeout=RUN_TIMEOUT,
                                       extra=['--diagnostics-subscribers', '1'])
            rc, out, err = netutil.finish(netutil.start(argv, env), RUN_TIMEOUT + 30)
        finally:
            netutil.stop(echo)
        _, diag_out, diag_err = netutil.finish(echo, 10)
    _check_run(rc, out, err, record, name, scenario.L, 5, steps)
    final = [d for d in netutil.yaml_docs(diag_out)
             if all(s['values'].get('step') == str(steps) for s in d['status'])]
    assert final, f'no /diagnostics of step {steps}; cmdf-echo stderr: {diag_err}'
    statuses = final[-1]['status']
    assert sorted(s['hardware_id'] for s in statuses) == [f'sensor_{i}' for i in range(1, 6)]
    for s in statuses:
        # With F = 2 the truth has grown like 2^300: float64 rounding, not noise, is all the
        # innovations hold, and the truth-free check says so (rightly); nothing else may warn.
        assert s['level'] == 'OK' or (s['level'] == 'WARN'
                                      and s['message'].startswith('innovations')), s
        for c in FAULTS:
            assert s['values'][c] == '0', (s['name'], c, s['values'][c])
        assert s['values']['rounds'] == str(steps * scenario.L)
        assert s['values']['late_estimates'] == '0'


def _one_line_error(res, prog):
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    ours = [line for line in lines if line.startswith(f'{prog}: error: ')]
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert len(ours) == 1 and 'Traceback' not in res.stderr, res.stderr
    return ours[0]


def test_installed_layout_resolves_like_ros2_run(tmp_path):
    """<prefix>/lib/cmdf_ros/<exe> via ament_index, bin/ prefixed only, the sensor's error."""
    env = netutil.ros_env(0, tmp_path / 'log')
    env.pop('PYTHONPATH')                         # the installed package, as ros2 run would
    env['AMENT_PREFIX_PATH'] = sys.prefix
    with netutil.domain() as dom:
        env['ROS_DOMAIN_ID'] = str(dom)
        code = ('from ament_index_python.packages import get_package_prefix; '
                'print(get_package_prefix("cmdf_ros"))')
        res = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                             text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        prefix = res.stdout.strip()
        for exe in NODES + PREFIXED:
            path = os.path.join(prefix, 'lib', 'cmdf_ros', exe)
            assert os.path.isfile(path) and os.access(path, os.X_OK), path
        # On PATH (the prefix's bin/): the prefixed names only, never the generic ones.
        for exe in PREFIXED:
            assert os.access(os.path.join(prefix, 'bin', exe), os.X_OK), exe
        for exe in NODES:
            assert not os.path.exists(os.path.join(prefix, 'bin', exe)), exe
        broken = os.path.join(BROKEN, 'disconnected.yaml')
        res = subprocess.run([os.path.join(prefix, 'lib', 'cmdf_ros', 'sensor'), '--ros-args',
                              '-p', f'scenario:={broken}', '-p', 'sensor_id:=1'],
                             env=env, capture_output=True, text=True, timeout=60)
    line = _one_line_error(res, 'sensor')
    assert 'topology' in line, line


@pytest.mark.parametrize('module, prog, args, expect', [
    ('cmdf_ros.nodes.sensor', 'sensor', ['-p', 'scenario:={broken}/duplicate_key.yaml',
                                         '-p', 'sensor_id:=1'], 'duplicate key'),
    ('cmdf_ros.nodes.sensor', 'sensor', ['-p', 'scenario:={case5}', '-p', 'sensor_id:=9'],
     'sensor_id: must be in 1..5'),
    # An integer for a float parameter is fine now (5 is 5.0); a string is not.
    ('cmdf_ros.nodes.sensor', 'sensor', ['-p', 'scenario:={case5}', '-p', 'sensor_id:=1',
                                         '-p', 'round_deadline:=soon'], 'round_deadline'),
    ('cmdf_ros.nodes.plant', 'plant', ['-p', 'scenario:={case5}', '-p', 'mode:=fast'],
     'mode: must be one of'),
    ('cmdf_ros.nodes.monitor', 'monitor', [], 'scenario: required'),
])
def test_nodes_reject_bad_input_with_one_line(tmp_path, module, prog, args, expect):
    """A bad scenario or parameter: status 2 and one line naming the field, no traceback."""
    subs = {'broken': BROKEN, 'case5': netutil.scenario_path('case5')}
    args = [a.format(**subs) for a in args]
    with netutil.domain() as dom:
        res = subprocess.run([sys.executable, '-m', module, '--ros-args'] + args,
                             env=netutil.ros_env(dom, tmp_path / 'log'), capture_output=True,
                             text=True, timeout=60)
    assert expect in _one_line_error(res, prog)


@pytest.mark.parametrize('args, expect', [
    (['{broken}/edge_self_loop.yaml'], 'topology.edges'),
    (['{case5}', '--plot', 'x.jpg'], '--plot'),
    (['{case5}', '--L', '-1'], '--L'),
    (['{case5}', '--namespace', 'no_slash'], '--namespace'),
    (['{case5}', '--kill', '3'], '--kill'),
    (['{case5}', '--kill', '3@x'], '--kill'),
    (['{case5}', '--kill', '3@10:-1'], '--kill'),
    (['{case5}', '--kill', '9@10'], '--kill: sensor 9'),
    (['{case5}', '--kill', '3@10:5'], '--kill: round 5 is not in 0..4'),
    (['{case5}', '--kill', '3@10:1', '--kill', '3@20'], '--kill: sensor 3@10:1 must be'),
    (['{case5}', '--restart-after', '1', '--sensors-per-process', '2'],
     '--restart-after: needs one process per sensor'),
])
def test_launcher_validates_before_starting(tmp_path, args, expect):
    """cmdf-launch refuses bad input with one line before any child starts."""
    subs = {'broken': BROKEN, 'case5': netutil.scenario_path('case5')}
    argv = [sys.executable, '-m', 'cmdf_ros.tools.launch'] + [a.format(**subs) for a in args]
    with netutil.domain() as dom:
        res = subprocess.run(argv, env=netutil.ros_env(dom, tmp_path / 'log'),
                             capture_output=True, text=True, timeout=60)
    assert expect in _one_line_error(res, 'cmdf-launch')
    assert 'ROS_DOMAIN_ID' not in res.stderr       # nothing was started


def test_launcher_reports_a_failing_child(tmp_path):
    """A child that fails makes cmdf-launch stop the rest, name it and exit 1."""
    params = tmp_path / 'bad.yaml'
    # Valid for the launcher, rejected by the monitor (a tolerance must be >= 0).
    params.write_text('monitor:\n  ros__parameters:\n    sigma_f_rtol: -1.0\n')
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    with netutil.domain() as dom:
        argv = netutil.launch_argv('example1', 5, tmp_path / 'r.jsonl', dom, timeout=60,
                                   extra=['--params-file', str(params)])
        env = dict(netutil.ros_env(dom, tmp_path), TMPDIR=str(tmp))
        rc, out, err = netutil.finish(netutil.start(argv, env), 90)
    assert rc == 1, (rc, err)
    assert 'monitor exited with status 2' in err
    assert 'sigma_f_rtol' in err
    # After a failure the run folder stays, and the last line says where.
    kept = err.strip().splitlines()[-1]
    assert kept.startswith("cmdf-launch: the children's output and logs are kept in "), err
    folder = pathlib.Path(kept.rsplit(' ', 1)[1])
    assert folder.parent == tmp and 'sigma_f_rtol' in (folder / 'monitor.stderr').read_text()


@pytest.mark.parametrize('keep', [False, True], ids=['default', 'keep-logs'])
def test_a_run_leaves_no_file_in_the_temp_dir(tmp_path, keep):
    """
    A normal run removes its run folder (children's output, ROS logs); --keep-logs keeps it.

    The launcher gets a private TMPDIR and no ROS_LOG_DIR, so everything it would leave
    behind lands there; the shared memory of its nodes is cleaned too. The domain lock
    folder (cmdf_ros_domains, one small lock file per id) is meant to stay: it is how
    concurrent launchers keep off each other's ids.
    """
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    with netutil.domain() as dom:
        argv = netutil.launch_argv('example1', 5, tmp_path / 'r.jsonl', dom, timeout=60,
                                   extra=['--keep-logs'] if keep else [])
        env = dict(netutil.ros_env(dom, tmp_path), TMPDIR=str(tmp))
        env.pop('ROS_LOG_DIR')
        rc, out, err = netutil.finish(netutil.start(argv, env), 90)
    assert rc == 0, (rc, err)
    report = json.loads(out)
    assert report['steps'] == 5
    # Nor in shared memory: what the nodes' Fast DDS left in /dev/shm is removed at the end
    # (tools.launch.shm.clean_shm); the tool finds nothing left to clean.
    shm = netutil.shm_clean()
    assert '0 zombie ports cleaned' in shm and '0 zombie segments cleaned' in shm, shm
    left = sorted(p.name for p in tmp.iterdir() if p.name != 'cmdf_ros_domains')
    if not keep:
        assert left == [] and report['logs'] is None, (left, err)
        assert 'kept in' not in err
        return
    assert len(left) == 1 and left[0].startswith('cmdf_launch_'), left
    folder = tmp / left[0]
    assert report['logs'] == str(folder)
    assert err.strip().splitlines()[-1].endswith(f'logs are kept in {folder}'), err
    assert (folder / 'monitor.stderr').is_file() and (folder / 'ros_log').is_dir()


def _wait_for_lines(path, count, timeout, procs=()):
    """Wait until the record has `count` lines (or fail, naming a process that died)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for name, p in procs:
            assert p.poll() is None, f'{name} exited with {p.poll()}'
        if os.path.exists(path):
            with open(path) as f:
                if sum(1 for _ in f) >= count:
                    return
        time.sleep(0.1)
    raise AssertionError(f'{path}: fewer than {count} lines after {timeout} s')


def _last_statuses(path):
    """Return {hardware_id: status} of the last complete /diagnostics message in a file."""
    text = path.read_text() if path.exists() else ''
    # cmdf-echo ends each message with '---': whatever follows the last one may be partial.
    complete = text[:text.rfind('---')] if '---' in text else ''
    docs = netutil.yaml_docs(complete) if complete else []
    return {st['hardware_id']: st for st in docs[-1]['status']} if docs else {}


def test_silent_and_degraded_sensors_are_reported(tmp_path):
    """
    Kill sensor 3 of case5 in mid-run (rate mode): /diagnostics says ERROR for it (silent).

    Sensor 4, its neighbour, completes its rounds at the deadline without it: WARN, degraded
    (the weights it actually used are reported, so its Sigma^f still matches the analytic
    one). The others keep reporting. /diagnostics is polled until that state shows (bounded),
    so a slow machine delays the verdict instead of failing it.
    """
    from cmdf_ros.tools import launch

    record = str(tmp_path / 'rec.jsonl')
    params = tmp_path / 'p.yaml'
    params.write_text('/**:\n  ros__parameters:\n    round_deadline: 0.2\n'
                      '    silence_timeout: 3.0\n    diagnostics_period: 0.5\n')
    s = load_scenario(netutil.scenario_path('case5'))
    args = launch.build_parser().parse_args([
        netutil.scenario_path('case5'), '--steps', '0', '--mode', 'rate', '--rate', '20',
        '--params-file', str(params)])
    diag = tmp_path / 'diagnostics.yaml'
    procs = {}
    last = {}
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        try:
            with open(diag, 'w') as out_file:
                echo = subprocess.Popen(
                    [sys.executable, '-m', 'cmdf_ros.tools.echo', '/diagnostics',
                     '--domain-id', str(dom), '--timeout', '120'],
                    env=env, stdout=out_file, stderr=subprocess.DEVNULL, text=True)
            for name, argv in launch.node_commands(args, s, record):
                # stderr kept per child, so that a failure below can say what the node said.
                with open(tmp_path / f'{name}.err', 'w') as err_file:
                    procs[name] = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                                                   stderr=err_file)
            _wait_for_lines(record, 10, 60, procs.items())
            procs['sensor_3'].kill()
            end = time.monotonic() + 45.0
            while time.monotonic() < end:
                time.sleep(0.5)
                last = _last_statuses(diag)
                if (last.get('sensor_3', {}).get('level') == 'ERROR'
                        and last.get('sensor_4', {}).get('level') == 'WARN'):
                    break
        finally:
            netutil.stop(echo)
            for p in procs.values():
                netutil.stop(p)
    tail = (tmp_path / 'sensor_4.err').read_text()[-3000:]
    assert last, 'no /diagnostics received'
    assert last['sensor_3']['level'] == 'ERROR' and 'silent' in last['sensor_3']['message']
    assert last['sensor_4']['level'] == 'WARN', (last['sensor_4'], tail)
    assert 'degraded' in last['sensor_4']['message']
    assert int(last['sensor_4']['values']['degraded']) > 0
    for key in ('sensor_1', 'sensor_2', 'sensor_5'):
        assert 'silent' not in last[key]['message'], last[key]


def test_ctrl_c_stops_every_child(tmp_path):
    """SIGINT to cmdf-launch in mid-run: status 130, the table so far, no child left over."""
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        argv = netutil.launch_argv('example1', 0, record, dom, timeout=120,
                                   extra=['--mode', 'rate', '--rate', '20'])
        proc = netutil.start(argv, netutil.ros_env(dom, tmp_path / 'log'))
        try:
            _wait_for_lines(str(record), 5, 60)
            under = netutil.descendants(proc.pid)
            proc.send_signal(signal.SIGINT)
            rc, out, err = netutil.finish(proc, 30)
        finally:
            netutil.stop(proc)
    assert rc == 130, (rc, err)
    assert 'interrupted' in err
    assert '"sensors"' in out
    left = subprocess.run(['pgrep', '-f', str(record)], capture_output=True, text=True)
    assert left.stdout.strip() == '', f'children left: {left.stdout}'
    # Nor the preload server and its helpers.
    assert not netutil.wait_gone(under, 10)


def _nices(pid):
    """Return the niceness of every thread of process `pid` (/proc/<pid>/task/*/stat)."""
    out = []
    for tid in os.listdir(f'/proc/{pid}/task'):
        fields = netutil.stat_fields(f'{pid}/task/{tid}')
        if fields is not None:
            out.append(int(fields[16]))
    return out


def _lines(path):
    try:
        with open(path) as f:
            return sum(1 for _ in f)
    except FileNotFoundError:
        return 0


def test_the_monitor_is_niced_once_the_network_runs_not_before(tmp_path):
    """
    The monitor starts at the sensors' niceness, and runs niced after the first step.

    cmdf-launch adds MONITOR_NICE to every thread of it once the record has a step: the
    sensors' start barrier waits for the monitor's readers, so it must not start last.
    """
    from cmdf_ros.tools.launch.children import MONITOR_NICE

    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        argv = netutil.launch_argv('example1', 0, record, dom, timeout=120,
                                   extra=['--mode', 'rate', '--rate', '20'])
        proc = netutil.start(argv, netutil.ros_env(dom, tmp_path / 'log'))
        try:
            before = None
            end = time.monotonic() + 60
            while before is None and time.monotonic() < end:
                pid = netutil.node_pid('monitor', proc.pid)
                if pid is not None and not _lines(record):
                    nices = _nices(pid)
                    # Renicing waits for a record line: none yet, so none has happened.
                    if not _lines(record):
                        before = nices
                time.sleep(0.02)
            _wait_for_lines(str(record), 5, 60)
            after = _nices(netutil.node_pid('monitor', proc.pid))
            sensor = _nices(netutil.node_pid('sensor_1', proc.pid))
        finally:
            netutil.stop(proc)
    assert before and set(before) == {0}, before
    assert len(after) > 1 and set(after) == {MONITOR_NICE}, after
    assert set(sensor) == {0}, sensor


def test_every_node_dies_with_a_killed_launcher(tmp_path):
    """
    SIGKILL to cmdf-launch: no node, and no process of its preload server, outlives it.

    The nodes are forks of the server; each dies with the server, which ends with the
    launcher (preload._release_server). Without that a fork held the server up, and the
    nodes of a killed launcher ran on for ever.
    """
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        argv = netutil.launch_argv('example1', 0, record, dom, timeout=120,
                                   extra=['--mode', 'rate', '--rate', '20'])
        proc = netutil.start(argv, netutil.ros_env(dom, tmp_path / 'log'))
        try:
            _wait_for_lines(str(record), 5, 60)
            under = netutil.descendants(proc.pid)
            nodes = sorted(filter(None, map(netutil.node_name, under)))
            assert nodes == ['monitor', 'plant', 'sensor_1', 'sensor_2', 'sensor_3'], nodes
            parents = {netutil.parent_and_state(pid) for pid in under if netutil.node_name(pid)}
            assert all(p is None or p[0] != proc.pid for p in parents), 'not forks'
            proc.kill()
            proc.wait(10)
            left = netutil.wait_gone(under, 10)
        finally:
            netutil.stop(proc)
    assert not left, under
