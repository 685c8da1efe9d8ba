"""
cmdf-analyze indices: the three index recursions from P0, per step and sensor.

Sigma, Sigma^f and Sigma^t (posteriors and priors), R^ts, the Phi terms (constant over k:
the table shows them once, the JSON repeats them per step) and the Loewner relations.
"""

from .common import add_L, add_steps, load, phi_relation, plural, require_actual, size
from .common import trace_prefix
from .. import tables

NAME = 'indices'
HELP = 'the three index recursions, Phi terms and relations per step'


def add_arguments(parser):
    """Add the options of `indices`."""
    add_steps(parser, 'to run')
    add_L(parser)


def main(args):
    """Run `indices`; return (JSON-ready result, text renderer)."""
    scenario = load(args)
    require_actual(args, scenario, NAME)
    steps = args.steps if args.steps is not None else scenario.steps
    res = run_indices(scenario, steps)
    return res, lambda: render_indices(res)


def run_indices(scenario, steps):
    """Return the JSON-ready result of `indices`."""
    from ...core.indices import index_recursion, relation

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
    tr = trace_prefix(n)
    lines = [f"{res['scenario']}: the three indices from Sigma_0|0 = P0 at L={res['L']}, "
             f"{plural(len(res['steps']), 'step')} (posteriors k|k)", '']
    first = res['steps'][0]['sensors'] if res['steps'] else []
    rows = [[e['id']] + [size(e[name], n) for name in ('phi', 'phi_f', 'phi_t', 'phi_ts')]
            + [phi_relation(e['phi'], e['phi_f'], e['phi_t'])] for e in first]
    lines.append('Phi terms (constant over k):')
    lines.append(tables.table(['sensor'] + [tr + x for x in ('Phi', 'Phi^f', 'Phi^t', 'Phi^ts')]
                              + ['relation'], rows))
    lines.append('')
    rows = []
    for step in res['steps']:
        for e in step['sensors']:
            rows.append([step['k'], e['id'], size(e['sigma'], n), size(e['sigma_f'], n),
                         size(e['sigma_t'], n), size(e['r_ts'], n), e['relation']])
    lines.append(tables.table(['k', 'sensor'] + [tr + x for x in
                                                 ('Sigma', 'Sigma^f', 'Sigma^t', 'R^ts')]
                              + ['relation'], rows))
    return '\n'.join(lines)
