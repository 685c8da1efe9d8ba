"""
cmdf-analyze: offline analysis of a scenario, without ROS.

Subcommands (each prints a readable table, or with ``--json`` one JSON document on stdout):

    check SCENARIO            validate and summarise (graph, weights, observability, Assumption 4)
    indices SCENARIO          the three index recursions, Phi terms and relations per step
    sweep-L SCENARIO          one-step indices and Phi terms against L (the paper's Cases 1-4)
    steady SCENARIO           steady states and the trace bound (printed and corrected)
    montecarlo SCENARIO       empirical error covariance against Sigma^t and Sigma^f
    plot-k SCENARIO           traces of the indices against k with steady levels (Case 5)

Exit status: 0 success, 1 an output file could not be written, 2 a usage error or an invalid
scenario (one line on stderr, never a traceback), 3 no steady state (Assumption 4 fails).
The JSON layout is documented in docs/ANALYZE.md; sensor ids are 1-based, matrices are nested
lists, and every quantity is a posterior (k|k) unless its name ends in ``_prior``.

The core modules are imported inside the subcommands, so ``--help`` and argument errors do not
pay for numpy, scipy or matplotlib, and this module never imports rclpy.
"""

import argparse
import json
import math
import os
import sys

from . import tables
from .cli import CliError, EXIT_USAGE, int_at_least, Parser

PROG = 'cmdf-analyze'

EXIT_OK = 0
EXIT_IO = 1
EXIT_NOT_STABILISABLE = 3
EXIT_INTERRUPTED = 130

ALPHA = 0.01
"""Level of the Monte Carlo consistency tests (two-sided chi-square)."""

DEFAULT_L_MAX = 20
DEFAULT_RUNS = 200
MAX_PANELS = 12


def _plot_path(text):
    """Accept a PNG path; refuse other extensions early, before any computation."""
    if not text.lower().endswith('.png'):
        raise argparse.ArgumentTypeError(f'expected a file name ending in .png, got {text!r}')
    return text


def build_parser():
    """Return the argument parser of cmdf-analyze."""
    parser = Parser(prog=PROG, description='Offline analysis of a CMDF scenario (no ROS).')
    parser.add_argument('--json', action='store_true', dest='json_top',
                        help='print one JSON document on stdout instead of tables')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)

    def command(name, help_text):
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument('scenario', metavar='SCENARIO', help='scenario YAML file')
        p.add_argument('--json', action='store_true',
                       help='print one JSON document on stdout instead of tables')
        return p

    def add_L(p):
        p.add_argument('--L', type=int_at_least(0), default=None, metavar='L',
                       help="consensus rounds (default: the scenario's consensus_rounds)")

    def add_steps(p, what):
        p.add_argument('--steps', type=int_at_least(1), default=None, metavar='K',
                       help=f"number of time steps {what} (default: the scenario's steps)")

    p = command('check', 'validate and summarise a scenario')
    add_L(p)

    p = command('indices', 'the three index recursions, Phi terms and relations per step')
    add_steps(p, 'to run')
    add_L(p)

    p = command('sweep-L', 'one-step indices and Phi terms against L = 0..M (Assumption 1)')
    p.add_argument('--sensor', type=int_at_least(1), default=1, metavar='I',
                   help='sensor id (default: 1)')
    p.add_argument('--L-max', type=int_at_least(0), default=DEFAULT_L_MAX, metavar='M',
                   dest='L_max', help=f'largest L of the sweep (default: {DEFAULT_L_MAX})')
    p.add_argument('--plot', type=_plot_path, default=None, metavar='FILE.png',
                   help='also write the two-panel figure to FILE.png')

    p = command('steady', 'steady states and trace bounds (Theorem 6, printed and corrected)')
    add_L(p)

    p = command('montecarlo', 'empirical error covariance against Sigma^t and Sigma^f')
    p.add_argument('--runs', type=int_at_least(2), default=DEFAULT_RUNS, metavar='R',
                   help=f'number of realisations (default: {DEFAULT_RUNS})')
    add_steps(p, 'per run')
    p.add_argument('--seed', type=int_at_least(0), default=None, metavar='S',
                   help="random seed (default: the scenario's seed)")
    add_L(p)
    p.add_argument('--no-progress', action='store_true',
                   help='no progress bar on stderr (it is shown only when stderr is a tty)')

    p = command('plot-k', 'traces of the indices against k with the steady-state levels')
    add_steps(p, 'to plot')
    add_L(p)
    p.add_argument('--sensor', type=int_at_least(1), default=None, metavar='I',
                   help='plot only this sensor (default: every sensor)')
    p.add_argument('--plot', type=_plot_path, required=True, metavar='FILE.png',
                   help='output figure')
    return parser


# Output helpers ----------------------------------------------------------------------------

def _jsonable(value):
    """Turn numpy arrays and scalars into lists and floats; NaN and infinities into None."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, 'tolist'):
        return _jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _warn(message):
    print(f'{PROG}: warning: {message}', file=sys.stderr)


def _one_line(text):
    return ' '.join(str(text).split('\n'))


def _tr(n):
    """Return the column prefix: traces for n > 1, the values themselves for scalar states."""
    return '' if n == 1 else 'Tr '


def _count(number, word):
    return f'{number} {word}' + ('' if number == 1 else 's')


def _trace(A):
    import numpy as np
    return float(np.trace(A))


def _size(A, n):
    """Return the table value of a matrix: the scalar itself when n == 1, else its trace."""
    return float(A[0, 0]) if n == 1 else _trace(A)


# Scenario loading ---------------------------------------------------------------------------

def _load(args):
    """Load the scenario of `args`, print its warnings, apply --L; raise CliError on failure."""
    from ..core.errors import ScenarioError
    from ..core.scenario import load_scenario

    path = args.scenario
    try:
        scenario = load_scenario(path)
    except ScenarioError as err:
        text = _one_line(err)
        # File-level problems already carry the path as their field.
        if err.field != str(path):
            text = f'{path}: {text}'
        raise CliError(text, EXIT_USAGE) from None
    except Exception as err:  # noqa: B902 - a loader bug must still not print a traceback
        raise CliError(f'{path}: unexpected {type(err).__name__} while reading the scenario: '
                       f'{_one_line(err)}', EXIT_USAGE) from None
    for warning in scenario.warnings:
        _warn(f'{path}: {_one_line(warning)}')
    if getattr(args, 'L', None) is not None:
        scenario = scenario.with_L(args.L)
    return scenario


def _check_sensor(scenario, sensor):
    if sensor is not None and not 1 <= sensor <= scenario.N:
        raise CliError(f'argument --sensor: sensor id must be in 1..{scenario.N} '
                       f'({scenario.name} has {scenario.N} sensors), got {sensor}')


# check --------------------------------------------------------------------------------------

def _mode(lam):
    return {'re': float(lam.real), 'im': float(lam.imag)}


def _mode_text(lam):
    return f'{lam.real:g}' if abs(lam.imag) < 1e-12 else f'{lam:g}'


def run_check(scenario):
    """Return the JSON-ready summary of `check`."""
    import numpy as np

    from ..core.indices import phi_terms
    from ..core.steady import assumption4_problems, observability_rank, unobservable_modes
    from ..core.topology import is_doubly_stochastic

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
        'warnings': list(scenario.warnings),
    }


def render_check(res, scenario):
    """Return the text report of `check`."""
    n = res['n']
    w = res['weights']
    lines = [tables.key_values([
        ('scenario', res['scenario']),
        ('source', res['source']),
        ('N', _count(res['N'], 'sensor')),
        ('n', _count(n, 'state')),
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
    if res['warnings']:
        lines.append('warnings:')
        lines.extend(f'  {_one_line(x)}' for x in res['warnings'])
    else:
        lines.append('warnings: none')
    return '\n'.join(lines)


def _wrap(text, indent):
    import textwrap
    return textwrap.fill(' '.join(text.split()), width=96, initial_indent=indent,
                         subsequent_indent=indent)


# indices ------------------------------------------------------------------------------------

def _phi_relation(phi, phi_f, phi_t):
    """Return the Loewner relation of the three Phi terms, in the words of `relation`."""
    from ..core.indices import relation
    # relation() names its arguments Sigma, Sigma^f, Sigma^t; the order and logic are the same.
    return relation(phi, phi_f, phi_t).replace('Sigma', 'Phi')


def run_indices(scenario, steps):
    """Return the JSON-ready result of `indices`."""
    from ..core.indices import index_recursion, relation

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
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'L': scenario.L, 'P0': scenario.P0, 'steps': out_steps}


def render_indices(res):
    """Return the text report of `indices`."""
    n = res['n']
    tr = _tr(n)
    lines = [f"{res['scenario']}: the three indices from Sigma_0|0 = P0 at L={res['L']}, "
             f"{_count(len(res['steps']), 'step')} (posteriors k|k)", '']
    first = res['steps'][0]['sensors'] if res['steps'] else []
    rows = [[e['id']] + [_size(e[name], n) for name in ('phi', 'phi_f', 'phi_t', 'phi_ts')]
            + [_phi_relation(e['phi'], e['phi_f'], e['phi_t'])] for e in first]
    lines.append('Phi terms (constant over k):')
    lines.append(tables.table(['sensor'] + [tr + x for x in ('Phi', 'Phi^f', 'Phi^t', 'Phi^ts')]
                              + ['relation'], rows))
    lines.append('')
    rows = []
    for step in res['steps']:
        for e in step['sensors']:
            rows.append([step['k'], e['id'], _size(e['sigma'], n), _size(e['sigma_f'], n),
                         _size(e['sigma_t'], n), _size(e['r_ts'], n), e['relation']])
    lines.append(tables.table(['k', 'sensor'] + [tr + x for x in
                                                 ('Sigma', 'Sigma^f', 'Sigma^t', 'R^ts')]
                              + ['relation'], rows))
    return '\n'.join(lines)


# sweep-L ------------------------------------------------------------------------------------

_SWEEP_NAMES = ('sigma', 'sigma_f', 'sigma_t', 'phi', 'phi_f', 'phi_t', 'phi_ts', 'r_ts')


def run_sweep(scenario, sensor, L_max):
    """Return the JSON-ready result of `sweep-L` for one sensor (1-based id)."""
    from ..core.indices import one_step, relation

    i = sensor - 1
    rows = []
    for L in range(L_max + 1):
        rec = one_step(scenario, L=L)
        t = rec.terms
        mats = {'sigma': rec.sigma[0, i], 'sigma_f': rec.sigma_f[0, i],
                'sigma_t': rec.sigma_t[0, i], 'phi': t.phi[i], 'phi_f': t.phi_f[i],
                'phi_t': t.phi_t[i], 'phi_ts': t.phi_ts[i], 'r_ts': rec.r_ts[0, i]}
        row = {'L': L}
        row.update(mats)
        row['trace'] = {name: _trace(mats[name]) for name in _SWEEP_NAMES}
        row['relation'] = relation(mats['sigma'], mats['sigma_f'], mats['sigma_t'])
        row['phi_relation'] = _phi_relation(mats['phi'], mats['phi_f'], mats['phi_t'])
        rows.append(row)
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'sensor': sensor, 'L_max': L_max, 'P_prev': scenario.P0,
            'rows': rows}


def _regimes(rows):
    """Group consecutive L with the same pair of relations: [(L_first, L_last, rel, phi_rel)]."""
    out = []
    for row in rows:
        key = (row['relation'], row['phi_relation'])
        if out and out[-1][2:] == key:
            out[-1] = (out[-1][0], row['L']) + key
        else:
            out.append((row['L'], row['L']) + key)
    return out


def render_sweep(res):
    """Return the text report of `sweep-L`."""
    n = res['n']
    tr = _tr(n)
    heads = ['L'] + [tr + x for x in ('Sigma', 'Sigma^f', 'Sigma^t', 'Phi', 'Phi^f', 'Phi^t',
                                      'Phi^ts', 'R^ts')] + ['relation']
    rows = [[r['L']] + [_size(r[name], n) for name in _SWEEP_NAMES] + [r['relation']]
            for r in res['rows']]
    lines = [f"{res['scenario']}, sensor {res['sensor']}: one-step indices (Assumption 1: all "
             f'three equal to P0 at k-1) against L', '', tables.table(heads, rows), '',
             'regimes:']
    for first, last, rel, phi_rel in _regimes(res['rows']):
        span = f'L = {first}' if first == last else f'L = {first}..{last}'
        lines.append(f'  {span}: {rel}; {phi_rel}')
    return '\n'.join(lines)


def plot_sweep(res, path):
    """Write the `sweep-L` figure of `res` to path."""
    from . import plots

    n = res['n']
    series = {name: [_size(r[name], n) for r in res['rows']] for name in _SWEEP_NAMES}
    plots.plot_sweep(path, [r['L'] for r in res['rows']], series, res['scenario'],
                     res['sensor'], trace=n > 1)


# steady -------------------------------------------------------------------------------------

def _contains(bound, value):
    lo, hi = bound
    tol = 1e-9 * max(1.0, abs(value))
    return bool(lo - tol <= value <= hi + tol)


def run_steady(scenario):
    """Return the JSON-ready result of `steady`; raises NotStabilisableError."""
    import numpy as np

    from ..core.indices import relation
    from ..core.steady import steady_state

    ss = steady_state(scenario)
    sensors = []
    for i in range(scenario.N):
        tr_t = _trace(ss.sigma_t_prior[i])
        bound = [float(v) for v in ss.trace_bound[i]]
        printed = [float(v) for v in ss.trace_bound_printed[i]]
        sensors.append({
            'id': i + 1,
            'sigma_prior': ss.sigma_prior[i], 'sigma_f_prior': ss.sigma_f_prior[i],
            'sigma_t_prior': ss.sigma_t_prior[i],
            'sigma': ss.sigma[i], 'sigma_f': ss.sigma_f[i], 'sigma_t': ss.sigma_t[i],
            'trace': {'sigma_prior': _trace(ss.sigma_prior[i]),
                      'sigma_f_prior': _trace(ss.sigma_f_prior[i]),
                      'sigma_t_prior': tr_t,
                      'sigma': _trace(ss.sigma[i]), 'sigma_f': _trace(ss.sigma_f[i]),
                      'sigma_t': _trace(ss.sigma_t[i])},
            'rho': float(ss.rho[i]), 'trace_bound': bound,
            'bound_holds': _contains(bound, tr_t),
            'rho_printed': float(ss.rho_printed[i]), 'trace_bound_printed': printed,
            'printed_bound_empty': bool(ss.rho_printed[i] < 0),
            'printed_bound_holds': _contains(printed, tr_t),
            'relation': relation(ss.sigma[i], ss.sigma_f[i], ss.sigma_t[i]),
            'relation_prior': relation(ss.sigma_prior[i], ss.sigma_f_prior[i],
                                       ss.sigma_t_prior[i]),
            'F_bar': ss.F_bar[i],
            'spectral_radius_F_bar': float(max(abs(np.linalg.eigvals(ss.F_bar[i])))),
            'P': ss.P[i],
        })
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'L': ss.L, 'sensors': sensors}


def _interval(bound):
    return f'[{tables.fmt(bound[0])}, {tables.fmt(bound[1])}]'


def render_steady(res):
    """Return the text report of `steady`."""
    n = res['n']
    tr = 'Tr '
    lines = [f"{res['scenario']}: steady states at L={res['L']}", '',
             'priors (k|k-1) and the bound on Tr(Sigma^t prior), as printed in Theorem 6 and '
             'corrected:']
    rows = []
    for e in res['sensors']:
        printed = _interval(e['trace_bound_printed'])
        if e['printed_bound_empty']:
            printed += ' empty'
        rows.append([e['id'], e['trace']['sigma_prior'], e['trace']['sigma_f_prior'],
                     e['trace']['sigma_t_prior'], printed, e['printed_bound_holds'],
                     _interval(e['trace_bound']), e['bound_holds']])
    lines.append(tables.table(
        ['sensor', tr + 'Sigma', tr + 'Sigma^f', tr + 'Sigma^t', 'printed bound', 'holds',
         'corrected bound', 'holds'], rows))
    lines.append('')
    lines.append('posteriors (k|k):')
    rows = [[e['id'], e['trace']['sigma'], e['trace']['sigma_f'], e['trace']['sigma_t'],
             e['spectral_radius_F_bar'], e['relation']] for e in res['sensors']]
    lines.append(tables.table(['sensor', tr + 'Sigma', tr + 'Sigma^f', tr + 'Sigma^t',
                               'spec. radius F_bar', 'relation'], rows))
    if n == 1:
        lines.append('(n = 1: traces are the values)')
    failed = [e['id'] for e in res['sensors'] if not e['printed_bound_holds']]
    if failed:
        lines.append('the printed bound does not contain Tr(Sigma^t prior) for sensor(s) '
                     + ', '.join(map(str, failed)) + '; see core/steady.py for the corrections')
    return '\n'.join(lines)


# montecarlo ---------------------------------------------------------------------------------

class _Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

    def __init__(self, label, enabled=True, stream=None):
        """Draw on `stream` (default stderr) if it is a tty and `enabled`."""
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.label = label
        self._last = -1

    def __call__(self, done, total):
        """Show done/total (redrawn only when the percentage changes)."""
        if not self.enabled:
            return
        pct = int(100 * done / total) if total else 100
        if pct == self._last:
            return
        self._last = pct
        width = 30
        fill = width * pct // 100
        self.stream.write(f'\r{self.label} [{"#" * fill}{"." * (width - fill)}] '
                          f'{pct:3d}% ({done}/{total})')
        self.stream.flush()

    def close(self):
        """End the bar's line."""
        if self.enabled and self._last >= 0:
            self.stream.write('\n')
            self.stream.flush()


def _verdict(p_t, p_f, nees_f, n):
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
    if p_t < ALPHA:
        text += ('; Sigma^t rejected, which should happen only 1% of the time: rerun with '
                 'another seed or more runs')
    return word, text


def run_montecarlo(scenario, runs, steps, seed, progress=None):
    """Return the JSON-ready result of `montecarlo`."""
    import numpy as np

    from ..core.indices import loewner
    from ..core.simulate import monte_carlo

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
        word, text = _verdict(p_t[last, i], p_f[last, i], nees_f[last, i], n)
        rel = str(loewner(rec.sigma_t[last, i], rec.sigma_f[last, i]))
        sensors.append({
            'id': i + 1,
            'empirical': res.empirical[last, i], 'sigma_t': rec.sigma_t[last, i],
            'sigma_f': rec.sigma_f[last, i],
            'trace': {'empirical': _trace(res.empirical[last, i]),
                      'sigma_t': _trace(rec.sigma_t[last, i]),
                      'sigma_f': _trace(rec.sigma_f[last, i])},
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
            'p_values': {'sigma_t': p_t, 'sigma_f': p_f}}


def _p_cell(p):
    # 'p=0.43' -> '0.43', 'p<1e-12' -> '<1e-12'
    text = tables.p_value(p)
    return text[2:] if text.startswith('p=') else text[1:]


def render_montecarlo(res):
    """Return the text report of `montecarlo`."""
    tr = _tr(res['n'])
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
    return '\n'.join(lines)


# plot-k -------------------------------------------------------------------------------------

def run_plot_k(scenario, steps, sensor, path):
    """Return the JSON-ready summary of `plot-k` (the figure is written by `plot_k`)."""
    import numpy as np

    from ..core.errors import NotStabilisableError
    from ..core.indices import index_recursion
    from ..core.steady import steady_state

    rec = index_recursion(scenario, steps)
    try:
        ss = steady_state(scenario)
    except NotStabilisableError as err:
        _warn(f'{scenario.source}: no steady-state levels drawn: {_one_line(err)}')
        ss = None
    ids = [sensor] if sensor is not None else list(range(1, scenario.N + 1))
    if len(ids) > MAX_PANELS:
        # One panel per sensor; beyond a dozen the figure is unreadable (and huge).
        _warn(f'{scenario.source}: plotting sensors 1..{MAX_PANELS} of {scenario.N}; use '
              '--sensor I for another one')
        ids = ids[:MAX_PANELS]
    entries = []
    for sid in ids:
        i = sid - 1
        entry = {'id': sid}
        for name in ('sigma', 'sigma_f', 'sigma_t'):
            entry[name] = np.trace(getattr(rec, name)[:, i], axis1=1, axis2=2)
        entry['steady'] = None if ss is None else {
            name: _trace(getattr(ss, name)[i]) for name in ('sigma', 'sigma_f', 'sigma_t')}
        entries.append(entry)
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'L': scenario.L, 'steps': steps, 'plot': path,
            'sensors': [{'id': e['id'], 'trace': {name: e[name] for name in
                                                  ('sigma', 'sigma_f', 'sigma_t')},
                         'steady_trace': e['steady']} for e in entries]}


def plot_k(res, path):
    """Write the `plot-k` figure of `res` to path."""
    from . import plots

    entries = [{'id': e['id'], 'steady': e['steady_trace'], **e['trace']}
               for e in res['sensors']]
    plots.plot_k(path, list(range(1, res['steps'] + 1)), entries, res['scenario'], res['L'],
                 trace=res['n'] > 1)


def render_plot_k(res):
    """Return the text report of `plot-k`: the last values against the steady levels."""
    rows = []
    for e in res['sensors']:
        st = e['steady_trace'] or {}
        rows.append([e['id']] + [e['trace'][name][-1] for name in ('sigma', 'sigma_f',
                                                                   'sigma_t')]
                    + [st.get(name) for name in ('sigma', 'sigma_f', 'sigma_t')])
    tr = 'Tr '
    lines = [f"{res['scenario']}: wrote {res['plot']} ({res['steps']} steps, L={res['L']})",
             tables.table(['sensor'] + [f'{tr}{x} k={res["steps"]}' for x in
                                        ('Sigma', 'Sigma^f', 'Sigma^t')]
                          + [f'{tr}{x} steady' for x in ('Sigma', 'Sigma^f', 'Sigma^t')],
                          rows)]
    return '\n'.join(lines)


# main ---------------------------------------------------------------------------------------

def _save_plot(write, path):
    """Call write(); turn a failure to write the file into CliError (exit 1)."""
    try:
        write()
    except (OSError, ValueError) as err:
        raise CliError(f'{path}: cannot write the plot ({_one_line(err)})', EXIT_IO) from None


def _dispatch(args):
    """Run the subcommand of `args`; return (JSON-ready result, text renderer)."""
    scenario = _load(args)
    command = args.command
    if command == 'check':
        res = run_check(scenario)
        return res, lambda: render_check(res, scenario)
    if command == 'indices':
        steps = args.steps if args.steps is not None else scenario.steps
        res = run_indices(scenario, steps)
        return res, lambda: render_indices(res)
    if command == 'sweep-L':
        _check_sensor(scenario, args.sensor)
        res = run_sweep(scenario, args.sensor, args.L_max)
        if args.plot:
            _save_plot(lambda: plot_sweep(res, args.plot), args.plot)
            res['plot'] = args.plot
        return res, lambda: render_sweep(res) + (f'\nwrote {args.plot}' if args.plot else '')
    if command == 'steady':
        from ..core.errors import NotStabilisableError
        try:
            res = run_steady(scenario)
        except NotStabilisableError as err:
            raise CliError(f'{args.scenario}: {_one_line(err)}', EXIT_NOT_STABILISABLE) from None
        return res, lambda: render_steady(res)
    if command == 'montecarlo':
        steps = args.steps if args.steps is not None else scenario.steps
        seed = args.seed if args.seed is not None else scenario.seed
        bar = _Progress(f'{PROG} montecarlo', enabled=not args.no_progress)
        try:
            res = run_montecarlo(scenario, args.runs, steps, seed, progress=bar)
        finally:
            bar.close()
        return res, lambda: render_montecarlo(res)
    if command == 'plot-k':
        _check_sensor(scenario, args.sensor)
        steps = args.steps if args.steps is not None else scenario.steps
        res = run_plot_k(scenario, steps, args.sensor, args.plot)
        _save_plot(lambda: plot_k(res, args.plot), args.plot)
        return res, lambda: render_plot_k(res)
    raise CliError(f'unknown command {command!r}')  # argparse makes this unreachable


def main(argv=None):
    """Run cmdf-analyze with `argv` (default sys.argv[1:]); return the exit status."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        args = parser.parse_args(argv)
        res, render = _dispatch(args)
        if args.json or args.json_top:
            text = json.dumps(_jsonable(res), allow_nan=False)
        else:
            text = render()
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return err.status
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:
        # `cmdf-analyze ... | head` closes the pipe early; that is not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
