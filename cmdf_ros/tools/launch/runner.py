"""
One run of the network: start the children, follow the record, inject faults, stop them all.

Progress and failures go to a stream (stderr); what the run ended with comes back as a
`RunResult`, for cli.main to report.
"""

from dataclasses import dataclass
import os
import signal
import sys
import tempfile
import time

from .children import child_env, Child, MONITOR_NICE, node_commands, pick_domain, stop_all
from .faults import Faults
from ..cli import CliError, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from ..progress import StepCounter
from ...protocol.record import RecordTail

PROG = 'cmdf-launch'


@dataclass(frozen=True)
class RunResult:
    """What a run ended with."""

    status: int
    """EXIT_OK, EXIT_FAILED (a child failed, or the timeout) or EXIT_INTERRUPTED."""
    record_path: str
    tail: RecordTail
    """The record as it was followed: `count` lines, the `last` one."""
    domain: int
    fault_events: dict
    """Sensor id -> ['killed@K', 'restarted', ...] in the order they happened."""


class _Interrupted(Exception):
    """SIGINT or SIGTERM to the launcher."""


def _on_signal(signum, frame):
    raise _Interrupted()


def _failed(children, faults):
    """Return the children that exited with an error their faults do not explain."""
    return [c for c in children
            if c.poll() not in (None, 0) and not c.killed and not faults.expected_death(c)]


def run(args, checked, stream=None):
    """
    Start the network of `args` (validated into `checked`), follow it, stop it.

    Return a RunResult; raise CliError when the record cannot be written or no domain is free.
    """
    scenario, steps, timeout = checked.scenario, checked.steps, checked.timeout
    domain, lock = pick_domain(args.domain_id)
    run_dir = tempfile.mkdtemp(prefix='cmdf_launch_')
    record_path = args.record or os.path.join(run_dir, 'record.jsonl')
    env = child_env(domain, os.path.join(run_dir, 'ros_log'))
    err = sys.stderr if stream is None else stream
    err.write(f'{PROG}: {scenario.name}: N={scenario.N}, L={scenario.L}, '
              f'steps={steps or "until Ctrl-C"}, ROS_DOMAIN_ID={domain}, logs in {run_dir}\n')
    err.flush()
    # Truncate now: the progress must not count the lines of an older run of the same file.
    try:
        open(record_path, 'w').close()
    except OSError as exc:
        raise CliError(f'--record: cannot write {record_path}: {exc.strerror or exc}') from None
    children = []
    tail = RecordTail(record_path)
    progress = StepCounter(PROG, steps, stream=err)
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = EXIT_OK
    started = time.monotonic()

    def report_fault(text):
        err.write(f'\n{PROG}: fault: {text} (+{time.monotonic() - started:.2f} s)\n')
        err.flush()

    faults = Faults(args.kill, args.restart_after, run_dir, report_fault)
    try:
        for name, argv in node_commands(args, scenario, record_path):
            # Niced for throughput in plant mode; with timing it must keep up with the clock.
            nice = MONITOR_NICE if name == 'monitor' and scenario.timing is None else 0
            children.append(Child(name, faults.argv(name, argv), env, run_dir, nice))
        faults.attach(children)
        while True:
            time.sleep(0.1)
            done = tail.poll()
            faults.outside_deaths(children, done > 0)
            faults.poll(children, env, run_dir)
            failed = _failed(children, faults)
            if failed:
                progress.close()
                for c in failed:
                    err.write(f'{PROG}: error: {c.name} exited with status {c.poll()}; '
                              'its last output:\n')
                    err.writelines(f'    {line}\n' for line in c.tail())
                status = EXIT_FAILED
                break
            if faults.finished(children):
                tail.poll()
                break
            progress.update(done, '' if done else 'waiting for discovery')
            if timeout and time.monotonic() - started > timeout:
                progress.close()
                running = [c.name for c in children if c.poll() is None]
                err.write(f'{PROG}: error: timed out after {timeout:g} s at step {done}; '
                          f'still running: {", ".join(running)}\n')
                for c in children:
                    if c.poll() is None:
                        err.writelines(f'    {c.name}: {line}\n' for line in c.tail(4))
                status = EXIT_FAILED
                break
        progress.close()
    except _Interrupted:
        progress.close()
        err.write(f'{PROG}: interrupted; stopping the network\n')
        status = EXIT_INTERRUPTED
    finally:
        # Ignore a second Ctrl-C while the children are being stopped: no orphans.
        for s in old:
            signal.signal(s, signal.SIG_IGN)
        stop_all(children)
        for s, handler in old.items():
            signal.signal(s, handler)
        if lock is not None:
            lock.close()
    tail.poll()
    return RunResult(status, record_path, tail, domain, faults.events)
