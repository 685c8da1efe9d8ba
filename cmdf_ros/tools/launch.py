"""
cmdf-launch: run a whole CMDF network (plant, N sensors, monitor) as separate OS processes.

    cmdf-launch SCENARIO [--steps K] [--seed S] [--L L] [--record FILE] [--plot FILE.png]
                [--json] [--domain-id D] [--timeout T] [--mode lockstep|rate] [--rate HZ]
                [--namespace NS] [--params-file FILE]

The scenario is validated before anything starts. The children run in their own ROS domain (a
free random one unless --domain-id is given), with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST,
ROS_LOG_DIR (a temporary directory unless set) and the Fast DDS profile of the package
(unless FASTRTPS_DEFAULT_PROFILES_FILE is set). Progress goes to stderr: one updating line on
a terminal, a line every few seconds otherwise. At the end the per-sensor table (traces of
Sigma, Sigma^f, Sigma^t at the last step, empirical MSE and NEES of the run) goes to stdout,
or with --json one JSON document.

Ctrl-C (or SIGTERM) stops every child: SIGINT, then SIGTERM and SIGKILL after grace periods;
the children also get SIGTERM if the launcher itself dies. Exit status: 0 success, 1 a child
failed or the run timed out (which child, and the tail of its stderr, on stderr), 2 a usage
error or an invalid scenario (one line), 130 interrupted.
"""

import argparse
import fcntl
import functools
import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time

from . import tables
from .cli import CliError, float_at_least, int_at_least, Parser

PROG = 'cmdf-launch'

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130

GRACE_INT = 5.0
"""Seconds the children get to exit after SIGINT before SIGTERM."""

GRACE_TERM = 2.0
"""Seconds after SIGTERM before SIGKILL."""

DOMAIN_RANGE = (1, 101)
"""Domain ids picked at random (0 is the ROS default, above 101 port ranges collide)."""

TAIL_LINES = 12

_NAMESPACE = re.compile(r'^(/[A-Za-z_][A-Za-z0-9_]*)+$')


class _Interrupted(Exception):
    """SIGINT or SIGTERM to the launcher."""


def _kill_spec(text):
    """Parse I@K or I@K:R (sensor id, step, round or None) of --kill."""
    sensor, sep, when = text.partition('@')
    step, colon, rnd = when.partition(':')
    try:
        out = (int(sensor), int(step), int(rnd) if colon else None)
    except ValueError:
        out = None
    if not sep or out is None or out[0] < 1 or out[1] < 1 or (colon and out[2] < 0):
        raise argparse.ArgumentTypeError(
            f'expected SENSOR@STEP or SENSOR@STEP:ROUND such as 3@10 or 3@10:1, got {text!r}')
    return out


def build_parser():
    """Return the argument parser of cmdf-launch."""
    p = Parser(prog=PROG, description='Run a CMDF sensor network (plant, sensors, monitor) '
                                      'as separate processes in their own ROS domain.')
    p.add_argument('scenario', metavar='SCENARIO', help='scenario YAML file')
    p.add_argument('--steps', type=int_at_least(0), default=None,
                   help='steps to run (default: the scenario value; 0 = until Ctrl-C)')
    p.add_argument('--seed', type=int_at_least(0), default=None,
                   help='noise seed of the plant (default: the scenario value)')
    p.add_argument('--L', type=int_at_least(0), default=None, metavar='L',
                   help='consensus rounds per step (default: the scenario value)')
    p.add_argument('--record', metavar='FILE', default=None,
                   help='write JSON Lines, one line per step (see docs/NETWORK.md)')
    p.add_argument('--plot', metavar='FILE.png', default=None,
                   help='write traces of Sigma, Sigma^f, Sigma^t and the empirical MSE over k')
    p.add_argument('--json', action='store_true', help='print the final table as JSON')
    p.add_argument('--domain-id', type=int_at_least(0), default=None, metavar='D',
                   help='ROS domain id (default: a free random one in 1..101)')
    p.add_argument('--timeout', type=float_at_least(0.0), default=None, metavar='T',
                   help='give up after T seconds (default 300, or never with --steps 0; '
                        '0 = never)')
    p.add_argument('--mode', choices=('lockstep', 'rate'), default='lockstep',
                   help='lockstep: step k+1 after every estimate of k (default); '
                        'rate: a fixed frequency')
    p.add_argument('--rate', type=float_at_least(0.0), default=10.0, metavar='HZ',
                   help='steps per second in rate mode (default 10; 0 = all at once)')
    p.add_argument('--namespace', metavar='NS', default=None,
                   help='ROS namespace of the whole network, e.g. /cmdf (default: none)')
    p.add_argument('--params-file', metavar='FILE', default=None,
                   help='ROS parameters YAML passed to every node (e.g. config/params/)')
    p.add_argument('--indices-subscribers', type=int_at_least(0), default=0,
                   help=argparse.SUPPRESS)
    p.add_argument('--kill', type=_kill_spec, action='append', default=[],
                   metavar='I@K[:R]',
                   help='fault injection: SIGKILL sensor I when step K starts (the plant holds '
                        'step K until the process is dead), or with :R in the middle of step '
                        'K, right after its round-R pair was acknowledged (the sensor kills '
                        'itself there); repeatable')
    p.add_argument('--restart-after', type=float_at_least(0.0), default=None, metavar='T',
                   help='start every killed sensor again, with the same command line, T s '
                        'after its kill')
    p.add_argument('--sensors-per-process', type=int_at_least(1), default=1, metavar='K',
                   help='run K sensor nodes in each sensor process (the sensor_group '
                        'executable; default 1: one process per sensor)')
    return p


# Set-up ---------------------------------------------------------------------------------------

def _one_line(text):
    text = str(text).strip()
    return text.splitlines()[0] if text else ''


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
    here = os.path.dirname(os.path.abspath(__file__))
    candidates = [os.path.join(here, '..', '..', name),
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


def node_commands(args, scenario, record_path):
    """Return [(name, argv)] of the plant, the sensors and the monitor."""
    py = [sys.executable, '-m']
    path = os.path.abspath(args.scenario)
    common = ['-p', f'scenario:={path}']
    if args.steps is not None:
        common += ['-p', f'steps:={args.steps}']
    rounds = [] if args.L is None else ['-p', f'consensus_rounds:={args.L}']
    params = [] if args.params_file is None else ['--params-file',
                                                  os.path.abspath(args.params_file)]

    namespace = [] if not args.namespace else ['-r', f'__ns:={args.namespace}']

    def ros_args(name, *extra):
        return (['--ros-args', '-r', f'__node:={name}'] + namespace + params + common
                + list(extra))

    lockstep = args.mode == 'lockstep'
    plant = ['-p', f'mode:={args.mode}', '-p', f'rate:={float(args.rate)}']
    if args.seed is not None:
        plant += ['-p', f'seed:={args.seed}']
    out = [('plant', py + ['cmdf_ros.nodes.plant'] + ros_args('plant', *plant))]
    per_process = getattr(args, 'sensors_per_process', 1) or 1
    for first in range(1, scenario.N + 1, per_process) if per_process > 1 else ():
        # sensor_group names each node sensor_<i> and sets its sensor_id itself.
        last = min(first + per_process - 1, scenario.N)
        extra = rounds + ['-p', f'estimate_subscribers:={2 if lockstep else 1}']
        out.append((f'sensors_{first}-{last}',
                    py + ['cmdf_ros.nodes.sensor_group', '--ids', f'{first}-{last}',
                          '--ros-args'] + namespace + params + common + extra))
    for i in range(1, scenario.N + 1) if per_process == 1 else ():
        extra = rounds + ['-p', f'sensor_id:={i}',
                          '-p', f'estimate_subscribers:={2 if lockstep else 1}']
        out.append((f'sensor_{i}', py + ['cmdf_ros.nodes.sensor']
                    + ros_args(f'sensor_{i}', *extra)))
    monitor = rounds + ['-p', f'record:={os.path.abspath(record_path)}',
                        '-p', f'indices_subscribers:={args.indices_subscribers}']
    out.append(('monitor', py + ['cmdf_ros.nodes.monitor'] + ros_args('monitor', *monitor)))
    return out


# Children -------------------------------------------------------------------------------------

MONITOR_NICE = 10
"""
Scheduling niceness added to the monitor. It only observes: on a loaded machine it should
yield the CPU to the plant and the sensors (whose rounds are the critical path) and catch up
from its KEEP_ALL queues; at nice 10 the network ran 10-20 % faster on 2 cores.
"""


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
    """One child process with its stdout and stderr in files of the run directory."""

    def __init__(self, name, argv, env, run_dir, nice=0):
        """Start the process (with `nice` added to its scheduling niceness)."""
        self.name = name
        self.argv = argv
        self.err_path = os.path.join(run_dir, f'{name}.stderr')
        self.out_path = os.path.join(run_dir, f'{name}.stdout')
        with open(self.out_path, 'wb') as out, open(self.err_path, 'wb') as err:
            self.proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=err,
                                         preexec_fn=functools.partial(_child_setup, nice))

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


# Faults ---------------------------------------------------------------------------------------

class Faults:
    """
    --kill I@K, --kill I@K:R and --restart-after T.

    I@K: the plant gets ``hold_steps`` K and pauses before publishing step K; the launcher
    sees 'holding before step K' in the plant's stderr, SIGKILLs sensor I, waits for it to be
    reaped and creates <run dir>/resume_K: the sensor dies before step K's measurement exists.
    I@K:R: sensor I gets ``kill_at`` 'K:R' and SIGKILLs itself right after its round-R pair of
    step K was acknowledged (only the process itself knows when that is); the launcher
    expects that death. A killed sensor is started again T s later (a new process, the same
    argv without ``kill_at``). Each kill is reported with the wall-clock time it happened.
    """

    _HOLD = re.compile(rb'holding before step (\d+)')
    _SELF = re.compile(r'after round (\d+) of step (\d+) at ([0-9.]+)')

    def __init__(self, args, run_dir, stream):
        """Plan the kills of `args`; fault events go to `stream`."""
        self.kills = {}
        self.self_kills = {}         # sensor id -> (step, round)
        for sensor, step, rnd in getattr(args, 'kill', ()):
            if rnd is None:
                self.kills.setdefault(step, []).append(sensor)
            else:
                self.self_kills[sensor] = (step, rnd)
        self.restart_after = getattr(args, 'restart_after', None)
        self.run_dir = run_dir
        self.stream = stream
        self.events = {}             # sensor id -> ['killed@K', 'restarted', ...]
        self._restarts = []          # (due time, sensor id, argv)
        self._plant = None
        self._pos = 0
        self._started = time.monotonic()

    def argv(self, name, argv):
        """Return the argv of child `name` (the plant gets the hold steps, sensors kill_at)."""
        for sensor, (step, rnd) in self.self_kills.items():
            if name == f'sensor_{sensor}':
                return argv + ['-p', f"kill_at:='{step}:{rnd}'"]
        if name != 'plant' or not self.kills:
            return argv
        # Quoted: a bare 10 would be a YAML integer, and the parameter is a string.
        steps = ','.join(str(k) for k in sorted(self.kills))
        return argv + ['-p', f"hold_steps:='{steps}'",
                       '-p', f'hold_dir:={self.run_dir}']

    def attach(self, children):
        """Find the plant among the children."""
        self._plant = next((c for c in children if c.name == 'plant'), None)

    def _say(self, text):
        self.stream.write(f'\n{PROG}: fault: {text} '
                          f'(+{time.monotonic() - self._started:.2f} s)\n')
        self.stream.flush()

    def expected_death(self, child):
        """Tell whether `child` died by a kill_at of its own (not a failure)."""
        return (child.poll() == -signal.SIGKILL and not getattr(child, 'restarted', False)
                and any(child.name == f'sensor_{i}' for i in self.self_kills))

    def _self_killed(self, children):
        for c in children:
            if getattr(c, 'killed', False) or not self.expected_death(c):
                continue
            c.killed = True
            sensor = int(c.name.split('_')[1])
            step, rnd = self.self_kills[sensor]
            match = None
            for line in c.tail(40):
                match = self._SELF.search(line) or match
            when = f' at {match.group(3)}' if match else ''
            self._say(f'killed sensor {sensor} (SIGKILL, pid {c.proc.pid}) after round {rnd} '
                      f'of step {step}{when}')
            self.events.setdefault(sensor, []).append(f'killed@{step}:{rnd}')
            if self.restart_after is not None:
                argv = list(c.argv)
                cut = argv.index(f"kill_at:='{step}:{rnd}'")
                del argv[cut - 1:cut + 1]
                self._restarts.append((time.monotonic() + self.restart_after, sensor, argv))

    def poll(self, children, env, run_dir):
        """Carry out the kills the plant waits for and the restarts that are due."""
        self._self_killed(children)
        if self._plant is not None and self.kills:
            try:
                with open(self._plant.err_path, 'rb') as f:
                    f.seek(self._pos)
                    chunk = f.read()
            except OSError:
                chunk = b''
            cut = chunk.rfind(b'\n') + 1
            self._pos += cut
            for match in self._HOLD.finditer(chunk[:cut]):
                self._kill(int(match.group(1)), children)
        now = time.monotonic()
        for item in [r for r in self._restarts if r[0] <= now]:
            self._restarts.remove(item)
            _, sensor, argv = item
            runs = sum(1 for e in self.events[sensor] if e == 'restarted') + 1
            child = Child(f'sensor_{sensor}.restart{runs}', argv, env, run_dir)
            child.restarted = True
            children.append(child)
            self.events[sensor].append('restarted')
            self._say(f'restarted sensor {sensor} (pid {child.proc.pid})')

    def _kill(self, step, children):
        for sensor in self.kills.pop(step, ()):
            name = f'sensor_{sensor}'
            live = [c for c in children if (c.name == name or c.name.startswith(name + '.'))
                    and c.poll() is None and not getattr(c, 'killed', False)]
            for c in live:
                c.killed = True
                c.signal(signal.SIGKILL)
                c.proc.wait()
                self._say(f'killed sensor {sensor} (SIGKILL, pid {c.proc.pid}) before step '
                          f'{step} at {time.time():.6f}')
                if self.restart_after is not None:
                    self._restarts.append((time.monotonic() + self.restart_after, sensor,
                                           c.argv))
            self.events.setdefault(sensor, []).append(f'killed@{step}')
        open(os.path.join(self.run_dir, f'resume_{step}'), 'w').close()

    def finished(self, children):
        """Tell whether the run is complete: plant, monitor and every unkilled sensor done."""
        required = [c for c in children
                    if not getattr(c, 'killed', False) and not getattr(c, 'restarted', False)]
        if not all(c.poll() == 0 for c in required):
            return False
        # A restarted sensor that has not caught up by now is stopped with the others.
        return True


# Progress -------------------------------------------------------------------------------------

class RecordTail:
    """Follow the record file the monitor writes: count lines, keep the last one."""

    def __init__(self, path):
        """Follow `path` (it may not exist yet)."""
        self.path = path
        self.count = 0
        self.last = None
        self._pos = 0
        self._partial = b''

    def poll(self):
        """Read what was appended; return the number of complete lines so far."""
        try:
            with open(self.path, 'rb') as f:
                f.seek(self._pos)
                chunk = f.read()
        except OSError:
            return self.count
        self._pos += len(chunk)
        data = self._partial + chunk
        lines = data.split(b'\n')
        self._partial = lines.pop()
        for line in lines:
            if line.strip():
                self.count += 1
                self.last = line
        return self.count


class Progress:
    """Progress on stderr: an updating line on a terminal, periodic lines otherwise."""

    def __init__(self, total, stream=None, period=5.0):
        """Report against `total` steps (0 = unbounded)."""
        self.stream = sys.stderr if stream is None else stream
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.total = total
        self.period = period
        self._last_print = 0.0
        self._last_text = None
        self._started = time.monotonic()
        self._first_step_at = None
        self._last_done = 0
        self._last_change = self._started

    def update(self, done, note=''):
        """Show `done` steps (redrawn at most 10 times a second)."""
        now = time.monotonic()
        if done and self._first_step_at is None:
            self._first_step_at = (now, done)
        if done != self._last_done:
            self._last_done, self._last_change = done, now
        rate = ''
        if self._first_step_at and done > self._first_step_at[1]:
            # Up to the latest step, so the figure stays put while the children exit.
            t0, d0 = self._first_step_at
            rate = f'  {(done - d0) / max(self._last_change - t0, 1e-9):.1f} steps/s'
        total = f'/{self.total}' if self.total else ''
        text = f'{PROG}: step {done}{total}{rate}  {now - self._started:.1f} s'
        if note:
            text += f'  ({note})'
        if self.tty:
            if text != self._last_text and now - self._last_print >= 0.1:
                self.stream.write('\r\033[K' + text)
                self.stream.flush()
                self._last_print, self._last_text = now, text
        elif now - self._last_print >= self.period:
            self.stream.write(text + '\n')
            self.stream.flush()
            self._last_print = now

    def close(self):
        """End the updating line."""
        if self.tty and self._last_text is not None:
            self.stream.write('\n')
            self.stream.flush()


# Results --------------------------------------------------------------------------------------

LEVEL_NAMES = ('OK', 'WARN', 'ERROR')


def summary_rows(last):
    """Return one dict per sensor from the last record line."""
    from ..core.indices import relation
    import numpy as np

    rows = []
    for key in sorted(last['indices'], key=int):
        ind = last['indices'][key]
        st = last['stats'].get(key, {})
        mats = [np.array(ind[name]) for name in ('sigma', 'sigma_f', 'sigma_t')]
        level = st.get('level')
        rows.append({
            'id': int(key),
            'trace_sigma': float(np.trace(mats[0])),
            'trace_sigma_f': float(np.trace(mats[1])),
            'trace_sigma_t': float(np.trace(mats[2])),
            'mse': st.get('mse'), 'nees': st.get('nees'), 'nees_t': st.get('nees_t'),
            'status': LEVEL_NAMES[int(level)] if level is not None else 'silent',
            'relation': relation(*mats),
        })
    return rows


def render(rows, k):
    """Return the text table of the final step."""
    headers = ['sensor', 'Tr Sigma', 'Tr Sigma^f', 'Tr Sigma^t', 'MSE', 'NEES', 'status',
               'relation']
    body = [[r['id'], r['trace_sigma'], r['trace_sigma_f'], r['trace_sigma_t'], r['mse'],
             r['nees'], r['status'], r['relation']] for r in rows]
    return (f'indices at k = {k} (posteriors); MSE and NEES (against Sigma^f) over the run\n'
            + tables.table(headers, body))


def steps_per_s(records):
    """Return the network's steps per second from the sensors' publish stamps, or None."""
    first = records[0].get('estimates', {})
    last = records[-1].get('estimates', {})
    spans = [last[key]['stamp'] - first[key]['stamp'] for key in first if key in last]
    if len(records) < 2 or not spans or max(spans) <= 0:
        return None
    # The slowest sensor sets the pace; step 1 is excluded (it includes the start barrier).
    return (len(records) - 1) / max(spans)


def read_record(path):
    """Return every line of a record file as a dict."""
    with open(path, encoding='utf-8') as f:
        return [json.loads(line) for line in f if line.strip()]


def plot_record(records, path, title):
    """Write traces of Sigma, Sigma^f, Sigma^t and the running empirical MSE, per sensor."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    import numpy as np

    ids = sorted(records[-1]['indices'], key=int)
    ks = [r['k'] for r in records]
    ncols = min(len(ids), 3)
    nrows = math.ceil(len(ids) / ncols)
    fig = Figure(figsize=(4.2 * ncols, 3.2 * nrows + 0.5), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    names = (('sigma', r'Tr $\Sigma$', 'tab:blue'), ('sigma_f', r'Tr $\Sigma^f$', 'tab:orange'),
             ('sigma_t', r'Tr $\Sigma^t$', 'tab:green'))
    for ax, key in zip(axes.flat, ids):
        for name, text, colour in names:
            ax.plot(ks, [np.trace(np.array(r['indices'][key][name])) for r in records],
                    color=colour, label=text)
        mse = [r['stats'].get(key, {}).get('mse') for r in records]
        ax.plot(ks, [np.nan if v is None else v for v in mse], color='black', linestyle=':',
                label='empirical MSE')
        ax.set_title(f'sensor {key}')
        ax.set_xlabel('time step $k$')
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize='small')
    for ax in list(axes.flat)[len(ids):]:
        ax.set_visible(False)
    fig.suptitle(title)
    fig.savefig(path, dpi=120)


# main -----------------------------------------------------------------------------------------

def _validate(args):
    """Load the scenario and check the options before anything starts."""
    from ..core.errors import ScenarioError
    from ..core.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
        if args.L is not None:
            scenario = scenario.with_L(args.L)
    except ScenarioError as err:
        raise CliError(_one_line(err)) from None
    if args.plot is not None:
        if not args.plot.lower().endswith('.png'):
            raise CliError(f'--plot: expected a file name ending in .png, got {args.plot!r}')
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise CliError('--plot: matplotlib is not installed') from None
    if args.namespace is not None and not _NAMESPACE.match(args.namespace):
        raise CliError(f'--namespace: expected an absolute ROS namespace such as /cmdf, got '
                       f'{args.namespace!r}')
    if args.params_file is not None and not os.path.isfile(args.params_file):
        raise CliError(f'--params-file: no such file: {args.params_file}')
    for option, path in (('--record', args.record), ('--plot', args.plot)):
        if path is not None:
            folder = os.path.dirname(os.path.abspath(path))
            if not os.path.isdir(folder):
                raise CliError(f'{option}: no such directory: {folder}')
    steps = scenario.steps if args.steps is None else args.steps
    L = scenario.L if args.L is None else args.L
    kills = getattr(args, 'kill', ())
    for sensor, step, rnd in kills:
        if sensor > scenario.N:
            raise CliError(f'--kill: sensor {sensor} is not in 1..{scenario.N}')
        if steps and step > steps:
            raise CliError(f'--kill: step {step} is after the last step {steps}')
        if rnd is not None and rnd >= L:
            raise CliError(f'--kill: round {rnd} is not in 0..{L - 1} (L = {L})')
        if rnd is not None and sum(1 for k in kills if k[0] == sensor) > 1:
            # The sensor kills itself at K:R; a second kill of it could not be placed.
            raise CliError(f'--kill: sensor {sensor}@{step}:{rnd} must be its only kill')
    if getattr(args, 'kill', ()) and getattr(args, 'sensors_per_process', 1) > 1:
        raise CliError('--kill: needs one process per sensor (--sensors-per-process 1)')
    if getattr(args, 'restart_after', None) is not None and not getattr(args, 'kill', ()):
        raise CliError('--restart-after: needs --kill')
    if args.timeout is None:
        args.timeout = 300.0 if steps else 0.0
    if args.mode == 'rate' and args.rate == 0 and steps == 0:
        raise CliError('--rate 0 (all steps at once) needs --steps > 0')
    return scenario, steps


def _on_signal(signum, frame):
    raise _Interrupted()


def run(args, scenario, steps, stream=None):
    """Start the network, follow it, stop it; return (status, record path, tail, domain)."""
    domain, lock = pick_domain(args.domain_id)
    run_dir = tempfile.mkdtemp(prefix='cmdf_launch_')
    record_path = args.record or os.path.join(run_dir, 'record.jsonl')
    env = child_env(domain, os.path.join(run_dir, 'ros_log'))
    err = sys.stderr if stream is None else stream
    err.write(f'{PROG}: {scenario.name}: N={scenario.N}, L={scenario.L}, '
              f'steps={steps or "until Ctrl-C"}, ROS_DOMAIN_ID={domain}, logs in {run_dir}\n')
    err.flush()
    # Truncate now: the progress must not count the lines of an older run of the same file.
    try:
        open(record_path, 'w').close()
    except OSError as exc:
        raise CliError(f'--record: cannot write {record_path}: {exc.strerror or exc}') from None
    children = []
    tail = RecordTail(record_path)
    progress = Progress(steps, stream=err)
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = EXIT_OK
    started = time.monotonic()
    faults = Faults(args, run_dir, err)
    args.fault_events = faults.events
    try:
        for name, argv in node_commands(args, scenario, record_path):
            nice = MONITOR_NICE if name == 'monitor' else 0
            children.append(Child(name, faults.argv(name, argv), env, run_dir, nice))
        faults.attach(children)
        while True:
            time.sleep(0.1)
            done = tail.poll()
            faults.poll(children, env, run_dir)
            failed = [c for c in children
                      if c.poll() not in (None, 0) and not getattr(c, 'killed', False)
                      and not faults.expected_death(c)]
            if failed:
                progress.close()
                for c in failed:
                    err.write(f'{PROG}: error: {c.name} exited with status {c.poll()}; '
                              'its last output:\n')
                    err.writelines(f'    {line}\n' for line in c.tail())
                status = EXIT_FAILED
                break
            if faults.finished(children):
                tail.poll()
                break
            note = '' if done else 'waiting for discovery'
            progress.update(done, note)
            if args.timeout and time.monotonic() - started > args.timeout:
                progress.close()
                running = [c.name for c in children if c.poll() is None]
                err.write(f'{PROG}: error: timed out after {args.timeout:g} s at step {done}; '
                          f'still running: {", ".join(running)}\n')
                for c in children:
                    if c.poll() is None:
                        err.writelines(f'    {c.name}: {line}\n' for line in c.tail(4))
                status = EXIT_FAILED
                break
        progress.close()
    except _Interrupted:
        progress.close()
        err.write(f'{PROG}: interrupted; stopping the network\n')
        status = EXIT_INTERRUPTED
    finally:
        # Ignore a second Ctrl-C while the children are being stopped: no orphans.
        for s in old:
            signal.signal(s, signal.SIG_IGN)
        stop_all(children)
        for s, handler in old.items():
            signal.signal(s, handler)
        if lock is not None:
            lock.close()
    tail.poll()
    return status, record_path, tail, domain


def main(argv=None):
    """Run cmdf-launch with `argv` (default sys.argv[1:]); return the exit status."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(argv)
        scenario, steps = _validate(args)
        status, record_path, tail, domain = run(args, scenario, steps)
        records = read_record(record_path) if tail.count else []
        if not records:
            if status == EXIT_OK:
                raise CliError('the monitor wrote no step', EXIT_FAILED)
            return status
        rows = summary_rows(records[-1])
        events = getattr(args, 'fault_events', {})
        for row in rows:
            row['faults'] = ', '.join(events.get(row['id'], ()))
            if row['faults']:
                row['status'] += f" ({row['faults']})"
        k = records[-1]['k']
        rate = steps_per_s(records)
        if args.plot:
            try:
                plot_record(records, args.plot, f'{scenario.name}: L={scenario.L}, k=1..{k}')
            except (OSError, ValueError) as exc:
                raise CliError(f'--plot: cannot write {args.plot}: {_one_line(exc)}',
                               EXIT_FAILED) from None
        if args.json:
            print(json.dumps({'scenario': scenario.name, 'source': os.path.abspath(args.scenario),
                              'L': scenario.L, 'steps': k, 'domain_id': domain,
                              'steps_per_s': rate, 'status': status, 'record': args.record,
                              'plot': args.plot, 'sensors': rows}))
        else:
            print(render(rows, k))
            for key, text in sorted(records[-1].get('health', {}).items(), key=lambda kv:
                                    int(kv[0])):
                print(f'sensor {key}: {text}')
            if rate:
                print(f'{len(records)} steps, {rate:.1f} steps/s')
        sys.stdout.flush()
        return status
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return err.status


if __name__ == '__main__':
    sys.exit(main())
