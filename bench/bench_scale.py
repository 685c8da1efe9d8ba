"""
Benchmark of many sensors: steps/s and resident memory per sensor for N = 5, 20 and 100.

    .venv/bin/python bench/bench_scale.py [--L 2] [--per-process 10] [--json]

Each configuration runs cmdf-launch in lockstep on a generated ring scenario (2-state
constant-velocity target, test/test_scale.py's generator): N = 5 and N = 20 with one process
per sensor, N = 100 with ``--sensors-per-process K``. While it runs, the VmRSS of every sensor
process (/proc/<pid>/status) is sampled every 0.2 s; the table shows the peak of their sum
divided by N, and the steps/s of the slowest sensor (from the record's publish stamps, step 1
excluded). Not a test: the figures depend on the machine (2 shared cores here).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, 'test'))

from cmdf_ros.tools import launch  # noqa: E402
import netutil  # noqa: E402
from test_scale import scale_scenario  # noqa: E402


def _children(pid):
    """Return the pids whose parent is `pid`."""
    out = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as f:
                fields = f.read().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(entry))
    return out


def _is_sensor(pid):
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return b'cmdf_ros.nodes.sensor' in f.read()
    except OSError:
        return False


def _rss_kb(pid):
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def run_one(N, K, L, steps, tmp, timeout):
    """Run one configuration; return a result row."""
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
        env = netutil.ros_env(domain, os.path.join(tmp, f'log{N}'))
        began = time.monotonic()
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        peak, procs = 0, 0
        while proc.poll() is None:
            sensors = [p for p in _children(proc.pid) if _is_sensor(p)]
            total = sum(_rss_kb(p) for p in sensors)
            if total > peak:
                peak, procs = total, len(sensors)
            time.sleep(0.2)
        out, err = proc.communicate()
        seconds = time.monotonic() - began
    finally:
        if lock is not None:
            lock.close()
    if proc.returncode != 0:
        raise RuntimeError(f'N={N}: cmdf-launch failed ({proc.returncode}):\n{err[-2000:]}')
    result = json.loads(out)
    return {'N': N, 'per_process': K, 'processes': procs, 'L': L, 'steps': steps,
            'steps_per_s': result['steps_per_s'], 'rss_mb_per_sensor': peak / 1024 / N,
            'rss_mb_total': peak / 1024, 'wall_s': seconds}


def main():
    """Run N = 5, 20, 100 and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--L', type=int, default=2)
    ap.add_argument('--per-process', type=int, default=10, help='K for N = 100')
    ap.add_argument('--timeout', type=float, default=240.0)
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix='cmdf_bench_scale_')
    rows = []
    for N, K, steps in ((5, 1, 100), (20, 1, 50), (100, a.per_process, 30)):
        rows.append(run_one(N, K, a.L, steps, tmp, a.timeout))
        if not a.json:
            r = rows[-1]
            print(f'N={N:3d} K={K:2d} ({r["processes"]:3d} sensor processes) L={a.L}: '
                  f'{r["steps_per_s"]:7.1f} steps/s, RSS {r["rss_mb_per_sensor"]:6.1f} MB per '
                  f'sensor ({r["rss_mb_total"]:.0f} MB in all), {r["wall_s"]:.1f} s wall',
                  flush=True)
    if a.json:
        print(json.dumps(rows))
    else:
        print('\n| N | sensors per process | processes | steps/s | RSS per sensor (MB) |')
        print('| --- | --- | --- | --- | --- |')
        for r in rows:
            print(f'| {r["N"]} | {r["per_process"]} | {r["processes"]} | '
                  f'{r["steps_per_s"]:.1f} | {r["rss_mb_per_sensor"]:.1f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
