"""
One sensor's steps and consensus rounds, as a plain class that never touches rclpy.

`ConsensusDriver` buffers consensus messages per (step, round), mixes round m + 1 only when
every in-neighbour's round-m terms are in, keeps early messages of later rounds and steps,
queues measurements that arrive while a step is still running, and counts everything unusual
in `Counters` (the names are the wire's, codec.COUNTER_NAMES).
"""

from collections import deque
import time

import numpy as np

from ..codec import COUNTER_NAMES
from ..codec import FAULT_COUNTERS
from ..core.cmdf import RoundTerms
from .deadline import AutoDeadline

MEASUREMENT_WINDOW = 10000
"""
A measurement more steps than this ahead of the step running is dropped as foreign.

So a plant may run at most this far ahead of the sensors: `--rate 0` (every step at once)
is refused for more steps (cmdf-launch, the plant).
"""


class Counters:
    """Named event counts (`COUNTER_NAMES`)."""

    def __init__(self):
        """Start every count at zero."""
        self._counts = dict.fromkeys(COUNTER_NAMES, 0)

    def inc(self, name, amount=1):
        """Add `amount` to the count `name`."""
        self._counts[name] += amount

    def __getitem__(self, name):
        """Return the count `name`."""
        return self._counts[name]

    def as_dict(self):
        """Return a copy of every count."""
        return dict(self._counts)

    def faults(self):
        """Return {name: count} of the fault counters that are not zero."""
        return {c: self._counts[c] for c in FAULT_COUNTERS if self._counts[c]}


class ConsensusDriver:
    """
    Sequence one sensor through its steps: predict, L consensus rounds, correct.

    `filt` has the interface of core.cmdf.SensorFilter (begin_step, mix_round, finish,
    neighbours, sensor_id). The driver calls ``send_round(step, rnd, terms)`` (terms a
    core.cmdf.RoundTerms) for rounds 0..L-1 and ``send_estimate(step, x, P, counters)`` after
    the correction; both are called from inside `on_measurement`, `on_round` or
    `check_deadline`, in order.

    ``deadline`` > 0 (seconds, measured by ``clock``) lets `check_deadline` complete a round
    whose messages are overdue, using the sensor's own terms in place of each missing one (the
    missing weight moves to the sensor itself, so the weights still sum to 1); 0 waits forever.
    An `AutoDeadline` in its place adapts it to the round times this sensor measures.

    Liveness: an in-neighbour missing at a deadline is marked *absent*: from then on every
    round mixes without waiting for it (its weight folded into the self weight, counted as
    ``degraded``), in the rest of the running step and after, until a message from it of
    the step being collected, the one before or a later one arrives; it is then waited for
    again from the next step that starts after that message (`absent`). So a neighbour
    dying mid-step costs one deadline, once. `missed` is, per sensor id - 1, the number of
    rounds of the last finished step in which that in-neighbour's terms were replaced.

    Fusion coefficients: every round message is a `RoundTerms` (U, V, c) with c the sender's
    coefficient vector (N values, c^(0) = e_sender), mixed with the same effective weights as
    U and V, so that U^(L)_i = sum_j [c_i^(L)]_j U^(0)_j whatever was missing. `coefficients`
    is the row of the last finished step (zeros if some neighbour sent no c).

    Rejoin: with ``rejoin=True`` a first measurement of a step k0 > 1 means that this sensor
    was restarted in a running network: steps are held until `on_neighbour_estimate` hands it
    an in-neighbour's posterior of a step s >= k0 - 1 (or `rejoin_fallback` gives x0, P0 at
    k0 - 1); it then continues at step s + 1 and `rejoined` is (source id or 0, s).
    ``hold=True`` queues measurements until `release` (the node's start barrier).

    Catching up: a running sensor left behind (a starved or paused process) has more than
    `catch_up` steps of measurements queued while its in-neighbours send rounds as far ahead.
    Its neighbours' messages of the backlog are gone or dropped as foreign, so it would run
    degraded at the rate for ever, never gaining. It drops the backlog (and the running step;
    counted ``dropped``) and rejoins as a restarted sensor does, at the neighbours' step;
    ``on_catch_up(last_finished, joining)`` tells the node to listen for their estimates.
    Both conditions are needed: a burst queues a backlog with the neighbours in step.
    """

    def __init__(self, filt, L, send_round, send_estimate, deadline=0.0,
                 clock=time.monotonic, max_ahead=64, rejoin=False, hold=False,
                 catch_up=32, on_catch_up=None):
        """Start idle, before step 1."""
        self.filt = filt
        self.sensor_id = filt.sensor_id
        self.L = int(L)
        self.neighbours = tuple(filt.neighbours)
        self._neighbour_set = frozenset(self.neighbours)
        self._send_round = send_round
        self._send_estimate = send_estimate
        self._auto = deadline if isinstance(deadline, AutoDeadline) else None
        self.deadline = self._auto.value if self._auto else float(deadline)
        self._clock = clock
        self.max_ahead = int(max_ahead)
        self.counters = Counters()
        self.step = 0             # step being run, or the last one finished
        self.rnd = 0              # the round whose terms are being collected
        self.busy = False
        self.finished = 0         # last step whose estimate was sent
        self._queued = 0          # last step whose measurement was accepted
        self._own = None
        self._round_started = 0.0
        self._pending = {}        # (step, rnd) -> {sender: (step, rnd, RoundTerms)}
        self._measurements = deque()
        N = filt.scenario.N
        self._unit = np.eye(N)[self.sensor_id - 1]
        self.coefficients = np.zeros(N)   # c_i^(L) of the last finished step
        self.missed = np.zeros(N)         # rounds each in-neighbour was left out, last step
        self._missed = np.zeros(N)        # the same, of the running step
        self.absent = {}          # in-neighbour -> None (absent) or the step it is back from
        self._heard = {}          # in-neighbour -> last step of any message from it
        self._expected = frozenset(self.neighbours)   # awaited in the running step
        self.hold = bool(hold)
        self.rejoin_enabled = bool(rejoin)
        self.joining = None       # first measurement step of a rejoin not yet initialised
        self.rejoined = None      # (source id or 0, step s) of the rejoin, once done
        self.used = (None, None, None)    # y, innovation, its covariance of the last step
        self.expect_from = 0      # timing: the earliest step the network can start at
        # Below max_ahead: the neighbours' traffic of the step it rejoins at is still kept.
        self.catch_up = min(int(catch_up), self.max_ahead // 2)
        self._on_catch_up = on_catch_up
        self._newest = {}         # in-neighbour -> newest step of its round messages

    @property
    def collecting(self):
        """Return the (step, round) whose messages are awaited next."""
        if self.busy:
            return (self.step, self.rnd)
        if self.joining is not None:
            # Rejoining at measurement step k0: it continues at some step >= k0, so the
            # neighbours' traffic from k0 on is buffered (not 'foreign' far beyond step 1).
            return (self.joining, 0)
        if self.finished == 0 and self.expect_from:
            # A time-triggered network starts at some step >= this one: a neighbour that
            # decided first may already send it, and it must be buffered, not dropped.
            return (self.expect_from, 0)
        return (self.finished + 1, 0)

    def buffered(self):
        """Return the number of buffered consensus messages."""
        return sum(len(slot) for slot in self._pending.values())

    def on_measurement(self, step, y):
        """Accept y of `step`; start it now, or queue it behind the running step."""
        if step <= self._queued:
            self.counters.inc('stale')
            return
        if (self.rejoin_enabled and self._queued == 0 and self.finished == 0 and step > 1
                and self.rejoined is None):
            # The network runs already: this sensor was (re)started in the middle of it.
            self.joining = step
            self._queued = step
            self._measurements.append((step, y))
            return
        if step > self._queued + 1 and self._queued > 0:
            # A measurement never arrived; the steps in between are skipped.
            self.counters.inc('dropped', step - self._queued - 1)
        self._queued = step
        self._measurements.append((step, y))
        self._catch_up()
        self._pump()

    def on_round(self, step, rnd, sender, terms):
        """Accept in-neighbour `sender`'s round-`rnd` `RoundTerms` (U, V[, c]) of `step`."""
        if sender not in self._neighbour_set or not 0 <= rnd < self.L:
            self.counters.inc('foreign')
            return
        key = (step, rnd)
        current = self.collecting
        if current[0] - 1 <= step <= current[0] + self.max_ahead:
            self._heard[sender] = max(self._heard.get(sender, 0), step)
            if sender in self.absent and self.absent[sender] is None:
                # Alive again: waited for from the next step that starts after this message.
                # Not on an older one: a neighbour steps behind would be waited for, missed
                # at the deadline and revived again, one deadline every step.
                running = self.step if self.busy else self.finished
                self.absent[sender] = max(step, running + 1)
        if step > self._newest.get(sender, 0):
            self._newest[sender] = step
            self._catch_up()
            current = self.collecting
        if key < current:
            self.counters.inc('stale')
            return
        if step > current[0] + self.max_ahead:
            self.counters.inc('foreign')
            return
        slot = self._pending.setdefault(key, {})
        if sender in slot:
            self.counters.inc('duplicate')
            return
        slot[sender] = (step, rnd, RoundTerms(*terms))
        if key != current or not self.busy:
            self.counters.inc('future')
            return
        if self._expected.issubset(slot):
            self._pump()

    def _catch_up(self):
        """Skip the backlog and rejoin when left behind (see the class docstring)."""
        ran = self.finished
        if not (self.catch_up > 0 and self.rejoin_enabled and self.joining is None and ran
                and self._queued - ran > self.catch_up):
            return
        # Every in-neighbour that is not gone must be that far ahead: a neighbour in step is
        # behind as well, and both catch up on their buffers (after a death everyone is
        # behind the plant, and a restarted sensor starts ahead of its neighbours).
        live = [self._newest.get(j, 0) for j in self.neighbours
                if not (j in self.absent and self.absent[j] is None)]
        if not live or min(live) - ran <= self.catch_up:
            return
        # At the step the neighbours are at, not at the newest measurement: on a loaded
        # machine the plant may be far ahead of everyone, and a neighbour's estimate of a
        # step it has not reached yet would never come.
        self.joining = min(self._queued, min(live))
        kept = deque((k, y) for k, y in self._measurements if k >= self.joining)
        self.counters.inc('dropped', len(self._measurements) - len(kept) + int(self.busy))
        self._measurements = kept
        self.busy = False
        self._own = None
        for key in [key for key in self._pending if key[0] < self.joining]:
            del self._pending[key]
        if self._on_catch_up is not None:
            self._on_catch_up(ran, self.joining)

    def on_neighbour_estimate(self, step, sender, x, P):
        """Initialise a rejoining sensor from in-neighbour `sender`'s posterior of `step`."""
        # Not while held: the start barrier can take seconds, and the copy must be of a step
        # the network is at when this sensor can take part.
        if (self.joining is None or self.hold or sender not in self._neighbour_set
                or step < self.joining - 1):
            return False
        self._rejoin(step, x, P, sender)
        return True

    def rejoin_fallback(self):
        """Initialise a rejoining sensor from x0, P0 at the step before its first measurement."""
        if self.joining is None:
            return False
        s = self.filt.scenario
        self._rejoin(self.joining - 1, s.x0, s.P0, 0)
        return True

    def _rejoin(self, step, x, P, source):
        self.filt.reset(x, P, step)
        self.joining = None
        self.rejoined = (int(source), int(step))
        self.finished = self.step = step
        self._queued = max(self._queued, step)
        self._measurements = deque((k, y) for k, y in self._measurements if k > step)
        for key in [key for key in self._pending if key[0] <= step]:
            del self._pending[key]
        self._pump()

    def start_at(self, step):
        """
        Begin a fresh run at `step` from x0, P0 (a time-triggered network's common start).

        Measurements of earlier steps are stale, and the first one is not taken for a rejoin.
        """
        self.filt.reset(self.filt.scenario.x0, self.filt.scenario.P0, step - 1)
        self.finished = self.step = self._queued = step - 1
        self._measurements = deque((k, y) for k, y in self._measurements if k >= step)
        self._pump()

    def release(self):
        """End the hold: start the queued steps (the start barrier has opened)."""
        self.hold = False
        self._pump()

    def check_deadline(self, now=None):
        """Complete the running round if it is overdue; return True if it did."""
        if not (self.busy and self.deadline > 0 and self.rnd < self.L):
            return False
        now = self._clock() if now is None else now
        if now - self._round_started <= self.deadline:
            return False
        key = (self.step, self.rnd)
        slot = self._pending.pop(key, {})
        missing = [j for j in self.neighbours if j in self._expected and j not in slot]
        self.counters.inc('dropped', len(missing))
        for j in missing:
            # Absent (not waited for, in this step or the next) until it speaks again: a
            # neighbour that died mid-step then costs one deadline, not one per step; a slow
            # one is waited for again from the step after its late message (on_round).
            self.absent[j] = None
        # Neither the absent nor the late are waited for in the rounds left of this step: a
        # neighbour that died after sending round r then costs one deadline, not L - r.
        self._expected = self._expected.difference(missing)
        self._mix(key, slot)
        self._pump()
        return True

    # The state machine ------------------------------------------------------------------

    def _pump(self):
        """Run everything that can run now: rounds whose inputs are complete, queued steps."""
        while True:
            if not self.busy:
                if not self._measurements or self.hold or self.joining is not None:
                    return
                self._begin(*self._measurements.popleft())
                continue
            if self.rnd == self.L:
                self._finish()
                continue
            key = (self.step, self.rnd)
            slot = self._pending.get(key, {})
            if not self._expected.issubset(slot):
                return
            # pop, not del: with nobody awaited (a leaf whose only neighbour is dead or late)
            # the round runs at once, and nothing of it may have been buffered.
            self._pending.pop(key, None)
            if not self._mix(key, slot):
                return

    def _begin(self, step, y):
        self.step = step
        self.rnd = 0
        self.busy = True
        for j, back in list(self.absent.items()):
            if back is not None and back <= step:
                del self.absent[j]
        self._expected = frozenset(j for j in self.neighbours if j not in self.absent)
        self._missed = np.zeros_like(self._unit)
        self._own = self.filt.begin_step(y)
        # What the step used, for its estimate: y (None: no measurement) and the innovation.
        self.used = (y,) + tuple(self.filt.innovation())
        self._round_started = self._clock()
        if self.L > 0:
            self._send_round(step, 0, self._own)

    def _mix(self, key, slot):
        """
        Mix the round `key` from `slot`; refuse (and count) terms tagged with other rounds.

        A neighbour not awaited (absent, or late at a deadline of this step) is replaced by the
        sensor's own terms: its weight is folded into the self weight, for U, V and c alike.
        """
        if any((s, r) != key for s, r, _ in slot.values()):
            self.counters.inc('mixed')
            return False
        own = self._own
        received = {self.sensor_id: own}
        left_out = False
        for j in self.neighbours:
            if j in slot and j in self._expected:
                received[j] = slot[j][2]
            else:
                received[j] = own
                self._missed[j - 1] += 1
                left_out = True
        if left_out:
            self.counters.inc('degraded')
        self._own = self.filt.mix_round(received)
        self.rnd += 1
        self.counters.inc('rounds')
        now = self._clock()
        if self._auto is not None and not left_out:
            self.deadline = self._auto.observe(now - self._round_started)
        self._round_started = now
        if self.rnd < self.L:
            self._send_round(self.step, self.rnd, self._own)
        return True

    def _finish(self):
        U, V, c = self._own.U, self._own.V, self._own.c
        x, P = self.filt.finish(U, V)
        # Unknown coefficients (a neighbour sent no c) are reported as zeros.
        self.coefficients = (np.zeros_like(self._unit) if c is None
                             else np.array(c, dtype=float))
        self.missed = self._missed
        self.busy = False
        self.finished = self.step
        self._own = None
        self._send_estimate(self.step, x, P, self.counters.as_dict())
