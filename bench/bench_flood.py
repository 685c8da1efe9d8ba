#!/usr/bin/env python3
"""
A network under a flood of forged traffic: what dropping it costs, beside the same run without.

    python bench/bench_flood.py [--steps 1500] [--repeat 1] [--baseline DIR]

case5's network (N = 5, L = 5; F = 0.9 instead of 2, so that a long run stays finite) in
lockstep under cmdf-launch with authentication, and beside it, in the
same domain, test/injector.py --forge: on every step it sees, one message of every forged
kind on every sensor's consensus, measurement and estimate topics (well-formed: untagged, a
zero tag, another key, a real message moved to another sensor's topic; about 11 a sensor),
as fast as the injector (one Python process) keeps up.
Every node must drop them (counted forged); test_bad_input proves the estimates do not move.
What this prints is the price: the network's steps/s, CPU per step by process kind, and the
forged messages the sensors dropped per second (their counters in the record), with and
without the flood, for this checkout and for every `--baseline DIR` (e.g. the code before a
change), in the same run. A dropped message costs an HMAC check, a counter and, at most
every 5 s, a log line (nodes.logthrottle: rclpy's own throttle cost about 0.2 ms for every
call).

Runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a free domain id per run and ROS_LOG_DIR
in a temporary directory (bench_network.run_network).
"""

import argparse
import json
import os
import sys
import tempfile

import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_network as bn  # noqa: E402
import netutil  # noqa: E402

INJECTOR = os.path.join(bn.REPO, 'test', 'injector.py')


def stable_case5(path):
    """Write case5 with F = 0.9 (stable: any number of steps) to `path`; return it."""
    with open(bn.CASE5) as f:
        data = yaml.safe_load(f)
    data['model']['F'] = [[0.9]]
    with open(path, 'w') as f:
        yaml.safe_dump(data, f)
    return path


def injector(path, timeout):
    """Return `beside` for bn.run_network: the forging injector in the run's domain."""
    def start(env):
        return netutil.start([sys.executable, INJECTOR, path, '--forge', '--count',
                              str(10 ** 9), '--timeout', str(timeout)], env)
    return start


def forged_per_s(record):
    """Return the forged messages the sensors counted per second of the run."""
    with open(record, encoding='utf-8') as f:
        records = [json.loads(line) for line in f if line.strip()]
    last, first = records[-1]['estimates'], records[0]['estimates']
    seconds = max(e['stamp'] for e in last.values()) - min(e['stamp'] for e in first.values())
    return sum(e['counters']['forged'] for e in last.values()) / seconds


def run(path, flood, a, tmp, checkout=None):
    """Run one network (with the injector's flood beside it if `flood`); return its figures."""
    beside = injector(path, a.timeout) if flood else None
    rate, _, cpu = bn.run_network(path, a.steps, 'lockstep', a.timeout, tmp,
                                  checkout=checkout, beside=beside)
    return {'steps_per_s': rate, 'cpu': cpu,
            'forged_per_s': forged_per_s(bn.record_path(tmp, 'lockstep', checkout=checkout))}


def main():
    """Run the benchmark; print one line per checkout and flood size."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--steps', type=int, default=1500)
    ap.add_argument('--repeat', type=int, default=1)
    ap.add_argument('--timeout', type=float, default=180.0)
    ap.add_argument('--baseline', metavar='DIR', action='append', default=[],
                    help='also run the checkout in DIR, same run (repeatable)')
    a = ap.parse_args()
    checkouts = [('this', None)] + [(os.path.basename(os.path.normpath(d)), os.path.abspath(d))
                                    for d in a.baseline]
    tmp = tempfile.mkdtemp(prefix='cmdf_flood_')
    path = stable_case5(os.path.join(tmp, 'case5_stable.yaml'))
    for rep in range(a.repeat):
        for flood in (False, True):
            for name, checkout in checkouts:
                row = run(path, flood, a, tmp, checkout)
                # A flood whose injector died or never matched is a run without one.
                dud = ' (NO FORGED MESSAGE ARRIVED)' if flood and not row['forged_per_s'] else ''
                print(f'{rep} {name:10s} {"flood" if flood else "no flood":8s}: '
                      f'{row["steps_per_s"]:6.1f} steps/s, forged dropped '
                      f'{row["forged_per_s"]:7.0f}/s, CPU per step {bn._cpu_text(row["cpu"])}'
                      f'{dud}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
