"""
cmdf-analyze indices: the three index recursions from P0, per step and sensor.

Sigma, Sigma^f and Sigma^t (posteriors and priors), R^ts, the Phi terms (constant over k:
the table shows them once, the JSON repeats them per step), the Loewner relations and, for
every pair, the trace and the extreme eigenvalues of the difference. --sensor, --every and
--last choose what is reported (the recursion always runs every step and sensor).

The recursions settle within tens of steps into a floating-point fixed point (or a short
cycle in the last bits), so most entries repeat an earlier entry of their sensor bit for
bit: `_Entries` finds them (`_first_rows`) and computes relations, differences and JSON text
of the distinct ones only. With --json the document is written straight from the arrays
(`IndicesJson`: each distinct matrix's text made once, the output streamed step by step);
`run_indices` builds the same document as plain Python data.
"""

import json

from .common import add_L, add_steps, check_sensors, difference_columns, difference_dict
from .common import incomparable_notes, load, paused_gc, phi_relation, phi_ts_check, plural
from .common import psd_text, require_actual, sensor_list, size, trace_prefix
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


def _first_rows(blocks, tag=None):
    """
    Return, per member, the flat index of the first member with bit for bit its values.

    `blocks` are float arrays of one leading shape, a member's values on their last axis (any
    strides); members count as equal only when `tag` (ints of the leading shape) is equal
    too. Members are grouped by a hash of their bits and then compared with their group's
    first, bit for bit; a collision (never seen) falls back to exact grouping.
    """
    import numpy as np

    shape = blocks[0].shape[:-1]
    count = int(np.prod(shape))
    if not count:
        return np.arange(0)
    rng = np.random.default_rng(0)
    key = np.zeros(shape, dtype=np.int64) if tag is None else tag.astype(np.int64)
    bits = [X.view(np.int64) for X in blocks]
    for B in bits:
        # Integer products wrap around: a hash, checked below.
        key = key * 1000003 + B @ (rng.integers(1, 2 ** 62, B.shape[-1]) * 2 + 1)
    _, first, inverse = np.unique(key.ravel(), return_index=True, return_inverse=True)
    src = first[np.ravel(inverse)]
    at = np.unravel_index(src, shape)
    if all(np.array_equal(B[at].reshape(B.shape), B) for B in bits) and (
            tag is None or np.array_equal(tag[at].reshape(shape), tag)):
        return src
    columns = [B.reshape(count, -1) for B in bits]
    if tag is not None:
        columns.append(tag.reshape(count, 1).astype(np.int64))
    tagged = np.concatenate(columns, axis=1)
    exact = tagged.view(np.dtype((np.void, tagged.shape[1] * 8))).ravel()
    _, first, inverse = np.unique(exact, return_index=True, return_inverse=True)
    return first[np.ravel(inverse)]


def _index(values):
    """Return an index selecting the 0-based sorted `values`: a slice when it can be one."""
    import numpy as np

    if not values:
        return slice(0, 0)
    step = values[1] - values[0] if len(values) > 1 else 1
    if step > 0 and values == list(range(values[0], values[0] + step * len(values), step)):
        return slice(values[0], values[-1] + 1, step)
    return np.array(values, dtype=int)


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
        width = len(self.ids)
        rows, cols = _index([k - 1 for k in self.ks]), _index([i - 1 for i in self.ids])
        # (steps reported, sensors reported, n, n), views of the recursion's arrays if they can.
        self.mats = {name: getattr(rec, name)[rows][:, cols] for name in _MATRICES}
        sensor = np.broadcast_to(np.arange(width), (len(self.ks), width))
        src = _first_rows([X.reshape(X.shape[:2] + (n * n,)) for X in self.mats.values()],
                          sensor)
        is_first = src == np.arange(len(src))
        first = np.flatnonzero(is_first)
        self.where = (np.cumsum(is_first) - 1)[src]
        self.first_sensor = first % max(width, 1)
        at = np.divmod(first, max(width, 1))
        # The distinct entries' matrices, (D, n, n) each.
        self.distinct = {name: X[at] for name, X in self.mats.items()}
        self.texts, self.columns = difference_columns(
            *(self.distinct[name] for name in ('sigma', 'sigma_f', 'sigma_t')))
        self.traces = {name: np.trace(X, axis1=-2, axis2=-1).tolist()
                       for name, X in self.distinct.items()}
        self.phis = {i: {name: getattr(t, name)[i - 1].tolist() for name in _PHI}
                     for i in self.ids}
        self.checks = {i: phi_ts_check(t.phi_ts[i - 1]) for i in self.ids}

    def head(self):
        """Return the document without its steps."""
        s = self.scenario
        return {'scenario': s.name, 'source': s.source, 'N': s.N, 'n': s.n, 'L': s.L,
                'P0': s.P0.tolist(), 'steps_run': self.steps, 'sensors': self.ids,
                'every': self.every, 'last': self.last}

    def entry(self, m, j, lists):
        """
        Return entry m (step-major) as a dict.

        j is its distinct entry (`where[m]`); `lists` maps the names of the matrices to their
        nested lists, shaped as `mats` (step, sensor, n, n).
        """
        width = len(self.ids)
        i = self.ids[m % width]
        out = {'id': i}
        out.update((name, lists[name][m // width][m % width]) for name in _MATRICES)
        out['trace'] = {name: self.traces[name][j] for name in _MATRICES}
        out['relation'] = self.texts[j]
        out['differences'] = difference_dict(self.columns, j)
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
        where = e.where.tolist()
        width = len(e.ids)
        out_steps = [{'k': k, 'sensors': [e.entry(m, where[m], lists)
                                          for m in range(a * width, (a + 1) * width)]}
                     for a, k in enumerate(e.ks)]
    res = e.head()
    res['steps'] = out_steps
    return res


def _matrix_texts(stack):
    """
    Return the JSON text of every matrix of a finite stack (M, n, n), as json.dumps writes it.

    Each distinct matrix is written once, and an exactly symmetric one from its upper
    triangle: the shortest repr of each number, as the json module writes floats.
    """
    import numpy as np

    count, n = len(stack), stack.shape[-1]
    src = _first_rows([stack.reshape(count, n * n)])
    is_first = src == np.arange(count)
    unique = stack[is_first]
    symmetric = np.all(unique.view(np.int64) == np.swapaxes(unique, 1, 2).view(np.int64),
                       axis=(1, 2))
    rows, cols = np.triu_indices(n)
    upper = np.empty((n, n), dtype=int)
    upper[rows, cols] = upper[cols, rows] = np.arange(len(rows))
    texts = [None] * len(unique)
    for mask, layout, values in ((symmetric, upper, unique[:, rows, cols]),
                                 (~symmetric, np.arange(n * n).reshape(n, n),
                                  unique.reshape(-1, n * n))):
        template = '[' + ','.join('[' + ','.join(f'{{{p}}}' for p in row) + ']'
                                  for row in layout) + ']'
        numbers = map(float.__repr__, values[mask].ravel().tolist())
        for p, group in zip(np.flatnonzero(mask).tolist(), zip(*[numbers] * values.shape[1])):
            texts[p] = template.format(*group)
    return [texts[p] for p in (np.cumsum(is_first) - 1)[src].tolist()]


class IndicesJson:
    """
    The `indices --json` document, written straight from the arrays by `json_chunks`.

    The same document as json.dumps(run_indices(...)) gives (compact separators): the text
    of each distinct entry is made once, each distinct matrix once, the Phi terms once per
    sensor, and the document goes out step by step, never whole in memory.
    """

    def __init__(self, scenario, steps, sensors=None, every=1, last=None):
        """Run the recursion and prepare the entries (see `run_indices`)."""
        self.entries = _Entries(scenario, steps, sensors, every, last)

    def to_json(self):
        """Return the JSON text (see `json_chunks`)."""
        return b''.join(self.json_chunks()).decode('ascii')

    def json_chunks(self):
        """
        Return the JSON text as an iterable of ASCII byte strings, the entries made now.

        Non-finite numbers fall back to json.dumps(plain(...)) (null), as one chunk.
        """
        e = self.entries
        try:
            with paused_gc():
                return self._chunks(self._entry_texts())
        except ValueError:
            return [json.dumps(plain(run_indices(e.scenario, e.steps, e.ids, e.every, e.last)),
                               allow_nan=False).encode('ascii')]

    def _entry_texts(self):
        """Return the JSON bytes of each distinct entry; ValueError when a number is not finite."""
        import numpy as np

        e = self.entries
        encode = json.JSONEncoder(allow_nan=False, separators=(',', ':')).encode
        numbers = [np.asarray(X, dtype=float) for X in e.distinct.values()]
        numbers += [np.asarray(v, dtype=float) for v in e.traces.values()]
        numbers += [np.asarray(c[q], dtype=float) for c in e.columns for q in (1, 2, 3)]
        if not all(np.isfinite(X).all() for X in numbers):
            raise ValueError('not finite')
        count = len(e.first_sensor)
        mats = _matrix_texts(np.concatenate(list(e.distinct.values())))
        values = [[str(e.ids[b]) for b in e.first_sensor.tolist()]]
        values += [mats[p * count:(p + 1) * count] for p in range(len(_MATRICES))]
        values += [list(map(float.__repr__, e.traces[name])) for name in _MATRICES]
        relations = {text: encode(text) for text in set(e.texts)}
        values.append([relations[text] for text in e.texts])
        keys = [encode(name) for name in _MATRICES]
        template = ['{"id":%s,', ''.join(f'{key}:%s,' for key in keys), '"trace":{',
                    ','.join(f'{key}:%s' for key in keys), '},"relation":%s,"differences":{']
        for p, (key, tr, lo, hi, ok) in enumerate(e.columns):
            template.append(f'{"," if p else ""}{encode(key)}:{{"trace":%s,"eig_min":%s,'
                            '"eig_max":%s,"comparable":%s}')
            values += [list(map(float.__repr__, tr)), list(map(float.__repr__, lo)),
                       list(map(float.__repr__, hi)), ['true' if x else 'false' for x in ok]]
        # The rest is per sensor: the Phi^ts check and the Phi terms.
        tails = {i: '},' + encode({'phi_ts_psd': e.checks[i]['psd'],
                                   'phi_ts_eig_min': e.checks[i]['eig_min'], **e.phis[i]})[1:]
                 for i in e.ids}
        values.append([tails[e.ids[b]] for b in e.first_sensor.tolist()])
        template = ''.join(template) + '%s'
        return [(template % row).encode('ascii') for row in zip(*values)]

    def _chunks(self, texts):
        e = self.entries
        encode = json.JSONEncoder(allow_nan=False, separators=(',', ':')).encode
        head = (encode(e.head())[:-1] + ',"steps":[').encode('ascii')
        width = len(e.ids)
        rows = e.where.reshape(len(e.ks), width).tolist() if width else [[] for _ in e.ks]

        def pieces():
            yield head
            for a, k in enumerate(e.ks):
                yield (b'{"k":%d,"sensors":[' if a == 0 else b',{"k":%d,"sensors":[') % k
                yield b','.join(map(texts.__getitem__, rows[a]))
                yield b']}'
            yield b']}'

        return pieces()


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
