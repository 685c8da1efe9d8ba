"""
The JSON Lines record of a network run: its one writer and its one reader.

One line per step, in step order, flushed as each step completes (docs/NETWORK.md has every
key). The monitor writes it through `RecordWriter` with orjson; cmdf-launch follows it while
the run goes (`RecordTail`) and reads it at the end (`read_record`), as do the tests and
benchmarks, with Python's json: another implementation reads what the writer wrote.
"""

import json
import math

import orjson

_DUMPS_OPTIONS = orjson.OPT_SERIALIZE_NUMPY
"""numpy arrays as (nested) lists and numpy scalars as numbers; NaN and infinities null."""


def _default(value):
    # orjson hands over numpy arrays that are not C-contiguous (e.g. a transposed view).
    # It refuses by itself, without asking this, what Python's json would have coerced: a
    # namedtuple, a dict key that is not a string, a non-native byte order; no row has any
    # (a new field that might: through `plain`).
    if hasattr(value, 'tolist'):        # not importing numpy: cmdf-analyze imports this
        return value.tolist()
    raise TypeError(f'record: {type(value).__name__} is not JSON serializable')


def plain(value):
    """
    Return a JSON-safe copy of `value`.

    numpy arrays and scalars become lists and numbers, tuples lists, dict keys strings, and
    NaN and infinities None (JSON has no such numbers; Python's json would write NaN).
    """
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if hasattr(value, 'tolist'):
        return plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(row):
    """Return a row (plain data and numpy arrays) as the bytes of one JSON line, no newline."""
    return orjson.dumps(row, default=_default, option=_DUMPS_OPTIONS)


class RecordWriter:
    """
    Write the record, one flushed line per step.

    orjson, not json: a step's row of case5 (5 KB) takes 5 us instead of 80-130 us, a tenth of
    the monitor's step. Its floats are the shortest that read back to the same double, as
    json's are, so json.loads gives the same numbers bit for bit (tested).
    """

    def __init__(self, path):
        """Open `path` for writing (OSError when it cannot be written)."""
        self.path = path
        self._file = open(path, 'wb')

    def write(self, row):
        """Append one step's row (a dict of plain data and numpy arrays) and flush it."""
        self._file.write(dumps(row) + b'\n')
        self._file.flush()

    def close(self):
        """Close the file (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None


def estimate_row(est):
    """
    Return a decoded estimate (codec.Estimate) as its record entry.

    Its arrays stay numpy arrays (the decoded estimate's own, which nothing changes):
    RecordWriter writes them as lists, without N lists of Python floats a step (at N = 100
    the coefficients and missed counts alone are 20 000 values).
    """
    return {'x': est.x, 'sigma_f': est.sigma_f, 'stamp': est.stamp,
            'counters': est.counters, 'coefficients': est.coefficients,
            'rejoin': list(est.rejoin), 'health': est.health, 'missed': est.missed,
            'y': est.y, 'y_stamp': est.y_stamp, 'innovation': est.innovation,
            'innovation_cov': est.innovation_cov}


def step_row(k, stamp, truth, estimates, indices, stats, health=None, late=None):
    """
    Return the record line of step k (its matrices as numpy arrays, see estimate_row).

    `truth` a codec.Truth or None; `estimates` {id: codec.Estimate} of the sensors that
    reported; `indices` {'sigma', 'sigma_f', 'sigma_t': (N, n, n) or None when unknown},
    arrays that are not changed afterwards (the monitor's state is replaced, never written);
    `stats` {name: (N,)};
    `health` {id: text} of the sensors with a numerical problem; `late` {id: {step:
    codec.Estimate}} of the estimates that came after their steps were handed out.
    """
    ids = range(1, len(next(iter(stats.values()))) + 1)
    # One list per statistic, not one conversion per sensor and statistic.
    columns = {name: [float(v) if math.isfinite(v) else None for v in values.tolist()]
               for name, values in stats.items()}
    row = {'k': k, 'stamp': stamp,
           'truth': None if truth is None else truth.x,
           'measurements': {} if truth is None else
           {str(i): y for i, y in zip(ids, truth.ys)},
           'estimates': {str(i): estimate_row(est) for i, est in sorted(estimates.items())},
           'indices': {str(i): {key: None if mats is None else mats[i - 1]
                                for key, mats in indices.items()} for i in ids},
           'stats': {str(i): {name: column[i - 1] for name, column in columns.items()}
                     for i in ids}}
    if health:
        row['health'] = {str(i): text for i, text in sorted(health.items())}
    for i, got in sorted((late or {}).items()):
        row.setdefault('late_estimates', {})[str(i)] = [
            {'k': t, 'x': e.x, 'sigma_f': e.sigma_f,
             'coefficients': e.coefficients, 'rejoin': list(e.rejoin)}
            for t, e in sorted(got.items())]
    return row


def verdict_row(verdicts):
    """Return {id: verdict} of the consistency windows that ended at a step (core.consistency)."""
    return {str(i): plain({'finding': v.finding, 'window': v.window, 'nis': v.nis,
                           'nis_expected': v.nis_expected, 'nis_bounds': v.nis_bounds,
                           'p_nis': v.p_nis, 'autocorr': v.autocorr,
                           'autocorr_expected': v.autocorr_expected,
                           'p_autocorr': v.p_autocorr, 'text': v.text})
            for i, v in sorted(verdicts.items())}


def identified_row(found, ids):
    """Return an online identification (protocol.datacheck.Identified) as its record entry."""
    r = found.result
    if r is None:
        return {'k': found.k, 'refused': found.refused}
    keys = [str(i) for i in ids]
    return plain({
        'k': found.k, 'steps_used': r.steps_used, 'lags': r.lags, 'burn_in': r.burn_in,
        'Q_structure': r.Q_structure, 'R_structure': r.R_structure, 'Q': r.Q,
        'R': dict(zip(keys, r.R)), 'Q_ci95': {'lower': r.Q_ci95[0], 'upper': r.Q_ci95[1]},
        'R_ci95': {i: {'lower': c[0], 'upper': c[1]} for i, c in zip(keys, r.R_ci95)},
        'sigma_t': dict(zip(keys, r.sigma_t)), 'sigma_f': dict(zip(keys, r.sigma_f)),
        'sigma_t_trace_ci95': dict(zip(keys, r.sigma_t_trace_ci95)),
        'interval_method': f'batch means over {r.blocks} blocks'})


def read_record(path):
    """Return every line of a record file as a dict, in order."""
    with open(path, encoding='utf-8') as f:
        return [json.loads(line) for line in f if line.strip()]


_SLIM_ESTIMATE = ('stamp', 'counters', 'missed', 'rejoin')


def read_record_slim(path):
    """
    Return the record's lines without their matrices, except the first and the last (whole).

    What a summary of a long run needs (cmdf-launch's table: stamps, counters, statuses,
    consistency verdicts) in a few hundred bytes a line instead of kilobytes: 20 000 steps
    of cv2d are about 200 MB of JSON, 800 MB as dicts.
    """
    out = []
    last = None
    with open(path, encoding='utf-8') as f:
        for line in f:
            if not line.strip():
                continue
            if last is not None:
                out.append(_slim(last) if out else last)
            last = json.loads(line)
    if last is not None:
        out.append(last)
    return out


def _slim(row):
    keep = {key: row[key] for key in ('k', 'stamp', 'stats', 'status', 'health', 'consistency')
            if key in row}
    keep['estimates'] = {i: {key: e.get(key) for key in _SLIM_ESTIMATE}
                         for i, e in row.get('estimates', {}).items()}
    keep['late_estimates'] = {i: [{'k': e.get('k')} for e in got]
                              for i, got in row.get('late_estimates', {}).items()}
    return keep


class RecordTail:
    """Follow a record file while it is written: count lines, keep the last one."""

    def __init__(self, path):
        """Follow `path` (it may not exist yet)."""
        self.path = path
        self.count = 0
        self.last = None
        self._pos = 0
        self._partial = b''

    def poll(self):
        """Read what was appended; return the number of complete lines so far."""
        try:
            with open(self.path, 'rb') as f:
                f.seek(self._pos)
                chunk = f.read()
        except OSError:
            return self.count
        self._pos += len(chunk)
        lines = (self._partial + chunk).split(b'\n')
        self._partial = lines.pop()
        for line in lines:
            if line.strip():
                self.count += 1
                self.last = line
        return self.count
