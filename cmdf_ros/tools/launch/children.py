"""
The processes of a cmdf-launch run: their command lines, environment, domain, start and stop.

Nothing here reads the command line or writes progress: `node_commands` takes the parsed
options, `Child` is one started process, `stop_all` stops them in order.
"""

import fcntl
import functools
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time

from ..cli import CliError, EXIT_FAILED

GRACE_INT = 5.0
"""Seconds the children get to exit after SIGINT before SIGTERM."""

GRACE_TERM = 2.0
"""Seconds after SIGTERM before SIGKILL."""

DOMAIN_RANGE = (1, 101)
"""Domain ids picked at random (0 is the ROS default, above 101 port ranges collide)."""

TAIL_LINES = 12

MONITOR_NICE = 10
"""
Scheduling niceness added to the monitor once the network runs. It only observes: on a loaded
machine it should yield the CPU to the plant and the sensors (whose rounds are the critical
path) and catch up from its KEEP_ALL queues; at nice 10 the network ran 10-20 % faster on 2
cores. Not before the first step: the sensors' start barrier waits for the monitor's readers,
and a niced monitor starting among a dozen processes came last (N = 10 ring, first step
4.4-5.0 s niced from the start, 3.8-4.2 s niced after it; 3 runs each, alternating).
"""


# Domain and environment -----------------------------------------------------------------------

def _domain_lock(domain):
    """Hold a per-host lock on a domain id; return the open file, or None if it is taken."""
    folder = os.path.join(tempfile.gettempdir(), 'cmdf_ros_domains')
    os.makedirs(folder, exist_ok=True)
    handle = open(os.path.join(folder, f'{domain}.lock'), 'w')
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def pick_domain(requested=None, rng=None):
    """Return (domain id, lock handle): the requested id, or a random one no launcher holds."""
    if requested is not None:
        if requested > 232:
            raise CliError(f'--domain-id: must be in 0..232, got {requested}')
        return requested, _domain_lock(requested)
    rng = rng or random.SystemRandom()
    ids = list(range(DOMAIN_RANGE[0], DOMAIN_RANGE[1] + 1))
    rng.shuffle(ids)
    for domain in ids:
        handle = _domain_lock(domain)
        if handle is not None:
            return domain, handle
    raise CliError('no free ROS domain id in 1..101 (every one is held by a running launcher)',
                   EXIT_FAILED)


def profile_path():
    """Return the package's Fast DDS profile, or None when it cannot be found."""
    name = os.path.join('config', 'dds', 'fastdds_profile.xml')
    # First the checkout this module runs from (config/ beside cmdf_ros/), then the installs.
    checkout = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..', '..')
    candidates = [os.path.join(checkout, name),
                  os.path.join(sys.prefix, 'share', 'cmdf_ros', name)]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(os.path.join(get_package_share_directory('cmdf_ros'), name))
    except Exception:  # noqa: B902 - no AMENT_PREFIX_PATH, or not installed: try the others
        pass
    for path in candidates:
        if os.path.isfile(path):
            return os.path.normpath(path)
    return None


def child_env(domain, log_dir, base=None):
    """Return the environment of the children: own domain, host-only discovery, logs."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)     # deprecated, and it would fight the range
    env['ROS_LOG_DIR'] = env.get('ROS_LOG_DIR') or log_dir
    env.setdefault('PYTHONUNBUFFERED', '1')
    if not env.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        profile = profile_path()
        if profile:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile
    return env


_SENSOR_NAME = re.compile(r'sensor_(\d+)(?:\.restart\d+)?|sensors_(\d+)-(\d+)')


def sensor_ids(name):
    """
    Return (ids, group) of a child named by `node_commands` or a restart; ((), False) if no sensor.

    sensor_<i> and sensor_<i>.restart<n> run sensor i alone, sensors_<a>-<b> (sensor_group)
    the sensors a..b: group True.
    """
    m = _SENSOR_NAME.fullmatch(name)
    if m is None:
        return (), False
    if m[1] is not None:
        return (int(m[1]),), False
    return tuple(range(int(m[2]), int(m[3]) + 1)), True


def node_commands(args, scenario, record_path, auth=None, replayed=None):
    """
    Return [(name, argv)] of the recorder (--bag), the plant, the sensors and the monitor.

    A timing scenario has no plant: real drivers feed the sensors, or with --simulate the
    simulated drivers node does. `auth` (key file, run id) makes every node tag and check its
    messages (codec.auth). With --replay, cmdf-replay stands in for the plant and every node
    runs the `replayed` steps.
    """
    py = [sys.executable, '-m']
    # The file that was validated: a bare name may be an installed scenario (core.locate),
    # which the nodes, started elsewhere, would look for in their own folder.
    path = os.path.abspath(scenario.source)
    common = ['-p', f'scenario:={path}']
    steps = args.steps if replayed is None else replayed
    if steps is not None:
        common += ['-p', f'steps:={steps}']
    if auth is not None:
        common += ['-p', f'auth_key_file:={auth[0]}', '-p', f'run_id:={auth[1]}']
    rounds = [] if args.L is None else ['-p', f'consensus_rounds:={args.L}']
    params = [] if args.params_file is None else ['--params-file',
                                                  os.path.abspath(args.params_file)]

    namespace = [] if not args.namespace else ['-r', f'__ns:={args.namespace}']

    def ros_args(name, *extra):
        return (['--ros-args', '-r', f'__node:={name}'] + namespace + params + common
                + list(extra))

    timing = scenario.timing is not None
    seed = [] if args.seed is None else ['-p', f'seed:={args.seed}']
    out = []
    if timing and getattr(args, 'replay', None):
        # tools.replay_timed drives /clock and the drivers' topics; simulated time stands
        # still while the rounds run, so the round deadline is not the period's.
        common += ['-p', 'use_sim_time:=true', '-p', 'input_reliable:=true',
                   '-p', 'round_deadline:=5.0']
    bag = getattr(args, 'bag', None)
    # A recorder must see step 1: every node that publishes waits for its readers too.
    extra = ['-p', 'extra_readers:=1'] if bag else []
    if bag:
        out.append(('recorder', py + ['cmdf_ros.nodes.recorder'] + ros_args(
            'recorder', *(rounds + seed + ['-p', f'bag:={os.path.abspath(bag)}']))))
    replay = getattr(args, 'replay', None)
    if replay:
        # The recorded measurements in the plant's place (tools.replay), in lockstep; or
        # the drivers' and /clock of a timing run (tools.replay_timed).
        out.append(('replay', py + ['cmdf_ros.tools.replay', os.path.abspath(replay),
                                    '--steps', str(steps)]
                    + (['--namespace', args.namespace] if args.namespace else [])
                    + ([] if auth is None else ['--auth-key-file', auth[0],
                                                '--run-id', auth[1]])))
    elif not timing:
        plant = ['-p', f'mode:={args.mode}', '-p', f'rate:={float(args.rate)}'] + seed + extra
        out.append(('plant', py + ['cmdf_ros.nodes.plant'] + ros_args('plant', *plant)))
    elif args.simulate:
        drivers = ['-p', f'jitter:={float(args.jitter)}',
                   '-p', f'dropout:={float(args.dropout)}'] + seed
        out.append(('drivers', py + ['cmdf_ros.nodes.drivers']
                    + ros_args('drivers', *drivers)))
    # The estimate's readers: the monitor, and the plant when it runs in lockstep.
    readers = 2 if not timing and args.mode == 'lockstep' else 1
    per_process = getattr(args, 'sensors_per_process', 1) or 1
    for first in range(1, scenario.N + 1, per_process) if per_process > 1 else ():
        # sensor_group names each node sensor_<i> and sets its sensor_id itself.
        last = min(first + per_process - 1, scenario.N)
        own = rounds + ['-p', f'estimate_subscribers:={readers}'] + extra
        out.append((f'sensors_{first}-{last}',
                    py + ['cmdf_ros.nodes.sensor_group', '--ids', f'{first}-{last}',
                          '--ros-args'] + namespace + params + common + own))
    for i in range(1, scenario.N + 1) if per_process == 1 else ():
        own = (rounds + ['-p', f'sensor_id:={i}', '-p', f'estimate_subscribers:={readers}']
               + extra)
        out.append((f'sensor_{i}', py + ['cmdf_ros.nodes.sensor']
                    + ros_args(f'sensor_{i}', *own)))
    indices_readers = args.indices_subscribers + (1 if bag else 0)
    monitor = rounds + ['-p', f'record:={os.path.abspath(record_path)}',
                        '-p', f'indices_subscribers:={indices_readers}',
                        '-p', 'diagnostics_subscribers:='
                        f'{getattr(args, "diagnostics_subscribers", 0)}']
    if getattr(args, 'identify_every', 0):
        monitor += ['-p', f'identify_every:={args.identify_every}',
                    '-p', f'identify_Q_structure:={args.Q_structure}',
                    '-p', f'identify_R_structure:={args.R_structure}']
    out.append(('monitor', py + ['cmdf_ros.nodes.monitor'] + ros_args('monitor', *monitor)))
    return out


# Processes ------------------------------------------------------------------------------------

def _child_setup(nice=0):
    """Run in each child before exec: die with the launcher (Linux), own process group."""
    try:
        import ctypes
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except OSError:
        pass
    # The terminal's Ctrl-C reaches the launcher only; it stops the children in order.
    os.setpgid(0, 0)
    if nice:
        os.nice(nice)


class Child:
    """
    One child process with its stdout and stderr in files of the run directory.

    Two flags belong to fault injection (see faults.Faults): `killed`, set when the launcher
    killed it or it died by its own kill_at, so that its death is not a failure and the run
    does not wait for it; `restarted`, given to a sensor started again after a kill, which the
    run does not wait for either (it is stopped with the others when the run is done).
    """

    def __init__(self, name, argv, env, run_dir, nice=0, restarted=False, preload=None):
        """
        Start the process (with `nice` added to its scheduling niceness).

        With `preload` (a preload.Preloader) it is a fork of the preloaded server, not an
        exec of `argv`; it behaves the same.
        """
        self.name = name
        self.argv = argv
        self.killed = False
        self.restarted = restarted
        self.err_path = os.path.join(run_dir, f'{name}.stderr')
        self.out_path = os.path.join(run_dir, f'{name}.stdout')
        with open(self.out_path, 'wb') as out, open(self.err_path, 'wb') as err:
            if preload is not None:
                self.proc = preload.start(argv, env, self.out_path, self.err_path, nice)
                return
            self.proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=err,
                                         preexec_fn=functools.partial(_child_setup, nice))

    def renice(self, increment):
        """Add `increment` to the niceness of every thread of the running child."""
        # Linux keeps a niceness per thread: the process's own covers only its main thread.
        try:
            tids = os.listdir(f'/proc/{self.proc.pid}/task')
        except OSError:
            return
        for tid in map(int, tids):
            try:
                os.setpriority(os.PRIO_PROCESS, tid,
                               os.getpriority(os.PRIO_PROCESS, tid) + increment)
            except OSError:
                pass    # the thread ended meanwhile

    def poll(self):
        """Return the exit status, or None while it runs."""
        return self.proc.poll()

    def signal(self, signum):
        """Send a signal if the child still runs."""
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(signum)
            except ProcessLookupError:
                pass

    def tail(self, lines=TAIL_LINES):
        """Return the last lines of its stderr (and of its stdout, where Fast DDS writes)."""
        out = []
        for path in (self.err_path, self.out_path):
            try:
                with open(path, 'rb') as f:
                    f.seek(0, os.SEEK_END)
                    f.seek(max(0, f.tell() - 8192))
                    text = f.read().decode('utf-8', 'replace')
            except OSError:
                continue
            out += [line for line in text.splitlines() if line.strip()][-lines:]
        return out[-lines:]


def stop_all(children, grace_int=GRACE_INT, grace_term=GRACE_TERM):
    """Stop every child: SIGINT, then SIGTERM, then SIGKILL; reap them all."""
    for sig, grace in ((signal.SIGINT, grace_int), (signal.SIGTERM, grace_term),
                       (signal.SIGKILL, 5.0)):
        running = [c for c in children if c.poll() is None]
        if not running:
            return
        for c in running:
            c.signal(sig)
        end = time.monotonic() + grace
        while time.monotonic() < end and any(c.poll() is None for c in running):
            time.sleep(0.05)
