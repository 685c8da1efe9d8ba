"""
One network, one scenario, one node per role: fingerprints, duplicates, giving up.

- core.fingerprint names the part of two scenarios that differs (unit tests);
- a sensor started with another R_nominal: the plant stops every node, naming the sensor and
  the part; every process exits with status 1 (real processes over DDS);
- a second plant started beside a running network refuses to start (the sensors' flags say
  the network runs), and the network finishes undisturbed; a second writer of a measurement
  topic there before the network makes the plant refuse, naming both nodes;
- a plant that gives up at its start barrier takes the sensors and the monitor with it: no
  process is left behind;
- a tool reading every estimate topic does not stand in for the missing monitor: the
  sensors' barriers name the monitor and never open.
"""

from dataclasses import replace
import os
import re
import sys
import time

from cmdf_ros.core.fingerprint import differences
from cmdf_ros.core.fingerprint import fingerprint
from cmdf_ros.core.fingerprint import part_names
from cmdf_ros.core.lti import with_covariances
from cmdf_ros.core.scenario import load_scenario
import netutil
import numpy as np
import pytest
import yaml


def _case5():
    return load_scenario(netutil.scenario_path('case5'))


def test_fingerprint_names_the_part_that_differs():
    """Another R_nominal of sensor 3, another L, x0: named; the actual covariances: ignored."""
    s = _case5()
    ours = fingerprint(s)
    assert len(ours) == len(part_names(s.N)) and all(v == int(v) < 2 ** 48 for v in ours)
    assert differences(ours, fingerprint(s)) == []
    sensors = list(s.sensors)
    sensors[2] = replace(sensors[2], R_nominal=sensors[2].R_nominal * 1.0001)
    other = replace(s, sensors=tuple(sensors))
    assert differences(ours, fingerprint(other)) == ['sensors[3]']
    assert differences(ours, fingerprint(s.with_L(4))) == ['consensus_rounds']
    moved = replace(s, x0=s.x0 + 1.0)
    assert differences(ours, fingerprint(moved)) == ['initial']
    actual = with_covariances(s, 3 * s.Q, [2 * sen.R for sen in s.sensors])
    assert differences(ours, fingerprint(actual)) == []
    assert differences(ours, ours[:-1]) == ['the number of sensors']
    assert differences(ours, (0.0,) * len(ours)) == []
    # The plant runs no consensus: its L is unknown and agrees with any sensor's.
    plant = fingerprint(s.with_L(4), runs_L=False)
    assert differences(ours, plant) == [] and differences(plant, ours) == []
    assert np.isfinite(ours).all()


# Real processes ------------------------------------------------------------------------------

def _node(module, scenario, name, *extra):
    return [sys.executable, '-m', f'cmdf_ros.nodes.{module}', '--ros-args', '-r',
            f'__node:={name}', '-p', f'scenario:={scenario}', *extra]


def _finish_all(procs, timeout):
    out = {}
    end = time.monotonic() + timeout
    for name, p in procs.items():
        out[name] = netutil.finish(p, max(1.0, end - time.monotonic()))
    return out


@pytest.mark.network
def test_a_sensor_with_another_scenario_stops_every_node(tmp_path):
    """Sensor 3 has another R_nominal: the plant names it and the part; all exit 1."""
    path = netutil.scenario_path('case5')
    data = yaml.safe_load(open(path))
    data['sensors'][2]['R_nominal'] = [[21.0]]
    other = tmp_path / 'case5_other.yaml'
    other.write_text(yaml.safe_dump(data))
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        procs = {'plant': netutil.start(_node('plant', path, 'plant'), env),
                 'monitor': netutil.start(_node('monitor', path, 'monitor'), env)}
        for i in range(1, 6):
            procs[f'sensor_{i}'] = netutil.start(_node(
                'sensor', other if i == 3 else path, f'sensor_{i}', '-p', f'sensor_id:={i}'),
                env)
        try:
            done = _finish_all(procs, 60)
        finally:
            for p in procs.values():
                netutil.stop(p)
    assert all(rc == 1 for rc, _, _ in done.values()), {
        k: (rc, err[-600:]) for k, (rc, _, err) in done.items() if rc != 1}
    plant_err = done['plant'][2]
    assert ('the scenario of sensor 3 differs from that of plant' in plant_err
            and 'in sensors[3]' in plant_err), plant_err
    for name in ('monitor', 'sensor_1', 'sensor_3'):
        assert 'stopped by plant: the scenario of sensor 3 differs' in done[name][2], done[name]


@pytest.mark.network
def test_a_second_plant_is_refused_and_the_network_runs_on(tmp_path):
    """A plant started beside a running network exits 1 at once (a sensor's flag); it runs on."""
    steps = 120
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        # Sensor 5 dies at step 5: its latched flag goes with it, so a second plant's barrier
        # would never open (and giving up would stop every node): it must refuse at once.
        argv = netutil.launch_argv('case5', steps, record, dom, timeout=150,
                                   extra=['--mode', 'rate', '--rate', '20', '--kill', '5@5'])
        launch = netutil.start(argv, env)
        second = None
        try:
            end = time.monotonic() + 60
            while time.monotonic() < end and not (
                    os.path.exists(record) and len(record.read_text().splitlines()) >= 10):
                time.sleep(0.2)
            second = netutil.start(_node('plant', netutil.scenario_path('case5'), 'plant'), env)
            rc2, _, err2 = netutil.finish(second, 60)
            rc, out, err = netutil.finish(launch, 180)
        finally:
            for p in (launch, second):
                if p is not None:
                    netutil.stop(p)
    assert rc2 == 1, err2
    # Decided by the sensors' latched flags (started), not by whether the second plant has
    # discovered the first one's writers yet (in CI, on a loaded host, it had not in 0.25 s).
    assert re.search(r'not starting: a network runs here already: sensor \d+ has had a '
                     r'measurement of step \d+ \(its ready flag\)', err2), err2
    assert rc == 0, f'{out}\n{err}'
    rows = netutil.read_record(record)
    assert [r['k'] for r in rows] == list(range(1, steps + 1))
    # Nothing of the second plant reached the sensors: it never opened its barrier, so it
    # published no step (the survivors' stale and degraded counters are sensor 5's death).
    assert 'ready after' not in err2, err2
    last = rows[-1]['estimates']
    assert sorted(last) == ['1', '2', '3', '4']
    assert all(e['counters']['forged'] == e['counters']['foreign'] == 0 for e in last.values())


@pytest.mark.network
def test_a_plant_that_gives_up_takes_every_node_with_it(tmp_path):
    """Sensor 5 never comes: the plant gives up after 4 s and nobody is left running."""
    path = netutil.scenario_path('case5')
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        procs = {'plant': netutil.start(_node('plant', path, 'plant', '-p',
                                              'ready_timeout:=4.0'), env),
                 'monitor': netutil.start(_node('monitor', path, 'monitor'), env)}
        for i in range(1, 5):
            procs[f'sensor_{i}'] = netutil.start(
                _node('sensor', path, f'sensor_{i}', '-p', f'sensor_id:={i}'), env)
        began = time.monotonic()
        try:
            done = _finish_all(procs, 40)
        finally:
            for p in procs.values():
                netutil.stop(p)
        seconds = time.monotonic() - began
    assert all(rc == 1 for rc, _, _ in done.values()), {k: v[0] for k, v in done.items()}
    assert seconds < 30, seconds        # not the sensors' own 60 s ready_timeout
    assert 'start barrier timed out' in done['plant'][2]
    for name in ('monitor', 'sensor_1', 'sensor_4'):
        assert 'stopped by plant: start barrier timed out' in done[name][2], done[name]


STAND_IN = """
import sys, time
import rclpy
from cmdf_ros.nodes.common import RELIABLE_ALL
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node('monitor')
subs = [node.create_subscription(Float64MultiArray, f's{i}/estimate', lambda m: None,
                                 RELIABLE_ALL) for i in range(1, 6)]
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
"""


@pytest.mark.network
def test_a_tool_on_the_estimates_does_not_stand_in_for_the_monitor(tmp_path):
    """
    No monitor, but a node named monitor reads every estimate: the sensors do not start.

    Counted, its readers gave each sensor its two (plant and "monitor"); named, the monitor
    is the node that publishes the indices, and the sensors' barriers wait for it.
    """
    path = netutil.scenario_path('case5')
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        procs = {'stand_in': netutil.start([sys.executable, '-c', STAND_IN, '40'], env),
                 'plant': netutil.start(_node('plant', path, 'plant', '-p',
                                              'ready_timeout:=30.0'), env)}
        for i in range(1, 6):
            procs[f'sensor_{i}'] = netutil.start(
                _node('sensor', path, f'sensor_{i}', '-p', f'sensor_id:={i}',
                      '-p', 'ready_timeout:=8.0'), env)
        try:
            done = {name: netutil.finish(procs[name], 40)
                    for name in procs if name.startswith('sensor')}
        finally:
            for p in procs.values():
                netutil.stop(p)
    for name, (rc, _, err) in done.items():
        assert rc == 1, (name, rc, err[-800:])
        i = name.split('_')[1]
        # The count was met (plant, stand-in and the neighbours, which read estimates for a
        # rejoin) but the monitor is named as missing.
        assert re.search(rf's{i}/estimate \([2-9]/2; not yet the monitor\)', err), (
            name, err[-800:])
        assert 'ready after' not in err, (name, err[-800:])


def test_the_two_publisher_check_names_both_nodes_and_counts_names_where_asked():
    """NetworkGuard._two_publishers on a stub graph: endpoints, or node names (by_name)."""
    from types import SimpleNamespace

    from cmdf_ros.nodes.guard import NetworkGuard

    graph = {'s1/measurement': ['/stray', '/plant'], 's3/estimate': ['/sensor_3', '/sensor_3']}
    node = SimpleNamespace(resolve_topic_name=lambda t: '/' + t,
                           nodes_on=lambda t, publishers: graph[t] if publishers else [])
    node.exclusive = [('s3/estimate', True), ('s1/measurement', False)]
    # A killed sensor's endpoints linger under the name its restart has: one node by name.
    assert NetworkGuard._two_publishers(node) == (
        '/s1/measurement has 2 publishers at the start: nodes /plant and /stray (a second node '
        'of the same role on this domain and namespace?)')
    node.exclusive = [('s3/estimate', False)]
    assert NetworkGuard._two_publishers(node).startswith('/s3/estimate has 2 publishers')
    graph['s1/measurement'] = ['/plant']
    node.exclusive = [('s3/estimate', True), ('s1/measurement', False)]
    assert NetworkGuard._two_publishers(node) == ''


STRAY = """
import sys, time
import rclpy
from cmdf_ros.nodes.common import RELIABLE_ALL
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node('stray')
pub = node.create_publisher(Float64MultiArray, 's1/measurement', RELIABLE_ALL)
print('up', flush=True)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
"""


@pytest.mark.network
def test_a_second_publisher_at_the_start_is_refused_naming_both(tmp_path):
    """
    Another writer of s1/measurement, there before the network: the network does not start.

    No sensor has measured anything, so no flag says a network runs: the two-publisher check
    (the plant's, at the end of its settle, or sensor 1's) names both nodes; no step is taken.
    """
    path = netutil.scenario_path('case5')
    timeout = ['-p', 'ready_timeout:=8.0']
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        procs = {'stray': netutil.start([sys.executable, '-c', STRAY, '40'], env)}
        try:
            assert procs['stray'].stdout.readline().strip() == 'up'
            procs['plant'] = netutil.start(_node('plant', path, 'plant', *timeout), env)
            # The plant has had seconds to discover the stray (a participant that is there
            # already is not always discovered by a new one within 0.5 s of its endpoints
            # matching others: seen, the network then ran); sensor 1 may see it first.
            time.sleep(3.0)
            procs['monitor'] = netutil.start(_node('monitor', path, 'monitor', *timeout), env)
            for i in range(1, 6):
                procs[f'sensor_{i}'] = netutil.start(
                    _node('sensor', path, f'sensor_{i}', '-p', f'sensor_id:={i}', *timeout),
                    env)
            done = _finish_all({k: procs[k] for k in ('plant', 'sensor_1')}, 30)
        finally:
            for p in procs.values():
                netutil.stop(p)
    rc, _, err = done['plant']
    assert rc == 1 and 'ready after' not in err, err[-800:]
    # The other writer's node may not be named yet in sensor 1's graph (_NODE_NAME_UNKNOWN_).
    refusal = r'not starting: /s1/measurement has 2 publishers at the start: nodes \S+ and /stray'
    assert any(re.search(refusal, done[name][2]) for name in ('plant', 'sensor_1')), {
        name: done[name][2][-400:] for name in ('plant', 'sensor_1')}
    assert 'a network runs here already' not in err, err[-800:]


def test_a_failed_publish_is_logged_not_a_crash():
    """NetworkGuard.send: Fast DDS refusing a sample (RCLError) is logged and dropped."""
    from types import SimpleNamespace

    from cmdf_ros.nodes.guard import NetworkGuard
    from cmdf_ros.nodes.logthrottle import LogThrottle
    from rclpy._rclpy_pybind11 import RCLError

    logged = []

    class Logger:
        def error(self, text, **kwargs):
            logged.append(text)

    def refuse(msg):
        raise RCLError('Failed to publish: cannot publish data, at ...')

    node = SimpleNamespace(throttled=LogThrottle(Logger()))
    pub = SimpleNamespace(topic_name='/s2/consensus', publish=refuse)
    NetworkGuard.send(node, pub, b'raw')
    assert logged == ['/s2/consensus: a message could not be published and is lost (Failed '
                      'to publish: cannot publish data, at ...)']
    sent = []
    NetworkGuard.send(node, SimpleNamespace(topic_name='/x', publish=sent.append), b'ok')
    assert sent == [b'ok'] and len(logged) == 1


def test_a_throttled_line_is_decided_before_the_logger_is_called():
    """
    LogThrottle: the first line of a key, then none of it for `period` s, keys apart.

    rclpy's own throttle (throttle_duration_sec) finds the call site by inspect on every call,
    about 0.2 ms even for a line it suppresses: the suppressed lines must not reach it.
    """
    from cmdf_ros.nodes.logthrottle import LogThrottle

    now, calls = [100.0], []

    class Logger:
        def warning(self, text, **kwargs):
            calls.append(('warning', text, kwargs))

        def error(self, text, **kwargs):
            calls.append(('error', text, kwargs))

    log = LogThrottle(Logger(), clock=lambda: now[0])
    assert log('forged', 'warning', 'a') is True
    for dt in (0.0, 1.0, 4.999):
        now[0] = 100.0 + dt
        assert log('forged', 'warning', 'b') is False
    assert log('malformed', 'error', 'c') is True       # another key is not throttled by it
    now[0] = 105.0
    assert log('forged', 'warning', 'd') is True        # the period has passed
    assert log('forged', 'warning', 'e') is False
    assert log('identify', 'warning', 'f', period=30.0) is True
    now[0] = 134.0
    assert log('identify', 'warning', 'g', period=30.0) is False
    assert log('forged', 'warning', 'h') is True
    assert calls == [('warning', 'a', {}), ('error', 'c', {}), ('warning', 'd', {}),
                     ('warning', 'f', {}), ('warning', 'h', {})]


def test_a_throttled_line_may_change_level_on_a_real_rclpy_logger():
    """
    A real rclpy logger takes LogThrottle's info, warning and error lines mixed, in any order.

    rclpy ties a call site to the first severity logged from it and raises ValueError for
    another ('Logger severity cannot be changed between calls'): all of LogThrottle's lines
    come from its own file, so one line for every level would have crashed a sensor at its
    first health error after a warning (seen in a replay test).
    """
    from cmdf_ros.nodes.logthrottle import LogThrottle
    import rclpy.logging

    now = [0.0]
    log = LogThrottle(rclpy.logging.get_logger('cmdf_test_throttle'), clock=lambda: now[0])
    for key, level in [('a', 'warning'), ('b', 'error'), ('c', 'info'), ('a', 'error'),
                       ('d', 'warning'), ('b', 'info')]:
        now[0] += 10.0
        assert log(key, level, f'{key} at {level}') is True
    with pytest.raises(ValueError, match="level: expected 'info', 'warning' or 'error'"):
        log('e', 'fatal', 'x')


def test_the_two_publisher_check_waits_from_the_endpoints_matching_not_the_flags():
    """
    NetworkGuard.duplicates_settled: `exclusive_settle` s from when every own endpoint matched.

    The plant's barrier also waits for every ready flag; counted from there, the plant's 0.5 s
    came on top of the last flag at every start.
    """
    from types import SimpleNamespace

    from cmdf_ros.nodes.guard import NetworkGuard
    from cmdf_ros.protocol.startup import EndpointBarrier

    readers = [0]
    barrier = EndpointBarrier()
    barrier.expect('s1/measurement', lambda: readers[0], 1)
    node = SimpleNamespace(barrier=barrier, exclusive_settle=0.5, _barrier_open=None)
    assert not NetworkGuard.duplicates_settled(node, 1.0)
    assert not NetworkGuard.duplicates_settled(node, 9.0)      # unmatched: no clock yet
    readers[0] = 1
    assert not NetworkGuard.duplicates_settled(node, 10.0)     # matched: the clock starts
    assert not NetworkGuard.duplicates_settled(node, 10.4)
    assert NetworkGuard.duplicates_settled(node, 10.5)
    readers[0] = 0                                             # a reader lost: still settled
    assert NetworkGuard.duplicates_settled(node, 10.6)
    # A node without a settle (sensors, monitor): settled at once, whatever has matched.
    node = SimpleNamespace(barrier=barrier, exclusive_settle=0.0, _barrier_open=None)
    assert NetworkGuard.duplicates_settled(node, 0.0)


def test_a_reader_that_never_acknowledges_does_not_take_the_others_flush():
    """
    nodes.common.flush asks every publisher in turn within one budget.

    Stub publishers: one whose reader never answers (a killed process stays matched until its
    lease ends), one acknowledged after 0.3 s. The second must be waited for until it is
    acknowledged, and flush must end within its budget (plus one slice).
    """
    from cmdf_ros.nodes import common

    class Pub:
        def __init__(self, acked_after):
            self.acked_at = time.monotonic() + acked_after
            self.asked = 0

        def wait_for_all_acked(self, timeout):
            self.asked += 1
            wait = timeout.nanoseconds / 1e9
            if time.monotonic() + wait >= self.acked_at:
                time.sleep(max(0.0, self.acked_at - time.monotonic()))
                return True
            time.sleep(wait)
            return False

    dead, live = Pub(float('inf')), Pub(0.3)
    began = time.monotonic()
    common.flush(dead, live, seconds=1.0)
    took = time.monotonic() - began
    assert live.acked_at <= time.monotonic() and live.asked >= 2
    assert 1.0 <= took < 1.0 + 3 * common.FLUSH_SLICE + 0.2, took
    assert dead.asked > live.asked          # asked until the budget ran out; live left early
    began = time.monotonic()
    common.flush(Pub(0.0), Pub(0.05))
    assert time.monotonic() - began < 0.5   # nothing to wait for: no budget spent


def test_the_two_publisher_check_waits_for_the_names_a_while():
    """NetworkGuard.names_known: False while a publisher has no node name, for NAME_WAIT s."""
    from types import SimpleNamespace

    from cmdf_ros.nodes import guard

    unnamed = '/_NODE_NAMESPACE_UNKNOWN_/' + guard.UNKNOWN_NAME
    graph = {'s1/measurement': ['/plant', unnamed]}
    node = SimpleNamespace(exclusive=[('s1/measurement', False)], _names_since=None,
                           nodes_on=lambda t, publishers: graph[t] if publishers else [])
    known = guard.NetworkGuard.names_known
    assert not known(node, 10.0)
    assert not known(node, 10.0 + 0.9 * guard.NAME_WAIT)
    graph['s1/measurement'] = ['/plant', '/stray']          # the name came
    assert known(node, 10.0 + 0.9 * guard.NAME_WAIT)
    graph['s1/measurement'] = ['/plant', unnamed]
    assert known(node, 10.0 + guard.NAME_WAIT)              # never came: check as it is
