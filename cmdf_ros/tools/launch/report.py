"""The end of a cmdf-launch run as data and text: one row per sensor from the record."""

from .. import tables


def summary_rows(last, fault_events=None):
    """
    Return one dict per sensor from the last record line.

    `fault_events` (sensor id -> ['killed@K', ...]) go into 'faults' and after the status.
    """
    from ...codec import LEVEL_NAMES
    from ...core.indices import relation
    import numpy as np

    events = fault_events or {}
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
        rows.append({
            'id': int(key),
            'trace_sigma': traces[0],
            'trace_sigma_f': traces[1],
            'trace_sigma_t': traces[2],
            'mse': st.get('mse'), 'nees': st.get('nees'), 'nees_t': st.get('nees_t'),
            'status': f'{status} ({faults})' if faults else status,
            'relation': relation(*mats) if None not in traces else '',
            'faults': faults,
        })
    return rows


def render(rows, k):
    """Return the text table of the final step."""
    headers = ['sensor', 'Tr Sigma', 'Tr Sigma^f', 'Tr Sigma^t', 'MSE', 'NEES', 'status',
               'relation']
    body = [[r['id'], r['trace_sigma'], r['trace_sigma_f'], r['trace_sigma_t'], r['mse'],
             r['nees'], r['status'], r['relation']] for r in rows]
    return (f'indices at k = {k} (posteriors); MSE and NEES (against Sigma^f) over the run\n'
            + tables.table(headers, body))


def steps_per_s(records):
    """Return the network's steps per second from the sensors' publish stamps, or None."""
    first = records[0].get('estimates', {})
    last = records[-1].get('estimates', {})
    spans = [last[key]['stamp'] - first[key]['stamp'] for key in first if key in last]
    if len(records) < 2 or not spans or max(spans) <= 0:
        return None
    # The slowest sensor sets the pace; step 1 is excluded (it includes the start barrier).
    return (len(records) - 1) / max(spans)
