"""
`colcon build` of this package in a fresh workspace, as on a ROS 2 machine, and its install.

colcon-core, colcon-ros and colcon-python-setup-py come from PyPI (requirements.txt); colcon
runs with this environment's Python, and no system ROS is needed to build an ament_python
package. The checkout is copied into <tmp>/ws/src/cmdf_ros (colcon writes beside setup.py)
and built once for the whole module; the tests then read <tmp>/ws/install.
"""

import ast
import glob
import os
import pathlib
import shutil
import subprocess
import sys

import netutil
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
COLCON = pathlib.Path(sys.executable).parent / 'colcon'
# What the brief of the package asks for, written out (setup.py must provide at least these).
NODES = ('plant', 'sensor', 'sensor_group', 'monitor', 'drivers', 'recorder')
PREFIXED = ('cmdf-plant', 'cmdf-sensor', 'cmdf-sensor-group', 'cmdf-monitor', 'cmdf-drivers',
            'cmdf-recorder', 'cmdf-analyze', 'cmdf-launch', 'cmdf-echo', 'cmdf-replay')
SKIP_COPY = shutil.ignore_patterns('.git', '.venv', 'build', 'install', 'log', 'out',
                                   '__pycache__', '*.egg-info', '.pytest_cache')


def setup_tables():
    """Return setup.py's (EXECUTABLES, ROS2_RUN_NAMES), read without running it."""
    tables = {}
    for node in ast.parse((ROOT / 'setup.py').read_text()).body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            if node.targets[0].id in ('EXECUTABLES', 'ROS2_RUN_NAMES'):
                tables[node.targets[0].id] = ast.literal_eval(node.value)
    return tables['EXECUTABLES'], tables['ROS2_RUN_NAMES']


def build_env(tmp):
    """Return the environment of the build: no ROS prefixes, no checkout on PYTHONPATH."""
    env = dict(os.environ)
    for key in ('AMENT_PREFIX_PATH', 'PYTHONPATH', 'COLCON_PREFIX_PATH', 'CMAKE_PREFIX_PATH'):
        env.pop(key, None)
    env['COLCON_HOME'] = str(tmp / 'colcon_home')     # no user defaults or mixins
    return env


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """Copy the checkout into ws/src/cmdf_ros, `colcon build` it; return (ws, output)."""
    assert COLCON.is_file(), (f'{COLCON}: colcon is not installed in this environment '
                              '(requirements.txt pins colcon-core, colcon-ros)')
    tmp = tmp_path_factory.mktemp('colcon')
    ws = tmp / 'ws'
    shutil.copytree(ROOT, ws / 'src' / 'cmdf_ros', ignore=SKIP_COPY)
    res = subprocess.run([str(COLCON), 'build'], cwd=ws, env=build_env(tmp),
                         capture_output=True, text=True, timeout=600)
    output = res.stdout + res.stderr
    assert res.returncode == 0, output[-4000:]
    return ws, output


def test_colcon_build_is_clean(workspace):
    """Exit 0, one package, and no colcon warning (e.g. a marker installed implicitly)."""
    ws, output = workspace
    assert 'Finished <<< cmdf_ros' in output
    warnings = [line for line in output.splitlines() if 'WARNING:colcon' in line]
    assert not warnings, warnings
    assert "doesn't explicitly install" not in output


def test_install_space_has_the_executables(workspace):
    """lib/cmdf_ros: every ros2-run name and every prefixed one; bin/: prefixed names only."""
    ws, _ = workspace
    executables, short = setup_tables()
    assert set(NODES) <= set(short) and set(PREFIXED) <= set(executables)
    prefix = ws / 'install' / 'cmdf_ros'
    lib = prefix / 'lib' / 'cmdf_ros'
    assert sorted(p.name for p in lib.iterdir()) == sorted(set(executables) | set(short))
    for path in lib.iterdir():
        assert path.is_file() and os.access(path, os.X_OK), path
    for name, target in short.items():
        module = executables[target]
        assert f'-m {module} ' in (lib / name).read_text(), name
    # Console scripts: colcon puts them in bin/, which its setup.sh adds to PATH.
    assert sorted(p.name for p in (prefix / 'bin').iterdir()) == sorted(executables)
    assert not set(NODES) & {p.name for p in (prefix / 'bin').iterdir()}


def test_install_space_has_the_share_files_and_the_marker(workspace):
    """share/cmdf_ros: package.xml and config/; the ament index marker of the package."""
    ws, _ = workspace
    prefix = ws / 'install' / 'cmdf_ros'
    share = prefix / 'share' / 'cmdf_ros'
    assert (share / 'package.xml').read_text() == (ROOT / 'package.xml').read_text()
    for folder, pattern in (('scenarios', '*.yaml'), ('params', '*.yaml'), ('dds', '*.xml')):
        shipped = sorted(os.path.basename(p) for p in
                         glob.glob(str(ROOT / 'config' / folder / pattern)))
        assert shipped, folder
        installed = sorted(p.name for p in (share / 'config' / folder).iterdir())
        assert installed == shipped, folder
    assert 'cv2d.yaml' in os.listdir(share / 'config' / 'scenarios')
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'cmdf_ros'
    assert marker.is_file()


def _sourced(ws, argv, env, cwd):
    """Run argv in cwd after sourcing the workspace's install/setup.sh, as a user would."""
    script = '. "$1/install/setup.sh" && shift && exec "$@"'
    return subprocess.run(['sh', '-c', script, 'sh', str(ws)] + list(argv), env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_sourced_install_resolves_its_package_and_scenarios(workspace, tmp_path):
    """After setup.sh: ament_index finds the install, bare scenario names resolve there."""
    ws, _ = workspace
    env = build_env(tmp_path)
    prefix = str(ws / 'install' / 'cmdf_ros')
    code = ('import cmdf_ros, sys; from ament_index_python.packages import '
            'get_package_prefix, get_package_share_directory; '
            'print(get_package_prefix("cmdf_ros")); '
            'print(get_package_share_directory("cmdf_ros")); print(cmdf_ros.__file__)')
    res = _sourced(ws, [sys.executable, '-c', code], env, tmp_path)
    assert res.returncode == 0, res.stderr
    got_prefix, share, module = res.stdout.split()
    assert got_prefix == prefix and share == os.path.join(prefix, 'share', 'cmdf_ros')
    assert module.startswith(prefix), module          # the colcon install, not the checkout
    for exe in ('lib/cmdf_ros/cmdf-analyze', 'bin/cmdf-analyze'):
        res = _sourced(ws, [os.path.join(prefix, exe), 'check', 'cv2d.yaml'], env, tmp_path)
        assert res.returncode == 0, (exe, res.stderr)
        assert 'cv2d' in res.stdout, res.stdout


@pytest.mark.network
@pytest.mark.parametrize('name, prog', [('sensor', 'sensor'), ('cmdf-sensor', 'sensor')])
def test_installed_node_runs_under_both_names(workspace, tmp_path, name, prog):
    """lib/cmdf_ros/<name> of the colcon install starts the node (it rejects a bad scenario)."""
    ws, _ = workspace
    broken = ROOT / 'test' / 'scenarios_broken' / 'disconnected.yaml'
    exe = ws / 'install' / 'cmdf_ros' / 'lib' / 'cmdf_ros' / name
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        env.pop('PYTHONPATH')
        env.pop('AMENT_PREFIX_PATH', None)
        res = _sourced(ws, [str(exe), '--ros-args', '-p', f'scenario:={broken}',
                            '-p', 'sensor_id:=1'], env, tmp_path)
    errors = [line for line in res.stderr.splitlines() if line.startswith(f'{prog}: error: ')]
    assert res.returncode == 2 and len(errors) == 1, res.stderr
    assert 'topology' in errors[0] and 'Traceback' not in res.stderr
