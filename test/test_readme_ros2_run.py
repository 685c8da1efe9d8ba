"""
The README's `ros2 run cmdf_ros ...` example, run as written against the installed package.

There is no ros2 CLI here (ros2cli is not on PyPI), so a test-local resolver does what
`ros2 run PKG EXE ARGS` does: find PKG's prefix with ament_index_python and run the
executable <prefix>/lib/PKG/EXE with ARGS. Each README line runs as its own process, all at
once (the README's "one terminal per line"), with `-p steps:=STEPS` appended and nothing else
changed, in a fresh folder (the monitor's `record:=run.jsonl` lands there), with LOCALHOST
discovery, an own ROS_DOMAIN_ID and ROS_LOG_DIR under the test's tmp folder. The network must
have run: every process exits 0, the monitor says it is done after STEPS steps, and its
record equals the in-process reference (core.cmdf.run_network).

Blocks whose scenario is not shipped (the "Using your own sensors" example names the user's
robots.yaml) cannot run as written; the test runs every block that uses shipped scenarios
and asserts that the network example is among them.
"""

import os
import pathlib
import re
import shlex
import subprocess
import sys
import time

from cmdf_ros.core.scenario import load_scenario
import netutil
import pytest

pytestmark = pytest.mark.network

ROOT = pathlib.Path(__file__).resolve().parents[1]
STEPS = 20
TIMEOUT = 150.0


def readme_blocks():
    """Return the README's fenced bash blocks that have `ros2 run` lines, as lists of argv."""
    text = (ROOT / 'README.md').read_text()
    out = []
    for block in re.findall(r'^ *```bash\n(.*?)^ *```', text, flags=re.S | re.M):
        lines = [shlex.split(line, comments=True) for line in block.splitlines()]
        runs = [argv for argv in lines if argv[:2] == ['ros2', 'run']]
        if runs:
            out.append(runs)
    return out


def ros2_run(argv, prefix_path):
    """Resolve `ros2 run PKG EXE ARGS...` to [<prefix of PKG>/lib/PKG/EXE, ARGS...]."""
    from ament_index_python.packages import get_package_prefix

    pkg, exe, args = argv[2], argv[3], argv[4:]
    old = os.environ.get('AMENT_PREFIX_PATH')
    os.environ['AMENT_PREFIX_PATH'] = prefix_path
    try:
        prefix = get_package_prefix(pkg)
    finally:
        if old is None:
            os.environ.pop('AMENT_PREFIX_PATH')
        else:
            os.environ['AMENT_PREFIX_PATH'] = old
    path = os.path.join(prefix, 'lib', pkg, exe)
    assert os.path.isfile(path) and os.access(path, os.X_OK), f'ros2 run: no executable {path}'
    return [path] + args


def _scenario_of(argv):
    """Return the value of `-p scenario:=...` in a command line."""
    values = [a.split(':=', 1)[1] for a in argv if a.startswith('scenario:=')]
    assert len(values) == 1, argv
    return values[0]


def _wait(proc, timeout):
    """Return the exit status of a process, or None when it is still running after timeout."""
    try:
        return proc.wait(timeout=max(timeout, 0.1))
    except subprocess.TimeoutExpired:
        return None


def _shipped(name):
    return (ROOT / 'config' / 'scenarios' / name).is_file()


def test_readme_has_the_network_example():
    """The block parsed here is the plant, every sensor of cv2d and the monitor."""
    runnable = [b for b in readme_blocks() if all(_shipped(_scenario_of(a)) for a in b)]
    assert len(runnable) == 1, runnable
    block = runnable[0]
    scenario = load_scenario(ROOT / 'config' / 'scenarios' / _scenario_of(block[0]))
    exes = [a[3] for a in block]
    assert exes == ['plant'] + ['sensor'] * scenario.N + ['monitor'], exes
    ids = sorted(int(a.split(':=')[1]) for argv in block for a in argv
                 if a.startswith('sensor_id:='))
    assert ids == list(range(1, scenario.N + 1))


@pytest.mark.parametrize('block', [b for b in readme_blocks()
                                   if all(_shipped(_scenario_of(a)) for a in b)],
                         ids=lambda b: _scenario_of(b[0]))
def test_readme_ros2_run_lines_run_a_network(tmp_path, block):
    """Every line as written (+ steps): exit 0, STEPS steps done, record equals the core."""
    name = _scenario_of(block[0])
    scenario = load_scenario(ROOT / 'config' / 'scenarios' / name)
    cwd = tmp_path / 'here'
    cwd.mkdir()
    procs = []
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        env.pop('PYTHONPATH')                      # the installed package, as ros2 run would
        env['AMENT_PREFIX_PATH'] = sys.prefix
        try:
            for i, argv in enumerate(block):
                cmd = ros2_run(argv, sys.prefix) + ['-p', f'steps:={STEPS}']
                out = open(tmp_path / f'{i}_{argv[3]}.out', 'w')
                procs.append((argv, out, subprocess.Popen(cmd, cwd=cwd, env=env, stdout=out,
                                                          stderr=subprocess.STDOUT)))
            end = time.monotonic() + TIMEOUT
            codes = [_wait(p, end - time.monotonic()) for _, _, p in procs]
        finally:
            for _, out, p in procs:
                netutil.stop(p)
                out.close()
    logs = {i: (tmp_path / f'{i}_{argv[3]}.out').read_text() for i, (argv, _, _) in
            enumerate(procs)}
    for i, ((argv, _, _), code) in enumerate(zip(procs, codes)):
        assert code == 0, (shlex.join(argv), code, logs[i][-3000:])
    monitor = logs[len(procs) - 1]
    assert f'done: {STEPS} steps' in monitor, monitor[-3000:]
    record = netutil.read_record(cwd / 'run.jsonl')
    netutil.check_against_core(record, scenario, STEPS)
