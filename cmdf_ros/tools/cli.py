"""
Command-line pieces shared by cmdf-analyze, cmdf-launch and cmdf-echo.

They all turn every error into one line on stderr and an exit status, never a traceback and
never argparse's own usage dump; imported at start-up, so it imports nothing heavy.
"""

import argparse
import math

from ..core.errors import one_line  # noqa: F401 - the tools take it from here

EXIT_OK = 0
EXIT_FAILED = 1
"""A run failed (cmdf-launch) or an output file could not be written (cmdf-analyze)."""
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class CliError(Exception):
    """An error to report as one line on stderr, with the exit status to return."""

    def __init__(self, message, status=EXIT_USAGE):
        """Keep the message (without the program prefix) and the exit status."""
        super().__init__(message)
        self.status = status


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and do not exit the interpreter."""

    def error(self, message):
        """Raise instead of printing the usage and exiting, so main() decides."""
        raise CliError(message, EXIT_USAGE)


def int_at_least(minimum):
    """Return an argparse type accepting integers >= minimum."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f'expected an integer >= {minimum}, got {text!r}') from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f'must be >= {minimum}, got {value}')
        return value
    parse.__name__ = f'integer >= {minimum}'
    return parse


def float_at_least(minimum):
    """Return an argparse type accepting finite numbers >= minimum."""
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
        if not math.isfinite(value) or value < minimum:
            raise argparse.ArgumentTypeError(f'must be >= {minimum}, got {text}')
        return value
    parse.__name__ = f'number >= {minimum}'
    return parse
