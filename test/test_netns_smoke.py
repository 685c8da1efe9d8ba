"""
DDS between emulated hosts (network namespaces on one bridge): what works and what is isolated.

Run as a script, this file is also the talker / listener the tests start inside the
namespaces: `python test_netns_smoke.py talker|listener --topic T ...` prints one JSON line.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from netns import EmulatedHosts
from netns import IFNAME
from netns import netns_unavailable_reason
from netns import ros_env
import pytest

COUNT = 20
PAYLOAD = 10000            # bytes per message: 20 of them cannot hide in discovery traffic
CHILD_TIMEOUT = 60.0


def _qos():
    """Return the QoS of both ends: RELIABLE, KEEP_ALL."""
    from rclpy.qos import HistoryPolicy
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy
    return QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL,
                      reliability=ReliabilityPolicy.RELIABLE)


def _spin_until(node, done, timeout):
    """Spin `node` until done() is true or `timeout` s pass; return done()."""
    import rclpy
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.02)
    return done()


def talker(args):
    """Wait for a subscriber; publish args.count strings; wait until acked and it left."""
    import rclpy
    from rclpy.duration import Duration
    from std_msgs.msg import String
    started = time.time()
    rclpy.init()
    node = rclpy.create_node('netns_talker')
    pub = node.create_publisher(String, args.topic, _qos())
    created = time.time()
    matched = _spin_until(node, lambda: pub.get_subscription_count() > 0, args.discovery_timeout)
    out = {'role': 'talker', 'matched': matched, 'started': started, 'created': created,
           'matched_at': time.time()}
    if matched:
        for k in range(args.count):
            pub.publish(String(data='%d:' % k + 'x' * args.payload))
        out['acked'] = pub.wait_for_all_acked(Duration(seconds=20.0))
        # Stay until the listener has gone, so that nothing is cut short by our exit.
        _spin_until(node, lambda: pub.get_subscription_count() == 0, 20.0)
    print(json.dumps(out), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def listener(args):
    """Receive args.count strings (or time out); report the sequence numbers received."""
    import rclpy
    from std_msgs.msg import String
    started = time.time()
    rclpy.init()
    node = rclpy.create_node('netns_listener')
    got = []
    node.create_subscription(String, args.topic, lambda m: got.append(m.data), _qos())
    created = time.time()
    matched = _spin_until(node, lambda: node.count_publishers(args.topic) > 0,
                          args.discovery_timeout)
    out = {'role': 'listener', 'matched': matched, 'started': started, 'created': created,
           'matched_at': time.time()}
    if matched:
        t1 = time.monotonic()
        _spin_until(node, lambda: len(got) >= args.count, 30.0)
        out['receive_s'] = time.monotonic() - t1
    out['received'] = [int(s.split(':', 1)[0]) for s in got]
    out['sizes'] = sorted({len(s) for s in got})
    if matched:
        # Node names travel on their own (ros_discovery_info) and may come after the
        # endpoints: give them a moment once the talker is matched.
        _spin_until(node, lambda: 'netns_talker' in node.get_node_names(), 5.0)
    out['nodes'] = sorted(n for n in node.get_node_names() if n != 'netns_listener')
    print(json.dumps(out), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def _parse_report(net, proc, role):
    """Wait for `proc` (stdout piped) and return its JSON line; fail with its output if none."""
    try:
        out, err = proc.communicate(timeout=CHILD_TIMEOUT)
    except subprocess.TimeoutExpired:
        net.stop(proc)      # the whole process group: `ip` and the python under it
        out, err = proc.communicate(timeout=10)
    for line in reversed(out.splitlines()):
        if line.startswith('{'):
            return json.loads(line)
    pytest.fail('%s printed no report (exit %s)\nstdout:\n%s\nstderr:\n%s'
                % (role, proc.returncode, out, err))


def _pair(net, domain_id, log_dir, env_talker, env_listener, discovery_timeout, where=(0, 1)):
    """Start the talker in host where[0] and the listener in where[1]; return both reports."""
    me = os.path.abspath(__file__)
    topic = '/netns_smoke'
    common = ['--topic', topic, '--count', str(COUNT), '--payload', str(PAYLOAD),
              '--discovery-timeout', str(discovery_timeout)]
    procs = []
    try:
        for i, (role, extra) in enumerate((('listener', env_listener),
                                           ('talker', env_talker))):
            env = ros_env(domain_id, log_dir, **extra)
            procs.append(net.popen(where[1 - i], [sys.executable, me, role] + common, env=env,
                                   stdout=-1, stderr=-1, text=True))
        lis = _parse_report(net, procs[0], 'listener')
        tlk = _parse_report(net, procs[1], 'talker')
    finally:
        for p in procs:
            net.stop(p)
    # Discovery time, on the wall clock the namespaces share: from rclpy.init() in the later
    # of the two processes until each side sees its match.
    both = max(tlk['started'], lis['started'])
    for rep in (tlk, lis):
        rep['discovery_s'] = rep['matched_at'] - both
    return tlk, lis


@pytest.fixture
def domain_id():
    """Yield a ROS_DOMAIN_ID no cmdf-launch (or other test) on this machine holds meanwhile."""
    from cmdf_ros.tools.launch import pick_domain
    domain, lock = pick_domain()
    try:
        yield domain
    finally:
        if lock is not None:
            lock.close()


@pytest.fixture
def hosts():
    """Yield two emulated hosts; skip with the reason if namespaces cannot be created here."""
    reason = netns_unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    with EmulatedHosts(2) as net:
        yield net


@pytest.fixture
def log_dir():
    """Yield a temporary directory for ROS_LOG_DIR."""
    with tempfile.TemporaryDirectory(prefix='cmdf_netns_log_') as d:
        yield d


def test_unavailable_reason_is_none_or_text():
    """netns_unavailable_reason() answers None (usable) or a non-empty explanation."""
    reason = netns_unavailable_reason()
    assert reason is None or (isinstance(reason, str) and reason)


def test_hosts_are_set_up_and_removed():
    """Each host has lo and lan0 at its address, reaches the others; all of it goes on exit."""
    reason = netns_unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    with EmulatedHosts(3) as net:
        names = [h.name for h in net.hosts] + [net.bridge_ns]
        for h in net.hosts:
            addr = net.run(h.index, ['ip', '-4', 'addr', 'show', IFNAME]).stdout
            assert '%s/24' % h.ip in addr
            routes = net.run(h.index, ['ip', 'route']).stdout
            assert 'default' not in routes
        # UDP from host 0 to host 2 over the bridge, with python only (no ping needed).
        code = ('import socket,sys;s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM);'
                's.bind(("0.0.0.0",9999));s.settimeout(10);print(s.recvfrom(100)[0].decode())')
        rx = net.popen(2, [sys.executable, '-c', code], stdout=-1, text=True)
        send = ('import socket,sys,time\ns=socket.socket(socket.AF_INET,socket.SOCK_DGRAM)\n'
                'for _ in range(50):\n s.sendto(b"hi",(sys.argv[1],9999));time.sleep(0.1)')
        tx = net.popen(0, [sys.executable, '-c', send, net.hosts[2].ip],
                       stderr=subprocess.DEVNULL)
        assert rx.communicate(timeout=15)[0].strip() == 'hi'
        net.stop(tx)
    listed = subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names)


@pytest.mark.network
def test_default_discovery_across_hosts(hosts, log_dir, domain_id):
    """Default discovery: talker and listener on two hosts exchange 20 messages, in order."""
    before = [hosts.link_stats(i) for i in range(2)]
    tlk, lis = _pair(hosts, domain_id, log_dir, {}, {}, discovery_timeout=20.0)
    after = [hosts.link_stats(i) for i in range(2)]
    print('default discovery: talker %.3f s, listener %.3f s, 20 messages in %.3f s'
          % (tlk['discovery_s'], lis['discovery_s'], lis.get('receive_s', -1)))
    assert tlk['matched'] and lis['matched']
    assert lis['received'] == list(range(COUNT))
    assert tlk['acked']
    assert 'netns_talker' in lis['nodes']
    # The data crossed the link (UDP), not shared memory: at least all the payload bytes.
    sent = after[0]['tx_bytes'] - before[0]['tx_bytes']
    got = after[1]['rx_bytes'] - before[1]['rx_bytes']
    print('host 0 sent %d bytes, host 1 received %d bytes on %s' % (sent, got, IFNAME))
    assert sent >= COUNT * PAYLOAD and got >= COUNT * PAYLOAD


@pytest.mark.network
def test_localhost_range_isolates_hosts(hosts, log_dir, domain_id):
    """With LOCALHOST range on both hosts nothing is discovered across them (10 s wait)."""
    env = {'discovery_range': 'LOCALHOST'}
    tlk, lis = _pair(hosts, domain_id, log_dir, env, env, discovery_timeout=10.0)
    assert not tlk['matched'] and not lis['matched']
    assert lis['received'] == [] and 'netns_talker' not in lis['nodes']


@pytest.mark.network
def test_static_peers_with_localhost_range(hosts, log_dir, domain_id):
    """LOCALHOST range plus ROS_STATIC_PEERS=<other host> on both: they talk again."""
    ips = [h.ip for h in hosts.hosts]
    tlk, lis = _pair(hosts, domain_id, log_dir,
                     {'discovery_range': 'LOCALHOST', 'static_peers': [ips[1]]},
                     {'discovery_range': 'LOCALHOST', 'static_peers': [ips[0]]},
                     discovery_timeout=20.0)
    print('static peers both ways: talker %.3f s, listener %.3f s'
          % (tlk['discovery_s'], lis['discovery_s']))
    assert tlk['matched'] and lis['matched']
    assert lis['received'] == list(range(COUNT))


@pytest.mark.network
def test_static_peer_on_one_side_is_enough(hosts, log_dir, domain_id):
    """Only the talker names the listener's host in ROS_STATIC_PEERS: still discovered."""
    ips = [h.ip for h in hosts.hosts]
    tlk, lis = _pair(hosts, domain_id, log_dir,
                     {'discovery_range': 'LOCALHOST', 'static_peers': [ips[1]]},
                     {'discovery_range': 'LOCALHOST'},
                     discovery_timeout=20.0)
    print('static peer one way: talker %.3f s, listener %.3f s'
          % (tlk['discovery_s'], lis['discovery_s']))
    assert tlk['matched'] and lis['matched']
    assert lis['received'] == list(range(COUNT))


def _discovery_server_argv():
    """Return the argv of the Fast DDS discovery server of this venv, or None if absent."""
    path = os.path.join(os.path.dirname(sys.executable), 'fast-discovery-server')
    return [path] if os.access(path, os.X_OK) else None


@pytest.mark.network
@pytest.mark.parametrize('discovery_range', [None, 'LOCALHOST'])
def test_discovery_server(log_dir, domain_id, discovery_range):
    """
    A Fast DDS discovery server on host 0; talker and listener on hosts 1 and 2 find it.

    They use ROS_DISCOVERY_SERVER=<host 0>:11811; it takes precedence over the LOCALHOST range.
    The server binary needs the venv's libraries on LD_LIBRARY_PATH, which this (re-exec'd)
    interpreter has and passes on.
    """
    reason = netns_unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    server_argv = _discovery_server_argv()
    if server_argv is None:
        pytest.skip('no fast-discovery-server beside %s' % sys.executable)
    with EmulatedHosts(3) as net:
        address = '%s:11811' % net.hosts[0].ip
        server = net.popen(0, server_argv + ['-i', '0', '-l', net.hosts[0].ip, '-p', '11811'],
                           env=ros_env(domain_id, log_dir), stdout=-1, stderr=-1, text=True)
        try:
            env = {'discovery_range': discovery_range, 'ROS_DISCOVERY_SERVER': address}
            tlk, lis = _pair(net, domain_id, log_dir, env, env, discovery_timeout=20.0,
                             where=(1, 2))
            assert server.poll() is None, server.communicate()
        finally:
            net.stop(server)
        out = server.communicate(timeout=10)[0]
    print('discovery server (range %s): talker %.3f s, listener %.3f s'
          % (discovery_range, tlk['discovery_s'], lis['discovery_s']))
    assert 'Server is running' in out
    assert tlk['matched'] and lis['matched']
    assert lis['received'] == list(range(COUNT))


def main(argv=None):
    """Run one role inside an emulated host (used by the tests above)."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('role', choices=['talker', 'listener'])
    parser.add_argument('--topic', default='/netns_smoke')
    parser.add_argument('--count', type=int, default=COUNT)
    parser.add_argument('--payload', type=int, default=PAYLOAD)
    parser.add_argument('--discovery-timeout', type=float, default=20.0)
    args = parser.parse_args(argv)
    {'talker': talker, 'listener': listener}[args.role](args)


if __name__ == '__main__':
    main()
