#!/usr/bin/env python3
"""
The bare per-round barrier of bench_network, alone or with the network's input and output.

    python bench/barrier.py --role member --member I --neighbours J,K --steps S --size P
        [--io lockstep|burst --measurement-size M --estimate-size E] [--timeout T]
    python bench/barrier.py --role plant|monitor --n N --steps S --io lockstep|burst ...

`bare` (``--io`` empty): N processes, one per graph node, each publishing
std_msgs/Float64MultiArray [step, round, payload...] and starting round r + 1 only when every
graph neighbour's (step, r) message is in; no arithmetic (after
/work/shared/bench/rclpy_ring.py, generalised from the ring to any graph; carried here, not
imported).

`floor` (``--io``): the same members, plus every DDS sample a step of the CMDF network has
besides its rounds, with nothing computed: a plant process publishes each member's
measurement (and the truth to the monitor), a member starts step k when its measurement of
step k is in and publishes an estimate after its last round, and a monitor process reads every
estimate. In lockstep the plant also reads the estimates and publishes step k + 1 after every
estimate of step k; in burst it publishes every step at once. Sample sizes are those of the
network's messages. This is the most a Python network with a plant, N sensors and a monitor
as processes can reach here, whatever its arithmetic costs.

Every process prints one JSON line: steps/s from its second step to its last, and the CPU
seconds (all its threads) it used over that span.

`run(..., fork=True)` starts the processes as cmdf-launch does by default: as forks of one
process that has imported the message classes and loaded their type supports (the launcher's
warm-up, tools/launch/warm.py) but not rclpy (``--role zygote``, which reads one JSON line
{argv, env, out} per process on stdin). Its first step is then the floor of the launcher's.
"""

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
import traceback


def _cpu():
    use = resource.getrusage(resource.RUSAGE_SELF)
    return use.ru_utime + use.ru_stime


def _rss_mb():
    with open('/proc/self/status') as f:
        return next(int(line.split()[1]) for line in f if line.startswith('VmRSS:')) / 1024


def _start(name):
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy

    rclpy.init()
    node = Node(name, start_parameter_services=False)
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE)
    ex = EventsExecutor()
    ex.add_node(node)
    return node, qos, ex


def _message(size):
    from std_msgs.msg import Float64MultiArray

    msg = Float64MultiArray()
    msg.data = [0.0] * max(size, 2)
    return msg


def _subscribe(node, qos, topic, into):
    from std_msgs.msg import Float64MultiArray

    return node.create_subscription(Float64MultiArray, topic,
                                    lambda msg: into.add((int(msg.data[0]), int(msg.data[1]))),
                                    qos)


def _wait(ex, done, deadline, what):
    """Spin until done(); False (after printing the error line) when the deadline passes."""
    while not done():
        ex.spin_once(timeout_sec=0.02)
        if time.monotonic() > deadline:
            print(json.dumps({'error': what}), flush=True)
            return False
    return True


def _report(ex, row):
    hold = time.monotonic() + 1.0   # keep serving the others finishing their last step
    while time.monotonic() < hold:
        ex.spin_once(timeout_sec=0.05)
    print(json.dumps(row), flush=True)
    # The result is out; a teardown that hangs (seen once at 100 % CPU) must not stall the run.
    os._exit(0)


def member(a):
    """One member: (with io: wait for the measurement,) L rounds, (publish the estimate)."""
    from std_msgs.msg import Float64MultiArray

    t0 = time.monotonic()
    idx, neighbours = a.member, [int(j) for j in a.neighbours.split(',') if j]
    node, qos, ex = _start(f'bare{idx}')
    pub = node.create_publisher(Float64MultiArray, f'bare/n{idx}', qos)
    seen = {j: set() for j in neighbours}
    subs = [_subscribe(node, qos, f'bare/n{j}', seen[j]) for j in neighbours]
    measured = set()
    if a.io:
        subs.append(_subscribe(node, qos, f'bare/m{idx}', measured))
        pub_est = node.create_publisher(Float64MultiArray, f'bare/e{idx}', qos)
        estimate = _message(a.estimate_size)
    readers = len(neighbours) + (0 if not a.io else 1 + (a.io == 'lockstep'))
    deadline = t0 + a.timeout
    if not _wait(ex, lambda: (pub.get_subscription_count() >= len(neighbours)
                              and all(s.get_publisher_count() >= 1 for s in subs)
                              and (not a.io or pub_est.get_subscription_count()
                                   >= readers - len(neighbours))),
                 deadline, f'member {idx}: match timeout'):
        return 1
    msg = _message(a.size)
    t_start = cpu_start = None
    for step in range(a.steps):
        if a.io and not _wait(ex, lambda: (step, 0) in measured, deadline,
                              f'member {idx}: no measurement of step {step}'):
            return 1
        for rnd in range(L):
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
                    print(json.dumps({'error': f'member {idx}: round timeout', 'step': step}),
                          flush=True)
                    return 1
            for s in seen.values():
                s.discard(key)
        if a.io:
            estimate.data[0] = float(step)
            pub_est.publish(estimate)
        if step == 0:
            t_start, cpu_start, first_at = time.monotonic(), _cpu(), time.time()
    elapsed, cpu = time.monotonic() - t_start, _cpu() - cpu_start
    _report(ex, {'role': 'member', 'idx': idx, 'steps_per_s': (a.steps - 1) / elapsed,
                 'cpu_s': cpu, 'first_at': first_at, 'rss_mb': _rss_mb(),
                 'ppid': os.getppid()})


def plant(a):
    """Publish every member's measurement of each step (lockstep: after its estimates)."""
    from std_msgs.msg import Float64MultiArray

    t0 = time.monotonic()
    node, qos, ex = _start('bare_plant')
    pubs = [node.create_publisher(Float64MultiArray, f'bare/m{i}', qos)
            for i in range(1, a.n + 1)]
    truth = node.create_publisher(Float64MultiArray, 'bare/truth', qos)
    estimates = {i: set() for i in range(1, a.n + 1)} if a.io == 'lockstep' else {}
    subs = [_subscribe(node, qos, f'bare/e{i}', got) for i, got in estimates.items()]
    deadline = t0 + a.timeout
    if not _wait(ex, lambda: (all(p.get_subscription_count() >= 1 for p in pubs)
                              and truth.get_subscription_count() >= 1
                              and all(s.get_publisher_count() >= 1 for s in subs)),
                 deadline, 'plant: match timeout'):
        return 1
    msg, state = _message(a.measurement_size), _message(3)
    t_start, cpu_start = time.monotonic(), _cpu()
    for step in range(a.steps):
        for p in pubs:
            msg.data[0] = float(step)
            p.publish(msg)
        state.data[0] = float(step)
        truth.publish(state)
        if estimates and not _wait(ex, lambda: all((step, 0) in got
                                                   for got in estimates.values()),
                                   deadline, f'plant: estimates of step {step}'):
            return 1
    from rclpy.duration import Duration

    # Burst: every sample is out at once; stay until the members have them (KEEP_ALL).
    for p in pubs + [truth]:
        p.wait_for_all_acked(Duration(seconds=max(1.0, deadline - time.monotonic())))
    _report(ex, {'role': 'plant', 'cpu_s': _cpu() - cpu_start,
                 'seconds': time.monotonic() - t_start})


def monitor(a):
    """Read every estimate and the truth of every step; compute nothing."""
    from std_msgs.msg import Float64MultiArray

    t0 = time.monotonic()
    node, qos, ex = _start('bare_monitor')
    count = {'estimates': 0, 'truth': 0}
    first = {}

    def counted(key):
        def cb(msg):
            count[key] += 1
            if key == 'estimates' and int(msg.data[0]) == 1 and 'cpu' not in first:
                first.update(cpu=_cpu(), t=time.monotonic())
        return cb

    subs = [node.create_subscription(Float64MultiArray, f'bare/e{i}', counted('estimates'),
                                     qos) for i in range(1, a.n + 1)]
    subs.append(node.create_subscription(Float64MultiArray, 'bare/truth', counted('truth'),
                                         qos))
    deadline = t0 + a.timeout
    if not _wait(ex, lambda: all(s.get_publisher_count() >= 1 for s in subs), deadline,
                 'monitor: match timeout'):
        return 1
    if not _wait(ex, lambda: count['estimates'] >= a.n * a.steps, deadline,
                 f'monitor: {count["estimates"]} of {a.n * a.steps} estimates'):
        return 1
    _report(ex, {'role': 'monitor', 'cpu_s': _cpu() - first['cpu'],
                 'seconds': time.monotonic() - first['t']})


def zygote():
    """Fork one process per JSON line {argv, env, out} on stdin; wait for them all."""
    import cmdf_ros.tools.launch.warm  # noqa: F401 - the launcher's preload of these messages

    pids = []
    for line in sys.stdin:
        job = json.loads(line)
        pid = os.fork()
        if pid == 0:
            os.environ.clear()
            os.environ.update(job['env'])
            fd = os.open(job['out'], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd, 1)
            sys.stdin.close()
            sys.argv = job['argv']
            code = 1
            try:
                code = main()
            except BaseException:   # a fork must never return into this loop
                traceback.print_exc()
            finally:
                sys.stdout.flush()
                os._exit(code or 0)
        pids.append(pid)
    return max(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) for pid in pids)


def _run_forked(argvs, env, timeout):
    """Run `argvs` as forks of one zygote; return their output lines."""
    with tempfile.TemporaryDirectory() as tmp:
        outs = [os.path.join(tmp, f'{i}.out') for i in range(len(argvs))]
        # Its own process group, which its forks share: one killpg ends them all.
        z = subprocess.Popen([sys.executable, os.path.abspath(__file__), '--role', 'zygote'],
                             env=env, stdin=subprocess.PIPE, text=True, start_new_session=True)
        try:
            z.stdin.write(''.join(json.dumps({'argv': argv[1:], 'env': env, 'out': out}) + '\n'
                                  for argv, out in zip(argvs, outs)))
            z.stdin.close()
            z.wait(timeout=timeout + 30)
        finally:
            try:
                os.killpg(z.pid, signal.SIGKILL)    # forks left by a timeout or an error
            except ProcessLookupError:
                pass
            z.wait()
        lines = []
        for out in outs:
            with open(out) as f:
                lines += f.read().splitlines()
        return lines


def _run_exec(argvs, env, timeout):
    """Run `argvs` as new processes; return their output lines."""
    procs = [subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, text=True)
             for argv in argvs]
    lines = []
    try:
        for p in procs:
            lines += p.communicate(timeout=timeout + 30)[0].splitlines()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return lines


L = 5
"""Consensus rounds per step, as in bench_network."""


def run(scenario, steps, size, timeout, env, io='', measurement_size=0, estimate_size=0,
        fork=False):
    """
    Run the barrier (bare, or with io 'lockstep' or 'burst'); return its figures.

    With `fork` the processes are forks of one zygote (see the module's docstring), else new
    interpreters.

    {'steps_per_s': of the slowest member, 'cpu_ms_per_step': {role: CPU ms per step, summed
    over that role's processes}, 'first_s': from starting the processes to the last member's
    end of step 1 (interpreters, imports, discovery, the first step), 'rss_mb': the largest
    resident memory of a member at its end, 'parents': the members' parent process ids}.
    """
    base = [sys.executable, os.path.abspath(__file__), '--steps', str(steps), '--timeout',
            str(timeout), '--io', io, '--size', str(size), '--measurement-size',
            str(measurement_size), '--estimate-size', str(estimate_size), '--n',
            str(scenario.N)]
    argvs = [base + ['--role', 'member', '--member', str(i), '--neighbours',
                     ','.join(str(j) for j in scenario.in_neighbours(i))]
             for i in range(1, scenario.N + 1)]
    if io:
        argvs += [base + ['--role', 'monitor'], base + ['--role', 'plant']]
    began = time.time()
    lines = (_run_forked if fork else _run_exec)(argvs, env, timeout)
    rows = [json.loads(line) for line in lines if line.startswith('{')]
    errors = [r for r in rows if 'error' in r]
    if errors or len(rows) != len(argvs):
        raise RuntimeError(f'barrier run ({io or "bare"}) failed: {errors or rows}')
    cpu = {}
    for r in rows:
        cpu[r['role']] = cpu.get(r['role'], 0.0) + 1000 * r['cpu_s'] / (steps - 1)
    return {'steps_per_s': min(r['steps_per_s'] for r in rows if r['role'] == 'member'),
            'cpu_ms_per_step': cpu,
            'first_s': max(r['first_at'] for r in rows if r['role'] == 'member') - began,
            'rss_mb': max(r['rss_mb'] for r in rows if r['role'] == 'member'),
            'parents': {r['ppid'] for r in rows if r['role'] == 'member'}}


def main():
    """Run one process of the barrier (see the module's docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--role', choices=('member', 'plant', 'monitor', 'zygote'), required=True)
    ap.add_argument('--member', type=int, default=0)
    ap.add_argument('--neighbours', default='')
    ap.add_argument('--n', type=int, default=0)
    ap.add_argument('--steps', type=int, default=300)
    ap.add_argument('--size', type=int, default=5)
    ap.add_argument('--io', choices=('', 'lockstep', 'burst'), default='')
    ap.add_argument('--measurement-size', type=int, default=0)
    ap.add_argument('--estimate-size', type=int, default=0)
    ap.add_argument('--timeout', type=float, default=180.0)
    a = ap.parse_args()
    if a.role == 'zygote':
        return zygote()
    return {'member': member, 'plant': plant, 'monitor': monitor}[a.role](a)


if __name__ == '__main__':
    sys.exit(main())
