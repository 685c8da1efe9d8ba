"""
Benchmark of many sensors: steps/s, start-up and resident memory per sensor for N = 5, 20, 100.

    .venv/bin/python bench/bench_scale.py [--L 2] [--per-process 10] [--only N] [--json]
        [--baseline DIR] [--breakdown]

Each configuration runs cmdf-launch in lockstep on a generated ring scenario (2-state
constant-velocity target, test/test_scale.py's generator): N = 5 and N = 20 with one process
per sensor, N = 100 with ``--sensors-per-process K``. While it runs, the VmRSS of every sensor
process (/proc/<pid>/status) is sampled every 0.2 s; the table shows the peak of their sum
divided by N and by the number of sensor processes, the steps/s of the slowest sensor (from
the record's publish stamps, step 1 excluded) and the first step: the time from starting
cmdf-launch to the last sensor's estimate of step 1.

``--baseline DIR`` (repeatable) also runs every configuration from another checkout of the
package (the code before a change), right after this one's, with DIR as the working directory
and first on PYTHONPATH. ``--breakdown`` prints what one sensor process's memory is made of
(RSS after each stage of its start, and the Python objects after the node is created,
tracemalloc), for this checkout and every baseline. The aims of issue 14 are printed at the
end (not asserted), the memory aim beside the floor: the RSS of a member of bench/barrier.py's
floor on the same ring (forks with rclpy and one node, without numpy, carrying every kind of
sample of the network at its sizes, computing nothing). Not a test: the figures depend on the
machine (2 shared cores here).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, 'test'))
sys.path.insert(0, HERE)

import bench_network  # noqa: E402
from cmdf_ros.core.scenario import load_scenario  # noqa: E402
from cmdf_ros.tools import launch  # noqa: E402
import netutil  # noqa: E402
from test_scale import scale_scenario  # noqa: E402

AIMS = {'rss_mb_per_process': 60.0, 'first_s': 2.0, 'steps_per_s_100': 20.0}
"""Issue 14: at most 60 MB per sensor process, N = 100 at 20 steps/s or more (not asserted)."""


def _descendants(pid):
    """Return the pids under `pid`: its children, or forks of its preload server."""
    return [int(e) for e in os.listdir('/proc') if e.isdigit() and int(e) != pid
            and netutil.descends_from(e, pid)]


def _is_sensor(pid):
    """Tell whether `pid` runs cmdf_ros.nodes.sensor or .sensor_group (argv or title)."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return b'-m cmdf_ros.nodes.sensor' in f.read().replace(b'\0', b' ')
    except OSError:
        return False


def _rss_kb(pid):
    return netutil.status_kb(pid, 'VmRSS:') or 0


def _pss_kb(pid):
    """
    Return the proportional set size of a process in kB (0 when it is gone).

    RSS counts every page a process maps, those it shares with others too: the libraries,
    and with the preload every page of the server that no fork has written. PSS divides each
    shared page among its sharers, so that the PSS of all processes adds up to the memory
    they take together.
    """
    return netutil.status_kb(pid, 'Pss:', 'smaps_rollup') or 0


def run_one(N, K, L, steps, tmp, timeout, checkout=None, extra=()):
    """Run one configuration (of this checkout, or of `checkout`); return a result row."""
    path = scale_scenario(os.path.join(tmp, f'ring{N}.yaml'), N, L, steps)
    record = os.path.join(tmp, f'rec{N}.jsonl')
    params = os.path.join(tmp, 'params.yaml')
    with open(params, 'w') as f:
        f.write('/**:\n  ros__parameters:\n    ready_timeout: 120.0\n')
    domain, lock = launch.pick_domain()
    try:
        argv = [sys.executable, '-m', 'cmdf_ros.tools.launch', path, '--steps', str(steps),
                '--record', record, '--json', '--domain-id', str(domain), '--timeout',
                str(timeout), '--params-file', params, '--sensors-per-process', str(K)]
        argv += list(extra)
        env = netutil.ros_env(domain, os.path.join(tmp, f'log{N}'))
        if checkout is not None:
            env['PYTHONPATH'] = checkout + os.pathsep + env['PYTHONPATH']
        began, began_wall = time.monotonic(), time.time()
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, cwd=checkout)
        peak, pss, procs = 0, 0, 0
        while proc.poll() is None:
            sensors = [p for p in _descendants(proc.pid) if _is_sensor(p)]
            total = sum(_rss_kb(p) for p in sensors)
            if total > peak:
                peak, procs = total, len(sensors)
                pss = sum(_pss_kb(p) for p in sensors)
            time.sleep(0.2)
        out, err = proc.communicate()
        seconds = time.monotonic() - began
    finally:
        if lock is not None:
            lock.close()
    if proc.returncode != 0:
        raise RuntimeError(f'N={N}: cmdf-launch failed ({proc.returncode}):\n{err[-2000:]}')
    result = json.loads(out)
    with open(record, encoding='utf-8') as f:
        first_row = json.loads(f.readline())
    first = max(e['stamp'] for e in first_row['estimates'].values()) - began_wall
    return {'N': N, 'per_process': K, 'processes': procs, 'L': L, 'steps': steps,
            'code': ('this' if checkout is None else os.path.basename(checkout))
            + ''.join(' ' + x for x in extra),
            'steps_per_s': result['steps_per_s'], 'rss_mb_per_sensor': peak / 1024 / N,
            'rss_mb_per_process': peak / 1024 / max(procs, 1), 'rss_mb_total': peak / 1024,
            'pss_mb_per_process': pss / 1024 / max(procs, 1),
            'first_s': first, 'wall_s': seconds}


BREAKDOWN = r'''
import os, sys, time, tracemalloc
def rss():
    with open('/proc/self/status') as f:
        return next(int(line.split()[1]) for line in f if line.startswith('VmRSS')) / 1024
rows = [('interpreter', rss())]
import numpy
rows.append(('+ numpy', rss()))
import rclpy
rows.append(('+ import rclpy', rss()))
rclpy.init(args=['--ros-args', '-p', 'scenario:=' + sys.argv[1], '-p', 'sensor_id:=1'])
rows.append(('+ rclpy.init', rss()))
from rclpy.node import Node
bare = Node('bare', start_parameter_services=False)
rows.append(('+ a bare Node (participant)', rss()))
import cmdf_ros.nodes.sensor as sensor
rows.append(('+ import cmdf_ros.nodes.sensor', rss()))
scipy = sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'matplotlib'))
tracemalloc.start()
node = sensor.SensorNode()
rows.append(('+ SensorNode (endpoints, filter)', rss()))
current, _ = tracemalloc.get_traced_memory()
rows.append(('  of which Python objects (tracemalloc)', current / 2 ** 20))
rows.append(('scipy/matplotlib modules loaded', len(scipy)))
print(repr(rows))
os._exit(0)
'''


def breakdown(tmp, checkout=None):
    """Return [(stage, MB)] of one sensor process of this checkout or of `checkout`."""
    path = scale_scenario(os.path.join(tmp, 'ring5.yaml'), 5, 2, 10)
    domain, lock = launch.pick_domain()
    try:
        env = netutil.ros_env(domain, os.path.join(tmp, 'log_breakdown'))
        if checkout is not None:
            env['PYTHONPATH'] = checkout + os.pathsep + env['PYTHONPATH']
        res = subprocess.run([sys.executable, '-c', BREAKDOWN, path], env=env, text=True,
                             capture_output=True, timeout=120, cwd=checkout or tmp)
    finally:
        if lock is not None:
            lock.close()
    if res.returncode != 0:
        raise RuntimeError(f'breakdown failed ({res.returncode}):\n{res.stderr[-2000:]}')
    import ast
    return ast.literal_eval(res.stdout.strip().splitlines()[-1])


def floor_rss(N, L, tmp):
    """
    Return the RSS in MB of the largest member of the floor on the ring of N (bench/barrier.py).

    The floor's members are forks, as cmdf-launch's nodes are, and carry every kind of DDS
    sample of the network's step at its sizes (lockstep; barrier.L = 5 rounds, not `L`: the
    rounds change the traffic, not what a process holds), with rclpy and one node each, no
    numpy and nothing computed: what a process of this design takes here before cmdf_ros.
    """
    scenario = load_scenario(scale_scenario(os.path.join(tmp, f'floor{N}.yaml'), N, L, 100))
    sizes = bench_network.message_sizes(scenario)
    return bench_network.run_barrier(scenario, 100, sizes, 120.0,
                                     os.path.join(tmp, f'log_floor{N}'), io='lockstep',
                                     fork=True)['rss_mb']


def print_aims(rows, floors):
    """Print the aims of issue 14 that this benchmark measures, with what this checkout reaches."""
    print('\naims (issue 14; not asserted):')
    for r in rows:
        if r['code'] != 'this':
            continue
        if r['per_process'] == 1:
            v, aim = r['rss_mb_per_process'], AIMS['rss_mb_per_process']
            print(f'  N={r["N"]:3d}: RSS per sensor process {v:6.1f} MB (aim <= {aim:g}): '
                  f'{"met" if v <= aim else "NOT met"}')
            v = r['pss_mb_per_process']
            print(f'  N={r["N"]:3d}: PSS per sensor process {v:6.1f} MB (aim <= {aim:g}): '
                  f'{"met" if v <= aim else "NOT met"} (shared pages divided among sharers)')
            f = floors.get(r['N'])
            if isinstance(f, str):
                print(f'           the floor could not be measured: {f}')
            elif f is not None:
                print(f'           the floor\'s largest member {f:6.1f} MB RSS (rclpy and a node, '
                      f'no numpy, the same kinds of samples): the floor is '
                      f'{"under" if f <= aim else "over"} the aim')
        if r['N'] == 100:
            v, aim = r['steps_per_s'], AIMS['steps_per_s_100']
            print(f'  N=100: {v:6.1f} steps/s (aim >= {aim:g}): '
                  f'{"met" if v >= aim else "NOT met"}')


def main():
    """Run N = 5, 20, 100 and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--L', type=int, default=2)
    ap.add_argument('--per-process', type=int, default=10, help='K for N = 100')
    ap.add_argument('--timeout', type=float, default=240.0)
    ap.add_argument('--only', type=int, action='append', choices=(5, 20, 100), default=[],
                    help='run only this N (repeatable)')
    ap.add_argument('--baseline', metavar='DIR', action='append', default=[],
                    help='also run every configuration from the checkout in DIR (repeatable)')
    ap.add_argument('--breakdown', action='store_true',
                    help='print what one sensor process\'s memory is made of')
    ap.add_argument('--no-preload', action='store_true',
                    help='also run every configuration with cmdf-launch --no-preload')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix='cmdf_bench_scale_')
    codes = [None] + [os.path.abspath(d) for d in a.baseline]
    if a.breakdown:
        for checkout in codes:
            stages = breakdown(tmp, checkout)
            if not a.json:
                print(f'memory of one sensor process ({checkout or "this checkout"}):')
                for stage, mb in stages:
                    print(f'  {stage:40s} {mb:7.1f}')
    rows = []
    # Enough steps that the rate is the steady one: at N = 100 the first steps after the
    # barrier are slower (late discovery, the monitor's first checks), and 30 steps were
    # about half of the rate.
    for N, K, steps in ((5, 1, 300), (20, 1, 200), (100, a.per_process, 300)):
        if a.only and N not in a.only:
            continue
        runs = [(c, ()) for c in codes] + ([(None, ('--no-preload',))] if a.no_preload else [])
        for checkout, extra in runs:
            rows.append(run_one(N, K, a.L, steps, tmp, a.timeout, checkout, extra))
            if not a.json:
                r = rows[-1]
                print(f'N={N:3d} K={K:2d} ({r["processes"]:3d} sensor processes) L={a.L} '
                      f'[{r["code"]}]: {r["steps_per_s"]:7.1f} steps/s, RSS '
                      f'{r["rss_mb_per_sensor"]:6.1f} MB per sensor, '
                      f'{r["rss_mb_per_process"]:6.1f} per process ({r["rss_mb_total"]:.0f} MB '
                      f'in all; PSS {r["pss_mb_per_process"]:.1f} per process), first step '
                      f'{r["first_s"]:.2f} s, {r["wall_s"]:.1f} s wall',
                      flush=True)
    if a.json:
        print(json.dumps(rows))
    else:
        print('\n| N | sensors per process | code | processes | steps/s | RSS per sensor (MB) '
              '| RSS per process (MB) | PSS per process (MB) | first step (s) |')
        print('| --- | --- | --- | --- | --- | --- | --- | --- | --- |')
        for r in rows:
            print(f'| {r["N"]} | {r["per_process"]} | {r["code"]} | {r["processes"]} | '
                  f'{r["steps_per_s"]:.1f} | {r["rss_mb_per_sensor"]:.1f} | '
                  f'{r["rss_mb_per_process"]:.1f} | {r["pss_mb_per_process"]:.1f} | '
                  f'{r["first_s"]:.2f} |')
        floors = {}
        for N in sorted({r['N'] for r in rows if r['per_process'] == 1}):
            try:
                floors[N] = floor_rss(N, a.L, tmp)
            except (RuntimeError, OSError, subprocess.SubprocessError) as err:
                floors[N] = str(err).splitlines()[0]     # the aims are printed all the same
        print_aims(rows, floors)
    return 0


if __name__ == '__main__':
    sys.exit(main())
