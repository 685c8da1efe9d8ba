"""
cmdf-analyze indices: the three index recursions from P0, per step and sensor.

Sigma, Sigma^f and Sigma^t (posteriors and priors), R^ts, the Phi terms (constant over k:
the table shows them once, the JSON repeats them per step), the Loewner relations and, for
every pair, the trace and the extreme eigenvalues of the difference. --sensor, --every and
--last choose what is reported (the recursion always runs every step and sensor).

The recursions settle within tens of steps into a floating-point fixed point (or a short
cycle in the last bits), so most entries repeat an earlier entry of their sensor bit for
bit: `_Entries` finds them (`_sources`) and computes relations, differences and JSON text
of the distinct ones only. With --json the document is written straight from the arrays
(`IndicesJson`); `run_indices` builds the same document as plain Python data.
"""

import json

from .common import add_L, add_steps, check_sensors, differences, incomparable_notes, load
from .common import paused_gc, phi_relation, phi_ts_check, plural, psd_text, require_actual
from .common import sensor_list, size, trace_prefix
from .. import tables
from ..cli import int_at_least
from ...protocol.record import plain

NAME = 'indices'
HELP = 'the three index recursions, Phi terms and relations per step'

_MATRICES = ('sigma', 'sigma_f', 'sigma_t', 'sigma_prior', 'sigma_f_prior', 'sigma_t_prior',
             'r_ts')
_PHI = ('phi', 'phi_f', 'phi_t', 'phi_ts')


def add_arguments(parser):
    """Add the options of `indices`."""
    add_steps(parser, 'to run')
    add_L(parser)
    parser.add_argument('--sensor', type=sensor_list, default=None, metavar='I[,J-K]',
                        help="report only these sensors, e.g. '2' or '1,3-5' (default: all)")
    parser.add_argument('--every', type=int_at_least(1), default=1, metavar='E',
                        help='report only the steps k = E, 2E, ... (default: 1, every step)')
    parser.add_argument('--last', type=int_at_least(1), default=None, metavar='M',
                        help='report only the last M of those steps (default: all of them)')


def main(args):
    """Run `indices`; return (JSON-ready result, text renderer)."""
    scenario = load(args)
    require_actual(args, scenario, NAME)
    ids = check_sensors(scenario, args.sensor, '--sensor')
    steps = args.steps if args.steps is not None else scenario.steps
    options = {'sensors': ids, 'every': args.every, 'last': args.last}
    if args.json or args.json_top:
        return IndicesJson(scenario, steps, **options), None
    res = run_indices(scenario, steps, **options)
    return res, lambda: render_indices(res)


def reported_steps(steps, every=1, last=None):
    """Return the 1-based steps reported: k = every, 2 every, ..., the last `last` of them."""
    ks = list(range(every, steps + 1, every))
    return ks[-last:] if last else ks


def _sources(rows, width):
    """
    Return per row the index of the first row of its sensor with bit for bit its values.

    `rows` is (M, D), step-major, `width` sensors per step. Rows are grouped by a hash of
    their bits and the sensor, and every row is then compared with its group's first, bit for
    bit; a collision (never seen) falls back to exact grouping.
    """
    import numpy as np

    count = len(rows)
    sensor = np.arange(count) % max(width, 1)
    if not count:
        return sensor
    bits = np.ascontiguousarray(rows).view(np.int64)
    weights = np.random.default_rng(0).integers(1, 2 ** 62, bits.shape[1]) * 2 + 1
    key = (bits * weights).sum(axis=1) * 1000003 + sensor
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    src = first[np.ravel(inverse)]
    if np.all(bits[src] == bits) and np.all(sensor[src] == sensor):
        return src
    tagged = np.concatenate([bits, sensor[:, None]], axis=1)
    exact = tagged.view(np.dtype((np.void, tagged.shape[1] * 8))).ravel()
    _, first, inverse = np.unique(exact, return_index=True, return_inverse=True)
    return first[np.ravel(inverse)]


class _Entries:
    """The reported entries of one recursion, with what is computed once per distinct one."""

    def __init__(self, scenario, steps, sensors, every, last):
        import numpy as np

        from ...core.indices import index_recursion

        rec = index_recursion(scenario, steps)
        t = rec.terms
        n = scenario.n
        self.scenario, self.steps = scenario, steps
        self.ids = list(range(1, scenario.N + 1)) if sensors is None else list(sensors)
        self.ks = reported_steps(steps, every, last)
        self.every, self.last = every, last
        count = len(self.ks) * len(self.ids)
        grid = np.ix_(np.array(self.ks, dtype=int) - 1, np.array(self.ids, dtype=int) - 1)
        self.mats = {name: getattr(rec, name)[grid].reshape(count, n, n) for name in _MATRICES}
        self.src = _sources(np.concatenate([X.reshape(count, n * n)
                                            for X in self.mats.values()], axis=1), len(self.ids))
        is_first = self.src == np.arange(count)
        first = np.flatnonzero(is_first)
        self.where = (np.cumsum(is_first) - 1)[self.src].tolist()
        self.src = self.src.tolist()
        self.texts, self.diffs = differences(*(self.mats[name][first]
                                               for name in ('sigma', 'sigma_f', 'sigma_t')))
        self.traces = {name: np.trace(self.mats[name][first], axis1=-2, axis2=-1).tolist()
                       for name in _MATRICES}
        self.phis = {i: {name: getattr(t, name)[i - 1].tolist() for name in _PHI}
                     for i in self.ids}
        self.checks = {i: phi_ts_check(t.phi_ts[i - 1]) for i in self.ids}

    def head(self):
        """Return the document without its steps."""
        s = self.scenario
        return {'scenario': s.name, 'source': s.source, 'N': s.N, 'n': s.n, 'L': s.L,
                'P0': s.P0.tolist(), 'steps_run': self.steps, 'sensors': self.ids,
                'every': self.every, 'last': self.last}

    def entry(self, m, matrices):
        """Return entry m (step-major) as a dict, with its matrices from `matrices(name, m)`."""
        i = self.ids[m % len(self.ids)]
        j = self.where[m]
        out = {'id': i}
        out.update((name, matrices(name, m)) for name in _MATRICES)
        out['trace'] = {name: self.traces[name][j] for name in _MATRICES}
        out['relation'] = self.texts[j]
        out['differences'] = {key: dict(d) for key, d in self.diffs[j].items()}
        out['phi_ts_psd'] = self.checks[i]['psd']
        out['phi_ts_eig_min'] = self.checks[i]['eig_min']
        out.update(self.phis[i])
        return out


def run_indices(scenario, steps, sensors=None, every=1, last=None):
    """
    Return the JSON-ready result of `indices` as plain Python data.

    `sensors` (1-based ids, default all), `every` and `last` choose the reported steps and
    sensors (see `reported_steps`); the recursion runs every step from P0.
    """
    e = _Entries(scenario, steps, sensors, every, last)
    with paused_gc():
        lists = {name: X.tolist() for name, X in e.mats.items()}
        width = len(e.ids)
        out_steps = [{'k': k, 'sensors': [e.entry(a * width + b, lambda name, m: lists[name][m])
                                          for b in range(width)]}
                     for a, k in enumerate(e.ks)]
    res = e.head()
    res['steps'] = out_steps
    return res


class IndicesJson:
    """
    The `indices --json` document, written straight from the arrays by `to_json`.

    The same document as json.dumps(run_indices(...)) gives (compact separators): each
    distinct entry is encoded once, the Phi terms once per sensor.
    """

    def __init__(self, scenario, steps, sensors=None, every=1, last=None):
        """Run the recursion and prepare the entries (see `run_indices`)."""
        self.entries = _Entries(scenario, steps, sensors, every, last)

    def to_json(self):
        """Return the JSON text; non-finite numbers fall back to json.dumps(plain(...)) (null)."""
        e = self.entries
        encode = json.JSONEncoder(allow_nan=False, separators=(',', ':')).encode
        try:
            with paused_gc():
                return self._encode(encode)
        except ValueError:
            return json.dumps(plain(run_indices(e.scenario, e.steps, e.ids, e.every, e.last)),
                              allow_nan=False)

    def _encode(self, encode):
        e = self.entries
        width = len(e.ids)
        phi = {i: ',' + encode(e.phis[i])[1:] for i in e.ids}
        known = {}

        def text(m):
            src = e.src[m]
            if src not in known:
                d = e.entry(src, lambda name, r: e.mats[name][r].tolist())
                known[src] = encode({k: v for k, v in d.items() if k not in _PHI})[:-1] \
                    + phi[d['id']]
            return known[src]

        # One join over all the pieces: the document is copied once.
        pieces = [encode(e.head())[:-1], ',"steps":[']
        for a, k in enumerate(e.ks):
            pieces.append(f'{{"k":{k},"sensors":[' if a == 0 else f',{{"k":{k},"sensors":[')
            for b in range(width):
                if b:
                    pieces.append(',')
                pieces.append(text(a * width + b))
            pieces.append(']}')
        pieces.append(']}')
        return ''.join(pieces)


def render_indices(res):
    """Return the text report of `indices`."""
    n = res['n']
    tr = trace_prefix(n)
    chosen = ''
    if res.get('every', 1) != 1 or res.get('last'):
        chosen = f", reported: {plural(len(res['steps']), 'step')}"
    lines = [f"{res['scenario']}: the three indices from Sigma_0|0 = P0 at L={res['L']}, "
             f"{plural(res.get('steps_run', len(res['steps'])), 'step')}{chosen} "
             '(posteriors k|k)', '']
    first = res['steps'][0]['sensors'] if res['steps'] else []
    rows = [[e['id']] + [size(e[name], n) for name in ('phi', 'phi_f', 'phi_t', 'phi_ts')]
            + [psd_text({'psd': e['phi_ts_psd'], 'eig_min': e['phi_ts_eig_min']}),
               phi_relation(e['phi'], e['phi_f'], e['phi_t'])] for e in first]
    lines.append('Phi terms (constant over k):')
    lines.append(tables.table(['sensor'] + [tr + x for x in ('Phi', 'Phi^f', 'Phi^t', 'Phi^ts')]
                              + ['Phi^ts >= 0', 'relation'], rows))
    lines.append('')
    rows, notes = [], []
    for step in res['steps']:
        for e in step['sensors']:
            d = e['differences']
            rows.append([step['k'], e['id'], size(e['sigma'], n), size(e['sigma_f'], n),
                         size(e['sigma_t'], n), size(e['r_ts'], n),
                         d['sigma_t_minus_sigma']['trace'], d['sigma_t_minus_sigma_f']['trace'],
                         e['relation']])
            note = incomparable_notes(d)
            if note:
                notes.append(f"  k={step['k']}, sensor {e['id']}: {note}")
    lines.append(tables.table(['k', 'sensor'] + [tr + x for x in
                                                 ('Sigma', 'Sigma^f', 'Sigma^t', 'R^ts')]
                              + ['Tr(St - S)', 'Tr(St - Sf)', 'relation'], rows))
    if notes:
        lines.append('')
        lines.append('incomparable pairs (extreme eigenvalues and trace of the difference):')
        lines.extend(notes)
    return '\n'.join(lines)
