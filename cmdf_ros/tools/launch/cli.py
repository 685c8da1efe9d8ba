"""
The command line of cmdf-launch: options, their validation before anything starts, the report.

`validate` checks the options against the scenario and returns a frozen `Checked`;
`runner.run` takes it and returns a RunResult; `main` prints the table (or JSON) and writes
the figure.
"""

import argparse
from dataclasses import dataclass
import json
import os
import re
import sys

from . import report
from .runner import finish_run_dir, PROG, run
from .. import plots
from ..cli import CliError, EXIT_FAILED, EXIT_OK, float_at_least, int_at_least, one_line
from ..cli import Parser
from ...protocol.consensus import MEASUREMENT_WINDOW
from ...protocol.record import read_record
from ...protocol.record import read_record_slim

_NAMESPACE = re.compile(r'^(/[A-Za-z_][A-Za-z0-9_]*)+$')

DEFAULT_TIMEOUT = 300.0
"""Seconds a run with a number of steps may take (--steps 0 runs until Ctrl-C)."""


def _kill_spec(text):
    """Parse I@K or I@K:R (sensor id, step, round or None) of --kill."""
    sensor, sep, when = text.partition('@')
    step, colon, rnd = when.partition(':')
    try:
        out = (int(sensor), int(step), int(rnd) if colon else None)
    except ValueError:
        out = None
    if not sep or out is None or out[0] < 1 or out[1] < 1 or (colon and out[2] < 0):
        raise argparse.ArgumentTypeError(
            f'expected SENSOR@STEP or SENSOR@STEP:ROUND such as 3@10 or 3@10:1, got {text!r}')
    return out


def build_parser():
    """Return the argument parser of cmdf-launch."""
    p = Parser(prog=PROG, description='Run a CMDF sensor network (plant, sensors, monitor) '
                                      'as separate processes in their own ROS domain.')
    p.add_argument('scenario', metavar='SCENARIO', help='scenario YAML file')
    p.add_argument('--steps', type=int_at_least(0), default=None,
                   help='steps to run (default: the scenario value; 0 = until Ctrl-C)')
    p.add_argument('--seed', type=int_at_least(0), default=None,
                   help='noise seed of the plant (default: the scenario value)')
    p.add_argument('--L', type=int_at_least(0), default=None, metavar='L',
                   help='consensus rounds per step (default: the scenario value)')
    p.add_argument('--record', metavar='FILE', default=None,
                   help='write JSON Lines, one line per step (see docs/NETWORK.md)')
    p.add_argument('--bag', metavar='DIR', default=None,
                   help='also record every topic into a rosbag2 bag (MCAP) in the new '
                        'directory DIR (cmdf-replay and cmdf-analyze read it)')
    p.add_argument('--replay', metavar='BAG', default=None,
                   help='no plant: cmdf-replay feeds the measurements of BAG (a --bag of a '
                        'plant run of this scenario) to the sensors, in lockstep')
    p.add_argument('--plot', metavar='FILE.png', default=None,
                   help='write traces of Sigma, Sigma^f, Sigma^t and the windowed empirical MSE '
                        'over k (replacing FILE if it exists, with a note)')
    p.add_argument('--json', action='store_true', help='print the final table as JSON')
    p.add_argument('--keep-logs', action='store_true',
                   help='keep the run folder (children\'s output, ROS logs) and print where it '
                        'is; without it the folder is removed at the end, except after a '
                        'failure')
    p.add_argument('--domain-id', type=int_at_least(0), default=None, metavar='D',
                   help='ROS domain id (default: a free random one in 1..101)')
    p.add_argument('--timeout', type=float_at_least(0.0), default=None, metavar='T',
                   help='give up after T seconds (default 300, or never with --steps 0; '
                        '0 = never)')
    p.add_argument('--mode', choices=('lockstep', 'rate'), default='lockstep',
                   help='lockstep: step k+1 after every estimate of k (default); '
                        'rate: a fixed frequency')
    p.add_argument('--rate', type=float_at_least(0.0), default=10.0, metavar='HZ',
                   help='steps per second in rate mode (default 10; 0 = all at once)')
    p.add_argument('--namespace', metavar='NS', default=None,
                   help='ROS namespace of the whole network, e.g. /cmdf (default: none)')
    p.add_argument('--params-file', metavar='FILE', default=None,
                   help='ROS parameters YAML passed to every node (e.g. config/params/)')
    p.add_argument('--no-auth', action='store_true', dest='no_auth',
                   help='do not authenticate the traffic (by default every run gets its own '
                        'network key and run id: untagged or wrongly tagged measurement, '
                        'consensus and estimate messages are dropped, counted forged)')
    p.add_argument('--identify-every', type=int_at_least(0), default=0, metavar='M',
                   dest='identify_every',
                   help='the monitor identifies Q and every R_i from the innovations every M '
                        'steps (latched on monitor/identified; default 0: never)')
    p.add_argument('--Q-structure', choices=('full', 'diagonal', 'scalar', 'scaled'),
                   default='full', dest='Q_structure',
                   help='--identify-every: free entries of Q (default: full)')
    p.add_argument('--R-structure', choices=('full', 'diagonal', 'scaled'), default='full',
                   dest='R_structure',
                   help='--identify-every: free entries of every R_i (default: full)')
    p.add_argument('--indices-subscribers', type=int_at_least(0), default=0,
                   help=argparse.SUPPRESS)
    p.add_argument('--diagnostics-subscribers', type=int_at_least(0), default=0,
                   help=argparse.SUPPRESS)
    p.add_argument('--kill', type=_kill_spec, action='append', default=[],
                   metavar='I@K[:R]',
                   help='fault injection: SIGKILL sensor I when step K starts (the plant holds '
                        'step K until the process is dead), or with :R in the middle of step '
                        'K, right after its round-R pair was acknowledged (the sensor kills '
                        'itself there); repeatable')
    p.add_argument('--restart-after', type=float_at_least(0.0), default=None, metavar='T',
                   help='start every killed sensor (--kill, or one that died by any signal '
                        'or exit after the first step) again, with the same command line, T s '
                        'after its death')
    p.add_argument('--simulate', action='store_true',
                   help='timing scenarios: simulate every sensor\'s driver (publish its input '
                        'message type on its input topic at the step times) instead of '
                        'waiting for real drivers')
    p.add_argument('--jitter', type=float_at_least(0.0), default=0.02, metavar='S',
                   help='--simulate: seconds a stamp may differ from the middle of its window')
    p.add_argument('--dropout', type=float_at_least(0.0), default=0.0, metavar='P',
                   help='--simulate: probability that a measurement is not sent')
    p.add_argument('--sensors-per-process', type=int_at_least(1), default=1, metavar='K',
                   help='run K sensor nodes in each sensor process (the sensor_group '
                        'executable; default 1: one process per sensor)')
    p.add_argument('--preload', action=argparse.BooleanOptionalAction, default=True,
                   help='start the nodes as forks of one process that has imported what '
                        'they need but rclpy (numpy, the message classes, this package; '
                        'default; each loads rclpy and has its own DDS participant, and its '
                        'command line as its process title); --no-preload starts each as a '
                        'new interpreter')
    return p


@dataclass(frozen=True)
class Checked:
    """The options of a run after validation, with what they leave to the scenario filled in."""

    scenario: object
    """The loaded Scenario, with --L applied."""
    steps: int
    """Steps to run (0 = until Ctrl-C)."""
    timeout: float
    """Seconds before the run gives up (0 = never)."""


def _check_kills(kills, scenario, steps):
    """Refuse kills of sensors, steps or rounds the run does not have."""
    L = scenario.L
    for sensor, step, rnd in kills:
        if sensor > scenario.N:
            raise CliError(f'--kill: sensor {sensor} is not in 1..{scenario.N}')
        if steps and step > steps:
            raise CliError(f'--kill: step {step} is after the last step {steps}')
        if rnd is not None and rnd >= L:
            raise CliError(f'--kill: round {rnd} is not in 0..{L - 1} (L = {L})')
        if rnd is not None and sum(1 for k in kills if k[0] == sensor) > 1:
            # The sensor kills itself at K:R; a second kill of it could not be placed.
            raise CliError(f'--kill: sensor {sensor}@{step}:{rnd} must be its only kill')


def _check_timing(args, scenario):
    """Refuse what a time-triggered (or a plant-driven) scenario cannot do."""
    from ...codec.inputs import check_inputs
    from ...core.errors import ScenarioError

    try:
        check_inputs(scenario)
    except ScenarioError as err:
        raise CliError(one_line(err)) from None
    if scenario.timing is None:
        if args.simulate:
            raise CliError('--simulate: needs a scenario with timing (the plant simulates '
                           'the others)')
        return
    missing = [s.id for s in scenario.sensors if s.input is None]
    if missing:
        raise CliError(f'{args.scenario}: timing needs an input for every sensor; sensors '
                       f'{missing} have none')
    if args.kill:
        raise CliError('--kill: not available for timing scenarios')
    if args.simulate and not scenario.has_actual:
        raise CliError('--simulate: needs the actual covariances (model.Q and every '
                       'sensors[i].R) to simulate the sensors')
    if args.dropout > 1.0:
        raise CliError(f'--dropout: must be a probability <= 1, got {args.dropout:g}')


def _check_paths(args):
    """Refuse output and input paths that cannot work, before anything starts."""
    if args.plot is not None:
        if not args.plot.lower().endswith('.png'):
            raise CliError(f'--plot: expected a file name ending in .png, got {args.plot!r}')
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise CliError('--plot: matplotlib is not installed') from None
    if args.namespace is not None and not _NAMESPACE.match(args.namespace):
        raise CliError(f'--namespace: expected an absolute ROS namespace such as /cmdf, got '
                       f'{args.namespace!r}')
    if args.params_file is not None and not os.path.isfile(args.params_file):
        raise CliError(f'--params-file: no such file: {args.params_file}')
    if args.bag is not None:
        from ...protocol.bag import check_new_bag
        problem = check_new_bag(args.bag)
        if problem:
            raise CliError(f'--bag: {problem}')
    for option, path in (('--record', args.record), ('--plot', args.plot)):
        if path is not None:
            folder = os.path.dirname(os.path.abspath(path))
            if not os.path.isdir(folder):
                raise CliError(f'{option}: no such directory: {folder}')


def _replay_steps(args, scenario):
    """Check --replay against the scenario; return the steps it replays."""
    from ...protocol.bag import BagError, open_bag
    from ...protocol.bagrecord import scenario_of

    for given, option in ((args.kill, '--kill'), (args.bag, '--bag'),
                          (args.simulate, '--simulate'), (args.seed is not None, '--seed'),
                          (args.mode == 'rate', '--mode rate'),
                          (args.restart_after is not None, '--restart-after')):
        if given:
            raise CliError(f'--replay: cannot be combined with {option}')
    try:
        with open_bag(args.replay) as bag:
            theirs = scenario_of(bag)
            prefix = (bag.meta.get('namespace', '/') or '/').rstrip('/') + '/'
            # A timing run has no measurement topics: its steps are those sensor 1 estimated.
            leaf = 's1/measurement' if scenario.timing is None else 's1/estimate'
            recorded = bag.counts.get(prefix + leaf, 0)
    except BagError as err:
        raise CliError(f'--replay: {one_line(err)}') from None
    if (theirs.N, theirs.n) != (scenario.N, scenario.n):
        raise CliError(f'--replay: {args.replay} is a run of {theirs.name} (N={theirs.N}, '
                       f'n={theirs.n}), not of {scenario.name} (N={scenario.N}, n={scenario.n})')
    if not recorded:
        raise CliError(f'--replay: {args.replay}: no measurements recorded')
    return recorded if args.steps is None else min(args.steps, recorded)


def validate(args):
    """Load the scenario and check the options of `args`; return Checked or raise CliError."""
    from ...core.errors import ScenarioError
    from ...core.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
        if args.L is not None:
            scenario = scenario.with_L(args.L)
    except ScenarioError as err:
        raise CliError(one_line(err)) from None
    _check_paths(args)
    _check_timing(args, scenario)
    steps = scenario.steps if args.steps is None else args.steps
    if args.replay is not None:
        steps = _replay_steps(args, scenario)
    _check_kills(args.kill, scenario, steps)
    if args.kill and args.sensors_per_process > 1:
        raise CliError('--kill: needs one process per sensor (--sensors-per-process 1)')
    if args.restart_after is not None and args.sensors_per_process > 1:
        # A sensor that dies, killed or not, is restarted as the process it was.
        raise CliError('--restart-after: needs one process per sensor (--sensors-per-process 1)')
    timeout = args.timeout
    if timeout is None:
        timeout = DEFAULT_TIMEOUT if steps else 0.0
    if args.mode == 'rate' and args.rate == 0 and steps == 0:
        raise CliError('--rate 0 (all steps at once) needs --steps > 0')
    if args.mode == 'rate' and args.rate == 0 and steps > MEASUREMENT_WINDOW:
        raise CliError(f'--rate 0 (all steps at once) needs --steps <= {MEASUREMENT_WINDOW}, '
                       f'not {steps}: a sensor drops a measurement that far ahead of its own '
                       'step as implausible; for a longer run use --rate HZ or lockstep')
    return Checked(scenario, steps, timeout)


def _print_report(args, checked, result, records, logs=None):
    """Print the final table (or JSON) of a run and write its figure."""
    scenario = checked.scenario
    rows = report.summary_rows(records[-1], result.fault_events, records,
                               report.monitor_settings(args.params_file))
    k = records[-1]['k']
    rate = report.steps_per_s(records)
    if args.plot:
        note = plots.replacing(args.plot)
        if note:
            print(f'{PROG}: note: --plot: {note}', file=sys.stderr)
        try:
            span = f"k={records[0]['k']}..{k}"
            plots.plot_record(records, args.plot, f'{scenario.name}: L={scenario.L}, {span}')
        except (OSError, ValueError) as exc:
            raise CliError(f'--plot: cannot write {args.plot}: {one_line(exc)}',
                           EXIT_FAILED) from None
    if args.json:
        print(json.dumps({'scenario': scenario.name, 'source': os.path.abspath(scenario.source),
                          'L': scenario.L, 'steps': len(records), 'last_step': k,
                          'domain_id': result.domain,
                          'steps_per_s': rate, 'status': result.status, 'record': args.record,
                          'bag': args.bag,
                          'plot': args.plot, 'logs': logs, 'sensors': rows}))
    else:
        print(report.render(rows, k))
        said = {r['id']: r['reason'] for r in rows}
        for key, text in sorted(records[-1].get('health', {}).items(),
                                key=lambda kv: int(kv[0])):
            if text not in said.get(int(key), ''):
                print(f'sensor {key}: {text}')
        if rate:
            print(f'{len(records)} steps, {rate:.1f} steps/s')
    sys.stdout.flush()


def _after_run(args, checked, result):
    """Report a finished run; remove its run folder unless --keep-logs or it failed."""
    status = result.status
    try:
        # The figure needs every matrix; the table only the first and last rows whole.
        read = read_record if args.plot else read_record_slim
        records = read(result.record_path) if result.tail.count else []
        if not records and result.status == EXIT_OK:
            raise CliError('the monitor wrote no step', EXIT_FAILED)
        if records:
            # After a failure the children's output is what explains it: kept, and named.
            keep = args.keep_logs or result.status == EXIT_FAILED
            _print_report(args, checked, result, records, result.run_dir if keep else None)
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        status = err.status
    finish_run_dir(result, args.keep_logs or status == EXIT_FAILED)
    return status


def main(argv=None):
    """Run cmdf-launch with `argv` (default sys.argv[1:]); return the exit status."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(argv)
        checked = validate(args)
        result = run(args, checked)
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return err.status
    return _after_run(args, checked, result)
