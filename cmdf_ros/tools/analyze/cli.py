"""
The command line of cmdf-analyze: the parser of every subcommand, dispatch and output.

Each subcommand is a module of this package with NAME, HELP, add_arguments(parser) and
main(args), which returns the JSON-ready result and a function rendering it as text; this
module prints one or the other and turns every error into one line and an exit status.
"""

import json
import os
import sys

from . import check, design, identify, indices, montecarlo, plot_k, steady, sweep
from .common import PROG
from ..cli import CliError, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, Parser
from ...protocol.record import plain

COMMANDS = (check, indices, sweep, steady, montecarlo, plot_k, design, identify)
"""The subcommand modules, in the order of the help text."""


def build_parser():
    """Return the argument parser of cmdf-analyze."""
    parser = Parser(prog=PROG, description='Offline analysis of a CMDF scenario (no ROS).')
    parser.add_argument('--json', action='store_true', dest='json_top',
                        help='print one JSON document on stdout instead of tables')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for command in COMMANDS:
        p = sub.add_parser(command.NAME, help=command.HELP, description=command.HELP)
        p.add_argument('scenario', metavar='SCENARIO', help='scenario YAML file')
        p.add_argument('--json', action='store_true',
                       help='print one JSON document on stdout instead of tables')
        command.add_arguments(p)
        p.set_defaults(main=command.main)
    return parser


_ASCII_SUPERSETS = ('utf-8', 'ascii', 'iso8859-1', 'cp1252')
"""Encodings (codecs names) that write ASCII text as the same bytes."""


def write_chunks(stream, chunks):
    """
    Write ASCII byte chunks and a newline to the text stream `stream`, as print would.

    The bytes go to the stream's binary buffer when it has one and its encoding writes ASCII
    as itself (the large `indices --json` documents, without a copy of them as text).
    """
    import codecs

    buffer = getattr(stream, 'buffer', None)
    encoding = getattr(stream, 'encoding', None)
    if buffer is not None and encoding and codecs.lookup(encoding).name in _ASCII_SUPERSETS:
        stream.flush()
        for chunk in chunks:
            buffer.write(chunk)
    else:
        for chunk in chunks:
            stream.write(chunk.decode('ascii'))
    stream.write('\n')


def main(argv=None):
    """Run cmdf-analyze with `argv` (default sys.argv[1:]); return the exit status."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        args = parser.parse_args(argv)
        res, render = args.main(args)
        chunks = None
        if args.json or args.json_top:
            if hasattr(res, 'json_chunks'):
                chunks = res.json_chunks()
            else:
                text = json.dumps(plain(res), allow_nan=False)
        else:
            text = render()
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return err.status
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED
    try:
        if chunks is not None:
            write_chunks(sys.stdout, chunks)
        else:
            print(text)
        sys.stdout.flush()
    except BrokenPipeError:
        # `cmdf-analyze ... | head` closes the pipe early; that is not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return EXIT_OK
