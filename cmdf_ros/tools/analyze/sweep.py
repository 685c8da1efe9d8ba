"""
cmdf-analyze sweep-L: one sensor's one-step indices and Phi terms against L = 0..M.

Assumption 1 of the paper: the three indices all equal P0 at k-1, so the rows differ only by
L, as in Cases 1-4 of Section VI; the `regimes` lines group consecutive L with the same
relations.
"""

from .common import check_sensor, differences, incomparable_notes, load, phi_relation
from .common import phi_ts_check, plot_path, psd_text, require_actual, save_plot, size, trace
from .common import trace_prefix
from .. import tables
from ..cli import int_at_least

NAME = 'sweep-L'
HELP = 'one-step indices and Phi terms against L = 0..M (Assumption 1)'

DEFAULT_L_MAX = 20


def add_arguments(parser):
    """Add the options of `sweep-L`."""
    parser.add_argument('--sensor', type=int_at_least(1), default=1, metavar='I',
                        help='sensor id (default: 1)')
    parser.add_argument('--L-max', type=int_at_least(0), default=DEFAULT_L_MAX, metavar='M',
                        dest='L_max', help=f'largest L of the sweep (default: {DEFAULT_L_MAX})')
    parser.add_argument('--plot', type=plot_path, default=None, metavar='FILE.png',
                        help='also write the two-panel figure to FILE.png')


def main(args):
    """Run `sweep-L` (and write its figure); return (JSON-ready result, text renderer)."""
    scenario = load(args)
    require_actual(args, scenario, NAME)
    check_sensor(scenario, args.sensor)
    res = run_sweep(scenario, args.sensor, args.L_max)
    if args.plot:
        save_plot(lambda: plot_sweep(res, args.plot), args.plot)
        res['plot'] = args.plot
    return res, lambda: render_sweep(res) + (f'\nwrote {args.plot}' if args.plot else '')


_SWEEP_NAMES = ('sigma', 'sigma_f', 'sigma_t', 'phi', 'phi_f', 'phi_t', 'phi_ts', 'r_ts')


def run_sweep(scenario, sensor, L_max):
    """Return the JSON-ready result of `sweep-L` for one sensor (1-based id)."""
    from ...core.indices import one_step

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
        row['trace'] = {name: trace(mats[name]) for name in _SWEEP_NAMES}
        row['relation'], row['differences'] = differences(mats['sigma'], mats['sigma_f'],
                                                          mats['sigma_t'])
        row['phi_relation'] = phi_relation(mats['phi'], mats['phi_f'], mats['phi_t'])
        check = phi_ts_check(mats['phi_ts'])
        row['phi_ts_psd'], row['phi_ts_eig_min'] = check['psd'], check['eig_min']
        rows.append(row)
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'sensor': sensor, 'L_max': L_max, 'P_prev': scenario.P0,
            'rows': rows, 'phi_ts_not_psd': _spans([r['L'] for r in rows
                                                    if not r['phi_ts_psd']])}


def _spans(values):
    """Return consecutive runs of integers as [[first, last], ...]."""
    out = []
    for v in values:
        if out and v == out[-1][1] + 1:
            out[-1][1] = v
        else:
            out.append([v, v])
    return out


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
    tr = trace_prefix(n)
    heads = ['L'] + [tr + x for x in ('Sigma', 'Sigma^f', 'Sigma^t', 'Phi', 'Phi^f', 'Phi^t',
                                      'Phi^ts', 'R^ts')] + ['Phi^ts >= 0', 'relation']
    rows = [[r['L']] + [size(r[name], n) for name in _SWEEP_NAMES]
            + [psd_text({'psd': r['phi_ts_psd'], 'eig_min': r['phi_ts_eig_min']}),
               r['relation']] for r in res['rows']]
    lines = [f"{res['scenario']}, sensor {res['sensor']}: one-step indices (Assumption 1: all "
             f'three equal to P0 at k-1) against L', '', tables.table(heads, rows), '',
             'regimes:']
    for first, last, rel, phi_rel in _regimes(res['rows']):
        span = f'L = {first}' if first == last else f'L = {first}..{last}'
        lines.append(f'  {span}: {rel}; {phi_rel}')
    spans = res.get('phi_ts_not_psd', [])
    if spans:
        worst = min((r for r in res['rows'] if not r['phi_ts_psd']),
                    key=lambda r: r['phi_ts_eig_min'])
        text = ', '.join(f'{a}' if a == b else f'{a}..{b}' for a, b in spans)
        lines.append(f"Phi^ts is not >= 0 (Theorem 2 does not apply) at L = {text}; "
                     f"smallest eigenvalue {tables.fmt(worst['phi_ts_eig_min'])} at "
                     f"L = {worst['L']}")
    notes = [f"  L = {r['L']}: {incomparable_notes(r['differences'])}" for r in res['rows']
             if incomparable_notes(r['differences'])]
    if notes:
        lines.append('incomparable pairs (extreme eigenvalues and trace of the difference):')
        lines.extend(notes)
    return '\n'.join(lines)


def plot_sweep(res, path):
    """Write the `sweep-L` figure of `res` to path."""
    from .. import plots

    n = res['n']
    series = {name: [size(r[name], n) for r in res['rows']] for name in _SWEEP_NAMES}
    plots.plot_sweep(path, [r['L'] for r in res['rows']], series, res['scenario'],
                     res['sensor'], trace=n > 1)
