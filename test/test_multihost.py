"""
The CMDF network spread over emulated hosts gives the same numbers as on one host.

Case 5 (5 sensors, tree 1-2, 2-4, 3-4, 4-5, L = 5), 30 steps, one seed. Three network
namespaces on one bridge stand for three machines:

    host 0: plant, monitor        host 1: sensors 1, 3, 5        host 2: sensors 2, 4

so the links 1-2, 3-4 and 4-5 cross hosts (UDP) and 2-4 stays inside host 2. Every child is
started with exactly the argv and environment cmdf-launch gives it (`node_commands`,
`child_env`), except for discovery: inside the namespaces either the default range (SUBNET,
multicast on the bridge) or LOCALHOST plus ROS_STATIC_PEERS naming the other hosts. The
monitor writes the record (its `record` parameter). The estimates must equal those of a
cmdf-launch run on the host (LOCALHOST) with the same seed, and core.cmdf.run_network applied
to the recorded measurements, to 1e-9 relative.
"""

import os
import signal
import subprocess
import sys
import time

from cmdf_ros.core.cmdf import run_network
from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.protocol.record import read_record
from cmdf_ros.tools import launch
from netns import EmulatedHosts
from netns import netns_unavailable_reason
import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIO = os.path.join(REPO, 'config', 'scenarios', 'case5.yaml')
STEPS = 30
SEED = 7
RTOL = 1e-9
RUN_TIMEOUT = 120.0
HOSTS = 3
PLACEMENT = {'plant': 0, 'monitor': 0, 'sensor_1': 1, 'sensor_3': 1, 'sensor_5': 1,
             'sensor_2': 2, 'sensor_4': 2}

pytestmark = [pytest.mark.network, pytest.mark.slow]


def _python_path(env):
    """Return PYTHONPATH with this checkout first, so every child runs the code under test."""
    old = env.get('PYTHONPATH')
    return REPO + (os.pathsep + old if old else '')


def _die_with_parent():
    """Run in a child before exec: SIGTERM it when this process dies (Linux prctl)."""
    try:
        import ctypes
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _tail(path, lines=15):
    """Return the last lines of a log file, indented, for a failure message."""
    try:
        with open(path, encoding='utf-8', errors='replace') as f:
            text = f.read().splitlines()[-lines:]
    except OSError as err:
        text = ['(%s)' % err]
    return '\n'.join('    ' + line for line in text)


def _read_record(path):
    """Return the record lines (dicts), sorted by step."""
    return sorted(read_record(path), key=lambda r: r['k'])


def _arrays(records, N):
    """Return (measurements list, x (K, N, n), sigma_f (K, N, n, n)) of a complete record."""
    assert [r['k'] for r in records] == list(range(1, STEPS + 1)), 'steps missing in record'
    keys = [str(i) for i in range(1, N + 1)]
    for r in records:
        missing = [key for key in keys if key not in r['estimates']]
        assert not missing, 'step %d: no estimate of sensor(s) %s' % (r['k'], missing)
    meas = [[np.array(r['measurements'][key]) for key in keys] for r in records]
    x = np.array([[r['estimates'][key]['x'] for key in keys] for r in records])
    sigma_f = np.array([[r['estimates'][key]['sigma_f'] for key in keys] for r in records])
    return meas, x, sigma_f


def _rel_err(a, b):
    """Return max |a - b| / |b| over the entries (0/0 counts as 0)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    diff = np.abs(a - b)
    scale = np.abs(b)
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = np.where(diff == 0, 0.0, diff / scale)
    return float(np.max(rel))


def _skip_without_netns():
    """Skip the calling test with the reason when namespaces cannot be created here."""
    reason = netns_unavailable_reason()
    if reason is not None:
        pytest.skip(reason)


@pytest.fixture(scope='module')
def scenario():
    """Return case 5 as shipped (L = 5)."""
    s = load_scenario(SCENARIO)
    assert s.N == 5 and s.L == 5
    return s


@pytest.fixture(scope='module')
def single_host(tmp_path_factory):
    """Run cmdf-launch on the host (LOCALHOST range, own domain); return (records, seconds)."""
    _skip_without_netns()      # without the multi-host half this reference is of no use
    tmp = tmp_path_factory.mktemp('single_host')
    record = str(tmp / 'record.jsonl')
    env = dict(os.environ)
    env.update({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_LOG_DIR': str(tmp / 'log'),
                'PYTHONPATH': _python_path(env)})
    for key in ('ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER', 'ROS_DOMAIN_ID'):
        env.pop(key, None)
    argv = [sys.executable, '-m', 'cmdf_ros.tools.launch', SCENARIO, '--steps', str(STEPS),
            '--seed', str(SEED), '--record', record, '--json', '--timeout', str(RUN_TIMEOUT)]
    t0 = time.monotonic()
    # cmdf-launch stops its nodes on SIGTERM, so nothing outlives a killed test run.
    res = subprocess.run(argv, env=env, capture_output=True, text=True,
                         timeout=RUN_TIMEOUT + 30, preexec_fn=_die_with_parent)
    elapsed = time.monotonic() - t0
    assert res.returncode == 0, 'cmdf-launch failed:\n%s\n%s' % (res.stdout, res.stderr)
    return _read_record(record), elapsed


def _run_multihost(tmp, discovery):
    """Run the network on 3 emulated hosts; return (records, seconds, first step s, stats)."""
    args = launch.build_parser().parse_args([SCENARIO, '--steps', str(STEPS),
                                             '--seed', str(SEED)])
    s = load_scenario(SCENARIO)
    record = os.path.join(tmp, 'record.jsonl')
    commands = launch.node_commands(args, s, record)
    assert sorted(name for name, _ in commands) == sorted(PLACEMENT)
    domain, lock = launch.pick_domain()
    logs = {}
    try:
        base = launch.child_env(domain, os.path.join(tmp, 'log'))
        base['PYTHONPATH'] = _python_path(base)
        for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS',
                    'ROS_DISCOVERY_SERVER'):
            base.pop(key, None)        # default range (SUBNET) inside the namespaces
        with EmulatedHosts(HOSTS) as net:
            procs = {}
            t0 = time.monotonic()
            started = time.time()
            for name, argv in commands:
                h = PLACEMENT[name]
                env = dict(base)
                if discovery == 'static_peers':
                    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
                    env['ROS_STATIC_PEERS'] = ';'.join(o.ip for o in net.hosts if o.index != h)
                logs[name] = os.path.join(tmp, name + '.log')
                with open(logs[name], 'wb') as out:
                    procs[name] = net.popen(h, argv, env=env, stdout=out,
                                            stderr=subprocess.STDOUT)
            deadline = t0 + RUN_TIMEOUT
            while time.monotonic() < deadline and any(p.poll() is None for p in procs.values()):
                failed = [n for n, p in procs.items() if p.poll() not in (None, 0)]
                if failed:
                    break
                time.sleep(0.1)
            elapsed = time.monotonic() - t0
            codes = {n: p.poll() for n, p in procs.items()}
            stats = [net.link_stats(i) for i in range(HOSTS)]
            for p in procs.values():
                net.stop(p)
    finally:
        if lock is not None:
            lock.close()
    bad = {n: c for n, c in codes.items() if c != 0}
    if bad:
        pytest.fail('multi-host run (%s) after %.1f s: exit codes %s (None = still running)\n%s'
                    % (discovery, elapsed, bad,
                       '\n'.join('%s:\n%s' % (n, _tail(logs[n])) for n in sorted(bad))))
    records = _read_record(record)
    # Wall clock (the namespaces share it): first child started -> monitor's line of step 1.
    first_step = records[0]['stamp'] - started if records else float('nan')
    return records, elapsed, first_step, stats


@pytest.mark.parametrize('discovery', ['subnet', 'static_peers'])
def test_multihost_equals_single_host(tmp_path, scenario, single_host, discovery):
    """Plant, sensors and monitor on 3 emulated hosts: the estimates of the host run, exactly."""
    _skip_without_netns()
    host_records, host_s = single_host
    records, elapsed, first_step, stats = _run_multihost(str(tmp_path), discovery)
    meas, x, sigma_f = _arrays(records, scenario.N)
    host_meas, host_x, host_sigma_f = _arrays(host_records, scenario.N)
    stamps = [r['stamp'] for r in records]
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    print('\n%s: multi-host %.1f s (step 1 after %.2f s, then %.0f steps/s), single host '
          '(cmdf-launch) %.1f s' % (discovery, elapsed, first_step, rate, host_s))
    for i, st in enumerate(stats):
        print('  host %d lan0: tx %d packets / %d bytes, rx %d packets / %d bytes'
              % (i, st['tx_packets'], st['tx_bytes'], st['rx_packets'], st['rx_bytes']))
    # The sensors' data crossed the bridge: at least one estimate per sensor and step goes
    # from hosts 1 and 2 to the monitor on host 0.
    assert stats[1]['tx_packets'] >= 3 * STEPS and stats[2]['tx_packets'] >= 2 * STEPS
    # Same seed, same plant: identical measurements.
    np.testing.assert_array_equal(np.array(meas), np.array(host_meas))
    # Same estimates as on one host, and as the in-process reference on these measurements.
    ref_x, ref_P = run_network(scenario, meas)
    errs = {'x vs single host': _rel_err(x, host_x),
            'sigma_f vs single host': _rel_err(sigma_f, host_sigma_f),
            'x vs run_network': _rel_err(x, ref_x),
            'sigma_f vs run_network': _rel_err(sigma_f, ref_P)}
    print('  max relative differences: ' + ', '.join('%s %.3g' % kv for kv in errs.items()))
    for what, err in errs.items():
        assert err <= RTOL, '%s: max relative difference %.3g > %g' % (what, err, RTOL)
