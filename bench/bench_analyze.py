"""
Benchmark of cmdf-analyze at scale: `indices --json` before and after, `steady` and `design`.

`indices --json` on a random scenario with N = 100, n = 4 (bench/bench_indices.py's
generator), 500 steps: before is the previous run_indices (kept below: one `relation` call
per step and sensor, the whole document through protocol.record.plain, then json.dumps); after
is the command itself (batched relations on the distinct entries only, the text of each
distinct matrix made once from its upper triangle, the constant Phi terms encoded once per
sensor, the document streamed to stdout step by step as bytes). Also the smaller documents
that --every, --last and --sensor give, and the end-to-end `steady` and `design` commands (in
process, stdout to /dev/null). Run from the repository root::

    PYTHONPATH=. .venv/bin/python bench/bench_analyze.py [--steps 500] [--N 100] [--no-before]
"""

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_indices import random_scenario  # noqa: E402
from cmdf_ros.core.indices import index_recursion, relation  # noqa: E402
from cmdf_ros.protocol.record import plain  # noqa: E402
from cmdf_ros.tools import analyze  # noqa: E402
import yaml  # noqa: E402


def before_indices_json(scenario, steps):
    """Return the JSON text of `indices` as the previous code made it."""
    rec = index_recursion(scenario, steps)
    t = rec.terms
    out_steps = []
    for k in range(steps):
        sensors = []
        for i in range(scenario.N):
            sensors.append({
                'id': i + 1,
                'sigma': rec.sigma[k, i], 'sigma_f': rec.sigma_f[k, i],
                'sigma_t': rec.sigma_t[k, i],
                'sigma_prior': rec.sigma_prior[k, i], 'sigma_f_prior': rec.sigma_f_prior[k, i],
                'sigma_t_prior': rec.sigma_t_prior[k, i], 'r_ts': rec.r_ts[k, i],
                'phi': t.phi[i], 'phi_f': t.phi_f[i], 'phi_t': t.phi_t[i],
                'phi_ts': t.phi_ts[i],
                'relation': relation(rec.sigma[k, i], rec.sigma_f[k, i], rec.sigma_t[k, i]),
            })
        out_steps.append({'k': k + 1, 'sensors': sensors})
    res = {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
           'n': scenario.n, 'L': scenario.L, 'P0': scenario.P0, 'steps': out_steps}
    return json.dumps(plain(res), allow_nan=False)


def timed(fn):
    """Return (seconds, result) of one call."""
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def run_cli(args, path):
    """Run cmdf-analyze in process with stdout to `path`; return (seconds, bytes written)."""
    with open(path, 'w', encoding='utf-8') as out, contextlib.redirect_stdout(out):
        seconds, rc = timed(lambda: analyze.main(args))
    assert rc == 0, args
    return seconds, os.path.getsize(path)


def main(argv=None):
    """Time and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--N', type=int, default=100, help='sensors (default 100)')
    parser.add_argument('--steps', type=int, default=500, help='steps (default 500)')
    parser.add_argument('--no-before', action='store_true', help='skip the previous code')
    args = parser.parse_args(argv)
    scenario = random_scenario(args.N, seed=1 + args.N)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, 'scenario.yaml')
        with open(path, 'w', encoding='utf-8') as f:
            yaml.safe_dump(scenario.to_dict(), f)
        out = os.path.join(tmp, 'out.json')
        steps = str(args.steps)
        if not args.no_before:
            seconds, text = timed(lambda: before_indices_json(scenario, args.steps))
            rows.append(('indices --json, before', seconds, len(text.encode())))
            del text
        rows.append(('indices --json',) + run_cli(['indices', path, '--steps', steps,
                                                   '--json'], out))
        with open(out, encoding='utf-8') as f:
            doc = json.load(f)
        assert len(doc['steps']) == args.steps and len(doc['steps'][0]['sensors']) == args.N
        del doc
        rows.append(('indices --json --every 10',) + run_cli(
            ['indices', path, '--steps', steps, '--every', '10', '--json'], out))
        rows.append(('indices --json --last 1',) + run_cli(
            ['indices', path, '--steps', steps, '--last', '1', '--json'], out))
        rows.append(('indices --json --sensor 1-5 --every 10',) + run_cli(
            ['indices', path, '--steps', steps, '--sensor', '1-5', '--every', '10', '--json'],
            out))
        rows.append(('steady --json --L 20',) + run_cli(['steady', path, '--L', '20', '--json'],
                                                        out))
        rows.append(('design --json --L-max 20',) + run_cli(
            ['design', path, '--L-max', '20', '--json'], out))
    print(f'cmdf-analyze on a random scenario: N = {args.N}, n = {scenario.n}, '
          f'L = {scenario.L}, {args.steps} steps (one run each)')
    width = max(len(r[0]) for r in rows)
    print(f'{"what":<{width}}  {"seconds":>8}  {"MB":>8}')
    for what, seconds, size in rows:
        print(f'{what:<{width}}  {seconds:>8.2f}  {size / 1e6:>8.1f}')


if __name__ == '__main__':
    main()
