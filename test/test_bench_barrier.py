"""
The benchmark's barrier (bench/barrier.py) runs over real DDS and counts what it claims.

bench_network divides the network's rate by the bare barrier's and by the floor's; these
tests only check that the barrier's processes really exchange every sample of every step (a
member cannot end a step without its neighbours' rounds, the monitor waits for every estimate)
and report figures of the right kinds. No speed is asserted.
"""

import json
import os
import subprocess
import sys

import netutil
from cmdf_ros.core.scenario import load_scenario
import pytest

sys.path.insert(0, os.path.join(netutil.REPO, 'bench'))
import barrier  # noqa: E402

STEPS = 12


@pytest.fixture(scope='module')
def case5():
    return load_scenario(netutil.scenario_path('case5')).with_L(barrier.L)


@pytest.mark.parametrize('io,fork', [('', False), ('lockstep', True), ('burst', False)])
def test_every_process_of_the_barrier_ends_with_its_figures(case5, io, fork, tmp_path):
    with netutil.domain() as dom:
        res = barrier.run(case5, STEPS, 14, 60.0, netutil.ros_env(dom, tmp_path), io, 7, 40,
                          fork=fork)
    assert res['steps_per_s'] > 0 and res['first_s'] > 0 and res['rss_mb'] > 0
    # Forks have one parent, the zygote; new interpreters are children of this process.
    assert (len(res['parents']) == 1 and os.getpid() not in res['parents']) if fork else (
        res['parents'] == {os.getpid()})
    # The plant's and monitor's figures only exist when they saw all steps' samples.
    assert set(res['cpu_ms_per_step']) == ({'member'} if not io
                                           else {'member', 'plant', 'monitor'})
    assert all(ms > 0 for ms in res['cpu_ms_per_step'].values())


def test_a_floor_member_without_plant_and_monitor_says_what_it_waited_for(tmp_path):
    argv_base = [sys.executable, barrier.__file__, '--role', 'member', '--steps', '3',
                 '--io', 'burst', '--timeout', '3', '--size', '14',
                 '--measurement-size', '7', '--estimate-size', '40']
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path)
        out = subprocess.run(argv_base + ['--member', '1', '--neighbours', ''], env=env,
                             capture_output=True, text=True, timeout=60).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith('{')]
    assert rows == [{'error': 'member 1: match timeout'}]
