#!/usr/bin/env python3
"""
Throughput of the CMDF network against a bare-rclpy barrier on the same graph, same run.

    python bench/bench_network.py [--steps 300] [--repeat 1] [--json] [--only 5|10]
        [--auth-cost] [--no-auth] [--baseline DIR]

Two configurations, both at L = 5: N = 5 on the case5 tree (1-2, 2-4, 3-4, 4-5) and N = 10 on
a ring (a scenario generated in a temporary file). For each:

- bare: N processes, one per graph node, each publishing std_msgs/Float64MultiArray
  [step, round, payload...] (the size of a consensus message) and starting round r + 1 only
  when every graph neighbour's (step, r) message is in; no arithmetic, no plant, no monitor.
  This is the limit of a per-round barrier over DDS here (bench/barrier.py, after
  /work/shared/bench/rclpy_ring.py, generalised from the ring to any graph).
- network lockstep: cmdf-launch (plant, N sensors, monitor with a record), the plant
  publishing step k + 1 after every estimate of step k: one more hop per step than bare.
- network burst: the plant publishes every step at once (--mode rate --rate 0), so the sensors
  run back to back like the bare members do.
- floor lockstep and floor burst: the bare members plus every other DDS sample of the
  network's step (a plant process publishing the measurements and the truth, an estimate per
  member and step read by a monitor process, and by the plant in lockstep), at the network's
  message sizes, with nothing computed (bench/barrier.py). No network of a plant, N sensor
  processes and a monitor can be faster here, so "network / floor" is what its own work
  (arithmetic, codecs, authentication, the monitor's indices and record) costs, and an aim
  above the floor's ratio cannot be met on this machine.

Rates are steps per second of the slowest member, from its second step to its last (the first
step is the start barrier), measured from the sensors' own publish stamps in the record. Each
repetition runs bare, the networks, the floors, bare, and divides by the mean of the two bare
rates. `first step` is the time from starting cmdf-launch to the last sensor's estimate of
step 1 (the start: interpreter, imports, discovery, the barrier), from the lockstep run (for
the floor: from starting its processes to the last member's end of its first step); each
repetition also runs lockstep with ``--no-preload`` (every node a new interpreter instead of
a fork of the launcher's preload server) and prints its first step beside it. The lockstep
floor's processes start as cmdf-launch's do, forks of one process that has imported the
messages (barrier.run's `fork`), the burst floor's as new interpreters: the two floors of the
first step with and without the preload.

`CPU per step` is the CPU time (every thread) of each kind of process per step, summed over
the processes of that kind: for the network, from /proc every 50 ms over the middle half of
its steps (a process that ended before that window, such as the plant in burst, is not
shown); for bare and the floor, as each process measured itself from its second step to its
last. The network runs CPU-bound on a 2-core machine, so its rate is about 2 cores divided by
this sum.

Comparisons within the same run (the VM's speed drifts between runs):

- ``--auth-cost``: also lockstep and burst with ``--no-auth`` (no HMAC tags), and the cost
  of authentication as 1 - authenticated / unauthenticated steps/s;
- ``--baseline DIR`` (repeatable): also lockstep and burst of another checkout of the
  package (e.g. the code before a change: ``git archive HEAD | tar -x -C DIR``), run with DIR
  as the working directory and first on PYTHONPATH, its own config/dds profile included,
  shown under DIR's last name;
- ``--no-auth``: every network run without authentication.

The aims of issue 14 are printed after the table (not asserted). Everything runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a free domain id per run and ROS_LOG_DIR in a
temporary directory.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, 'test'))

import barrier  # noqa: E402
from cmdf_ros import codec  # noqa: E402
from cmdf_ros.core.scenario import load_scenario  # noqa: E402
from cmdf_ros.tools import launch  # noqa: E402
from cmdf_ros.tools.launch.shm import clean_shm  # noqa: E402
import netutil  # noqa: E402

CASE5 = os.path.join(REPO, 'config', 'scenarios', 'case5.yaml')
L = 5


def ring_scenario(path, N):
    """Write a scalar N-sensor ring scenario (case5's numbers) and return its path."""
    data = {
        'name': f'ring{N}', 'steps': 300,
        'model': {'F': [[2.0]], 'Q': [[10.0]], 'Q_nominal': [[20.0]]},
        'initial': {'x0': [0.0], 'P0': [[20.0]]},
        'sensors': [{'H': [[1.0]], 'R': [[10.0]], 'R_nominal': [[20.0]]} for _ in range(N)],
        'topology': {'edges': [[i, i % N + 1] for i in range(1, N + 1)],
                     'weights': 'metropolis'},
        'consensus_rounds': L,
    }
    with open(path, 'w') as f:
        yaml.safe_dump(data, f)
    return path


# Network ------------------------------------------------------------------------------------

def record_path(log_dir, mode, auth=True, checkout=None, extra=()):
    """Return the file of the record of `run_network` with these arguments."""
    tag = ('' if auth else '_noauth') + ('' if checkout is None else '_base') + ''.join(extra)
    return os.path.join(log_dir, f'record_{mode}{tag}.jsonl')


def run_network(path, steps, mode, timeout, log_dir, auth=True, checkout=None, extra=(),
                beside=None):
    """
    Run cmdf-launch; return (steps/s of the slowest sensor, seconds to the first step).

    The rate comes from the sensors' publish stamps in the record; the first step is the time
    from starting cmdf-launch to the last sensor's estimate of step 1. `checkout`: run the
    package of that directory instead of this one; `extra`: more cmdf-launch options;
    `beside(env)`: start another process (a Popen) in the run's domain first, stopped after.
    """
    record = record_path(log_dir, mode, auth, checkout, extra)
    domain, lock = launch.pick_domain()
    other = None
    try:
        argv = [sys.executable, '-m', 'cmdf_ros.tools.launch', path, '--steps', str(steps),
                '--L', str(L), '--record', record, '--json', '--domain-id', str(domain),
                '--timeout', str(timeout)]
        if mode == 'burst':
            argv += ['--mode', 'rate', '--rate', '0']
        if not auth:
            argv.append('--no-auth')
        argv += list(extra)
        env = netutil.ros_env(domain, log_dir)
        if checkout is not None:
            env['PYTHONPATH'] = checkout + os.pathsep + env['PYTHONPATH']
        if beside is not None:
            other = beside(env)
        began = time.time()
        with open(os.path.join(log_dir, 'launch.out'), 'w+') as out, \
                open(os.path.join(log_dir, 'launch.err'), 'w+') as err:
            proc = subprocess.Popen(argv, env=env, stdout=out, stderr=err, text=True,
                                    cwd=checkout)
            snaps = wait_sampling(proc, timeout + 60)
            err.seek(0)
            stderr = err.read()
    finally:
        if other is not None:
            netutil.stop(other)
        if lock is not None:
            lock.close()
    if proc.returncode != 0:
        raise RuntimeError(f'cmdf-launch failed ({proc.returncode}):\n{stderr}')
    with open(record, encoding='utf-8') as f:
        records = [json.loads(line) for line in f if line.strip()]
    ids = sorted(records[0]['estimates'], key=int)
    rates = []
    for key in ids:
        t1 = records[0]['estimates'][key]['stamp']
        tk = records[-1]['estimates'][key]['stamp']
        rates.append((len(records) - 1) / (tk - t1))
    first = max(records[0]['estimates'][key]['stamp'] for key in ids) - began
    return min(rates), first, cpu_per_step(snaps, records)


def _cpu_by_pid(pids):
    """Return {pid: (role, CPU seconds)} of the processes `pids` that still exist."""
    tick = os.sysconf('SC_CLK_TCK')
    out = {}
    for pid in pids:
        fields = netutil.stat_fields(pid)
        if fields is not None:
            name = netutil.node_name(pid) or 'launcher'
            out[pid] = (name.split('_')[0], (int(fields[11]) + int(fields[12])) / tick)
    return out


def wait_sampling(proc, timeout, period=0.05):
    """Wait for cmdf-launch; return [(time, {pid: (role, CPU s)})] taken every `period` s."""
    end, snaps, pids, scanned = time.monotonic() + timeout, [], set(), 0.0
    while proc.poll() is None and time.monotonic() < end:
        if time.monotonic() - scanned > 0.5:    # forks and restarts: look again now and then
            pids, scanned = netutil.descendants(proc.pid) | {proc.pid}, time.monotonic()
        snaps.append((time.time(), _cpu_by_pid(pids)))
        time.sleep(period)
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    return snaps


def cpu_per_step(snaps, records):
    """
    Return {role: CPU ms per step} over the middle half of the steps of a network run.

    The CPU (all threads, from /proc) of cmdf-launch's processes by role (sensor, monitor,
    plant; launcher counts the launcher and its preload server) between the snapshots nearest
    to the moments the last sensor published its estimate of step K / 4 and of step 3 K / 4,
    divided by the steps the sensors made between those snapshots.
    """
    if len(records) < 8 or len(snaps) < 2:
        return {}

    def when(k):
        return max(e['stamp'] for e in records[k]['estimates'].values())
    ka, kb = len(records) // 4, 3 * len(records) // 4
    ta, tb = when(ka), when(kb)
    (sa, a), (sb, b) = (min(snaps, key=lambda s: abs(s[0] - t)) for t in (ta, tb))
    if sb <= sa:
        return {}
    steps = (kb - ka) / (tb - ta) * (sb - sa)
    cpu = {}
    for pid in a.keys() & b.keys():
        role = b[pid][0]
        cpu[role] = cpu.get(role, 0.0) + 1000 * (b[pid][1] - a[pid][1]) / steps
    return cpu


def run_barrier(scenario, steps, sizes, timeout, log_dir, io='', fork=False):
    """Run bench/barrier.py (bare, or the floor with io 'lockstep' or 'burst') in a free domain."""
    domain, lock = launch.pick_domain()
    env = netutil.ros_env(domain, log_dir)
    try:
        return barrier.run(scenario, steps, sizes['consensus'], timeout, env, io,
                           sizes['measurement'], sizes['estimate'], fork=fork)
    finally:
        # Its processes end by os._exit: their shared memory stays (cmdf-launch cleans its own).
        clean_shm(env)
        if lock is not None:
            lock.close()


def message_sizes(scenario):
    """Return the float count of each message of the network (authenticated), by topic."""
    m = max(s.m for s in scenario.sensors)
    return {'consensus': codec.ConsensusCodec(scenario.n, scenario.N, tagged=True)._wire.count,
            'measurement': codec.MeasurementCodec(m, 1, tagged=True)._wire.count,
            'estimate': codec.EstimateCodec(scenario.n, scenario.N, m,
                                            tagged=True)._wire.count}


def measure(row, path, scenario, sizes, a, baselines, tmp):
    """
    Run one repetition into `row`: bare, the networks, the floor, bare.

    The ratios use the mean of the two bare runs around the others, since the shared VM's
    speed drifts between runs.
    """
    auth = row['auth']
    before = run_barrier(scenario, a.steps, sizes, a.timeout, tmp)
    for mode in ('lockstep', 'burst'):
        row[mode], first, row['cpu_' + mode] = run_network(path, a.steps, mode, a.timeout,
                                                           tmp, auth)
        if mode == 'lockstep':
            row['first_s'] = first
    # The same lockstep run with each node a new interpreter (cmdf-launch's default forks
    # them from its preload server): what the preload gains at the start.
    row['lockstep_no_preload'], row['first_s_no_preload'], _ = run_network(
        path, a.steps, 'lockstep', a.timeout, tmp, auth, extra=['--no-preload'])
    if a.auth_cost and auth:
        for mode in ('lockstep', 'burst'):
            row[mode + '_noauth'], _, _ = run_network(path, a.steps, mode, a.timeout, tmp,
                                                      False)
    for name, checkout in baselines.items():
        for mode in ('lockstep', 'burst'):
            row[f'{mode}_{name}'], first, _ = run_network(path, a.steps, mode, a.timeout,
                                                          tmp, auth, checkout)
            if mode == 'lockstep':
                row[f'first_s_{name}'] = first
    # The lockstep floor starts as cmdf-launch does (forks of a process that has imported
    # the messages), the burst floor as with --no-preload (new interpreters): two first steps.
    for mode, fork in (('lockstep', True), ('burst', False)):
        floor = run_barrier(scenario, a.steps, sizes, a.timeout, tmp, mode, fork)
        row['floor_' + mode], row['cpu_floor_' + mode] = (floor['steps_per_s'],
                                                          floor['cpu_ms_per_step'])
        row['first_s_floor' + ('' if fork else '_no_preload')] = floor['first_s']
    after = run_barrier(scenario, a.steps, sizes, a.timeout, tmp)
    bare = 0.5 * (before['steps_per_s'] + after['steps_per_s'])
    row.update(bare=bare, bare_runs=[before['steps_per_s'], after['steps_per_s']],
               cpu_bare=before['cpu_ms_per_step'], rss_mb_bare=before['rss_mb'])
    for key in ['lockstep', 'burst', 'floor_lockstep', 'floor_burst', 'lockstep_noauth',
                'burst_noauth', 'lockstep_no_preload'] + [
                    f'{mode}_{name}' for name in baselines for mode in ('lockstep', 'burst')]:
        if key in row:
            row['ratio_' + key] = row[key] / bare
    for mode in ('lockstep', 'burst'):
        row[f'of_floor_{mode}'] = row[mode] / row['floor_' + mode]
    if 'burst_noauth' in row:
        row['auth_cost'] = 1.0 - row['burst'] / row['burst_noauth']
        row['auth_cost_lockstep'] = 1.0 - row['lockstep'] / row['lockstep_noauth']


def _cpu_text(cpu):
    return ', '.join(f'{role} {ms:.1f}' for role, ms in sorted(cpu.items())) + (
        f' = {sum(cpu.values()):.1f} ms' if cpu else 'not measured')


def print_row(label, row, baselines):
    """Print one repetition: steps/s, ratios, first step, CPU per step by role."""
    pad = ''
    print(f'{label:16s} bare {row["bare"]:7.1f} steps/s ({row["bare_runs"][0]:.0f}, '
          f'{row["bare_runs"][1]:.0f}) | network lockstep {row["lockstep"]:7.1f} '
          f'({row["ratio_lockstep"]:.2f}) | burst {row["burst"]:7.1f} '
          f'({row["ratio_burst"]:.2f}) | first step {row["first_s"]:.2f} s '
          f'({row["first_s_no_preload"]:.2f} s --no-preload)', flush=True)
    print(f'{pad:16s} floor (bare + the network\'s other samples, no arithmetic): lockstep '
          f'{row["floor_lockstep"]:7.1f} ({row["ratio_floor_lockstep"]:.2f}) | burst '
          f'{row["floor_burst"]:7.1f} ({row["ratio_floor_burst"]:.2f}) | network / floor: '
          f'lockstep {row["of_floor_lockstep"]:.2f}, burst {row["of_floor_burst"]:.2f} | '
          f'first step {row["first_s_floor"]:.2f} s '
          f'({row["first_s_floor_no_preload"]:.2f} s new interpreters)', flush=True)
    for name, key in (('bare', 'cpu_bare'), ('floor burst', 'cpu_floor_burst'),
                      ('network burst', 'cpu_burst'), ('floor lockstep', 'cpu_floor_lockstep'),
                      ('network lockstep', 'cpu_lockstep')):
        print(f'{pad:16s} CPU per step, {name + ":":17s} {_cpu_text(row[key])}'
              + (f' (a member process: {row["rss_mb_bare"]:.1f} MB RSS)' if name == 'bare'
                 else ''), flush=True)
    if 'burst_noauth' in row:
        print(f'{pad:16s} without auth: lockstep {row["lockstep_noauth"]:7.1f} '
              f'({row["ratio_lockstep_noauth"]:.2f}) | burst {row["burst_noauth"]:7.1f} '
              f'({row["ratio_burst_noauth"]:.2f}) | cost of auth: lockstep '
              f'{100 * row["auth_cost_lockstep"]:.1f} %, burst {100 * row["auth_cost"]:.1f} %',
              flush=True)
    for name in baselines:
        print(f'{pad:16s} {name + ":":13s} lockstep {row["lockstep_" + name]:7.1f} '
              f'({row["ratio_lockstep_" + name]:.2f}) | burst {row["burst_" + name]:7.1f} '
              f'({row["ratio_burst_" + name]:.2f}) | first step '
              f'{row["first_s_" + name]:.2f} s', flush=True)


AIMS = {'ratio_lockstep': 0.75, 'ratio_burst': 0.85, 'first_s': 2.0, 'auth_cost': 0.05}
"""Issue 14 (and 13, for authentication): printed beside the figures, never asserted."""


def print_aims(results):
    """Print each aim of issue 14 with the median reached and whether it is met."""
    print('\naims (issue 14; not asserted):')
    for label in dict.fromkeys(r['config'] for r in results):
        rows = [r for r in results if r['config'] == label]

        def med(key):
            return statistics.median(r[key] for r in rows)
        for key, text, at_most in (('ratio_lockstep', 'lockstep / bare', False),
                                   ('ratio_burst', 'burst / bare', False),
                                   ('first_s', 'seconds to the first step', True),
                                   ('auth_cost', 'authentication cost (burst)', True)):
            if key not in rows[0]:
                continue
            v, aim = med(key), AIMS[key]
            met = v <= aim if at_most else v >= aim
            print(f'  {label:16s} {text:28s} {v:6.2f} (aim {"<=" if at_most else ">="} '
                  f'{aim:g}): {"met" if met else "NOT met"}')
            floor = key.replace('ratio_', 'ratio_floor_')
            if floor != key and floor in rows[0]:
                f = med(floor)
                print(f'  {"":16s} {"  the floor reaches":28s} {f:6.3f}: the aim is '
                      + ('within the floor' if f >= aim else
                         'above the floor, out of reach of any network of these processes '
                         'on this machine'))
            if key == 'first_s' and 'first_s_floor' in rows[0]:
                f = med('first_s_floor')
                print(f'  {"":16s} {"  the floor reaches":28s} {f:6.2f} (forks, as cmdf-launch '
                      'starts its nodes): the aim is '
                      + ('within the floor' if f <= aim else 'below the floor, out of reach'))


def main():
    """Run the benchmark; print a table (or JSON) of steps/s and the ratios."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--steps', type=int, default=300)
    ap.add_argument('--repeat', type=int, default=1)
    ap.add_argument('--timeout', type=float, default=180.0)
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--only', choices=('5', '10'), default=None)
    ap.add_argument('--no-auth', action='store_true',
                    help='run every network without authentication (cmdf-launch --no-auth)')
    ap.add_argument('--auth-cost', action='store_true',
                    help='also run lockstep and burst with --no-auth, same run')
    ap.add_argument('--baseline', metavar='DIR', action='append', default=[],
                    help='also run lockstep and burst of the checkout in DIR, same run '
                    '(repeatable)')
    a = ap.parse_args()
    baselines = {os.path.basename(os.path.normpath(d)): os.path.abspath(d) for d in a.baseline}
    tmp = tempfile.mkdtemp(prefix='cmdf_bench_')
    configs = [('N=5 case5 tree', CASE5), ('N=10 ring', ring_scenario(
        os.path.join(tmp, 'ring10.yaml'), 10))]
    if a.only:
        configs = [configs[0 if a.only == '5' else 1]]
    results = []
    for label, path in configs:
        scenario = load_scenario(path).with_L(L)
        sizes = message_sizes(scenario)
        rows = []
        for rep in range(a.repeat):
            row = {'config': label, 'N': scenario.N, 'L': L, 'steps': a.steps, 'repeat': rep,
                   'auth': not a.no_auth}
            measure(row, path, scenario, sizes, a, baselines, tmp)
            rows.append(row)
            if not a.json:
                print_row(label, row, baselines)
        results += rows
        if a.repeat > 1 and not a.json:
            keys = [k for k in rows[0]
                    if k.startswith(('ratio_', 'first_s')) or k == 'auth_cost']
            med = ', '.join(f'{k} {statistics.median(r[k] for r in rows):.2f}' for k in keys)
            print(f'{label:16s} medians over {a.repeat} runs: {med}', flush=True)
    if a.json:
        print(json.dumps(results))
    else:
        print_aims(results)
    return 0


if __name__ == '__main__':
    sys.exit(main())
