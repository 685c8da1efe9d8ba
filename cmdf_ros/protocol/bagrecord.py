"""
A bag read as a record: the rows `record.read_record` gives for a JSONL record, from a bag.

`read_rows(path)` reads either: a bag (a directory, or a .mcap file) is decoded with the
codec of the scenario embedded in its metadata, one row per step that has the monitor's
indices or any sensor's estimate, with the keys of the JSONL record: ``k``, ``stamp`` (the
receive time in seconds of the step's last indices, or estimate, as the recorder saw it),
``truth``, ``measurements`` (the plant's measurement topics, else the truth's copy),
``estimates`` (the first estimate of each sensor and step, exactly as `record.estimate_row`
writes it), ``indices``, ``stats`` and, on the first row, ``run``. The record's ``health``,
``late_estimates`` and the monitor's verdicts have no message of their own and are absent.
`scenario_of(bag)` is the embedded scenario, `BagError` every problem, with the path.
"""

import os
import tempfile

from .bag import BagError
from .bag import is_bag
from .bag import open_bag
from .record import estimate_row
from .record import plain
from .record import read_record
from .. import codec


def scenario_of(bag):
    """Return the scenario embedded in an opened bag's metadata (BagError if none or bad)."""
    from ..core.errors import ScenarioError
    from ..core.scenario import load_scenario

    text = bag.meta.get('scenario')
    if not text:
        raise BagError(bag.path, 'no scenario in its metadata (not a bag of cmdf_ros)')
    # The scenario loader reads files (it owns the YAML dialect): give it one.
    fd, path = tempfile.mkstemp(suffix='.yaml', prefix='cmdf_bag_scenario_')
    try:
        with os.fdopen(fd, 'w', encoding='utf-8') as f:
            f.write(text)
        scenario = load_scenario(path)
    except ScenarioError as err:
        raise BagError(bag.path, f'its scenario is not valid: {err}') from None
    finally:
        os.unlink(path)
    L = bag.meta.get('L')
    return scenario.with_L(int(L)) if L not in (None, '') else scenario


class Tolerant:
    """
    Decode with a codec built by `make(tagged)`, untagged or tagged (codec.auth), as it comes.

    A bag of an authenticated run holds its measurement and estimate messages with their
    tags; reading it needs no key (the tag is not checked here), only the tagged layout.
    """

    def __init__(self, make):
        """Build the untagged codec now, the tagged one when a message needs it."""
        self._make = make
        self._codecs = [make(False)]

    def decode(self, data, *args):
        """Return the decoded message; CodecError (the untagged one's) if neither fits."""
        try:
            return self._codecs[-1].decode(data, *args)
        except codec.CodecError as err:
            if len(self._codecs) > 1:
                raise
            first = err
        try:
            self._codecs.append(self._make(True))
            return self._codecs[-1].decode(data, *args)
        except (codec.CodecError, TypeError):
            del self._codecs[1:]
            raise first from None


def _topic(ns, leaf):
    return ns.rstrip('/') + '/' + leaf


def bag_rows(bag, scenario=None):
    """Return the record rows of an opened bag (decoded with `scenario`, default its own)."""
    scenario = scenario_of(bag) if scenario is None else scenario
    ns = bag.meta.get('namespace', '/') or '/'
    N, n, ids = scenario.N, scenario.n, [s.id for s in scenario.sensors]
    topics = {_topic(ns, 'truth'): ('truth', None),
              _topic(ns, 'monitor/indices'): ('indices', None)}
    for i in ids:
        topics[_topic(ns, f's{i}/estimate')] = ('estimate', i)
        topics[_topic(ns, f's{i}/measurement')] = ('measurement', i)
    if not any(name in bag.topics for name, (kind, _) in topics.items() if kind == 'estimate'):
        raise BagError(bag.path, f'no estimate topic of {scenario.name} (expected '
                       f'{_topic(ns, "s1/estimate")} ... for N = {N})')
    ms = [s.m for s in scenario.sensors]
    decoders = {'truth': codec.TruthCodec(n, ms), 'indices': codec.IndicesCodec(n, N)}
    estimates = {i: Tolerant(lambda t, m=ms[i - 1]: codec.EstimateCodec(n, N, m, tagged=t))
                 for i in ids}
    measurements = {i: Tolerant(lambda t, i=i: codec.MeasurementCodec(ms[i - 1], i, tagged=t))
                    for i in ids}
    steps = {}

    def step(k):
        return steps.setdefault(k, {'k': k, 'stamp': None, 'truth': None, 'y': {}, 'est': {},
                                    'ind': {}})

    wanted = [name for name in topics if name in bag.topics]
    for name, log_time, data in bag.messages(wanted):
        kind, i = topics[name]
        try:
            if kind == 'estimate':
                est = estimates[i].decode(data, i)
                row = step(est.step)
                row['est'].setdefault(i, est)
                if not row['ind']:
                    row['stamp'] = log_time / 1e9
            elif kind == 'measurement':
                meas = measurements[i].decode(data)
                step(meas.step)['y'].setdefault(i, meas.y)
            elif kind == 'truth':
                truth = decoders['truth'].decode(data)
                step(truth.step)['truth'] = truth
            else:
                ind = decoders['indices'].decode(data)
                row = step(ind.step)
                row['ind'][ind.sender] = ind
                row['stamp'] = log_time / 1e9
        except codec.CodecError as err:
            raise BagError(bag.path, f'{name} at {log_time} ns does not decode with the '
                           f'scenario {scenario.name}: {err}') from None
    rows = [_row(steps[k], ids) for k in sorted(steps)
            if steps[k]['est'] or steps[k]['ind']]
    if rows:
        rows[0]['run'] = {'scenario': bag.meta.get('scenario_path', ''), 'name': scenario.name,
                          'N': N, 'n': n, 'L': scenario.L,
                          'steps': int(bag.meta.get('steps') or 0), 'bag': str(bag.path),
                          'seed': _int(bag.meta.get('seed')), 'version': bag.meta.get('version')}
    return rows


def _row(s, ids):
    truth = s['truth']
    ys = dict(s['y'])
    if truth is not None:
        for i in ids:
            ys.setdefault(i, truth.ys[i - 1])
    ind = s['ind']

    def matrix(i, key):
        mat = getattr(ind[i], key)
        return None if mat is None else mat.tolist()

    return {'k': s['k'], 'stamp': s['stamp'],
            'truth': None if truth is None else truth.x.tolist(),
            'measurements': {str(i): ys[i].tolist() for i in ids if i in ys},
            'estimates': {str(i): plain(estimate_row(e)) for i, e in sorted(s['est'].items())},
            'indices': {str(i): {key: matrix(i, key) for key in ('sigma', 'sigma_f', 'sigma_t')}
                        for i in ids if i in ind},
            'stats': {str(i): {key: plain(float(v)) for key, v in ind[i].stats.items()}
                      for i in ids if i in ind}}


def read_rows(path):
    """
    Return the rows of a JSONL record or of a bag at `path`, chosen by what `path` is.

    A directory or a name ending in .mcap is a bag; anything else a JSONL record (which
    raises what `record.read_record` raises). A bag's problems raise BagError.
    """
    if is_bag(path):
        with open_bag(path) as bag:
            return bag_rows(bag)
    return read_record(path)


def _int(text):
    """Return a metadata value as an int when it is one, else as it is."""
    try:
        return int(text)
    except (TypeError, ValueError):
        return text
