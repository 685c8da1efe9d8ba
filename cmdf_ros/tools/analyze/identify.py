"""
cmdf-analyze identify: the actual Q and R_i identified from a record's innovations.

Reads a JSON Lines record of a network run (protocol.record.read_record), or the bag of one
(protocol.bagrecord.read_rows: the same rows from the bag's messages): per step every
sensor's posterior `x` and measurement (`y` of its estimate, or the plant's `measurements`);
`truth` is never used. The innovations e_{i,k} = y_{i,k} - H_i F x_{i,k-1|k-1} after the
burn-in go to core.identify (autocovariance least squares over the whole network); the
result is Q-hat and every R-hat_i with 95% intervals, the steady Sigma^t each sensor's error
really has under them next to the Sigma^f it believes, and the nominal covariances to adopt.

Exit status: 0 success; 2 usage, unreadable or foreign record, incomplete data, too few
steps; 3 the covariances are not identifiable (the message names the entries and the
structure that would do) or no steady state exists.
"""

from .common import add_L, load
from .. import tables
from ..cli import CliError, EXIT_USAGE, int_at_least, one_line

NAME = 'identify'
HELP = "the actual Q and R_i identified from a record's innovations (no truth needed)"

Q_STRUCTURES = ('full', 'diagonal', 'scalar', 'scaled')   # core.lti's (no numpy here)
R_STRUCTURES = ('full', 'diagonal', 'scaled')
WEIGHTINGS = ('optimal', 'unweighted')
EXIT_UNIDENTIFIABLE = 3


def add_arguments(parser):
    """Add the options of `identify`."""
    parser.add_argument('record', metavar='RECORD',
                        help='JSON Lines record of a run (cmdf-launch --record), or its bag '
                             '(--bag: a directory or a .mcap file)')
    parser.add_argument('--lags', type=int_at_least(1), default=10, metavar='M',
                        help='innovation covariances at lags 0..M (default: 10)')
    parser.add_argument('--burn-in', type=int_at_least(0), default=None, metavar='B',
                        dest='burn_in',
                        help='steps dropped at the start (default: until the gains settle)')
    parser.add_argument('--Q-structure', choices=Q_STRUCTURES, default='full',
                        dest='Q_structure', help='free entries of Q (default: full)')
    parser.add_argument('--R-structure', choices=R_STRUCTURES, default='full',
                        dest='R_structure', help='free entries of every R_i (default: full)')
    parser.add_argument('--weighting', choices=WEIGHTINGS, default='optimal',
                        help='least squares weighting (default: optimal)')
    parser.add_argument('--blocks', type=int_at_least(5), default=20, metavar='B',
                        help='batch-means blocks for the intervals (default: 20)')
    add_L(parser)


def main(args):
    """Run `identify`; return (JSON-ready result, text renderer)."""
    from ...core.errors import NotStabilisableError
    from ...core.identify import Unidentifiable

    scenario = load(args)
    measurements, estimates, x0, first = read_run(args.record, scenario)
    try:
        res = run_identify(scenario, measurements, estimates, x0, args)
    except (Unidentifiable, NotStabilisableError) as err:
        raise CliError(f'{args.scenario}: {one_line(err)}', EXIT_UNIDENTIFIABLE) from None
    except ValueError as err:
        raise CliError(f'{args.record}: {one_line(err)}', EXIT_USAGE) from None
    res['record'] = str(args.record)
    res['first_step'] = first
    return res, lambda: render_identify(res)


def _fail(record, text):
    raise CliError(f'{record}: {text}', EXIT_USAGE)


def read_run(record, scenario):
    """
    Return (measurements, estimates (K, N, n), x_{first-1|first-1}, first k) of a record.

    Every line must have every sensor's estimate and measurement (complete data); the
    record's `run` line must match the scenario's N, n and L.
    """
    import json

    import numpy as np

    from ...protocol.bag import BagError
    from ...protocol.bagrecord import read_rows

    try:
        rows = read_rows(record)
    except BagError as err:
        raise CliError(one_line(err), EXIT_USAGE) from None
    except OSError as err:
        _fail(record, f'cannot read the record ({err.strerror or err})')
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        _fail(record, f'not a JSON Lines record ({one_line(err)})')
    if not rows:
        _fail(record, 'the record is empty')
    if not all(isinstance(r, dict) and 'k' in r and isinstance(r.get('estimates'), dict)
               for r in rows):
        _fail(record, "not a record of a run: every line needs 'k' and 'estimates'")
    run = rows[0].get('run')
    if isinstance(run, dict):
        theirs = tuple(run.get(key) for key in ('N', 'n', 'L'))
        ours = (scenario.N, scenario.n, scenario.L)
        if theirs != ours:
            _fail(record, f"a record of another scenario: its run has N={theirs[0]}, "
                  f"n={theirs[1]}, L={theirs[2]} ({run.get('name')}), the scenario "
                  f'{scenario.name} has N={ours[0]}, n={ours[1]}, L={ours[2]}'
                  + (' (give --L if the run used another L)' if theirs[:2] == ours[:2]
                     else ''))
    rows = sorted(rows, key=lambda r: r['k'])
    ks = [r['k'] for r in rows]
    for a, b in zip(ks, ks[1:]):
        if b != a + 1:
            _fail(record, f'steps {a + 1}..{b - 1} are missing: identify needs every step')
    xs, ys = [], []
    for r in rows:
        x_row, y_row = [], []
        for sen in scenario.sensors:
            key = str(sen.id)
            est = r['estimates'].get(key)
            if not isinstance(est, dict) or est.get('x') is None:
                _fail(record, f"sensor {sen.id} has no estimate at step {r['k']}: identify "
                      'needs complete data (every estimate and measurement of every step)')
            y = est.get('y')
            if y is None:
                y = (r.get('measurements') or {}).get(key)
            if y is None:
                _fail(record, f"sensor {sen.id} has no measurement at step {r['k']}: identify "
                      'needs complete data (every estimate and measurement of every step)')
            x, y = np.asarray(est['x'], dtype=float), np.asarray(y, dtype=float)
            if x.shape != (scenario.n,) or y.shape != (sen.m,):
                _fail(record, f"sensor {sen.id} at step {r['k']}: x has {x.size} entries and "
                      f'y {y.size}, the scenario needs {scenario.n} and {sen.m}')
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                _fail(record, f"sensor {sen.id} at step {r['k']}: x or y is not finite")
            x_row.append(x)
            y_row.append(y)
        xs.append(x_row)
        ys.append(y_row)
    estimates = np.array(xs)
    if ks[0] == 1:
        return ys, estimates, None, 1
    # A record that starts later: its first posteriors only seed the innovations.
    return ys[1:], estimates[1:], estimates[0], ks[0] + 1


def run_identify(scenario, measurements, estimates, x0, args):
    """Return the JSON-ready result of `identify` (raises the core's errors)."""
    import numpy as np

    from ...core.identify import identify, min_steps

    K = len(measurements)
    if K < min_steps(args.lags) + (args.burn_in or 0):
        raise ValueError(f'too few steps: {K} in the record, need at least '
                         f'{min_steps(args.lags)} after the burn-in for --lags {args.lags}')
    out = identify(scenario, measurements, estimates, lags=args.lags, burn_in=args.burn_in,
                   Q_structure=args.Q_structure, R_structure=args.R_structure,
                   weighting=args.weighting, blocks=args.blocks, x0=x0)
    ids = [str(s.id) for s in scenario.sensors]

    def ci(pair):
        return {'lower': pair[0], 'upper': pair[1]}

    def tr(A):
        return float(np.trace(A))

    rec_trace = {i: {'sigma_f': tr(out.recommended_sigma_f[a]),
                     'sigma_t': tr(out.recommended_sigma_t[a])} for a, i in enumerate(ids)}
    res = {
        'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
        'n': scenario.n, 'L': scenario.L, 'steps_used': out.steps_used,
        'burn_in': out.burn_in, 'lags': out.lags, 'blocks': out.blocks,
        'weighting': out.weighting, 'Q_structure': out.Q_structure,
        'R_structure': out.R_structure, 'identifiable': True,
        'constrained': out.constrained, 'condition': out.condition,
        'fit_chi2': out.fit_chi2, 'fit_dof': out.fit_dof, 'fit_p': out.fit_p,
        'notes': list(out.notes),
        'interval_method': f'batch means over {out.blocks} blocks (t, {out.blocks - 1} dof)',
        'Q': out.Q, 'R': dict(zip(ids, out.R)),
        'Q_ci95': ci(out.Q_ci95), 'R_ci95': {i: ci(c) for i, c in zip(ids, out.R_ci95)},
        'parameters': [{'name': name, 'value': float(v), 'ci95': list(c), 'se_model': float(se)}
                       for name, v, c, se in zip(out.names, out.theta, out.theta_ci95,
                                                 out.theta_se_model)],
        'sigma_t': dict(zip(ids, out.sigma_t)), 'sigma_f': dict(zip(ids, out.sigma_f)),
        'sigma': None if out.sigma is None else dict(zip(ids, out.sigma)),
        'trace': {i: {'sigma_f': tr(out.sigma_f[a]), 'sigma_t': tr(out.sigma_t[a]),
                      'sigma_t_ci95': list(out.sigma_t_trace_ci95[a])}
                  for a, i in enumerate(ids)},
        'nominal': {'Q_nominal': scenario.Q_nominal,
                    'R_nominal': {i: s.R_nominal for i, s in zip(ids, scenario.sensors)}},
        'recommended': {'Q_nominal': out.recommended_Q,
                        'R_nominal': dict(zip(ids, out.recommended_R)), 'trace': rec_trace},
    }
    return res


def _ci_text(value, lo, hi):
    return f'{tables.fmt(float(value), 4)} +/- {tables.fmt(float(hi - lo) / 2, 2)}'


def _matrix_lines(name, M, ci):
    import numpy as np

    M = np.asarray(M)
    half = (np.asarray(ci['upper']) - np.asarray(ci['lower'])) / 2
    lines = [f'{name} (+/- 95% half-width):']
    for row, hrow in zip(M, half):
        lines.append('  ' + '  '.join(f'{_ci_text(v, v - h, v + h):>18}' for v, h in
                                      zip(row, hrow)))
    return lines


def render_identify(res):
    """Return the text report of `identify`."""
    lines = [f"{res['scenario']}: covariances identified from {res['record']} "
             f"({res['steps_used']} steps after a burn-in of {res['burn_in']}, lags "
             f"0..{res['lags']}, {res['weighting']} weighting, Q {res['Q_structure']}, "
             f"R {res['R_structure']}; no truth used)",
             f"95% intervals: {res['interval_method']}", '']
    for i, t in res['trace'].items():
        lo, hi = t['sigma_t_ci95']
        lines.append(f"sensor {i}: believes Tr Sigma^f = {tables.fmt(t['sigma_f'], 4)}; "
                     f"its error is about Tr Sigma^t = {_ci_text(t['sigma_t'], lo, hi)}")
    lines.append('')
    lines += _matrix_lines('Q-hat', res['Q'], res['Q_ci95'])
    for i, R in res['R'].items():
        lines += _matrix_lines(f'R-hat_{i}', R, res['R_ci95'][i])
    lines += [f'note: {text}' for text in res['notes']]
    if res['fit_p'] is not None and res['fit_p'] < 1e-3:
        lines.append(f"warning: the model does not fit the innovations (chi-square "
                     f"{tables.fmt(res['fit_chi2'], 4)} on {res['fit_dof']} dof, "
                     f"{tables.p_value(res['fit_p'])}): another structure, L or model?")
    lines += ['', 'recommendation: Q_nominal = Q-hat, R_nominal_i = R-hat_i (made positive '
              'definite); then, in steady state:']
    rows = [[i, res['trace'][i]['sigma_f'], res['trace'][i]['sigma_t'], t['sigma_f'],
             t['sigma_t']] for i, t in res['recommended']['trace'].items()]
    lines.append(tables.table(['sensor', 'Tr Sigma^f now', 'Tr Sigma^t now',
                               'Tr Sigma^f recommended', 'Tr Sigma^t recommended'], rows,
                              digits=4, indent='  '))
    return '\n'.join(lines)
