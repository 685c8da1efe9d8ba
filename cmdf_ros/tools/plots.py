"""
Figures of the tools: the paper's L sweeps (Cases 1-4), the k recursions (Case 5), a run.

`plot_sweep` and `plot_k` draw cmdf-analyze's figures, `plot_record` cmdf-launch's (from the
record of a network run).

matplotlib is imported inside the functions, and only its object-oriented API with the Agg
canvas is used (no pyplot, no global backend switch): importing this module costs nothing,
the CLI starts fast when no plot is asked for, and it works without a display.
"""

import math

MSE_WINDOW_MAX = 25
"""The widest default MSE window of plot_record, in steps."""

# Mathtext symbols of the paper, keyed by the JSON names of cmdf-analyze.
SYMBOLS = {
    'sigma': r'\Sigma_{%s,k|k}',
    'sigma_f': r'\Sigma^f_{%s,k|k}',
    'sigma_t': r'\Sigma^t_{%s,k|k}',
    'r_ts': r'R^{ts}_{%s,k|k}',
    'phi': r'\Phi_{%s,k}',
    'phi_f': r'\Phi^f_{%s,k}',
    'phi_t': r'\Phi^t_{%s,k}',
    'phi_ts': r'\Phi^{ts}_{%s,k}',
}

# One colour per quantity, shared by the panels and the dashed steady-state levels.
_STYLE = {
    'sigma': dict(color='tab:blue', marker='o'),
    'sigma_f': dict(color='tab:orange', marker='s'),
    'sigma_t': dict(color='tab:green', marker='^'),
    'r_ts': dict(color='tab:gray', marker='x', linestyle=':'),
    'phi': dict(color='tab:blue', marker='o'),
    'phi_f': dict(color='tab:orange', marker='s'),
    'phi_t': dict(color='tab:green', marker='^'),
    'phi_ts': dict(color='tab:red', marker='d', linestyle='--'),
}


def label(name, sensor, trace):
    """Return the mathtext legend label of one sensor's quantity, e.g. for Sigma^f of sensor 1."""
    symbol = SYMBOLS[name] % sensor
    return f'$\\mathrm{{Tr}}({symbol})$' if trace else f'${symbol}$'


def _figure(width, height):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path):
    # dpi fixed so the files are the same size on every machine.
    fig.savefig(path, dpi=120)


def plot_sweep(path, L_values, series, scenario, sensor, trace):
    """
    Write the two-panel figure of one-step indices and Phi terms against L.

    `series` maps the names of SYMBOLS to sequences (one value per L, traces when `trace`);
    the left panel shows Sigma, Sigma^f, Sigma^t and R^ts (a covariance, same units), the right
    panel the four Phi terms, with a zero line since the sign of Phi^ts is what the paper's
    theorems turn on.
    """
    fig = _figure(11.0, 4.4)
    left, right = fig.subplots(1, 2)
    for name in ('sigma', 'sigma_f', 'sigma_t', 'r_ts'):
        left.plot(L_values, series[name], label=label(name, sensor, trace),
                  markersize=4, **_STYLE[name])
    for name in ('phi', 'phi_f', 'phi_t', 'phi_ts'):
        right.plot(L_values, series[name], label=label(name, sensor, trace),
                   markersize=4, **_STYLE[name])
    right.axhline(0.0, color='black', linewidth=0.6)
    what = 'trace' if trace else 'value'
    left.set_title('one-step indices (Assumption 1)')
    right.set_title('consensus information terms')
    for ax in (left, right):
        ax.set_xlabel('fusion step $L$')
        ax.set_ylabel(what)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize='small')
        ax.xaxis.get_major_locator().set_params(integer=True)
    fig.suptitle(f'{scenario}: sensor {sensor}, indices against the fusion step $L$')
    _save(fig, path)


def _panels(count):
    """Return a figure and its axes for `count` panels, three to a row."""
    ncols = min(count, 3)
    nrows = math.ceil(count / ncols)
    fig = _figure(4.2 * ncols, 3.2 * nrows + 0.5)
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def _finish_panel(ax, title, ylabel=None):
    ax.set_title(title)
    ax.set_xlabel('time step $k$')
    if ylabel is not None:
        ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize='small')


def _hide_unused(axes, count):
    for ax in list(axes.flat)[count:]:
        ax.set_visible(False)


def plot_k(path, k_values, sensors, scenario, L, trace):
    """
    Write the traces of the three posterior indices against k, one panel per sensor.

    `sensors` is a list of dicts with 'id', 'sigma', 'sigma_f', 'sigma_t' (sequences over k)
    and optionally 'steady' (a dict of the same three names to one level each, drawn dashed).
    """
    count = len(sensors)
    fig, axes = _panels(count)
    for ax, entry in zip(axes.flat, sensors):
        sid = entry['id']
        for name in ('sigma', 'sigma_f', 'sigma_t'):
            style = dict(_STYLE[name])
            style['marker'] = None
            ax.plot(k_values, entry[name], label=label(name, sid, trace), **style)
            level = (entry.get('steady') or {}).get(name)
            if level is not None:
                ax.axhline(level, color=style['color'], linestyle='--', linewidth=0.9)
        _finish_panel(ax, f'sensor {sid}', 'trace' if trace else 'value')
    _hide_unused(axes, count)
    note = ' (dashed: steady states)' if any(e.get('steady') for e in sensors) else ''
    fig.suptitle(f'{scenario}: indices against $k$ at $L={L}${note}')
    _save(fig, path)


def mse_window(steps):
    """Return the default width of the MSE window for a run of `steps`: odd, about a tenth."""
    return max(1, min(MSE_WINDOW_MAX, (steps // 10) | 1))


def windowed_mean(values, window):
    """
    Return the centred moving mean of `values` over `window` (odd) steps, NaNs left out.

    Entry k is the mean of the finite values among k - w//2 .. k + w//2 (clipped to the run),
    NaN when there is none: a per-step estimate of E|e_k|^2 from one run, where a running mean
    since k = 1 would carry the start-up transient along for the rest of the run.
    """
    import numpy as np

    v = np.asarray(values, dtype=float)
    half = int(window) // 2
    ok = np.isfinite(v)
    # Sums and counts over the window from cumulative sums: O(K), not O(K w).
    total = np.concatenate(([0.0], np.cumsum(np.where(ok, v, 0.0))))
    count = np.concatenate(([0], np.cumsum(ok)))
    k = np.arange(len(v))
    lo = np.clip(k - half, 0, len(v))
    hi = np.clip(k + half + 1, 0, len(v))
    n = count[hi] - count[lo]
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(n > 0, (total[hi] - total[lo]) / np.maximum(n, 1), np.nan)


def record_series(records, window=None):
    """
    Return what plot_record draws: (ks, window, {sensor key: {name: values over k}}).

    Names: 'sigma', 'sigma_f', 'sigma_t' (traces; left out when unknown) and 'mse', the
    windowed mean of the recorded per-step squared error |e_k|^2 ('sq_err').
    """
    import numpy as np

    ks = [r['k'] for r in records]
    window = mse_window(len(records)) if window is None else int(window)
    out = {}
    for key in sorted(records[-1]['indices'], key=int):
        series = {}
        for name in ('sigma', 'sigma_f', 'sigma_t'):
            # Without the actual covariances Sigma and Sigma^t are null: not drawn.
            if all(r['indices'][key].get(name) is not None for r in records):
                series[name] = np.array([np.trace(np.array(r['indices'][key][name]))
                                         for r in records])
        sq = [r['stats'].get(key, {}).get('sq_err') for r in records]
        series['mse'] = windowed_mean([np.nan if v is None else v for v in sq], window)
        out[key] = series
    return ks, window, out


def replacing(path):
    """Return the note to print when writing `path` replaces an existing file, else ''."""
    import os

    return f'replacing the existing {path}' if os.path.exists(path) else ''


def _legend_below(fig, axes):
    """Put one legend for all panels below them, outside every axes (it covers no data)."""
    handles = {}
    for ax in axes:
        for handle, text in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(text, handle)
    return fig.legend(list(handles.values()), list(handles), loc='outside lower center',
                      ncols=min(len(handles), 4), fontsize='small')


def plot_record(records, path, title, window=None):
    """
    Write cmdf-launch's figure: per sensor, Tr Sigma, Sigma^f, Sigma^t and the windowed MSE.

    `records` are the lines of a network run's record (cmdf_ros.protocol.record), in order;
    `window` the MSE window in steps (default `mse_window`). Returns the Figure.
    """
    import numpy as np

    ks, window, series = record_series(records, window)
    fig, axes = _panels(len(series))
    names = (('sigma', r'Tr $\Sigma_{i,k|k}$', 'tab:blue'),
             ('sigma_f', r'Tr $\Sigma^f_{i,k|k}$', 'tab:orange'),
             ('sigma_t', r'Tr $\Sigma^t_{i,k|k}$', 'tab:green'))
    used = list(axes.flat)[:len(series)]
    for ax, (key, lines) in zip(used, series.items()):
        for name, text, colour in names:
            if name in lines:
                ax.plot(ks, lines[name], color=colour, label=text)
        mse = ('empirical $|e_k|^2$' if window == 1 else
               f'empirical MSE: mean of $|e_k|^2$ over {window} steps')
        ax.plot(ks, lines['mse'], color='black', linestyle=':', label=mse)
        ax.set_title(f'sensor {key}')
        ax.set_xlabel('time step $k$')
        ax.grid(True, alpha=0.3)
        if np.isfinite(lines['mse']).any():
            ax.set_ylim(bottom=0.0)
    _hide_unused(axes, len(series))
    _legend_below(fig, used)
    fig.suptitle(title)
    _save(fig, path)
    return fig
