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
    return float(A[0, 0]) if n == 1 else trace(A)


def phi_relation(phi, phi_f, phi_t):
    """Return the Loewner relation of the three Phi terms, in the words of `relation`."""
    from ...core.indices import relation
    # relation() names its arguments Sigma, Sigma^f, Sigma^t; the order and logic are the same.
    return relation(phi, phi_f, phi_t).replace('Sigma', 'Phi')
