#!/usr/bin/env python3
"""
Latency of a time-triggered network: from a step's window closing to each estimate published.

    python bench/bench_timing.py [--steps 150] [--sizes 4,10] [--L 3] [--json]

For each N a scenario is generated: N sensors on a ring, a 2-D constant-velocity target
measured in position by every sensor, timing period 0.1 s, L = 3. cmdf-launch runs it with
--simulate (the simulated drivers publish PointStamped inputs at the step times) and a record;
the latency of sensor i at step k is its estimate's publish stamp (wall clock) minus the end of
the window, t0 + kT. That includes the sensors' allowance for transport delay
(``transport_delay``, 5 ms by default) and the L consensus rounds over DDS. The first 5 steps
are left out (discovery settling). Everything runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST,
a free domain id and ROS_LOG_DIR in a temporary directory. Figures are printed, not asserted.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, 'test'))

from cmdf_ros.core.scenario import load_scenario  # noqa: E402
from cmdf_ros.protocol.record import read_record  # noqa: E402
import netutil  # noqa: E402

PERIOD = 0.1
WARMUP = 5


def ring_scenario(path, N, L, steps):
    """Write an N-sensor ring tracking a 2-D constant-velocity target; return the path."""
    data = {
        'name': f'timed_ring{N}', 'steps': steps, 'consensus_rounds': L,
        'timing': {'period': PERIOD},
        'model': {'constant_velocity': {'dims': 2, 'dt': PERIOD, 'q': 1.0, 'q_actual': 1.0}},
        'initial': {'x0': [0.0, 0.0, 0.0, 0.0], 'P0': 10.0},
        'sensors': [{'H': [[1, 0, 0, 0], [0, 0, 1, 0]], 'R': 1.0, 'R_nominal': 1.0,
                     'input': {'topic': f'/bench/robot{i}/target',
                               'type': 'geometry_msgs/msg/PointStamped',
                               'fields': ['point.x', 'point.y']}}
                    for i in range(1, N + 1)],
        'topology': {'edges': [[i, i % N + 1] for i in range(1, N + 1)],
                     'weights': 'metropolis'},
    }
    with open(path, 'w', encoding='utf-8') as f:
        yaml.safe_dump(data, f)
    return path


def latencies(records, scenario):
    """Return how late (s) every estimate after the warm-up came, from its window's end."""
    timing = scenario.timing
    out = []
    for r in records[WARMUP:]:
        end = timing.end(r['k'])
        out += [e['stamp'] - end for e in r['estimates'].values()]
    return np.array(out)


def run(N, L, steps, tmp):
    """Run one network; return its latency figures."""
    path = ring_scenario(os.path.join(tmp, f'ring{N}.yaml'), N, L, steps)
    scenario = load_scenario(path)
    record = os.path.join(tmp, f'ring{N}.jsonl')
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, os.path.join(tmp, 'log'))
        argv = [sys.executable, '-m', 'cmdf_ros.tools.launch', path, '--simulate', '--steps',
                str(steps), '--record', record, '--domain-id', str(dom), '--json']
        res = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        raise RuntimeError(f'cmdf-launch failed ({res.returncode}):\n{res.stderr[-3000:]}')
    records = read_record(record)
    lat = latencies(records, scenario)
    return {'N': N, 'L': L, 'steps': len(records), 'estimates': int(lat.size),
            'median_ms': 1e3 * float(np.median(lat)),
            'p99_ms': 1e3 * float(np.quantile(lat, 0.99)),
            'max_ms': 1e3 * float(lat.max()), 'min_ms': 1e3 * float(lat.min())}


def main():
    """Run every size and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument('--steps', type=int, default=150)
    p.add_argument('--sizes', default='4,10')
    p.add_argument('--L', type=int, default=3)
    p.add_argument('--json', action='store_true')
    a = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_timing_') as tmp:
        for N in (int(v) for v in a.sizes.split(',')):
            rows.append(run(N, a.L, a.steps, tmp))
            r = rows[-1]
            if not a.json:
                print(f"N={r['N']:3d} L={r['L']} ring, period {PERIOD:g} s: window close to "
                      f"estimate published: median {r['median_ms']:.1f} ms, p99 "
                      f"{r['p99_ms']:.1f} ms, max {r['max_ms']:.1f} ms "
                      f"({r['estimates']} estimates)", flush=True)
    if a.json:
        print(json.dumps(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
