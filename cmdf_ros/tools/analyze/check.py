"""
cmdf-analyze check: validate a scenario and summarise it.

Sizes, the graph and its weights, observability per sensor and collectively, and whether
Assumption 4 holds at this L (a steady state exists), and whether the actual covariances are
given (without them only the nominal quantities can be computed). A file that loads is valid:
exit 0 even when Assumption 4 fails, the actual covariances are unknown or there are warnings.
"""

from .common import add_L, load, plural
from .. import tables
from ..cli import one_line

NAME = 'check'
HELP = 'validate and summarise a scenario'


def add_arguments(parser):
    """Add the options of `check`."""
    add_L(parser)


def main(args):
    """Run `check`; return (JSON-ready result, text renderer)."""
    scenario = load(args)
    res = run_check(scenario)
    return res, lambda: render_check(res, scenario)


def _mode(lam):
    """Return an eigenvalue as JSON."""
    return {'re': float(lam.real), 'im': float(lam.imag)}


def _mode_text(lam):
    """Return an eigenvalue as text: real ones without the imaginary part."""
    return f'{lam.real:g}' if abs(lam.imag) < 1e-12 else f'{lam:g}'


def run_check(scenario):
    """Return the JSON-ready summary of `check`."""
    import numpy as np

    from ...core.actual import describe_missing
    from ...core.indices import phi_terms
    from ...core.steady import assumption4_problems, observability_rank, unobservable_modes
    from ...core.topology import is_doubly_stochastic

    N, n = scenario.N, scenario.n
    neighbours = [set() for _ in range(N)]
    for i, j in scenario.edges:
        neighbours[i - 1].add(j)
        neighbours[j - 1].add(i)
    terms = phi_terms(scenario)
    sensors = []
    for s in scenario.sensors:
        rank = observability_rank(scenario.F, s.H)
        modes = unobservable_modes(scenario.F, terms.phi_f[s.id - 1])
        sensors.append({
            'id': s.id, 'm': s.m, 'degree': len(neighbours[s.id - 1]),
            'neighbours': sorted(neighbours[s.id - 1]),
            'in_neighbours': list(scenario.in_neighbours(s.id)),
            'observability_rank': rank, 'locally_observable': rank == n,
            'detectable': not modes, 'undetectable_modes': [_mode(m) for m in modes],
        })
    H_all = np.vstack([s.H for s in scenario.sensors])
    collective = observability_rank(scenario.F, H_all)
    eig = np.sort(np.abs(np.linalg.eigvals(scenario.W)))[::-1]
    problems = assumption4_problems(scenario)
    missing = scenario.missing_actual
    return {
        'scenario': scenario.name, 'source': scenario.source,
        'description': scenario.description, 'valid': True,
        'N': N, 'n': n, 'L': scenario.L, 'steps': scenario.steps, 'seed': scenario.seed,
        'sensors': sensors,
        'edges': [list(e) for e in scenario.edges],
        'degrees': [e['degree'] for e in sensors],
        'weights': {'rule': scenario.weights_rule, 'W': scenario.W,
                    'doubly_stochastic': is_doubly_stochastic(scenario.W),
                    'symmetric': bool(np.allclose(scenario.W, scenario.W.T, atol=1e-12)),
                    # |lambda_2| of W sets how fast W^L approaches 11^T / N.
                    'second_eigenvalue_modulus': float(eig[1]) if N > 1 else 0.0},
        'collective_observability_rank': collective,
        'collectively_observable': collective == n,
        'assumption4': {'L': scenario.L, 'holds': not problems, 'problems': problems},
        'actual_covariances': {'given': not missing, 'missing': list(missing),
                               'missing_text': describe_missing(missing)},
        'warnings': list(scenario.warnings),
    }


def render_check(res, scenario):
    """Return the text report of `check`."""
    n = res['n']
    w = res['weights']
    lines = [tables.key_values([
        ('scenario', res['scenario']),
        ('source', res['source']),
        ('N', plural(res['N'], 'sensor')),
        ('n', plural(n, 'state')),
        ('L', f"{res['L']} consensus rounds"),
        ('steps, seed', f"{res['steps']}, {res['seed']}"),
    ])]
    if res['description']:
        lines.append('description')
        lines.append(_wrap(res['description'], '  '))
    lines.append('')
    rows = []
    for e in res['sensors']:
        modes = ', '.join(_mode_text(complex(m['re'], m['im'])) for m in e['undetectable_modes'])
        rows.append([e['id'], e['m'], e['degree'], ' '.join(map(str, e['neighbours'])) or '-',
                     f"{e['observability_rank']}/{n}", e['locally_observable'],
                     'yes' if e['detectable'] else f'no ({modes})'])
    lines.append(tables.table(
        ['sensor', 'm', 'degree', 'neighbours', 'obs. rank', 'observable alone',
         f"fused model detectable at L={res['L']}"], rows))
    lines.append('')
    edges = ', '.join(f'{i}-{j}' for i, j in res['edges'])
    lines.append(f'edges        {edges}')
    lines.append(f"weights      {w['rule']}; doubly stochastic: "
                 f"{tables.fmt(w['doubly_stochastic'])}; symmetric: {tables.fmt(w['symmetric'])}"
                 f"; |lambda_2(W)| = {tables.fmt(w['second_eigenvalue_modulus'])}")
    lines.append('W =')
    lines.append(tables.matrix(scenario.W, indent='  '))
    lines.append(f"collective observability of (F, [H_1; ...; H_N]): rank "
                 f"{res['collective_observability_rank']}/{n} "
                 f"({'observable' if res['collectively_observable'] else 'NOT observable'})")
    a4 = res['assumption4']
    if a4['holds']:
        lines.append(f"Assumption 4 at L={a4['L']}: holds for every sensor (steady states exist)")
    else:
        lines.append(f"Assumption 4 at L={a4['L']}: FAILS (no steady state):")
        lines.extend(f'  {p}' for p in a4['problems'])
    actual = res.get('actual_covariances', {'given': True})
    if actual['given']:
        lines.append('actual covariances: given (Q and every R_i)')
    else:
        lines.append(f"actual covariances: unknown (not given: {actual['missing_text']})")
        lines.append('  only the nominal Sigma^f and Phi^f can be computed: indices, sweep-L, '
                     'montecarlo and plot-k need them; steady gives Sigma^f only')
    if res['warnings']:
        lines.append('warnings:')
        lines.extend(f'  {one_line(x)}' for x in res['warnings'])
    else:
        lines.append('warnings: none')
    return '\n'.join(lines)


def _wrap(text, indent):
    import textwrap
    return textwrap.fill(' '.join(text.split()), width=96, initial_indent=indent,
                         subsequent_indent=indent)
