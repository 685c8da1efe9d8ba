"""
The end of a cmdf-launch run as data and text: one row per sensor from the record.

Each row has the traces of the three indices at the last step, the MSE and both NEES of the
run next to the value they should have (the state size n), the monitor's level and, for
WARN and ERROR, its reason. The record holds the level but not the /diagnostics message, so
`reasons` rebuilds it with the monitor's own `protocol.reporting.verdict` from what the
record does hold (who reported, the counters, the health texts, the indices); where that
does not give the recorded level, the reason says so instead of guessing.
"""

from .. import tables

MONITOR_DEFAULTS = {'sigma_f_rtol': 1e-6, 'fault_hold': 10.0, 'consistency_confirm': 3}
"""The monitor parameters the reasons depend on, with the monitor's defaults."""

UNEXPLAINED = 'the record does not say why (see /diagnostics)'


def monitor_settings(params_file=None):
    """
    Return MONITOR_DEFAULTS updated from a ROS parameters file, as the monitor reads it.

    Entries under '/**' apply first, then those of a node named 'monitor' (in any namespace).
    A file that cannot be read leaves the defaults (the monitor itself rejects a bad one).
    """
    import yaml

    out = dict(MONITOR_DEFAULTS)
    if not params_file:
        return out
    try:
        with open(params_file, encoding='utf-8') as f:
            doc = yaml.safe_load(f)
    except (OSError, yaml.YAMLError):
        return out
    if not isinstance(doc, dict):
        return out
    nodes = sorted((key for key in doc if isinstance(key, str)
                    and (key == '/**' or key.strip('/').split('/')[-1] == 'monitor')),
                   key=lambda key: key != '/**')
    for key in nodes:
        params = (doc[key] or {}).get('ros__parameters') if isinstance(doc[key], dict) else None
        for name in MONITOR_DEFAULTS:
            value = (params or {}).get(name)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                out[name] = type(MONITOR_DEFAULTS[name])(value)
    return out


def _silent_text(records, key):
    """Return the monitor's silence reason of a sensor absent from the last step, or ''."""
    if key in records[-1].get('estimates', {}):
        return ''
    # The monitor notes the first step of the absence (an estimate, even a late one, ends it).
    first = None
    for r in reversed(records):
        if key in r.get('estimates', {}):
            break
        first = r
        if key in r.get('late_estimates', {}):
            break
    # Went without it: an estimate of that step counts rounds without it in `missed`.
    i = int(key)
    went = any(len(e.get('missed') or ()) >= i and e['missed'][i - 1]
               for e in first.get('estimates', {}).values())
    if went:
        return (f"no estimate of step {first['k']}; its neighbours went on without it "
                '(round deadline)')
    return f"no estimate of step {first['k']} within the timeout"


def _faults(records, key, fault_hold):
    """Return the sensor's fault counters as the monitor shows them at the last step."""
    from ...protocol.reporting import fault_counts

    counts, moved = {}, None
    for r in records:
        est = r.get('estimates', {}).get(key)
        if est is None:
            continue
        now = fault_counts(est['counters'])
        if now != counts:
            counts, moved = now, r.get('stamp')
    last = records[-1].get('stamp')
    if fault_hold and moved is not None and last is not None and last - moved > fault_hold:
        return {}
    return counts


def _consistency(records, key, confirm):
    """
    Return the sensor's truth-free consistency warning at the last step, or ''.

    The record's 'consistency' entries are the verdicts of the windows that ended; this
    replays the monitor's debounce (protocol.datacheck): `confirm` rejecting windows in a row
    with the same finding raise the warning, `confirm` consistent ones in a row clear it.
    """
    warning, old, rejections, accepted = '', None, 0, 0
    for r in records:
        v = r.get('consistency', {}).get(key)
        if v is None:
            continue
        if v.get('finding') == 'consistent':
            rejections, accepted = 0, accepted + 1
            if accepted >= confirm:
                warning = ''
        else:
            rejections = rejections + 1 if old is not None and old == v.get('finding') else 1
            accepted = 0
            if rejections >= confirm:
                warning = (f"{v.get('text')} ({rejections} windows of {v.get('window')} "
                           'steps in a row)')
        old = v.get('finding')
    return warning


def reasons(records, settings=None):
    """
    Return {sensor id: (level, message)} of the last step of a record, as /diagnostics says.

    `settings` are the monitor parameters of MONITOR_DEFAULTS (see `monitor_settings`). Where the
    rebuilt level differs from the recorded one (a reason the record does not hold), the
    message is UNEXPLAINED.
    """
    from ...core.indices import relation
    from ...core.relations import loewner
    from ...protocol.reporting import verdict
    import numpy as np

    cfg = dict(MONITOR_DEFAULTS, **(settings or {}))
    last = records[-1]
    if isinstance(last.get('status'), dict):
        # The monitor wrote why (records of this version): no need to rebuild it.
        return {int(key): (int(last['stats'][key]['level']), text)
                for key, text in sorted(last['status'].items(), key=lambda kv: int(kv[0]))
                if last['stats'].get(key, {}).get('level') is not None}
    out = {}
    for key in sorted(last['indices'], key=int):
        level = last['stats'].get(key, {}).get('level')
        if level is None:
            continue
        mats = [None if last['indices'][key].get(name) is None
                else np.array(last['indices'][key][name])
                for name in ('sigma', 'sigma_f', 'sigma_t')]
        known = all(m is not None for m in mats)
        rel_err = None
        for r in records:
            if key in r.get('estimates', {}):
                rel_err = r['stats'].get(key, {}).get('sigma_f_rel_err')
        got = verdict(silent=_silent_text(records, key),
                      sigma_f_error=rel_err, sigma_f_rtol=cfg['sigma_f_rtol'],
                      overconfident=(mats[2] is not None
                                     and str(loewner(mats[2], mats[1])) not in ('<=', '=')),
                      faults=_faults(records, key, cfg['fault_hold']),
                      relation=relation(*mats) if known else '',
                      health=last.get('health', {}).get(key, ''),
                      consistency=_consistency(records, key, cfg['consistency_confirm']))
        out[int(key)] = (int(level), got[1] if got[0] == int(level) else UNEXPLAINED)
    return out


def summary_rows(last, fault_events=None, records=None, settings=None):
    """
    Return one dict per sensor from the last record line.

    `fault_events` (sensor id -> ['killed@K', ...]) go into 'faults' and after the status.
    'nees_expected' is the state size n. 'reason' is the monitor's message of a WARN or ERROR
    (see `reasons`; from `records`, the whole record, else from `last` alone), else ''.
    """
    from ...codec import LEVEL_NAMES, OK
    from ...core.indices import relation
    import numpy as np

    events = fault_events or {}
    why = reasons(records or [last], settings)
    rows = []
    for key in sorted(last['indices'], key=int):
        ind = last['indices'][key]
        st = last['stats'].get(key, {})
        # Without the actual covariances only Sigma^f is known (the others are null).
        mats = [None if ind.get(name) is None else np.array(ind[name])
                for name in ('sigma', 'sigma_f', 'sigma_t')]
        traces = [None if m is None else float(np.trace(m)) for m in mats]
        level = st.get('level')
        faults = ', '.join(events.get(int(key), ()))
        status = LEVEL_NAMES[int(level)] if level is not None else 'silent'
        level_why = why.get(int(key))
        rows.append({
            'id': int(key),
            'trace_sigma': traces[0],
            'trace_sigma_f': traces[1],
            'trace_sigma_t': traces[2],
            'mse': st.get('mse'), 'nees': st.get('nees'), 'nees_t': st.get('nees_t'),
            'nees_expected': len(ind['sigma_f']),
            'status': f'{status} ({faults})' if faults else status,
            'relation': relation(*mats) if None not in traces else '',
            'faults': faults,
            'reason': level_why[1] if level_why and level_why[0] != OK else '',
        })
    return rows


def render(rows, k):
    """Return the text table of the final step, and one line per WARN or ERROR saying why."""
    headers = ['sensor', 'Tr Sigma', 'Tr Sigma^f', 'Tr Sigma^t', 'MSE', 'NEES', 'NEES^t',
               'expected', 'status', 'relation']
    body = [[r['id'], r['trace_sigma'], r['trace_sigma_f'], r['trace_sigma_t'], r['mse'],
             r['nees'], r['nees_t'], r['nees_expected'], r['status'], r['relation']]
            for r in rows]
    lines = [f'indices at k = {k} (posteriors); MSE and NEES (e against Sigma^f, NEES^t '
             'against Sigma^t) over the run',
             'expected: n, the state size; NEES^t should be near it, NEES only for a '
             'consistent filter',
             tables.table(headers, body)]
    lines += [f"sensor {r['id']}: {r['status'].split(' ')[0]}: {r['reason']}"
              for r in rows if r['reason']]
    return '\n'.join(lines)


def steps_per_s(records):
    """Return the network's steps per second from the sensors' publish stamps, or None."""
    first = records[0].get('estimates', {})
    last = records[-1].get('estimates', {})
    spans = [last[key]['stamp'] - first[key]['stamp'] for key in first if key in last]
    if len(records) < 2 or not spans or max(spans) <= 0:
        return None
    # The slowest sensor sets the pace; step 1 is excluded (it includes the start barrier).
    return (len(records) - 1) / max(spans)
