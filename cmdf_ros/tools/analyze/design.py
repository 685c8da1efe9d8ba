"""
cmdf-analyze design: how many consensus rounds, how much inflation, which mismatch matters.

Steady-state posteriors (k|k) against L = 0..--L-max next to the centralised Kalman filter
under the actual covariances, the L from which each sensor stays within --eps of it, the
inflation factors that make Sigma^f cover Sigma^t, and the mismatches ranked by their cost
(core.design). Needs the actual covariances, like indices and sweep-L.
"""

from .common import add_L, load, require_actual
from .. import tables
from ..cli import CliError, float_at_least, int_at_least, one_line

NAME = 'design'
HELP = 'rounds, inflation and sensitivity from the steady states (design answers)'

DEFAULT_L_MAX = 30
DEFAULT_EPS = 0.05


def add_arguments(parser):
    """Add the options of `design`."""
    parser.add_argument('--L-max', type=int_at_least(0), default=DEFAULT_L_MAX, metavar='M',
                        dest='L_max', help=f'largest L of the sweep (default: {DEFAULT_L_MAX})')
    parser.add_argument('--eps', type=float_at_least(0.0), default=DEFAULT_EPS, metavar='E',
                        help='tolerance as a fraction of Tr P_c (default: '
                             f'{DEFAULT_EPS:g}, i.e. 5%%)')
    add_L(parser)


def main(args):
    """Run `design`; return (JSON-ready result, text renderer)."""
    from ...core.errors import NotStabilisableError

    scenario = load(args)
    require_actual(args, scenario, NAME)
    try:
        res = run_design(scenario, args.L_max, args.eps)
    except NotStabilisableError as err:
        raise CliError(f'{args.scenario}: {one_line(err)}', 3) from None
    return res, lambda: render_design(res)


def run_design(scenario, L_max=DEFAULT_L_MAX, eps=DEFAULT_EPS):
    """Return the JSON-ready result of `design`."""
    from ...core.design import design

    d = design(scenario, L_max=L_max, eps=eps)
    ref = d.centralised
    by_L = []
    for e in d.by_L:
        row = {'L': e['L'], 'exists': e['exists'], 'problem': e['problem'], 'sensors': [],
               'mean': None}
        if e['exists']:
            for i, s in enumerate(scenario.sensors):
                values = {name: float(e[name][i]) for name in ('sigma', 'sigma_f', 'sigma_t')}
                row['sensors'].append(dict(
                    id=s.id, **values,
                    within_sigma=abs(values['sigma'] - ref['trace']) <= eps * ref['trace'],
                    within_sigma_t=abs(values['sigma_t'] - ref['trace']) <= eps * ref['trace']))
            row['mean'] = {name: float(e[name].mean()) for name in ('sigma', 'sigma_f',
                                                                    'sigma_t')}
        by_L.append(row)
    limit = None
    if d.limit is not None:
        limit = {'trace': d.limit['trace'], 'posterior': d.limit['posterior'],
                 'prior': d.limit['prior'],
                 'excess': (d.limit['trace'] - ref['trace']) / ref['trace']}
    infl = None
    if d.inflation is not None:
        i = d.inflation
        infl = {'joint': i['joint'], 'Q_only': i['Q_only']['factor'],
                'R_only': i['R_only']['factor'],
                'per_sensor': {str(s.id): float(c)
                               for s, c in zip(scenario.sensors, i['per_sensor'])},
                'search': {'Q_only': i['Q_only'], 'R_only': i['R_only']},
                'condition': 'c Sigma^f >= Sigma^t (Loewner) for every sensor, steady '
                             'posteriors; null: no factor up to 2^30 works'}
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'L': d.L, 'L_max': d.L_max, 'eps': d.eps, 'compared': d.compared,
            'centralised': {'trace': ref['trace'], 'trace_prior': ref['trace_prior'],
                            'posterior': ref['posterior'], 'prior': ref['prior']},
            'sigma_t_limit': limit,
            'L_within': {str(k): v for k, v in d.L_within.items()},
            'inflation': infl, 'mean_trace_sigma_t': d.mean_trace_sigma_t,
            'sensitivity': d.sensitivity, 'problem': d.problem, 'by_L': by_L}


def _span(rows, name):
    values = [e[name] for e in rows]
    lo, hi = tables.fmt(min(values)), tables.fmt(max(values))
    return lo if lo == hi else f'{lo}..{hi}'


def _factor(value):
    return 'no factor up to 2^30 works' if value is None else f'c = {tables.fmt(value)}'


def render_design(res):
    """Return the text report of `design`."""
    ref = res['centralised']
    eps = res['eps']
    lines = [f"{res['scenario']}: design from the steady states, compared as {res['compared']}"
             f", eps = {eps:g} of Tr P_c",
             f"reference: centralised Kalman filter under the actual Q, R_i (stacked H, "
             f"block-diagonal R): Tr P_c = {tables.fmt(ref['trace'])} (prior "
             f"{tables.fmt(ref['trace_prior'])})"]
    lim = res['sigma_t_limit']
    if lim is not None:
        lines.append(f"Sigma^t levels off (L -> infinity: the centralised filter built from "
                     f"Q^u, R^u) at Tr = {tables.fmt(lim['trace'])}, "
                     f"{100 * lim['excess']:+.3g}% of Tr P_c")
    lines += ['', 'steady traces against L (min..max over the sensors; within: how many '
              'sensors are within eps of Tr P_c):']
    rows = []
    for row in res['by_L']:
        if not row['exists']:
            rows.append([row['L'], 'no steady state', '-', '-', 0, 0])
            continue
        s = row['sensors']
        rows.append([row['L'], _span(s, 'sigma'), _span(s, 'sigma_f'), _span(s, 'sigma_t'),
                     sum(e['within_sigma'] for e in s), sum(e['within_sigma_t'] for e in s)])
    lines.append(tables.table(['L', 'Tr Sigma', 'Tr Sigma^f', 'Tr Sigma^t', 'within (Sigma)',
                               'within (Sigma^t)'], rows))
    lines += ['', f"per sensor: the smallest L from which every L up to {res['L_max']} is "
              'within eps (-: not within at L_max):']
    infl = res['inflation'] or {}
    rows = [[sid, v['sigma'], v['sigma_t'], v['sigma_t_levels_off_at'],
             (infl.get('per_sensor') or {}).get(sid)] for sid, v in res['L_within'].items()]
    lines.append(tables.table(['sensor', 'L: Sigma ~ P_c', 'L: Sigma^t ~ P_c',
                               'L: Sigma^t ~ its limit', f"c_i at L={res['L']}"], rows))
    if res['problem']:
        lines += ['', f"inflation and sensitivity: none at L={res['L']} ({res['problem']})"]
        return '\n'.join(lines)
    lines += ['', f"inflation at L={res['L']}: the smallest c with c Sigma^f >= Sigma^t for every "
              'sensor (Loewner, steady posteriors)',
              f"  Q^u and every R^u by the same c: {_factor(infl['joint'])} (exact: Sigma^t does "
              'not change, Sigma^f scales by c; the largest generalised eigenvalue of '
              '(Sigma^t, Sigma^f))',
              f"  Q^u alone: {_factor(infl['Q_only'])}",
              f"  every R^u alone: {_factor(infl['R_only'])}",
              '  (alone: found numerically, doubling then bisection; the gains change with c)',
              '', f"sensitivity at L={res['L']}: the change of the mean steady Tr Sigma^t "
              f"({tables.fmt(res['mean_trace_sigma_t'])}) when one nominal covariance is set to "
              'its actual value:']
    rows = [[e['rank'], e['what'], 'yes' if e['mismatched'] else 'no (already actual)',
             e['delta_trace_sigma_t'], f"{100 * e['relative']:+.3g}%"]
            for e in res['sensitivity']]
    lines.append(tables.table(['rank', 'set to actual', 'mismatched', 'change of mean Tr St',
                               'relative'], rows))
    return '\n'.join(lines)
