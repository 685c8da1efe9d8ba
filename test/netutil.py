"""
Helpers of the network tests: environments, cmdf-launch and cmdf-echo runs, reference runs.

Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, its own ROS_DOMAIN_ID (held with
the launcher's per-host lock while the test runs) and a ROS_LOG_DIR under the test's tmp
directory; PYTHONPATH starts with this checkout so the children run the code under test.
"""

import contextlib
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

from cmdf_ros.core.cmdf import run_network
from cmdf_ros.protocol.record import read_record  # noqa: F401 - the tests' reader of records
from cmdf_ros.tools import launch
import numpy as np
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIOS = os.path.join(REPO, 'config', 'scenarios')
RTOL = 1e-9


def scenario_path(name):
    """Return the path of a shipped scenario."""
    return os.path.join(SCENARIOS, f'{name}.yaml')


def ros_env(domain, log_dir):
    """Return an environment confined to this host and to `domain`, logging under log_dir."""
    env = dict(os.environ)
    for key in ('ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER', 'ROS_LOCALHOST_ONLY'):
        env.pop(key, None)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_LOG_DIR'] = str(log_dir)
    old = env.get('PYTHONPATH')
    env['PYTHONPATH'] = REPO + (os.pathsep + old if old else '')
    return env


@contextlib.contextmanager
def domain():
    """Hold a free domain id (the launcher's lock) for the duration of a test."""
    dom, lock = launch.pick_domain()
    try:
        yield dom
    finally:
        if lock is not None:
            lock.close()


def launch_argv(name, steps, record, dom, seed=None, L=None, timeout=150.0, extra=()):
    """Return the cmdf-launch command line of a test run."""
    argv = [sys.executable, '-m', 'cmdf_ros.tools.launch', scenario_path(name), '--steps',
            str(steps), '--record', str(record), '--domain-id', str(dom), '--json',
            '--timeout', str(timeout)]
    if seed is not None:
        argv += ['--seed', str(seed)]
    if L is not None:
        argv += ['--L', str(L)]
    return argv + list(extra)


def start(argv, env):
    """Start a process with captured text output."""
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def finish(proc, timeout):
    """Wait for a process (killing it on timeout); return (returncode, stdout, stderr)."""
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop(proc)
        out, err = proc.communicate()
        return None, out, err + f'\n(killed after {timeout} s)'
    return proc.returncode, out, err


def stop(proc, grace=5.0):
    """Stop a process: SIGINT, then SIGKILL after the grace period."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def node_name(pid):
    """
    Return the node name (the `__node:=` argument) of process `pid`, or None.

    Found in its argv, or in its title: a child that cmdf-launch forks from its preload
    server names itself by its command line (words then separated by spaces, not NULs).
    """
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            words = f.read().replace(b'\0', b' ').split()
    except OSError:
        return None
    for word in words:
        if word.startswith(b'__node:='):
            return word[len(b'__node:='):].decode()
    return None


def stat_fields(pid):
    """Return the fields of /proc/<pid>/stat after the command name, or None when it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None


def status_kb(pid, key, name='status'):
    """Return the kB value of line `key` (e.g. 'VmRSS:') of /proc/<pid>/<name>, or None."""
    try:
        with open(f'/proc/{pid}/{name}') as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def parent_and_state(pid):
    """Return (parent pid, state letter) of a process, or None when it is gone."""
    fields = stat_fields(pid)
    return None if fields is None else (int(fields[1]), fields[0])


def descends_from(pid, root):
    """Tell whether process `pid` is `root` or one of its descendants (forks included)."""
    pid = int(pid)
    for _ in range(16):
        if pid == root:
            return True
        stat = parent_and_state(pid)
        if stat is None or stat[0] <= 1:
            return False
        pid = stat[0]
    return False


def node_pid(name, root):
    """Return the pid of the live process of node `name` started under process `root`."""
    for pid in filter(str.isdigit, os.listdir('/proc')):
        if node_name(pid) == name and descends_from(pid, root):
            stat = parent_and_state(pid)
            if stat is not None and stat[1] != 'Z':
                return int(pid)
    return None


def descendants(root):
    """Return the pids of the live processes under `root` (children, forks, their children)."""
    return {int(pid) for pid in filter(str.isdigit, os.listdir('/proc'))
            if int(pid) != root and descends_from(pid, root) and alive(pid)}


def alive(pid):
    """Tell whether process `pid` runs (exists and is not a zombie)."""
    stat = parent_and_state(pid)
    return stat is not None and stat[1] != 'Z'


def wait_gone(pids, timeout):
    """Wait up to `timeout` s for the processes `pids` to end; return those still running."""
    deadline = time.monotonic() + timeout
    while any(map(alive, pids)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [pid for pid in pids if alive(pid)]


def ros_log_lines(log_dir):
    """Return {node name: [text of each line]} of the ROS log files in `log_dir`."""
    lines = {}
    for path in pathlib.Path(log_dir).glob('*.log'):
        for line in path.read_text(errors='replace').splitlines():
            m = re.match(r'\[[A-Z]+\] \[[0-9.]+\] \[([^\]]+)\]: (.*)', line)
            if m:
                lines.setdefault(m[1], []).append(m[2])
    return lines


def shm_clean():
    """Run the Fast DDS wheels' `fastdds shm clean`; return what it printed."""
    tool = os.path.join(sys.prefix, 'tools', 'fastdds', 'fastdds.py')
    return subprocess.run([sys.executable, tool, 'shm', 'clean'], capture_output=True,
                          text=True, timeout=60).stdout


def record_arrays(records, N):
    """Return (measurements, x (K, N, n), sigma_f (K, N, n, n)) of a complete record."""
    keys = [str(i) for i in range(1, N + 1)]
    meas = [[np.array(r['measurements'][key]) for key in keys] for r in records]
    x = np.array([[r['estimates'][key]['x'] for key in keys] for r in records])
    sigma_f = np.array([[r['estimates'][key]['sigma_f'] for key in keys] for r in records])
    return meas, x, sigma_f


def assert_close(actual, expected, what, rtol=RTOL):
    """Assert max |a - e| <= rtol * max(|e|, tiny) entrywise, naming the worst entry."""
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape, f'{what}: shape {actual.shape} != {expected.shape}'
    tol = rtol * np.maximum(np.abs(expected), 1e-300)
    bad = np.abs(actual - expected) > tol
    if bad.any():
        idx = tuple(int(v) for v in np.argwhere(bad)[0])
        raise AssertionError(f'{what}: entry {idx}: {actual[idx]!r} != {expected[idx]!r}')


def check_against_core(records, scenario, steps):
    """Check a record: every step present, estimates equal core.cmdf.run_network."""
    assert [r['k'] for r in records] == list(range(1, steps + 1))
    meas, x, sigma_f = record_arrays(records, scenario.N)
    x_ref, P_ref = run_network(scenario, meas)
    assert_close(x, x_ref, 'x_hat')
    assert_close(sigma_f, P_ref, 'Sigma^f')


def yaml_docs(text):
    """Return the messages printed by cmdf-echo (YAML documents separated by ---)."""
    return [d for d in yaml.safe_load_all(text) if d is not None]
