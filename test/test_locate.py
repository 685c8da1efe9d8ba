"""Bare scenario names: `-p scenario:=cv2d.yaml` finds the installed (or checked-out) file."""

import json
import os
import subprocess
import sys

from cmdf_ros.core.errors import ScenarioError
from cmdf_ros.core.locate import find_scenario
from cmdf_ros.core.scenario import load_scenario
import netutil
import pytest


def test_a_bare_name_is_looked_up_among_the_shipped_scenarios(tmp_path, monkeypatch):
    """From any folder: 'cv2d.yaml' and 'cv2d' are the shipped file; a path is never looked up."""
    monkeypatch.chdir(tmp_path)
    with open(netutil.scenario_path('cv2d'), encoding='utf-8') as f:
        shipped = f.read()
    for name in ('cv2d.yaml', 'cv2d'):
        # The installed copy (share/cmdf_ros/config/scenarios) or the checkout's: the same.
        path = find_scenario(name)
        assert os.path.isabs(path) and path.endswith(os.path.join('scenarios', 'cv2d.yaml'))
        with open(path, encoding='utf-8') as f:
            assert f.read() == shipped
        assert load_scenario(name).name == 'cv2d'
    (tmp_path / 'cv2d.yaml').write_text('name: mine\n')
    assert find_scenario('cv2d.yaml') == 'cv2d.yaml'        # a file here wins
    assert find_scenario('sub/case5.yaml') == 'sub/case5.yaml'
    with pytest.raises(ScenarioError, match='^nope.yaml: cannot read the file'):
        load_scenario('nope.yaml')


@pytest.mark.network
def test_a_node_given_a_bare_name_loads_it(tmp_path):
    """The README's `-p scenario:=cv2d.yaml` works from any folder (the node then waits)."""
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        res = subprocess.run(
            [sys.executable, '-m', 'cmdf_ros.nodes.monitor', '--ros-args', '-p',
             'scenario:=cv2d.yaml', '-p', 'ready_timeout:=0.5'],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    # Not a scenario error (status 2): the barrier times out, nobody else is there.
    assert res.returncode == 1, res.stderr
    assert 'monitor of cv2d' in res.stderr and 'start barrier timed out' in res.stderr


@pytest.mark.network
def test_cmdf_launch_runs_a_bare_scenario_name_from_any_folder(tmp_path):
    """The launcher hands its nodes the file it validated, not the name (seen: 'not found')."""
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        res = subprocess.run(
            [sys.executable, '-m', 'cmdf_ros.tools.launch', 'example1', '--steps', '3',
             '--json', '--domain-id', str(dom), '--timeout', '90'],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=150)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out['steps'] == 3 and out['source'] == os.path.abspath(find_scenario('example1'))
