"""
What the subcommands of cmdf-analyze share: options, scenario loading, warnings, table sizes.

Only the standard library at import time; numpy and the core modules are imported inside the
functions that need them.
"""

import argparse
import sys

from ..cli import CliError, EXIT_FAILED, EXIT_USAGE, int_at_least, one_line

PROG = 'cmdf-analyze'


def plot_path(text):
    """Accept a PNG path; refuse other extensions early, before any computation."""
    if not text.lower().endswith('.png'):
        raise argparse.ArgumentTypeError(f'expected a file name ending in .png, got {text!r}')
    return text


def add_L(parser):
    """Add --L (consensus rounds, default the scenario's)."""
    parser.add_argument('--L', type=int_at_least(0), default=None, metavar='L',
                        help="consensus rounds (default: the scenario's consensus_rounds)")


def add_steps(parser, what):
    """Add --steps (time steps `what`, default the scenario's)."""
    parser.add_argument('--steps', type=int_at_least(1), default=None, metavar='K',
                        help=f"number of time steps {what} (default: the scenario's steps)")


def warn(message):
    """Print a warning line on stderr."""
    print(f'{PROG}: warning: {message}', file=sys.stderr)


def load(args):
    """Load the scenario of `args`, print its warnings, apply --L; raise CliError on failure."""
    from ...core.errors import ScenarioError
    from ...core.scenario import load_scenario

    path = args.scenario
    try:
        scenario = load_scenario(path)
    except ScenarioError as err:
        text = one_line(err)
        # File-level problems already carry the path as their field.
        if err.field != str(path):
            text = f'{path}: {text}'
        raise CliError(text, EXIT_USAGE) from None
    except Exception as err:  # noqa: B902 - a loader bug must still not print a traceback
        raise CliError(f'{path}: unexpected {type(err).__name__} while reading the scenario: '
                       f'{one_line(err)}', EXIT_USAGE) from None
    for warning in scenario.warnings:
        warn(f'{path}: {one_line(warning)}')
    if getattr(args, 'L', None) is not None:
        scenario = scenario.with_L(args.L)
    return scenario


def require_actual(args, scenario, command):
    """Refuse a scenario without the actual covariances: one line, exit 2."""
    from ...core.actual import ActualCovariancesUnknown, require_actual as core_require

    try:
        core_require(scenario, command)
    except ActualCovariancesUnknown as err:
        raise CliError(f'{args.scenario}: {one_line(err)}', EXIT_USAGE) from None


def check_sensor(scenario, sensor):
    """Refuse a --sensor id the scenario does not have (None: every sensor)."""
    if sensor is not None and not 1 <= sensor <= scenario.N:
        raise CliError(f'argument --sensor: sensor id must be in 1..{scenario.N} '
                       f'({scenario.name} has {scenario.N} sensors), got {sensor}')


def save_plot(write, path):
    """Call write(); turn a failure to write the file into CliError (exit 1)."""
    from ..plots import replacing

    note = replacing(path)
    if note:
        # A second run to the same file must not replace the first one's figure silently.
        print(f'{PROG}: note: {note}', file=sys.stderr)
    try:
        write()
    except (OSError, ValueError) as err:
        raise CliError(f'{path}: cannot write the plot ({one_line(err)})', EXIT_FAILED) from None


def trace_prefix(n):
    """Return the column prefix: traces for n > 1, the values themselves for scalar states."""
    return '' if n == 1 else 'Tr '


def plural(number, word):
    """Return '1 step', '3 steps'."""
    return f'{number} {word}' + ('' if number == 1 else 's')


def trace(A):
    """Return the trace of a matrix as a float."""
    import numpy as np
    return float(np.trace(A))


def size(A, n):
    """Return the table value of a matrix: the scalar itself when n == 1, else its trace."""
    return float(A[0][0]) if n == 1 else trace(A)


def phi_relation(phi, phi_f, phi_t):
    """Return the Loewner relation of the three Phi terms, in the words of `relation`."""
    from ...core.indices import relation
    # relation() names its arguments Sigma, Sigma^f, Sigma^t; the order and logic are the same.
    return relation(phi, phi_f, phi_t).replace('Sigma', 'Phi')


def sensor_list(text):
    """Accept sensor ids as a list of ids and ranges, e.g. '1,3-5' (1-based, sorted, unique)."""
    ids = set()
    for part in text.split(','):
        part = part.strip()
        first, dash, last = part.partition('-')
        try:
            lo = int(first)
            hi = int(last) if dash else lo
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected sensor ids such as '1,3-5', got {text!r}") from None
        if lo < 1 or hi < lo:
            raise argparse.ArgumentTypeError(
                f"expected ids >= 1 and ranges 'a-b' with a <= b, got {part!r}")
        ids.update(range(lo, hi + 1))
    return sorted(ids)


def check_sensors(scenario, ids, option):
    """Refuse sensor ids the scenario does not have (None: every sensor); return the ids."""
    if ids is None:
        return list(range(1, scenario.N + 1))
    bad = [i for i in ids if i > scenario.N]
    if bad:
        raise CliError(f'argument {option}: sensor id must be in 1..{scenario.N} '
                       f'({scenario.name} has {scenario.N} sensors), got {bad[0]}')
    return list(ids)


PAIRS = ((0, 1, 'sigma_f_minus_sigma', 'Sigma^f - Sigma'),
         (0, 2, 'sigma_t_minus_sigma', 'Sigma^t - Sigma'),
         (1, 2, 'sigma_t_minus_sigma_f', 'Sigma^t - Sigma^f'))
"""The differences reported beside every relation: (a, b, JSON key, text) of B - A."""


def difference_columns(sigma, sigma_f, sigma_t):
    """
    Return (relation texts, columns) of stacks (..., n, n).

    The texts are shaped like the leading axes (as `relation_texts` gives them); the columns
    are, per pair of PAIRS, (JSON key, trace, eig_min, eig_max, comparable), each a flat list
    of the values of B - A over the members (what `differences` puts in one dict per member).
    """
    import numpy as np

    from ...core.relations import relation_texts

    texts, diffs = relation_texts(sigma, sigma_f, sigma_t)
    columns = []
    for a, b, key, _ in PAIRS:
        d = diffs[(a, b)]
        columns.append((key, np.ravel(d['trace']).tolist(), np.ravel(d['eig_min']).tolist(),
                        np.ravel(d['eig_max']).tolist(),
                        (np.ravel(d['verdict']) != 'incomparable').tolist()))
    return texts, columns


def difference_dict(columns, m):
    """Return the difference dict of member m of `difference_columns`' columns."""
    return {key: {'trace': tr[m], 'eig_min': lo[m], 'eig_max': hi[m], 'comparable': ok[m]}
            for key, tr, lo, hi, ok in columns}


def differences(sigma, sigma_f, sigma_t):
    """
    Return (relation texts, per-member difference dicts) of stacks (..., n, n).

    Each difference dict maps the JSON keys of PAIRS to {'trace', 'eig_min', 'eig_max',
    'comparable'} of B - A: how far the difference goes each way when the pair is
    incomparable in the Loewner order, and which is larger on average.
    """
    import numpy as np

    texts, columns = difference_columns(sigma, sigma_f, sigma_t)
    shape = np.broadcast_shapes(*(np.shape(X) for X in (sigma, sigma_f, sigma_t)))[:-2]
    flat = [difference_dict(columns, m) for m in range(int(np.prod(shape)))]
    if not shape:
        return texts, flat[0]
    return texts, np.array(flat, dtype=object).reshape(shape).tolist()


def incomparable_notes(diffs):
    """Return text for the incomparable pairs of one difference dict ('' when none)."""
    from .. import tables

    notes = []
    for _, _, key, text in PAIRS:
        d = diffs[key]
        if not d['comparable']:
            notes.append(f"{text}: eig in [{tables.fmt(d['eig_min'])}, "
                         f"{tables.fmt(d['eig_max'])}], Tr {tables.fmt(d['trace'])}")
    return '; '.join(notes)


def phi_ts_check(phi_ts):
    """Return {'psd', 'eig_min'} of Phi^ts (the hypothesis Phi^ts >= 0 of Theorem 2)."""
    from ...core.relations import semidefinite

    psd, low = semidefinite(phi_ts)
    return {'psd': bool(psd), 'eig_min': float(low)}


def psd_text(check):
    """Return 'yes' or 'no (min eig -0.033)' for a `phi_ts_check`."""
    from .. import tables

    return 'yes' if check['psd'] else f"no (min eig {tables.fmt(check['eig_min'])})"


class paused_gc:  # noqa: N801 - used like a function: `with paused_gc():`
    """
    Pause Python's cyclic garbage collector while a large document is built or encoded.

    Millions of new lists and dicts (none of them cyclic) otherwise trigger collection after
    collection, each walking everything alive: that made `indices --json` several times slower.
    """

    def __enter__(self):
        """Disable the collector, remembering whether it was on."""
        import gc
        self._was = gc.isenabled()
        gc.disable()
        return self

    def __exit__(self, *exc):
        """Re-enable it if it was on."""
        import gc
        if self._was:
            gc.enable()
        return False
