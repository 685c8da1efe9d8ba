"""
Emulated hosts: Linux network namespaces joined by a bridge, for multi-host DDS tests.

Plain Python (no pytest). Each emulated host is a network namespace with its own loopback and
one interface `lan0` (10.200.<subnet>.<i+1>/24) whose veth peer is a port of a bridge. The
bridge lives in a namespace of its own, so nothing at all is added to the root namespace (no
interface, no address, no route), and the host's own interfaces are never touched. The
namespaces have no route anywhere else, so default DDS discovery (SUBNET range, multicast)
inside them can reach only the other emulated hosts.

    with EmulatedHosts(2) as net:
        p = net.popen(0, [sys.executable, 'talker.py'], env=ros_env(domain_id=42, log_dir=d))
        print(net.hosts[1].ip)

Everything is named `cmdfT<pid>n<seq>-...` (`-br`, `-h0`, `-h1`, ...), so concurrent runs never
clash. It is all removed on exit of the `with` block (also on an exception or Ctrl-C), at
interpreter exit and on SIGTERM; namespaces left behind by a process that was SIGKILLed are
removed by the next run (`remove_stale()`: only those whose creating process is gone).
"""

import atexit
import functools
import itertools
import os
import re
import shutil
import signal
import subprocess
import threading
import time

PREFIX = 'cmdfT'
IFNAME = 'lan0'
"""Name of each emulated host's interface on the bridge."""
IP_TIMEOUT = 10.0
_NAME_RE = re.compile(r'^%s(\d+)n\d+' % PREFIX)
_seq = itertools.count()
_live = set()
_live_lock = threading.Lock()
_signal_installed = False


class NetnsError(RuntimeError):
    """An `ip` command failed; the message holds the command and its stderr."""


def _ip(*args, check=True):
    """Run `ip <args>` and return the CompletedProcess; raise NetnsError if it fails."""
    argv = ['ip'] + [str(a) for a in args]
    try:
        res = subprocess.run(argv, capture_output=True, text=True, timeout=IP_TIMEOUT)
    except subprocess.TimeoutExpired:
        raise NetnsError('%s: timed out after %.0f s' % (' '.join(argv), IP_TIMEOUT))
    if check and res.returncode != 0:
        raise NetnsError('%s: exit %d: %s' % (' '.join(argv), res.returncode,
                                              res.stderr.strip() or res.stdout.strip()))
    return res


def _existing_netns():
    """Return the names of the network namespaces known to `ip netns`."""
    res = _ip('netns', 'list', check=False)
    return [line.split()[0] for line in res.stdout.splitlines() if line.strip()]


def _kill_netns_pids(ns, grace=2.0):
    """SIGTERM, then SIGKILL, every process still running in namespace `ns`."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        pids = [int(p) for p in _ip('netns', 'pids', ns, check=False).stdout.split()]
        if not pids:
            return
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline:
            if not _ip('netns', 'pids', ns, check=False).stdout.split():
                return
            time.sleep(0.05)


def _delete_netns(ns):
    """Kill what runs in `ns` and delete it (its veth ends go with it)."""
    _kill_netns_pids(ns)
    _ip('netns', 'del', ns, check=False)


def _pid_alive(pid):
    """Return True if process `pid` exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale():
    """Delete namespaces named by this module whose creating process no longer exists."""
    removed = []
    for ns in _existing_netns():
        match = _NAME_RE.match(ns)
        if match and not _pid_alive(int(match.group(1))):
            _delete_netns(ns)
            removed.append(ns)
    return removed


@functools.lru_cache(maxsize=None)
def netns_unavailable_reason():
    """
    Return None if emulated hosts can be created here, else a string saying why not.

    Checks, in order: Linux, the `ip` tool, root, then creates a probe namespace with a bridge
    and a veth pair in it and runs a command inside it with `ip netns exec`.
    """
    if os.uname().sysname != 'Linux':
        return 'network namespaces need Linux (this is %s)' % os.uname().sysname
    if shutil.which('ip') is None:
        return "the 'ip' tool (iproute2) is not installed"
    if os.geteuid() != 0:
        return 'creating network namespaces needs root (euid is %d)' % os.geteuid()
    probe = '%s%dn%d-probe' % (PREFIX, os.getpid(), next(_seq))
    try:
        _ip('netns', 'add', probe)
    except NetnsError as exc:
        return 'cannot create a network namespace: %s' % exc
    try:
        _ip('-n', probe, 'link', 'add', 'br0', 'type', 'bridge')
        _ip('-n', probe, 'link', 'add', 'va', 'type', 'veth', 'peer', 'name', 'vb')
        _ip('-n', probe, 'link', 'set', 'va', 'master', 'br0')
        res = subprocess.run(['ip', 'netns', 'exec', probe, 'ip', 'link', 'show', 'vb'],
                             capture_output=True, text=True, timeout=IP_TIMEOUT)
        if res.returncode != 0:
            return "'ip netns exec' does not work here: %s" % res.stderr.strip()
    except NetnsError as exc:
        return 'cannot create a bridge or veth pair in a namespace: %s' % exc
    except subprocess.TimeoutExpired:
        return "'ip netns exec' timed out"
    finally:
        _ip('netns', 'del', probe, check=False)
    return None


def ros_env(domain_id, log_dir, discovery_range=None, static_peers=None, base=None, **extra):
    """
    Return an environment for a ROS 2 process: a copy of `base` (default os.environ).

    ROS_DOMAIN_ID and ROS_LOG_DIR are always set. `discovery_range` None removes
    ROS_AUTOMATIC_DISCOVERY_RANGE (default: SUBNET, only for processes inside emulated
    hosts), else sets it ('LOCALHOST', 'SUBNET', 'OFF'). `static_peers` is a list of
    addresses for ROS_STATIC_PEERS (None removes it). ROS_LOCALHOST_ONLY and
    ROS_DISCOVERY_SERVER inherited from `base` are removed; `extra` is added last.
    """
    env = dict(os.environ if base is None else base)
    for key in ('ROS_LOCALHOST_ONLY', 'ROS_DISCOVERY_SERVER', 'ROS_STATIC_PEERS',
                'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        env.pop(key, None)
    env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env['ROS_LOG_DIR'] = str(log_dir)
    if discovery_range is not None:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range
    if static_peers:
        env['ROS_STATIC_PEERS'] = ';'.join(static_peers)
    env.update({k: str(v) for k, v in extra.items()})
    return env


class Host:
    """One emulated host: a network namespace with `lan0` at `ip` on the bridge."""

    def __init__(self, index, name, ip):
        """Record the index in EmulatedHosts.hosts, the namespace name and the address."""
        self.index = index
        self.name = name
        self.ip = ip

    def __repr__(self):
        """Return e.g. Host(0, cmdfT123n0-h0, 10.200.7.1)."""
        return 'Host(%d, %s, %s)' % (self.index, self.name, self.ip)


def _on_sigterm(signum, frame):
    """Remove every live EmulatedHosts, then die of SIGTERM as if unhandled."""
    with _live_lock:
        live = list(_live)
    for net in live:
        net.close()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)


def _install_cleanup_hooks():
    """Register the atexit hook once, and the SIGTERM hook if SIGTERM is unhandled."""
    global _signal_installed
    if _signal_installed:
        return
    _signal_installed = True
    atexit.register(_close_all)
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL):
        signal.signal(signal.SIGTERM, _on_sigterm)


def _close_all():
    """Close every EmulatedHosts still open (atexit)."""
    with _live_lock:
        live = list(_live)
    for net in live:
        net.close()


class EmulatedHosts:
    """
    A context manager for `count` emulated hosts on one bridge.

    hosts[i] has namespace hosts[i].name and address hosts[i].ip = 10.200.<subnet>.<i+1>.
    `subnet` (1-254) defaults to a value derived from the pid; as the addresses exist only
    inside these namespaces, equal `subnet` values in concurrent runs do not clash.
    `mcast_snooping` False (default) makes the bridge flood multicast to every port, as a
    plain switch does.
    """

    def __init__(self, count, subnet=None, mcast_snooping=False):
        """Only record the parameters; the namespaces are created by __enter__ (or open())."""
        if not 1 <= count <= 250:
            raise ValueError('count must be 1..250, not %r' % (count,))
        seq = next(_seq)
        self.count = count
        self.subnet = int(subnet) if subnet is not None else (os.getpid() + seq) % 254 + 1
        if not 1 <= self.subnet <= 254:
            raise ValueError('subnet must be 1..254, not %r' % (subnet,))
        self.mcast_snooping = mcast_snooping
        self.tag = '%s%dn%d-' % (PREFIX, os.getpid(), seq)
        self.bridge_ns = self.tag + 'br'
        self.hosts = [Host(i, '%sh%d' % (self.tag, i), '10.200.%d.%d' % (self.subnet, i + 1))
                      for i in range(count)]
        self._procs = []
        self._created = []
        self._closed = False

    def open(self):
        """Create the namespaces, bridge and links; on any failure undo all and raise."""
        reason = netns_unavailable_reason()
        if reason is not None:
            raise NetnsError(reason)
        remove_stale()
        _install_cleanup_hooks()
        with _live_lock:
            _live.add(self)
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def _build(self):
        """Create the bridge namespace, then one namespace, veth pair and address per host."""
        br = self.bridge_ns
        _ip('netns', 'add', br)
        self._created.append(br)
        _ip('-n', br, 'link', 'set', 'lo', 'up')
        _ip('-n', br, 'link', 'add', 'br0', 'type', 'bridge',
            'mcast_snooping', '1' if self.mcast_snooping else '0')
        _ip('-n', br, 'link', 'set', 'br0', 'up')
        for h in self.hosts:
            _ip('netns', 'add', h.name)
            self._created.append(h.name)
            # The veth pair is born in the bridge namespace; one end moves straight into the
            # host namespace, so the root namespace never sees either end.
            port = 'p%d' % h.index
            _ip('-n', br, 'link', 'add', port, 'type', 'veth', 'peer', 'name', IFNAME,
                'netns', h.name)
            _ip('-n', br, 'link', 'set', port, 'master', 'br0')
            _ip('-n', br, 'link', 'set', port, 'up')
            _ip('-n', h.name, 'link', 'set', 'lo', 'up')
            _ip('-n', h.name, 'addr', 'add', '%s/24' % h.ip, 'dev', IFNAME)
            _ip('-n', h.name, 'link', 'set', IFNAME, 'up')
        self._wait_links_up()

    def _wait_links_up(self, timeout=5.0):
        """Wait until every host's interface reports carrier (LOWER_UP)."""
        deadline = time.monotonic() + timeout
        for h in self.hosts:
            while 'LOWER_UP' not in _ip('-n', h.name, 'link', 'show', IFNAME).stdout:
                if time.monotonic() > deadline:
                    raise NetnsError('%s: %s has no carrier after %.0f s'
                                     % (h.name, IFNAME, timeout))
                time.sleep(0.02)

    def __enter__(self):
        """Create everything and return self."""
        return self.open()

    def __exit__(self, exc_type, exc, tb):
        """Stop the children and remove everything, whatever happened."""
        left = self.close()
        if left and exc_type is None:
            raise NetnsError('namespaces left behind: %s' % ', '.join(left))
        return False

    def popen(self, i, argv, env=None, **kwargs):
        """
        Start `argv` in host i with `ip netns exec` and return its subprocess.Popen.

        `env` defaults to a copy of os.environ; keyword arguments go to Popen (for example
        stdout/stderr). The Popen is the `ip` process, which runs `argv` as its child and exits
        with its status; both are in a session (process group) of their own, which stop() and
        close() signal as a whole.
        """
        if self._closed:
            raise NetnsError('EmulatedHosts already closed')
        kwargs.setdefault('start_new_session', True)
        kwargs.setdefault('stdin', subprocess.DEVNULL)
        proc = subprocess.Popen(['ip', 'netns', 'exec', self.hosts[i].name] + list(argv),
                                env=dict(os.environ) if env is None else env, **kwargs)
        self._procs.append(proc)
        return proc

    def run(self, i, argv, timeout=30.0, **kwargs):
        """Run `argv` in host i to completion and return the CompletedProcess (text output)."""
        kwargs.setdefault('capture_output', True)
        kwargs.setdefault('text', True)
        return subprocess.run(['ip', 'netns', 'exec', self.hosts[i].name] + list(argv),
                              timeout=timeout, **kwargs)

    def link_stats(self, i):
        """Return {'rx_bytes', 'tx_bytes', 'rx_packets', 'tx_packets'} of host i's interface."""
        out = _ip('-n', self.hosts[i].name, '-s', 'link', 'show', IFNAME).stdout.splitlines()
        for k, line in enumerate(out):
            if line.strip().startswith('RX:'):
                rx = out[k + 1].split()
            if line.strip().startswith('TX:'):
                tx = out[k + 1].split()
        return {'rx_bytes': int(rx[0]), 'rx_packets': int(rx[1]),
                'tx_bytes': int(tx[0]), 'tx_packets': int(tx[1])}

    def stop(self, proc, grace=3.0):
        """SIGINT the process group of `proc`, then SIGKILL after `grace` s; return its code."""
        if proc.poll() is None:
            for sig, wait in ((signal.SIGINT, grace), (signal.SIGKILL, 5.0)):
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    proc.wait(timeout=wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
        return proc.poll()

    def close(self):
        """
        Stop the children started here and delete every namespace (idempotent).

        Return the names of namespaces of this instance that still exist (normally none).
        """
        if self._closed:
            return []
        self._closed = True
        try:
            for proc in self._procs:
                self.stop(proc, grace=1.0)
            for ns in reversed(self._created):
                _delete_netns(ns)
        finally:
            with _live_lock:
                _live.discard(self)
        return [ns for ns in _existing_netns() if ns.startswith(self.tag)]
