"""
One run of the network: start the children, follow the record, inject faults, stop them all.

Progress and failures go to a stream (stderr); what the run ended with comes back as a
`RunResult`, for cli.main to report.
"""

from dataclasses import dataclass
import json
import os
import shutil
import signal
import sys
import tempfile
import time

from .children import child_env, Child, MONITOR_NICE, node_commands, pick_domain
from .children import sensor_ids
from .children import stop_all
from .faults import Faults
from .shm import clean_shm
from .shm import remove_dead_ports
from ..cli import CliError, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from ..progress import StepCounter
from ...codec.auth import make_key
from ...codec.auth import new_run_id
from ...protocol.record import RecordTail

PROG = 'cmdf-launch'

LINGER_S = 15.0
"""
Seconds a sensor process may still run once the record is complete with its estimates of the
last step; then, if every other node has ended, it is stopped with a warning, not counted a
failure: its work is in the record. Longer than a node's own exit watchdog
(nodes.common.EXIT_GRACE, 10 s after its last step: it exits with its status), shorter than
its faulthandler (25 s: status 1), which is all that can end a node whose teardown holds the
GIL in a C call that never returns (seen once: a sensor_group in Publisher.wait_for_all_acked
after its last step, CI).
"""


def _finished_sensors(children, done, steps, last):
    """
    Return the sensor processes still running whose sensors all reported the last step.

    Only when the record is complete (`done` of `steps` lines, `last` the last one): a
    sensor that hung before its work was done is not in it, and stays a failure (timeout).
    """
    if not steps or done < steps or last is None:
        return []
    reported = set(json.loads(last).get('estimates', {}))
    out = []
    for c in children:
        ids, _ = sensor_ids(c.name)
        if ids and c.poll() is None and not (c.killed or c.restarted) and all(
                str(i) in reported for i in ids):
            out.append(c)
    return out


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
    run_dir: str = ''
    """
    The run's temporary folder (`finish_run_dir` removes or keeps it).

    It holds each child's stdout and stderr, the ROS logs unless ROS_LOG_DIR is set, the
    record unless --record is given, and the fault-injection files.
    """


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
    # A port a killed run left broken would hang this run's node given it (shm.py).
    remove_dead_ports()
    err = sys.stderr if stream is None else stream
    err.write(f'{PROG}: {scenario.name}: N={scenario.N}, L={scenario.L}, '
              f'steps={steps or "until Ctrl-C"}, ROS_DOMAIN_ID={domain}, logs in {run_dir}\n')
    err.flush()
    # Truncate now: the progress must not count the lines of an older run of the same file.
    try:
        open(record_path, 'w').close()
    except OSError as exc:
        shutil.rmtree(run_dir, ignore_errors=True)
        raise CliError(f'--record: cannot write {record_path}: {exc.strerror or exc}') from None
    children = []
    tail = RecordTail(record_path)
    progress = StepCounter(PROG, steps, stream=err)
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = EXIT_OK
    started = time.monotonic()
    complete = None         # since when the record is complete and sensors that made it run

    def report_fault(text):
        err.write(f'\n{PROG}: fault: {text} (+{time.monotonic() - started:.2f} s)\n')
        err.flush()

    faults = Faults(args.kill, args.restart_after, run_dir, report_fault)
    preload = None
    if getattr(args, 'preload', False):
        from .preload import Preloader, PreloadError
        try:
            preload = faults.preload = Preloader()
        except PreloadError as exc:
            err.write(f'{PROG}: note: {exc}; each node starts as a new interpreter\n')
    auth = None
    if not getattr(args, 'no_auth', False):
        # A fresh key and run id per run: nothing from another run (or another user of the
        # domain) is accepted. The key lives in the run folder, mode 0600.
        key_path = os.path.join(run_dir, 'network.key')
        make_key(key_path)
        auth = (key_path, new_run_id())
    try:
        # A replay runs the bag's steps (validate counted them).
        replayed = steps if getattr(args, 'replay', None) else None
        niced = []
        for name, argv in node_commands(args, scenario, record_path, auth, replayed):
            children.append(Child(name, faults.argv(name, argv), env, run_dir,
                                  preload=preload))
            # Niced for throughput in plant mode once it runs (children.MONITOR_NICE); with
            # timing it must keep up with the clock. The recorder is off the critical path
            # as well (KEEP_ALL queues hold its input).
            if name in ('monitor', 'recorder') and scenario.timing is None:
                niced.append(children[-1])
        faults.attach(children)
        while True:
            time.sleep(0.1)
            done = tail.poll()
            if done and niced:
                for c in niced:
                    c.renice(MONITOR_NICE)
                niced = []
            faults.poll(children, env, run_dir)
            # One look at who ended: of those, sensors that died after the start are faults
            # (a look of its own let a death between the two end the run: CI, a SIGKILL from
            # outside at step 15).
            failed = _failed(children, faults)
            faults.outside_deaths(failed, done > 0)
            failed = [c for c in failed if not c.killed]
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
            lingering = _finished_sensors(children, done, steps, tail.last)
            complete = (complete or time.monotonic()) if lingering else None
            if lingering and time.monotonic() - complete > LINGER_S and all(
                    c.poll() == 0 for c in children if not sensor_ids(c.name)[0]):
                progress.close()
                err.write(f'{PROG}: warning: {", ".join(c.name for c in lingering)} still '
                          f'running {LINGER_S:g} s after the last step was recorded and the '
                          'other nodes had ended (a shutdown that hangs); stopped, the run is '
                          'complete\n')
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
        # The nodes' shared memory outlives them, killed or not (shm.clean_shm).
        clean_shm(env)
        if lock is not None:
            lock.close()
    tail.poll()
    return RunResult(status, record_path, tail, domain, faults.events, run_dir)


def finish_run_dir(result, keep, stream=None):
    """
    Remove the run folder of `result`, or with `keep` leave it and say where it is.

    Return the folder's path when it is kept, else None. A folder that cannot be removed is
    named in a warning line (and counts as kept).
    """
    err = sys.stderr if stream is None else stream
    if not result.run_dir or not os.path.isdir(result.run_dir):
        return None
    if not keep:
        failed = []
        shutil.rmtree(result.run_dir, onerror=lambda func, path, exc: failed.append(path))
        if not failed:
            return None
        err.write(f'{PROG}: warning: could not remove all of {result.run_dir}\n')
    else:
        err.write(f'{PROG}: the children\'s output and logs are kept in {result.run_dir}\n')
    err.flush()
    return result.run_dir
