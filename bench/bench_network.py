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
  This is the limit of a per-round barrier over DDS here (after /work/shared/bench/rclpy_ring.py,
  generalised from the ring to any graph; carried here, not imported).
- network lockstep: cmdf-launch (plant, N sensors, monitor with a record), the plant
  publishing step k + 1 after every estimate of step k: one more hop per step than bare.
- network burst: the plant publishes every step at once (--mode rate --rate 0), so the sensors
  run back to back like the bare members do.

Rates are steps per second of the slowest member, from its second step to its last (the first
step is the start barrier), measured from the sensors' own publish stamps in the record. Each
repetition runs bare, lockstep, burst, bare, and divides by the mean of the two bare rates.
`first step` is the time from starting cmdf-launch to the last sensor's estimate of step 1
(the start: interpreter, imports, discovery, the barrier), from the lockstep run; each
repetition also runs lockstep with ``--no-preload`` (every node a new interpreter instead of
a fork of the launcher's preload server) and prints its first step beside it.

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

from cmdf_ros.core.scenario import load_scenario  # noqa: E402
from cmdf_ros.tools import launch  # noqa: E402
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


# Bare barrier -------------------------------------------------------------------------------

def member(idx, neighbours, steps, rounds, size, timeout):
    """One bare member: publish (step, round), wait for every neighbour's, repeat."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    t0 = time.monotonic()
    rclpy.init()
    node = Node(f'bare{idx}', start_parameter_services=False)
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Float64MultiArray, f'bare/n{idx}', qos)
    seen = {j: set() for j in neighbours}

    def make_cb(src):
        def cb(msg):
            seen[src].add((int(msg.data[0]), int(msg.data[1])))
        return cb

    subs = [node.create_subscription(Float64MultiArray, f'bare/n{j}', make_cb(j), qos)
            for j in neighbours]
    ex = EventsExecutor()
    ex.add_node(node)
    deadline = t0 + timeout
    while not (pub.get_subscription_count() >= len(neighbours)
               and all(s.get_publisher_count() >= 1 for s in subs)):
        ex.spin_once(timeout_sec=0.02)
        if time.monotonic() > deadline:
            print(json.dumps({'idx': idx, 'error': 'match timeout'}), flush=True)
            return 1
    msg = Float64MultiArray()
    msg.data = [0.0] * max(size, 2)
    t_start = None
    for step in range(steps):
        for rnd in range(rounds):
            msg.data[0] = float(step)
            msg.data[1] = float(rnd)
            pub.publish(msg)
            key = (step, rnd)
            last = time.monotonic()
            while not all(key in s for s in seen.values()):
                ex.spin_once(timeout_sec=0.05)
                now = time.monotonic()
                if now - last > 0.5:  # as the reference does: re-send, duplicates are harmless
                    pub.publish(msg)
                    last = now
                if now > deadline:
                    print(json.dumps({'idx': idx, 'error': 'round timeout', 'step': step}),
                          flush=True)
                    return 1
            for s in seen.values():
                s.discard(key)
        if step == 0:
            t_start = time.monotonic()
    elapsed = time.monotonic() - t_start
    hold = time.monotonic() + 1.0   # keep serving neighbours that finish their last round
    while time.monotonic() < hold:
        ex.spin_once(timeout_sec=0.05)
    print(json.dumps({'idx': idx, 'steps_per_s': (steps - 1) / elapsed}), flush=True)
    # The result is out; a teardown that hangs (seen once at 100 % CPU) must not stall the run.
    os._exit(0)


def run_bare(scenario, steps, size, timeout, log_dir):
    """Run the bare barrier on the scenario's graph; return steps/s of the slowest member."""
    domain, lock = launch.pick_domain()
    try:
        env = netutil.ros_env(domain, log_dir)
        procs = []
        for i in range(1, scenario.N + 1):
            nbrs = ','.join(str(j) for j in scenario.in_neighbours(i))
            procs.append(subprocess.Popen(
                [sys.executable, os.path.abspath(__file__), '--member', str(i),
                 '--neighbours', nbrs, '--steps', str(steps), '--size', str(size),
                 '--timeout', str(timeout)], env=env, stdout=subprocess.PIPE, text=True))
        rows = []
        try:
            for p in procs:
                out, _ = p.communicate(timeout=timeout + 30)
                rows += [json.loads(line) for line in out.splitlines() if line.startswith('{')]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    finally:
        if lock is not None:
            lock.close()
    errors = [r for r in rows if 'error' in r]
    if errors or len(rows) != scenario.N:
        raise RuntimeError(f'bare run failed: {errors or rows}')
    return min(r['steps_per_s'] for r in rows)


# Network ------------------------------------------------------------------------------------

def run_network(path, steps, mode, timeout, log_dir, auth=True, checkout=None, extra=()):
    """
    Run cmdf-launch; return (steps/s of the slowest sensor, seconds to the first step).

    The rate comes from the sensors' publish stamps in the record; the first step is the time
    from starting cmdf-launch to the last sensor's estimate of step 1. `checkout`: run the
    package of that directory instead of this one; `extra`: more cmdf-launch options.
    """
    tag = ('' if auth else '_noauth') + ('' if checkout is None else '_base') + ''.join(extra)
    record = os.path.join(log_dir, f'record_{mode}{tag}.jsonl')
    domain, lock = launch.pick_domain()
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
        began = time.time()
        res = subprocess.run(argv, env=env, capture_output=True, text=True,
                             timeout=timeout + 60, cwd=checkout)
    finally:
        if lock is not None:
            lock.close()
    if res.returncode != 0:
        raise RuntimeError(f'cmdf-launch failed ({res.returncode}):\n{res.stderr}')
    with open(record) as f:
        records = [json.loads(line) for line in f if line.strip()]
    ids = sorted(records[0]['estimates'], key=int)
    rates = []
    for key in ids:
        t1 = records[0]['estimates'][key]['stamp']
        tk = records[-1]['estimates'][key]['stamp']
        rates.append((len(records) - 1) / (tk - t1))
    first = max(records[0]['estimates'][key]['stamp'] for key in ids) - began
    return min(rates), first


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
    ap.add_argument('--member', type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument('--neighbours', default='', help=argparse.SUPPRESS)
    ap.add_argument('--size', type=int, default=5, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.member is not None:
        nbrs = [int(j) for j in a.neighbours.split(',') if j]
        return member(a.member, nbrs, a.steps, L, a.size, a.timeout)
    baselines = {os.path.basename(os.path.normpath(d)): os.path.abspath(d) for d in a.baseline}
    tmp = tempfile.mkdtemp(prefix='cmdf_bench_')
    configs = [('N=5 case5 tree', CASE5), ('N=10 ring', ring_scenario(
        os.path.join(tmp, 'ring10.yaml'), 10))]
    if a.only:
        configs = [configs[0 if a.only == '5' else 1]]
    results = []
    for label, path in configs:
        scenario = load_scenario(path).with_L(L)
        size = 3 + scenario.n * scenario.n + scenario.n
        rows = []
        for rep in range(a.repeat):
            # bare, network(s), bare: the ratios use the mean of the two bare runs around
            # them, since the shared VM's speed drifts between runs.
            auth = not a.no_auth
            before = run_bare(scenario, a.steps, size, a.timeout, tmp)
            lockstep, first = run_network(path, a.steps, 'lockstep', a.timeout, tmp, auth)
            burst, _ = run_network(path, a.steps, 'burst', a.timeout, tmp, auth)
            # The same lockstep run with each node a new interpreter (cmdf-launch's default
            # forks them from its preload server): what the preload gains at the start.
            extra = {}
            extra['lockstep_no_preload'], extra['first_s_no_preload'] = run_network(
                path, a.steps, 'lockstep', a.timeout, tmp, auth, extra=['--no-preload'])
            if a.auth_cost and auth:
                extra['lockstep_noauth'], _ = run_network(path, a.steps, 'lockstep', a.timeout,
                                                          tmp, False)
                extra['burst_noauth'], _ = run_network(path, a.steps, 'burst', a.timeout, tmp,
                                                       False)
            for name, checkout in baselines.items():
                extra[f'lockstep_{name}'], extra[f'first_s_{name}'] = run_network(
                    path, a.steps, 'lockstep', a.timeout, tmp, auth, checkout)
                extra[f'burst_{name}'], _ = run_network(path, a.steps, 'burst', a.timeout, tmp,
                                                        auth, checkout)
            after = run_bare(scenario, a.steps, size, a.timeout, tmp)
            bare = 0.5 * (before + after)
            row = {'config': label, 'N': scenario.N, 'L': L, 'steps': a.steps, 'repeat': rep,
                   'auth': auth, 'bare': bare, 'bare_runs': [before, after],
                   'lockstep': lockstep, 'burst': burst, 'ratio_lockstep': lockstep / bare,
                   'ratio_burst': burst / bare, 'first_s': first, **extra}
            for key in ['lockstep_noauth', 'burst_noauth', 'lockstep_no_preload'] + [
                    f'{mode}_{name}' for name in baselines for mode in ('lockstep', 'burst')]:
                if key in row:
                    row['ratio_' + key] = row[key] / bare
            if 'burst_noauth' in row:
                row['auth_cost'] = 1.0 - burst / row['burst_noauth']
                row['auth_cost_lockstep'] = 1.0 - lockstep / row['lockstep_noauth']
            rows.append(row)
            if not a.json:
                print(f'{label:16s} bare {bare:7.1f} steps/s ({before:.0f}, {after:.0f}) | '
                      f'network lockstep {lockstep:7.1f} ({row["ratio_lockstep"]:.2f}) | '
                      f'burst {burst:7.1f} ({row["ratio_burst"]:.2f}) | first step '
                      f'{first:.2f} s ({row["first_s_no_preload"]:.2f} s --no-preload)',
                      flush=True)
                if 'burst_noauth' in row:
                    print(f'{"":16s} without auth: lockstep {row["lockstep_noauth"]:7.1f} '
                          f'({row["ratio_lockstep_noauth"]:.2f}) | burst '
                          f'{row["burst_noauth"]:7.1f} ({row["ratio_burst_noauth"]:.2f}) | '
                          f'cost of auth: lockstep {100 * row["auth_cost_lockstep"]:.1f} %, '
                          f'burst {100 * row["auth_cost"]:.1f} %', flush=True)
                for name in baselines:
                    print(f'{"":16s} {name + ":":13s} lockstep {row["lockstep_" + name]:7.1f} '
                          f'({row["ratio_lockstep_" + name]:.2f}) | burst '
                          f'{row["burst_" + name]:7.1f} ({row["ratio_burst_" + name]:.2f}) | '
                          f'first step {row["first_s_" + name]:.2f} s', flush=True)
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
