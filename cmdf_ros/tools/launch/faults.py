"""Fault injection of cmdf-launch: --kill I@K, --kill I@K:R and --restart-after T."""

import os
import re
import signal
import time

from .children import Child
from .children import sensor_ids


class Faults:
    """
    Carry out the kills and restarts of a run, and keep the events per sensor.

    I@K: the plant gets ``hold_steps`` K and pauses before publishing step K; the launcher
    sees 'holding before step K' in the plant's stderr, SIGKILLs sensor I, waits for it to be
    reaped and creates <run dir>/resume_K: the sensor dies before step K's measurement exists.
    I@K:R: sensor I gets ``kill_at`` 'K:R' and SIGKILLs itself right after its round-R pair of
    step K was acknowledged (only the process itself knows when that is); the launcher
    expects that death. A killed sensor is started again T s later (a new process, the same
    argv without ``kill_at``). Each kill is reported with the wall-clock time it happened.
    """

    _HOLD = re.compile(rb'holding before step (\d+)')
    _SELF = re.compile(r'after round (\d+) of step (\d+) at ([0-9.]+)')

    def __init__(self, kills, restart_after, run_dir, report):
        """
        Plan `kills`, (sensor, step, round or None) triples, and the restarts.

        `restart_after` is the delay of a restart in seconds (None: no restarts); `report` is
        called with the text of each kill and restart when it happens.
        """
        self.kills = {}              # step -> sensor ids the launcher kills before it
        self.self_kills = {}         # sensor id -> (step, round)
        for sensor, step, rnd in kills:
            if rnd is None:
                self.kills.setdefault(step, []).append(sensor)
            else:
                self.self_kills[sensor] = (step, rnd)
        self.restart_after = restart_after
        self.run_dir = run_dir
        self.report = report
        self.events = {}             # sensor id -> ['killed@K', 'restarted', ...]
        self._restarts = []          # (due time, sensor id, argv)
        self._plant = None
        self._pos = 0
        self.preload = None          # a preload.Preloader: restarts are forks of it too

    def argv(self, name, argv):
        """Return the argv of child `name` (the plant gets the hold steps, sensors kill_at)."""
        for sensor, (step, rnd) in self.self_kills.items():
            if name == f'sensor_{sensor}':
                return argv + ['-p', f"kill_at:='{step}:{rnd}'"]
        if name != 'plant' or not self.kills:
            return argv
        # Quoted: a bare 10 would be a YAML integer, and the parameter is a string.
        steps = ','.join(str(k) for k in sorted(self.kills))
        return argv + ['-p', f"hold_steps:='{steps}'",
                       '-p', f'hold_dir:={self.run_dir}']

    def attach(self, children):
        """Find the plant among the children."""
        self._plant = next((c for c in children if c.name == 'plant'), None)

    def expected_death(self, child):
        """Tell whether `child` died by a kill_at of its own (not a failure)."""
        return (child.poll() == -signal.SIGKILL and not child.restarted
                and any(child.name == f'sensor_{i}' for i in self.self_kills))

    def _self_killed(self, children):
        for c in children:
            if c.killed or not self.expected_death(c):
                continue
            c.killed = True
            sensor = int(c.name.split('_')[1])
            step, rnd = self.self_kills[sensor]
            match = None
            for line in c.tail(40):
                match = self._SELF.search(line) or match
            when = f' at {match.group(3)}' if match else ''
            self.report(f'killed sensor {sensor} (SIGKILL, pid {c.proc.pid}) after round {rnd} '
                        f'of step {step}{when}')
            self.events.setdefault(sensor, []).append(f'killed@{step}:{rnd}')
            if self.restart_after is not None:
                self._restarts.append((time.monotonic() + self.restart_after, sensor,
                                       self._without_kill_at(c.argv)))

    def outside_deaths(self, children, started):
        """
        Take sensors that died by themselves (a signal from outside, a crash) as faults.

        Once the network has `started` (a step is recorded), a sensor process that ends with
        anything but 0 is a fault like a --kill: reported, gone without (its neighbours'
        deadlines and the monitor's evidence rule handle it) and restarted after
        --restart-after. Before the first step it is a failure to start, not a fault.
        """
        if not started:
            return
        for c in children:
            status = c.poll()
            if c.killed or status in (None, 0) or self.expected_death(c):
                continue
            sensor = _sensor_of(c.name)
            if sensor is None:
                continue
            c.killed = True
            how = (f'signal {signal.Signals(-status).name}' if status < 0
                   else f'exit status {status}')
            self.report(f'sensor {sensor} (pid {c.proc.pid}) died by {how}, not by '
                        'cmdf-launch; the network goes on without it'
                        + ('' if self.restart_after is None else
                           f', restart in {self.restart_after:g} s'))
            self.events.setdefault(sensor, []).append(f'died ({how})')
            if self.restart_after is not None:
                self._restarts.append((time.monotonic() + self.restart_after, sensor,
                                       self._without_kill_at(c.argv)))

    @staticmethod
    def _without_kill_at(argv):
        argv = list(argv)
        for n, item in enumerate(argv):
            if item.startswith('kill_at:='):
                del argv[n - 1:n + 1]
                break
        return argv

    def poll(self, children, env, run_dir):
        """Carry out the kills the plant waits for and the restarts that are due."""
        self._self_killed(children)
        if self._plant is not None and self.kills:
            try:
                with open(self._plant.err_path, 'rb') as f:
                    f.seek(self._pos)
                    chunk = f.read()
            except OSError:
                chunk = b''
            cut = chunk.rfind(b'\n') + 1
            self._pos += cut
            for match in self._HOLD.finditer(chunk[:cut]):
                self._kill(int(match.group(1)), children)
        now = time.monotonic()
        for item in [r for r in self._restarts if r[0] <= now]:
            self._restarts.remove(item)
            _, sensor, argv = item
            runs = sum(1 for e in self.events.get(sensor, ()) if e == 'restarted') + 1
            child = Child(f'sensor_{sensor}.restart{runs}', argv, env, run_dir, restarted=True,
                          preload=self.preload)
            children.append(child)
            self.events.setdefault(sensor, []).append('restarted')
            self.report(f'restarted sensor {sensor} (pid {child.proc.pid})')

    def _kill(self, step, children):
        for sensor in self.kills.pop(step, ()):
            name = f'sensor_{sensor}'
            live = [c for c in children if (c.name == name or c.name.startswith(name + '.'))
                    and c.poll() is None and not c.killed]
            for c in live:
                c.killed = True
                c.signal(signal.SIGKILL)
                c.proc.wait()
                self.report(f'killed sensor {sensor} (SIGKILL, pid {c.proc.pid}) before step '
                            f'{step} at {time.time():.6f}')
                if self.restart_after is not None:
                    self._restarts.append((time.monotonic() + self.restart_after, sensor,
                                           c.argv))
            self.events.setdefault(sensor, []).append(f'killed@{step}')
        open(os.path.join(self.run_dir, f'resume_{step}'), 'w').close()

    @staticmethod
    def finished(children):
        """Tell whether the run is complete: plant, monitor and every unkilled sensor done."""
        # A restarted sensor that has not caught up by now is stopped with the others.
        return all(c.poll() == 0 for c in children if not c.killed and not c.restarted)


def _sensor_of(name):
    """Return the sensor id of a child named sensor_<i> (or sensor_<i>.restart<n>), else None."""
    ids, group = sensor_ids(name)
    return ids[0] if ids and not group else None
