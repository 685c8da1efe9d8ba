"""
cmdf-analyze steady: steady states and the trace bound of Theorem 6, printed and corrected.

Exit 3 (EXIT_NOT_STABILISABLE) with the reason when no steady state exists (Assumption 4).
Without the actual covariances only the nominal steady state (Sigma^f, F_bar) is reported:
the keys that need Q and R_i are null in the JSON, and the text says what is missing.
"""

from .common import add_L, differences, incomparable_notes, load, phi_ts_check, psd_text
from .common import trace
from .. import tables
from ..cli import CliError, one_line

NAME = 'steady'
HELP = 'steady states and trace bounds (Theorem 6, printed and corrected)'

EXIT_NOT_STABILISABLE = 3


def add_arguments(parser):
    """Add the options of `steady`."""
    add_L(parser)


def main(args):
    """Run `steady`; return (JSON-ready result, text renderer)."""
    from ...core.errors import NotStabilisableError

    scenario = load(args)
    try:
        res = run_steady(scenario)
    except NotStabilisableError as err:
        raise CliError(f'{args.scenario}: {one_line(err)}', EXIT_NOT_STABILISABLE) from None
    return res, lambda: render_steady(res)


def _contains(bound, value):
    lo, hi = bound
    tol = 1e-9 * max(1.0, abs(value))
    return bool(lo - tol <= value <= hi + tol)


def run_steady(scenario):
    """Return the JSON-ready result of `steady`; raises NotStabilisableError."""
    import numpy as np

    from ...core.indices import phi_terms
    from ...core.steady import steady_state

    ss = steady_state(scenario)
    if not ss.has_actual:
        return _nominal_only(scenario, ss)
    phi_ts = phi_terms(scenario).phi_ts
    rel, diffs = differences(ss.sigma, ss.sigma_f, ss.sigma_t)
    rel_prior, diffs_prior = differences(ss.sigma_prior, ss.sigma_f_prior, ss.sigma_t_prior)
    radius = np.abs(np.linalg.eigvals(ss.F_bar)).max(axis=-1)
    sensors = []
    for i in range(scenario.N):
        tr_t = trace(ss.sigma_t_prior[i])
        bound = [float(v) for v in ss.trace_bound[i]]
        printed = [float(v) for v in ss.trace_bound_printed[i]]
        check = phi_ts_check(phi_ts[i])
        sensors.append({
            'id': i + 1,
            'sigma_prior': ss.sigma_prior[i], 'sigma_f_prior': ss.sigma_f_prior[i],
            'sigma_t_prior': ss.sigma_t_prior[i],
            'sigma': ss.sigma[i], 'sigma_f': ss.sigma_f[i], 'sigma_t': ss.sigma_t[i],
            'trace': {'sigma_prior': trace(ss.sigma_prior[i]),
                      'sigma_f_prior': trace(ss.sigma_f_prior[i]),
                      'sigma_t_prior': tr_t,
                      'sigma': trace(ss.sigma[i]), 'sigma_f': trace(ss.sigma_f[i]),
                      'sigma_t': trace(ss.sigma_t[i])},
            'rho': float(ss.rho[i]), 'trace_bound': bound,
            'bound_holds': _contains(bound, tr_t),
            # The width of the corrected interval next to what it brackets: the actual gap
            # Tr(Sigma^t prior) - Tr(Sigma^f prior), which lies within +-rho.
            'bound_width': bound[1] - bound[0], 'trace_gap': float(ss.trace_gap[i]),
            'rho_printed': float(ss.rho_printed[i]), 'trace_bound_printed': printed,
            'printed_bound_empty': bool(ss.rho_printed[i] < 0),
            'printed_bound_holds': _contains(printed, tr_t),
            'relation': rel[i], 'relation_prior': rel_prior[i],
            'differences': diffs[i], 'differences_prior': diffs_prior[i],
            'phi_ts_psd': check['psd'], 'phi_ts_eig_min': check['eig_min'],
            'F_bar': ss.F_bar[i],
            'spectral_radius_F_bar': float(radius[i]),
            'P': ss.P[i],
        })
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'L': ss.L, 'actual_covariances': True, 'sensors': sensors}


_NEED_ACTUAL = ('sigma_prior', 'sigma_t_prior', 'sigma', 'sigma_t', 'rho', 'trace_bound',
                'bound_holds', 'bound_width', 'trace_gap', 'differences', 'differences_prior',
                'phi_ts_psd', 'phi_ts_eig_min', 'rho_printed', 'trace_bound_printed',
                'printed_bound_empty', 'printed_bound_holds', 'relation', 'relation_prior')


def _nominal_only(scenario, ss):
    """Return the `steady` result of a scenario without the actual covariances."""
    import numpy as np

    from ...core.actual import describe_missing

    sensors = []
    for i in range(scenario.N):
        entry = {'id': i + 1, 'sigma_f_prior': ss.sigma_f_prior[i], 'sigma_f': ss.sigma_f[i],
                 'trace': {'sigma_f_prior': trace(ss.sigma_f_prior[i]),
                           'sigma_f': trace(ss.sigma_f[i])},
                 'F_bar': ss.F_bar[i],
                 'spectral_radius_F_bar': float(max(abs(np.linalg.eigvals(ss.F_bar[i])))),
                 'P': ss.P[i]}
        entry.update(dict.fromkeys(_NEED_ACTUAL))
        sensors.append(entry)
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'L': ss.L, 'actual_covariances': False,
            'missing': list(scenario.missing_actual),
            'missing_text': describe_missing(scenario.missing_actual), 'sensors': sensors}


def _interval(bound):
    return f'[{tables.fmt(bound[0])}, {tables.fmt(bound[1])}]'


def render_steady(res):
    """Return the text report of `steady`."""
    n = res['n']
    tr = 'Tr '
    if not res.get('actual_covariances', True):
        rows = [[e['id'], e['trace']['sigma_f_prior'], e['trace']['sigma_f'],
                 e['spectral_radius_F_bar']] for e in res['sensors']]
        return '\n'.join([
            f"{res['scenario']}: nominal steady state at L={res['L']} (what the filters converge "
            'to)', '',
            tables.table(['sensor', tr + 'Sigma^f prior', tr + 'Sigma^f', 'spec. radius F_bar'],
                         rows),
            'Sigma, Sigma^t and the trace bounds need the actual covariances (not given: '
            f"{res['missing_text']})"])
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
                     _interval(e['trace_bound']), e['bound_holds'], e['bound_width'],
                     e['trace_gap']])
    lines.append(tables.table(
        ['sensor', tr + 'Sigma', tr + 'Sigma^f', tr + 'Sigma^t', 'printed bound', 'holds',
         'corrected bound', 'holds', 'width', 'gap St-Sf'], rows))
    lines.append('(width: of the corrected interval, 2 rho unless clipped at 0; gap: '
                 'Tr(Sigma^t prior) - Tr(Sigma^f prior), which the bound puts within +-rho)')
    lines.append('')
    lines.append('posteriors (k|k):')
    rows = [[e['id'], e['trace']['sigma'], e['trace']['sigma_f'], e['trace']['sigma_t'],
             e['spectral_radius_F_bar'],
             psd_text({'psd': e['phi_ts_psd'], 'eig_min': e['phi_ts_eig_min']}),
             e['relation']] for e in res['sensors']]
    lines.append(tables.table(['sensor', tr + 'Sigma', tr + 'Sigma^f', tr + 'Sigma^t',
                               'spec. radius F_bar', 'Phi^ts >= 0', 'relation'], rows))
    notes = [(e['id'], incomparable_notes(e['differences'])) for e in res['sensors']]
    notes = [f'  sensor {i}: {text}' for i, text in notes if text]
    if notes:
        lines.append('incomparable pairs (extreme eigenvalues and trace of the difference):')
        lines.extend(notes)
    if n == 1:
        lines.append('(n = 1: traces are the values)')
    failed = [e['id'] for e in res['sensors'] if not e['printed_bound_holds']]
    if failed:
        lines.append('the printed bound does not contain Tr(Sigma^t prior) for sensor(s) '
                     + ', '.join(map(str, failed)) + '; see core/steady.py for the corrections')
    return '\n'.join(lines)
