"""
Real sensors, real time: a network driven by an independent publisher, without a plant.

test/timed_publisher.py (plain rclpy, no cmdf_ros code) plays four robots' drivers at 10 Hz:
geometry_msgs/PointStamped on /robot<i>/target, stamps jittered inside each window, sensor 2
missing every 4th step, sensor 3 every 7th, sensor 1 sent an extra, earlier measurement
every 5th step (the later one must be used), and sensor 4 a later one with NaN in it every
6th step (it must be dropped and counted, never used). cmdf-launch runs the four sensors and
the monitor only (the scenario has timing and inputs, and no actual covariances: nobody knows
them). The checks are against what the publisher logged and an offline recomputation by the
core.
"""

import json
import os
import signal
import subprocess
import sys
import time

from cmdf_ros.core.cmdf import run_network
from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.core.scenario import parse_scenario
import netutil
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.network

HERE = os.path.dirname(os.path.abspath(__file__))
STEPS = 60
PERIOD = 0.1
DROP = {2: 4, 3: 7}
EARLY = {1: 5}
NAN = {4: 6}


def _scenario(tmp_path):
    """robots_gps without the actual covariances (a real deployment does not know them)."""
    base = load_scenario(netutil.scenario_path('robots_gps'))
    data = base.to_dict()
    data['model'].pop('Q', None)
    data['model'].get('constant_velocity', {}).pop('q_actual', None)
    for sensor in data['sensors']:
        sensor.pop('R', None)
    data['timing'] = {'period': PERIOD, 'epoch': 0.0}
    data['steps'] = STEPS
    path = tmp_path / 'robots_real.yaml'
    path.write_text(yaml.safe_dump(data))
    scenario = parse_scenario(data)
    assert not scenario.has_actual and scenario.timing is not None
    return path, scenario


def _log(path):
    meas, odo = {}, []
    with open(path, encoding='utf-8') as f:
        for line in f:
            item = json.loads(line)
            if 'odometry' in item:
                odo.append(item)
            else:
                # The latest stamp of a window wins (the publisher sends in stamp order).
                meas[(item['topic'], item['k'])] = item
    return meas, odo


def _run(tmp_path, scenario_path, topics, steps, publisher_args=(), launch_args=()):
    """Run the publisher and cmdf-launch; return (rc, stderr, records, publisher log path)."""
    log = tmp_path / 'published.jsonl'
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        publisher = subprocess.Popen(
            [sys.executable, os.path.join(HERE, 'timed_publisher.py'), '--topics',
             ','.join(topics), '--period', str(PERIOD), '--log', str(log)]
            + list(publisher_args),
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            argv = [sys.executable, '-m', 'cmdf_ros.tools.launch', str(scenario_path),
                    '--steps', str(steps), '--record', str(record), '--domain-id', str(dom),
                    '--json', '--timeout', '120'] + list(launch_args)
            rc, out, err = netutil.finish(netutil.start(argv, env), 150)
        finally:
            publisher.send_signal(signal.SIGTERM)
            publisher.communicate(timeout=20)
    records = netutil.read_record(record) if rc == 0 else []
    return rc, err, records, log


def test_real_time_network_from_an_independent_publisher(tmp_path):
    """60 steps, no stall; y as published; estimates as the core recomputes; Odometry too."""
    path, scenario = _scenario(tmp_path)
    topics = [s.input.topic for s in scenario.sensors]
    params = tmp_path / 'reliable.yaml'
    # The estimates are checked against full consensus: a fixed, long round deadline, so
    # that a starved machine slows the rounds instead of dropping one (the auto deadline,
    # one period, is for real time; test_faults checks it).
    params.write_text('/**:\n  ros__parameters:\n    input_reliable: true\n'
                      '    round_deadline: 5.0\n')
    rc, err, records, log = _run(
        tmp_path, path, topics, STEPS,
        ['--jitter', '0.02', '--drop', ','.join(f'{i}:{m}' for i, m in DROP.items()),
         '--early', ','.join(f'{i}:{m}' for i, m in EARLY.items()),
         '--nan', ','.join(f'{i}:{m}' for i, m in NAN.items()),
         '--odometry', 's1/odometry,s4/odometry'], ['--params-file', str(params)])
    assert rc == 0, err
    ks = [r['k'] for r in records]
    k0 = ks[0]
    assert ks == list(range(k0, k0 + STEPS)), 'steps missing or out of order'
    meas, odo = _log(log)
    timing = scenario.timing
    ys = []
    late = []
    for r in records:
        k = r['k']
        assert r['truth'] is None
        row = []
        for i, topic in enumerate(topics, start=1):
            est = r['estimates'][str(i)]
            sent = meas.get((topic, k))
            if i in DROP and k % DROP[i] == 0:
                assert sent is None
            if sent is None:
                assert est['y'] is None and est['y_stamp'] is None, (k, i)
                row.append(None)
                continue
            if est['y'] is None:
                # Missing only when no reader had matched yet (nobody waits for a driver, so
                # discovery may end after the start), or late for its step on a starved
                # machine: then the sensor counts it (checked below, on its last counters:
                # the callback may run after this step's estimate went out).
                late.append((k - k0, i, sent['matched']))
                row.append(None)
                continue
            assert est['y'] == sent['y'], (k - k0, i, est['y'], sent['y'])
            assert abs(est['y_stamp'] - (sent['sec'] + sent['nanosec'] * 1e-9)) < 1e-6
            assert timing.step_of(est['y_stamp']) == k
            row.append(np.array(sent['y']))
        ys.append(row)
        # The monitor wrote each step within one period of its window closing.
        assert r['stamp'] - timing.end(k) < PERIOD, (k - k0, r['stamp'] - timing.end(k))
    matched_missing = [x for x in late if x[2]]
    # At most 2N, or one stall of the loaded host within three steps (CI: every sensor but one
    # missed its window in steps 23-25, 10 measurements at N = 4); each counted (below).
    hit = [x[0] for x in matched_missing]
    assert len(hit) <= 2 * scenario.N or max(hit) - min(hit) < 3, (
        f'measurements not used: {late}')
    # The sensors wait for their drivers at the start: hardly any window is lost to discovery.
    assert len(late) - len(matched_missing) <= 2 * scenario.N, f'lost to discovery: {late}'
    for i in range(1, scenario.N + 1):
        counted = records[-1]['estimates'][str(i)]['counters']['late']
        missed = [x for x in late if x[1] == i and x[2]]
        assert len(missed) <= counted, (i, missed, counted)
    # Windows without a measurement: each of sensor 2's 4th and 3's 7th steps, at least, and
    # the sensors count them themselves.
    empty = sum(y is None for row in ys for y in row)
    assert empty >= STEPS // 4 + STEPS // 7 - 2
    last = records[-1]['estimates']
    for i in DROP:
        missed = sum(1 for row in ys if row[i - 1] is None)
        assert last[str(i)]['counters']['empty'] >= missed - 1   # the first may be before
        assert last[str(i)]['counters']['foreign'] == 0
    assert records[-1]['estimates']['1']['counters']['superseded'] >= STEPS // 5 - 1
    # Sensor 4's NaN messages were dropped and counted, the good one of the window used.
    assert records[-1]['estimates']['4']['counters']['malformed'] >= STEPS // 6 - 1
    # Estimates and Sigma^f: the core's filters on the recorded measurements, from x0, P0.
    x, P = run_network(scenario, ys)
    for k, r in enumerate(records):
        for i in range(1, scenario.N + 1):
            est = r['estimates'][str(i)]
            np.testing.assert_allclose(est['x'], x[k, i - 1], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(est['sigma_f'], P[k, i - 1], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(r['indices'][str(i)]['sigma_f'], P[k, i - 1],
                                       rtol=1e-9, atol=1e-12)
            assert r['indices'][str(i)]['sigma'] is None
    # Odometry of sensors 1 and 4: stamped t0 + kT, the same numbers as the estimates.
    out_spec = scenario.output
    by_step = {(o['odometry'], timing.step_of((o['sec'], o['nanosec']))): o for o in odo}
    seen = 0
    for k, r in enumerate(records):
        for i in (1, 4):
            o = by_step.get((f's{i}/odometry', r['k']))
            if o is None:
                continue
            seen += 1
            assert abs(o['sec'] + o['nanosec'] * 1e-9 - timing.end(r['k'])) < 1e-6
            assert o['frame_id'] == out_spec.frame_id
            np.testing.assert_allclose(o['position'][:2], x[k, i - 1][list(out_spec.position)],
                                       rtol=1e-12)
            np.testing.assert_allclose(o['velocity'][:2], x[k, i - 1][list(out_spec.velocity)],
                                       rtol=1e-12)
            cov = np.array(o['pose_cov']).reshape(6, 6)
            pos = list(out_spec.position)
            np.testing.assert_allclose(cov[:2, :2], P[k, i - 1][np.ix_(pos, pos)], rtol=1e-12)
            assert cov[2, 2] >= 1e6 and cov[0, 2] == 0.0       # z: not in the state
    got = sorted((t, k - k0) for t, k in by_step)
    assert seen >= 2 * STEPS - 4, f'only {seen} odometry messages of {2 * STEPS}: {got}'


def test_use_sim_time_makes_the_steps_follow_clock(tmp_path):
    """With use_sim_time the steps are the windows of /clock, far from the wall clock's."""
    path, scenario = _scenario(tmp_path)
    topics = [s.input.topic for s in scenario.sensors]
    params = tmp_path / 'sim.yaml'
    # Full consensus is checked: a long round deadline (see the test above).
    params.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n'
                      '    round_deadline: 5.0\n')
    offset = 5000.0
    rc, err, records, log = _run(tmp_path, path, topics, 20, ['--clock', str(offset)],
                                 ['--params-file', str(params)])
    assert rc == 0, err
    ks = [r['k'] for r in records]
    assert ks == list(range(ks[0], ks[0] + 20))
    timing = scenario.timing
    # Steps of simulated time: near offset / T, nowhere near the wall clock's steps.
    assert offset / PERIOD < ks[0] < (offset + 120.0) / PERIOD
    meas, _ = _log(log)
    ys = []
    for r in records:
        row = []
        for i, topic in enumerate(topics, start=1):
            sent = meas.get((topic, r['k']))
            est = r['estimates'][str(i)]
            assert (est['y'] is None) == (sent is None)
            assert sent is None or est['y'] == sent['y']
            if sent is not None:
                assert timing.step_of(est['y_stamp']) == r['k']
            row.append(None if sent is None else np.array(sent['y']))
        ys.append(row)
    x, P = run_network(scenario, ys)
    for k, r in enumerate(records):
        for i in range(1, scenario.N + 1):
            np.testing.assert_allclose(r['estimates'][str(i)]['x'], x[k, i - 1], rtol=1e-9,
                                       atol=1e-12)


def test_a_sensor_restarted_in_a_timed_network_rejoins_from_a_neighbour(tmp_path):
    """
    Sensor 3 of a time-triggered network SIGKILLed from outside, started again 1 s later.

    It joins the running network (its flag says so) and starts from an in-neighbour's
    estimate (`rejoin` = (j, s)), not from x0, P0: its readers of the neighbours' estimates
    are created when the join is decided, before its first step.
    """
    scenario = load_scenario(netutil.scenario_path('robots_gps'))
    steps = 100
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        proc = netutil.start(netutil.launch_argv(
            'robots_gps', steps, record, dom, extra=['--simulate', '--restart-after', '1.0']),
            env)
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and (
                    not record.exists() or len(record.read_text().splitlines()) < 20):
                time.sleep(0.05)
            pid = netutil.node_pid('sensor_3', proc.pid)
            assert pid is not None, 'sensor_3 not found'
            os.kill(pid, signal.SIGKILL)
            rc, out, err = netutil.finish(proc, 150)
        finally:
            netutil.stop(proc)
    assert rc == 0, err
    assert 'restarted sensor 3' in err
    records = netutil.read_record(record)
    by_k = {r['k']: dict(r['estimates']) for r in records}
    for r in records:
        for key, late in r.get('late_estimates', {}).items():
            for e in late:
                by_k.setdefault(e['k'], {})[key] = e
    ks = sorted(by_k)
    has3 = [k for k in ks if '3' in by_k[k]]
    gone = [k for k in ks if has3[0] < k < has3[-1] and k not in has3]
    assert gone, 'sensor 3 was never absent'
    back = min(k for k in has3 if k > max(gone))
    rejoin = by_k[back]['3']['rejoin']
    assert rejoin[0] in scenario.in_neighbours(3) and rejoin[1] == back - 1, rejoin
