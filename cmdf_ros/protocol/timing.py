"""
Time-triggered steps: which measurement a sensor uses, and at which step the network starts.

With ``timing: {period: T, epoch: t0}`` step k is the window of header stamps
(t0 + (k-1)T, t0 + kT] (core.timing.Timing). A sensor starts step k once that window has
closed plus an allowance for transport delay, with the latest measurement stamped in the
window (`MeasurementWindows`); nothing waits for a measurement that does not come.

The start (`StartAgreement`): every node that is ready says from which step it could start;
once every sensor has said so, the network starts at the largest of those steps, so sensors on
different hosts agree on it from the ready flags alone. A sensor that finds the network already
running (a flag says it started before this sensor could) joins as a restarted sensor does.
"""

from typing import NamedTuple

from ..core.timing import exact_seconds

START_MARGIN = 2
"""Steps between being ready and the earliest step a node offers to start at."""


class Measured(NamedTuple):
    """A measurement kept for its step: y, its header stamp (float and exact)."""

    y: object
    stamp: float
    exact: object


class MeasurementWindows:
    """
    Per step, the latest measurement stamped in its window; counts what is not used.

    `add` returns what happened to a measurement: 'ok' (kept), 'superseded' (a later one of
    the same window replaced it, or it is older than the one kept), 'stale' (of a window
    before the run's first step), 'late' (its step has started already) or 'early' (more
    than `horizon` steps ahead of the running one: a stamp the clock cannot have produced
    yet, dropped). `take(k)` hands out step k's measurement (or
    None) and forgets every window up to k.
    """

    def __init__(self, timing, horizon=1000):
        """Use the step windows of `timing` (core.timing.Timing)."""
        self.timing = timing
        self.horizon = int(horizon)
        self.started = 0            # the last step handed out
        self.first = 0              # the first step of the run (skip_to)
        self._kept = {}             # step -> Measured

    def add(self, stamp, y):
        """
        Keep y stamped `stamp` if it is the latest of its window; return what happened.

        `stamp` is best the header stamp itself (sec, nanosec): compared exactly, while float
        seconds at Unix times are only good to about 240 ns.
        """
        exact = exact_seconds(stamp)
        k = self.timing.step_of(exact)
        if k < self.first:
            return 'stale'
        if k <= self.started:
            return 'late'
        if self.started and k > self.started + self.horizon:
            return 'early'
        held = self._kept.get(k)
        if held is not None and held.exact > exact:
            return 'superseded'
        self._kept[k] = Measured(y, float(exact), exact)
        # A replaced measurement is superseded as well: one count either way.
        return 'ok' if held is None else 'superseded'

    def take(self, k):
        """Return the Measured of step k (None when none came) and forget windows <= k."""
        got = self._kept.pop(k, None)
        for t in [t for t in self._kept if t <= k]:
            del self._kept[t]
        self.started = max(self.started, k)
        return got

    def skip_to(self, k):
        """Forget everything before step k (the network starts or rejoins there)."""
        self.started = max(self.started, k - 1)
        self.first = k
        for t in [t for t in self._kept if t < k]:
            del self._kept[t]


class Start(NamedTuple):
    """How a node begins: 'start' (with everyone) or 'join' (a running network)."""

    kind: str
    first: int          # the first step this node runs
    network: int        # the step the network started at


class StartAgreement:
    """
    The common first step of a timing network, from the sensors' ready flags.

    Each flag is (sender, ready_step, started): the earliest step the sender could start at,
    and the step the network started at as that sender knows it (0 while not started). With
    ``monitor`` the monitor's flag (sender 0) is awaited too: estimates sent before it listens
    would be lost.
    `decide(own_ready)` returns None while some sensor's flag is missing, else a `Start`:
    ('start', k0, k0) with k0 the largest ready step (every sensor computes the same), or
    ('join', k, s) when some flag says the network started at s before this sensor could take
    part (it was restarted): it joins at its own ready step k.
    """

    def __init__(self, sensor_ids, monitor=False):
        """Wait for a flag from each of `sensor_ids` (and from the monitor, sender 0)."""
        self.ids = frozenset(int(i) for i in sensor_ids) | ({0} if monitor else set())
        self._ready = {}
        self._started = {}

    def add(self, sender, ready_step, started=0):
        """Record a sender's flag (the latest one counts); ignore unknown senders."""
        if sender in self.ids:
            self._ready[sender] = int(ready_step)
            self._started[sender] = int(started)

    def missing(self):
        """Return the ids whose flag has not come, ascending (0: the monitor)."""
        return sorted(self.ids - self._ready.keys())

    def network_start(self):
        """Return the step the network started at, as some flag says, or None."""
        running = [s for s in self._started.values() if s]
        return min(running) if running else None

    def decide(self, own_ready):
        """Return None or a `Start`; see the class docstring."""
        started = self.network_start()
        if started is not None and started < own_ready:
            return Start('join', int(own_ready), started)
        if self.missing():
            return None
        k0 = max(max(self._ready.values()), int(own_ready))
        return Start('start', k0, k0)
