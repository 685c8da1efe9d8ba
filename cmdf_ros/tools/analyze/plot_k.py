"""
cmdf-analyze plot-k: traces of the three indices against k, with the steady levels (Case 5).

Without a steady state the figure has no levels and a warning says why; one panel per sensor,
at most MAX_PANELS.
"""

from .common import add_L, add_steps, check_sensor, check_sensors, load, plot_path
from .common import require_actual, save_plot, sensor_list, trace, warn
from .. import tables
from ..cli import int_at_least, one_line

NAME = 'plot-k'
HELP = 'traces of the indices against k with the steady-state levels'

MAX_PANELS = 12


def add_arguments(parser):
    """Add the options of `plot-k`."""
    add_steps(parser, 'to plot')
    add_L(parser)
    parser.add_argument('--sensor', type=int_at_least(1), default=None, metavar='I',
                        help='plot only this sensor (default: every sensor)')
    parser.add_argument('--sensors', type=sensor_list, default=None, metavar='I[,J-K]',
                        help=f"plot these sensors, e.g. '1,3-5' (at most {MAX_PANELS} panels; "
                             'default: every sensor)')
    parser.add_argument('--plot', type=plot_path, required=True, metavar='FILE.png',
                        help='output figure')


def main(args):
    """Run `plot-k` and write its figure; return (JSON-ready result, text renderer)."""
    scenario = load(args)
    require_actual(args, scenario, NAME)
    check_sensor(scenario, args.sensor)
    chosen = None
    if args.sensors is not None or args.sensor is not None:
        chosen = sorted(set(check_sensors(scenario, args.sensors, '--sensors') if args.sensors
                            else []) | ({args.sensor} if args.sensor is not None else set()))
    steps = args.steps if args.steps is not None else scenario.steps
    res = run_plot_k(scenario, steps, chosen, args.plot)
    save_plot(lambda: plot_k(res, args.plot), args.plot)
    return res, lambda: render_plot_k(res)


def run_plot_k(scenario, steps, sensor, path):
    """
    Return the JSON-ready summary of `plot-k` (the figure is written by `plot_k`).

    `sensor` is one 1-based id, a list of them, or None (every sensor); beyond MAX_PANELS
    the first MAX_PANELS are plotted, with a warning.
    """
    import numpy as np

    from ...core.errors import NotStabilisableError
    from ...core.indices import index_recursion
    from ...core.steady import steady_state

    rec = index_recursion(scenario, steps)
    try:
        ss = steady_state(scenario)
    except NotStabilisableError as err:
        warn(f'{scenario.source}: no steady-state levels drawn: {one_line(err)}')
        ss = None
    if sensor is None:
        ids = list(range(1, scenario.N + 1))
    else:
        ids = [sensor] if isinstance(sensor, int) else list(sensor)
    if len(ids) > MAX_PANELS:
        # One panel per sensor; beyond a dozen the figure is unreadable (and huge).
        warn(f'{scenario.source}: plotting {MAX_PANELS} of the {len(ids)} sensors asked for '
             f'({ids[0]}..{ids[MAX_PANELS - 1]}); choose them with --sensors, e.g. '
             "--sensors 1,3-5")
        ids = ids[:MAX_PANELS]
    entries = []
    for sid in ids:
        i = sid - 1
        entry = {'id': sid}
        for name in ('sigma', 'sigma_f', 'sigma_t'):
            entry[name] = np.trace(getattr(rec, name)[:, i], axis1=1, axis2=2)
        entry['steady'] = None if ss is None else {
            name: trace(getattr(ss, name)[i]) for name in ('sigma', 'sigma_f', 'sigma_t')}
        entries.append(entry)
    return {'scenario': scenario.name, 'source': scenario.source, 'N': scenario.N,
            'n': scenario.n, 'L': scenario.L, 'steps': steps, 'plot': path,
            'sensors': [{'id': e['id'], 'trace': {name: e[name] for name in
                                                  ('sigma', 'sigma_f', 'sigma_t')},
                         'steady_trace': e['steady']} for e in entries]}


def plot_k(res, path):
    """Write the `plot-k` figure of `res` to path."""
    from .. import plots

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
