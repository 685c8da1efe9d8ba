"""
Many sensors over real DDS: N = 20 sensor processes, and N = 100 sensors, several per process.

Both networks run on this 2-core machine under cmdf-launch and must give, at every step, the
estimates of core.cmdf.run_network on the recorded measurements (1e-9 relative; in practice
bit for bit). The N = 100 run uses ``--sensors-per-process``, so it also checks that sensors
sharing one process (sensor_group) cannot be told apart from sensors in their own.
"""

import json
import sys
import time

from cmdf_ros.core.scenario import load_scenario
import netutil
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.network

FAULTS = ('dropped', 'duplicate', 'stale', 'mixed', 'foreign', 'malformed', 'degraded')


def scale_scenario(path, N, L, steps, topology='ring', seed=0):
    """
    Write an N-sensor scenario with a 2-state constant-velocity target; return its path.

    Every sensor measures the position with its own noise (R_i between 0.5 and 2, the filter
    told a value 20 % off); ``topology`` is 'ring' or 'tree' (a random tree drawn from
    `seed`: sensor i > 1 hangs off a uniformly drawn sensor < i).
    """
    rng = np.random.default_rng(seed)
    if topology == 'ring':
        edges = [[i, i % N + 1] for i in range(1, N + 1)] if N > 2 else [[1, 2]]
    elif topology == 'tree':
        edges = [[int(rng.integers(1, i)), i] for i in range(2, N + 1)]
    else:
        raise ValueError(topology)
    sensors = []
    for i in range(N):
        r = 0.5 + 1.5 * i / max(N - 1, 1)
        sensors.append({'H': [[1.0, 0.0]], 'R': [[r]],
                        'R_nominal': [[r * (0.8 if i % 2 else 1.2)]]})
    data = {
        'name': f'{topology}{N}', 'steps': steps, 'seed': 7,
        'model': {'F': [[1.0, 0.5], [0.0, 1.0]],
                  'Q': [[0.02, 0.06], [0.06, 0.25]],
                  'Q_nominal': [[0.03, 0.09], [0.09, 0.375]]},
        'initial': {'x0': [0.0, 1.0], 'P0': [[10.0, 0.0], [0.0, 4.0]]},
        'sensors': sensors,
        'topology': {'edges': edges, 'weights': 'metropolis'},
        'consensus_rounds': L,
    }
    with open(path, 'w') as f:
        yaml.safe_dump(data, f)
    return str(path)


def _run(tmp_path, path, steps, extra=(), timeout=110.0):
    """Run cmdf-launch on `path`; return (records, seconds, stderr)."""
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        argv = netutil.launch_argv('unused', steps, record, dom, timeout=timeout,
                                   extra=list(extra))
        argv[3] = path                        # the generated scenario, not a shipped one
        env = netutil.ros_env(dom, tmp_path / 'log')
        began = time.monotonic()
        rc, out, err = netutil.finish(netutil.start(argv, env), timeout + 30)
        seconds = time.monotonic() - began
    assert rc == 0, f'cmdf-launch failed ({rc}):\n{out}\n{err}'
    return netutil.read_record(record), seconds, err


def _check(records, path, steps, L):
    scenario = load_scenario(path).with_L(L)
    netutil.check_against_core(records, scenario, steps)
    for key, est in records[-1]['estimates'].items():
        faults = {c: est['counters'][c] for c in FAULTS if est['counters'][c]}
        assert not faults, f'sensor {key}: {faults}'
        assert est['counters']['rounds'] == steps * L


def test_20_sensor_processes_on_a_random_tree(tmp_path):
    """N = 20, one process per sensor, random tree, n = 2, L = 2, 15 steps."""
    N, L, steps = 20, 2, 15
    path = scale_scenario(tmp_path / 'tree20.yaml', N, L, steps, topology='tree', seed=3)
    records, seconds, _ = _run(tmp_path, path, steps)
    _check(records, path, steps, L)
    print(f'N={N}: {seconds:.1f} s')


def test_100_sensors_ten_per_process_on_a_ring(tmp_path):
    """N = 100 as 10 sensor_group processes of 10 sensors, ring, n = 2, L = 1, 10 steps."""
    N, L, steps = 100, 1, 10
    path = scale_scenario(tmp_path / 'ring100.yaml', N, L, steps, topology='ring')
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    ready_timeout: 90.0\n')
    records, seconds, _ = _run(tmp_path, path, steps,
                               extra=['--sensors-per-process', '10', '--params-file',
                                      str(params)])
    _check(records, path, steps, L)
    print(f'N={N}: {seconds:.1f} s')


GRAPH_PROBE = """
import json, sys, time
import rclpy
rclpy.init()
node = rclpy.create_node('graph_probe')
want, N = sys.argv[1], int(sys.argv[2])
end = time.monotonic() + 20
# Every topic named in argv 1 has a reader (the graph is discovered piece by piece), then 1 s.
while time.monotonic() < end and not all(node.get_subscriptions_info_by_topic(t)
                                         for t in want.split(',')):
    rclpy.spin_once(node, timeout_sec=0.1)
time.sleep(1.0)
print(json.dumps({i: sorted(e.node_name for e in node.get_subscriptions_info_by_topic(
    f'/s{i}/consensus')) for i in range(1, N + 1)}))
"""


def test_neighbours_in_one_process_exchange_rounds_without_dds(tmp_path):
    """
    A ring of 6 as two processes of 3 sensors: in-process rounds go over the local bus.

    On the DDS graph only the neighbours in the other process read a sensor's consensus
    topic (sensor 2's has no reader at all), and the estimates are the core's.
    """
    N, L, steps = 6, 2, 80
    path = scale_scenario(tmp_path / 'ring6.yaml', N, L, steps, topology='ring')
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        argv = netutil.launch_argv('unused', steps, record, dom, timeout=110,
                                   extra=['--sensors-per-process', '3', '--mode', 'rate',
                                          '--rate', '10'])
        argv[3] = path
        launch = netutil.start(argv, env)
        try:
            end = time.monotonic() + 60
            while time.monotonic() < end and not (record.exists()
                                                  and record.stat().st_size > 0):
                time.sleep(0.1)
            probe = netutil.finish(netutil.start(
                [sys.executable, '-c', GRAPH_PROBE,
                 '/s1/consensus,/s3/consensus,/s4/consensus,/s6/consensus', str(N)], env), 60)
            rc, out, err = netutil.finish(launch, 140)
        finally:
            netutil.stop(launch)
    assert rc == 0, err
    assert probe[0] == 0, probe[2]
    readers = json.loads(probe[1])
    assert readers == {'1': ['sensor_6'], '2': [], '3': ['sensor_4'], '4': ['sensor_3'],
                       '5': [], '6': ['sensor_1']}, readers
    _check(netutil.read_record(record), path, steps, L)


@pytest.mark.parametrize('per_process', [1, 3])
def test_a_directed_ring_one_process_each_and_all_in_one(tmp_path, per_process):
    """
    A ring of 3 with one-way weights: sensor i reads only i - 1, and is read only by i + 1.

    Its consensus topic must be read by its out-neighbour (not its in-neighbour, which never
    subscribes), and in one process its rounds go to the sensor that mixes them: the
    estimates are the core's, with no fault counted.
    """
    N, L, steps = 3, 2, 30
    path = scale_scenario(tmp_path / 'directed3.yaml', N, L, steps, topology='ring')
    data = yaml.safe_load(open(path))
    data['topology']['weights'] = [[0.5, 0.0, 0.5], [0.5, 0.5, 0.0], [0.0, 0.5, 0.5]]
    with open(path, 'w') as f:
        yaml.safe_dump(data, f)
    extra = ['--sensors-per-process', str(per_process)] if per_process > 1 else []
    records, _, err = _run(tmp_path, path, steps, extra=extra, timeout=90.0)
    _check(records, path, steps, L)
