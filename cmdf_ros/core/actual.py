"""
The actual covariances Q and R_i are optional: a real deployment does not know them.

A scenario gives them all (``model.Q`` or ``model.constant_velocity.q_actual``, and every
``sensors[i].R``) or none of them: the indices Sigma and Sigma^t, the Phi terms other than
Phi^f and the plant need every one, and a partial set is most likely a slip (an R written
where R_nominal was meant). Without them only the nominal quantities exist (Sigma^f, Phi^f,
the filter itself); whatever needs the actual ones raises `ActualCovariancesUnknown`.
"""

from collections.abc import Mapping


class ActualCovariancesUnknown(ValueError):
    """
    Something needs the actual covariances and the scenario does not give them.

    The message is ``'<what>: needs the actual covariances; <missing> are not given'``, e.g.
    ``'simulate: needs the actual covariances; model.Q and sensors[1..4].R are not given'``;
    ``what`` and ``missing`` (the field paths) are kept as attributes.
    """

    def __init__(self, what, missing):
        """Name what needs them and the missing field paths."""
        self.what = what
        self.missing = tuple(missing)
        if not self.missing:
            super().__init__(f'{what}: needs the actual covariances, which are not given')
            return
        verb = 'is' if len(self.missing) == 1 else 'are'
        super().__init__(f'{what}: needs the actual covariances; '
                         f'{describe_missing(self.missing)} {verb} not given')

    def __reduce__(self):
        """Pickle with both arguments."""
        return (type(self), (self.what, self.missing))


def missing_actual(scenario):
    """Return the field paths of the actual covariances the scenario lacks (empty: none)."""
    missing = ['model.Q'] if scenario.Q is None else []
    missing += [f'sensors[{s.id}].R' for s in scenario.sensors if s.R is None]
    return tuple(missing)


def require_actual(scenario, what):
    """Raise `ActualCovariancesUnknown` naming `what` unless every actual covariance is given."""
    missing = missing_actual(scenario)
    if missing:
        raise ActualCovariancesUnknown(what, missing)


def describe_missing(paths):
    """
    Join field paths for a message: 'model.Q and sensors[1..4].R'.

    Consecutive sensors' R are written as one range ``sensors[a..b].R``.
    """
    parts, run = [], []

    def flush():
        if run:
            parts.append(f'sensors[{run[0]}].R' if len(run) == 1 else
                         f'sensors[{run[0]}..{run[-1]}].R')
            run.clear()

    for path in paths:
        sid = _sensor_of(path)
        if sid is not None and (not run or sid == run[-1] + 1):
            run.append(sid)
            continue
        flush()
        if sid is not None:
            run.append(sid)
        else:
            parts.append(path)
    flush()
    if len(parts) <= 1:
        return ''.join(parts)
    return ', '.join(parts[:-1]) + ' and ' + parts[-1]


def _sensor_of(path):
    if path.startswith('sensors[') and path.endswith('].R'):
        text = path[len('sensors['):-len('].R')]
        if text.isdigit():
            return int(text)
    return None


def actual_source(data):
    """
    Return the first field of a raw scenario that gives an actual covariance, or None.

    Looked up before validation, so that a missing one can be reported at its own field;
    anything malformed here is left to the validation to report.
    """
    model = data.get('model') if isinstance(data, Mapping) else None
    if isinstance(model, Mapping):
        if 'Q' in model:
            return 'model.Q'
        cv = model.get('constant_velocity')
        if isinstance(cv, Mapping) and 'q_actual' in cv:
            return 'model.constant_velocity.q_actual'
    sensors = data.get('sensors') if isinstance(data, Mapping) else None
    if isinstance(sensors, (list, tuple)):
        for k, entry in enumerate(sensors, start=1):
            if isinstance(entry, Mapping) and 'R' in entry:
                return f'sensors[{k}].R'
    return None


def all_or_none(source):
    """Return the hint of a missing actual covariance when `source` gives another one."""
    return (f'{source} gives an actual covariance, so every one is needed: give model.Q and '
            'every sensors[i].R, or leave them all out')
