"""
cmdf-analyze montecarlo: the empirical error covariance against Sigma^t and Sigma^f.

R seeded realisations of plant and filter, and per step and sensor two exact chi-square tests
at ALPHA; the verdict uses the last step. A progress bar goes to stderr on a terminal.
"""

from .common import add_L, add_steps, load, PROG, require_actual, trace, trace_prefix
from .. import tables
from ..cli import int_at_least
from ..progress import Bar

NAME = 'montecarlo'
HELP = 'empirical error covariance against Sigma^t and Sigma^f'

ALPHA = 0.01
"""Level of the Monte Carlo consistency tests (two-sided chi-square)."""

DEFAULT_RUNS = 200


def add_arguments(parser):
    """Add the options of `montecarlo`."""
    parser.add_argument('--runs', type=int_at_least(2), default=DEFAULT_RUNS, metavar='R',
                        help=f'number of realisations (default: {DEFAULT_RUNS})')
    add_steps(parser, 'per run')
    parser.add_argument('--seed', type=int_at_least(0), default=None, metavar='S',
                        help="random seed (default: the scenario's seed)")
    add_L(parser)
    parser.add_argument('--no-progress', action='store_true',
                        help='no progress bar on stderr (it is shown only when stderr is a tty)')


def main(args):
    """Run `montecarlo`; return (JSON-ready result, text renderer)."""
    scenario = load(args)
    require_actual(args, scenario, NAME)
    steps = args.steps if args.steps is not None else scenario.steps
    seed = args.seed if args.seed is not None else scenario.seed
    bar = Bar(f'{PROG} montecarlo', enabled=not args.no_progress)
    try:
        res = run_montecarlo(scenario, args.runs, steps, seed, progress=bar)
    finally:
        bar.close()
    return res, lambda: render_montecarlo(res)


def _verdict(p_t, p_f, nees_f, n, problems=()):
    """Return (filter word, verdict text) of one sensor from its last-step tests."""
    def part(p, name):
        word = 'consistent' if p >= ALPHA else 'inconsistent'
        return f'{word} with {name} ({tables.p_value(p)})'

    text = f"{part(p_t, 'Sigma^t')}; {part(p_f, 'Sigma^f')}"
    if p_f >= ALPHA:
        word = 'consistent'
        text += ": the filter's own covariance is credible"
    elif nees_f > n:
        word = 'overconfident'
        text += ': the filter is overconfident (errors larger than Sigma^f)'
    else:
        word = 'pessimistic'
        text += ': the filter is pessimistic (errors smaller than Sigma^f)'
    if problems:
        text += '; not to be trusted: ' + problems[0]
    elif p_t < ALPHA:
        text += ('; Sigma^t rejected, which should happen only 1% of the time: rerun with '
                 'another seed or more runs')
    return word, text


def run_montecarlo(scenario, runs, steps, seed, progress=None):
    """Return the JSON-ready result of `montecarlo`."""
    import numpy as np

    from ...core.indices import loewner
    from ...core.simulate import monte_carlo

    res = monte_carlo(scenario, runs, steps, seed, progress=progress)
    rec = res.recursion
    n = scenario.n
    p_t = res.p_values('sigma_t')
    p_f = res.p_values('sigma_f')
    nees_t = res.nees('sigma_t')
    nees_f = res.nees('sigma_f')
    last = steps - 1
    analytic_words = {'<=': 'pessimistic', '>=': 'overconfident', '=': 'exact',
                      'incomparable': 'mixed'}
    sensors = []
    for i in range(scenario.N):
        word, text = _verdict(p_t[last, i], p_f[last, i], nees_f[last, i], n, res.problems)
        rel = str(loewner(rec.sigma_t[last, i], rec.sigma_f[last, i]))
        sensors.append({
            'id': i + 1,
            'empirical': res.empirical[last, i], 'sigma_t': rec.sigma_t[last, i],
            'sigma_f': rec.sigma_f[last, i],
            'trace': {'empirical': trace(res.empirical[last, i]),
                      'sigma_t': trace(rec.sigma_t[last, i]),
                      'sigma_f': trace(rec.sigma_f[last, i])},
            'nees_t': float(nees_t[last, i]), 'nees_f': float(nees_f[last, i]),
            'p_t': float(p_t[last, i]), 'p_f': float(p_f[last, i]),
            'consistent_t': bool(p_t[last, i] >= ALPHA),
            'consistent_f': bool(p_f[last, i] >= ALPHA),
            'rejected_fraction_t': float(np.mean(p_t[:, i] < ALPHA)),
            'rejected_fraction_f': float(np.mean(p_f[:, i] < ALPHA)),
            # Sigma^t <= Sigma^f in the Loewner order means the filter over-reports its error.
            'analytic': analytic_words[rel],
            'filter': word, 'verdict': text,
        })
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N, 'n': n,
            'L': scenario.L, 'runs': runs, 'steps': steps, 'seed': seed, 'alpha': ALPHA,
            'dof': runs * n, 'sensors': sensors,
            'p_values': {'sigma_t': p_t, 'sigma_f': p_f},
            # The errors come from the error recursion (w and v only, no truth to subtract), so
            # an unstable F does not break them; `problems` says when something is still out
            # of the float64 range (a diverging filter).
            'numerics': {'method': 'error recursion', 'problems': list(res.problems),
                         'max_abs_error': float(np.abs(res.errors).max()),
                         'in_range': not res.problems}}


def _p_cell(p):
    # 'p=0.43' -> '0.43', 'p<1e-12' -> '<1e-12'
    text = tables.p_value(p)
    return text[2:] if text.startswith('p=') else text[1:]


def render_montecarlo(res):
    """Return the text report of `montecarlo`."""
    tr = trace_prefix(res['n'])
    lines = [f"{res['scenario']}: {res['runs']} runs x {res['steps']} steps, seed "
             f"{res['seed']}, L={res['L']}; tests at {res['alpha']:g} "
             f"(chi-square, {res['dof']} dof per sensor and step)", '',
             f"last step k={res['steps']}:"]
    rows = [[e['id'], e['trace']['empirical'], e['trace']['sigma_t'], e['trace']['sigma_f'],
             e['nees_t'], _p_cell(e['p_t']), e['nees_f'], _p_cell(e['p_f'])]
            for e in res['sensors']]
    lines.append(tables.table(
        ['sensor', tr + 'empirical', tr + 'Sigma^t', tr + 'Sigma^f', 'NEES^t', 'p^t',
         'NEES^f', 'p^f'], rows))
    lines.append(f"(NEES: average e^T C^-1 e over runs, {res['n']} when C is right)")
    lines.append('')
    lines.append(f"over all {res['steps']} steps, fraction of steps rejected at "
                 f"{res['alpha']:g}:")
    rows = [[e['id'], e['rejected_fraction_t'], e['rejected_fraction_f'], e['analytic']]
            for e in res['sensors']]
    lines.append(tables.table(['sensor', 'Sigma^t', 'Sigma^f', 'analytic Sigma^t vs Sigma^f'],
                              rows))
    lines.append('(overconfident: Sigma^t >= Sigma^f, pessimistic: Sigma^t <= Sigma^f, mixed: '
                 'incomparable)')
    lines.append('')
    lines.append('verdict:')
    lines.extend(f"  sensor {e['id']}: {e['verdict']}" for e in res['sensors'])
    problems = res.get('numerics', {}).get('problems', [])
    if problems:
        lines.append('')
        lines.append('WARNING: ' + '; '.join(problems))
    return '\n'.join(lines)
