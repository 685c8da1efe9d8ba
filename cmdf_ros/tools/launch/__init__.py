"""
cmdf-launch: run a whole CMDF network (plant, N sensors, monitor) as separate OS processes.

    cmdf-launch SCENARIO [--steps K] [--seed S] [--L L] [--record FILE] [--bag DIR]
                [--replay BAG] [--plot FILE.png] [--json] [--domain-id D] [--timeout T]
                [--mode lockstep|rate] [--rate HZ] [--namespace NS] [--params-file FILE]
                [--keep-logs] [--no-preload]

The scenario is validated before anything starts. The children run in their own ROS domain (a
free random one unless --domain-id is given), with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST,
ROS_LOG_DIR (in the run folder unless set) and the Fast DDS profile of the package
(unless FASTRTPS_DEFAULT_PROFILES_FILE is set). Progress goes to stderr: one updating line on
a terminal, a line every few seconds otherwise. At the end the per-sensor table (traces of
Sigma, Sigma^f, Sigma^t at the last step, empirical MSE and both NEES of the run next to
their expected value n, the status, and the monitor's reason of each WARN and ERROR) goes
to stdout, or with --json one JSON document. The temporary run folder (children's output,
ROS logs) is removed at the end unless --keep-logs is given or the run failed; then the
last line of stderr says where it is.

Ctrl-C (or SIGTERM) stops every child: SIGINT, then SIGTERM and SIGKILL after grace periods;
the children also get SIGTERM if the launcher itself dies. Exit status: 0 success, 1 a child
failed or the run timed out (which child, and the tail of its stderr, on stderr), 2 a usage
error or an invalid scenario (one line), 130 interrupted.

The nodes are forks of a preload server that has imported what they need but rclpy
(`preload`; --no-preload starts each as a new interpreter).

Modules: `cli` (options, validation, main, the report), `runner` (one run: `run`),
`children` (the processes, their environment and domain), `preload` (the fork server and
its forks; `warm`, imported by the server only), `faults` (--kill and --restart-after) and
`report` (the per-sensor rows); the progress line is
cmdf_ros.tools.progress, the figure cmdf_ros.tools.plots.plot_record, the record
cmdf_ros.protocol.record.
"""

import importlib
import sys

_EXPORTS = {'build_parser': 'cli', 'Checked': 'cli', 'Child': 'children',
            'child_env': 'children', 'Faults': 'faults', 'node_commands': 'children',
            'pick_domain': 'children', 'profile_path': 'children', 'PROG': 'runner',
            'run': 'runner', 'RunResult': 'runner', 'stop_all': 'children', 'validate': 'cli'}
"""Names of this package and their modules, imported when first asked for (PEP 562)."""

__all__ = sorted(_EXPORTS) + ['main']


def main(argv=None):
    """
    Run cmdf-launch (cli.main) with `argv`; as a program (`argv` None), preload first.

    The program starts its preload server before it imports the rest of the launcher
    (numpy, the codecs, the scenario's validation: 0.3-0.4 s), so that the server's own
    imports overlap them (preload.prestart); this package imports nothing until asked.
    """
    started = False
    if argv is None:
        from . import preload
        started = preload.prestart(sys.argv[1:])
    try:
        from .cli import main as run_cli
        return run_cli(argv)
    finally:
        if started:
            preload.stop_server()


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(f'{__name__}.{module}'), name)
