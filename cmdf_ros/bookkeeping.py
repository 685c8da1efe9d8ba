"""
Protocol state of the cmdf_ros nodes, as plain classes that never touch rclpy.

- `ConsensusDriver`: one sensor's steps and consensus rounds. It buffers consensus messages per
  (step, round), mixes round m + 1 only when every in-neighbour's round-m pair is in, keeps
  early messages of later rounds and steps, queues measurements that arrive while a step is
  still running, and counts everything unusual in `Counters`.
- `EndpointBarrier` and `ReadyFlags`: the start barrier (matched DDS endpoints, latched flags).
- `StepCollector` (the plant's lockstep) and `StepAssembler` (the monitor's per-step join).
- `ErrorStats`, `RateMeter`, `verdict`: what the monitor reports.

The nodes only decode messages, feed these classes and publish what they hand back, so the
whole protocol can be driven and tested without ROS.
"""

from collections import deque
import time

import numpy as np

COUNTER_NAMES = ('rounds', 'dropped', 'duplicate', 'stale', 'future', 'mixed', 'foreign',
                 'malformed', 'degraded')
"""
Per-sensor protocol counters, in the order of the ``counters`` segment of an estimate.

rounds: consensus rounds mixed. dropped: in-neighbour messages (or measurements) that never
came, replaced at the round deadline. duplicate: a second message for the same (step, round,
sender). stale: a message for a round (or a measurement for a step) already done. future:
messages that came early for a later round or step and were buffered (normal, not a fault).
mixed: a round whose buffered pairs carried another (step, round) than the one being mixed
(refused; impossible unless the buffering is broken). foreign: a sender that is not an
in-neighbour, a round >= L, or a step implausibly far ahead. malformed: messages that failed
to decode. degraded: rounds completed at the deadline without every in-neighbour.
"""

FAULT_COUNTERS = tuple(c for c in COUNTER_NAMES if c not in ('rounds', 'future'))
"""The counters that stay zero in normal operation."""

OK, WARN, ERROR = 0, 1, 2
"""Diagnostic levels, as in diagnostic_msgs/DiagnosticStatus."""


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
    neighbours, sensor_id). The driver calls ``send_round(step, rnd, (U, V))`` for rounds
    0..L-1 and ``send_estimate(step, x, P, counters)`` after the correction; both are called
    from inside `on_measurement`, `on_round` or `check_deadline`, in order.

    ``deadline`` > 0 (seconds, measured by ``clock``) lets `check_deadline` complete a round
    whose messages are overdue, using the sensor's own pair in place of each missing one (the
    missing weight moves to the sensor itself, so the weights still sum to 1); 0 waits forever.

    Liveness: an in-neighbour missing at a deadline is not waited for in the rest of the
    running step (so a neighbour dying mid-step costs one deadline, not one per round left).
    If no message of the running step came from it at all it is marked *absent*: from then on
    every round mixes without waiting for it (its weight folded into the self weight, counted
    as ``degraded``) until a message from it arrives, after which it is waited for again from
    the next step on (`absent`). `missed` is, per sensor id - 1, the number of rounds of the
    last finished step in which that in-neighbour's pair was replaced by the own one.

    Fusion coefficients: every round message is a triple (U, V, c) with c the sender's
    coefficient vector (N values, c^(0) = e_sender), mixed with the same effective weights as
    U and V, so that U^(L)_i = sum_j [c_i^(L)]_j U^(0)_j whatever was missing. `coefficients`
    is the row of the last finished step (zeros if some neighbour sent a plain pair (U, V)).

    Rejoin: with ``rejoin=True`` a first measurement of a step k0 > 1 means that this sensor
    was restarted in a running network: steps are held until `on_neighbour_estimate` hands it
    an in-neighbour's posterior of a step s >= k0 - 1 (or `rejoin_fallback` gives x0, P0 at
    k0 - 1); it then continues at step s + 1 and `rejoined` is (source id or 0, s).
    ``hold=True`` queues measurements until `release` (the node's start barrier).
    """

    def __init__(self, filt, L, send_round, send_estimate, deadline=0.0,
                 clock=time.monotonic, max_ahead=64, rejoin=False, hold=False):
        """Start idle, before step 1."""
        self.filt = filt
        self.sensor_id = filt.sensor_id
        self.L = int(L)
        self.neighbours = tuple(filt.neighbours)
        self._neighbour_set = frozenset(self.neighbours)
        self._send_round = send_round
        self._send_estimate = send_estimate
        self.deadline = float(deadline)
        self._clock = clock
        self.max_ahead = int(max_ahead)
        self.counters = Counters()
        self.step = 0             # step being run, or the last one finished
        self.rnd = 0              # the round whose pairs are being collected
        self.busy = False
        self.finished = 0         # last step whose estimate was sent
        self._queued = 0          # last step whose measurement was accepted
        self._own = None
        self._round_started = 0.0
        self._pending = {}        # (step, rnd) -> {sender: (step, rnd, pair)}
        self._measurements = deque()
        N = filt.scenario.N
        self._unit = np.eye(N)[self.sensor_id - 1]
        self.coefficients = np.zeros(N)   # c_i^(L) of the last finished step
        self.missed = np.zeros(N)         # rounds each in-neighbour was left out, last step
        self._missed = np.zeros(N)        # the same, of the running step
        self.absent = {}          # in-neighbour -> None (absent) or the step it is back from
        self._heard = {}          # in-neighbour -> last step of any message from it
        self._expected = frozenset(self.neighbours)   # awaited in the running step
        self._c_known = True
        self.hold = bool(hold)
        self.rejoin_enabled = bool(rejoin)
        self.joining = None       # first measurement step of a rejoin not yet initialised
        self.rejoined = None      # (source id or 0, step s) of the rejoin, once done

    @property
    def collecting(self):
        """Return the (step, round) whose messages are awaited next."""
        if self.busy:
            return (self.step, self.rnd)
        if self.joining is not None:
            # Rejoining at measurement step k0: it continues at some step >= k0, so the
            # neighbours' traffic from k0 on is buffered (not 'foreign' far beyond step 1).
            return (self.joining, 0)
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
        self._pump()

    def on_round(self, step, rnd, sender, pair):
        """Accept in-neighbour `sender`'s round-`rnd` pair of `step` (or triple (U, V, c))."""
        if sender not in self._neighbour_set or not 0 <= rnd < self.L:
            self.counters.inc('foreign')
            return
        key = (step, rnd)
        current = self.collecting
        if step <= current[0] + self.max_ahead:
            self._heard[sender] = max(self._heard.get(sender, 0), step)
            if sender in self.absent and self.absent[sender] is None:
                # Alive again: waited for from the next step that starts after this message.
                running = self.step if self.busy else self.finished
                self.absent[sender] = max(step, running + 1)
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
        slot[sender] = (step, rnd, pair)
        if key != current or not self.busy:
            self.counters.inc('future')
            return
        if self._expected.issubset(slot):
            self._pump()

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
            if self._heard.get(j, 0) < self.step:
                self.absent[j] = None         # nothing at all from it in this step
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
        self._c_known = True
        self._missed = np.zeros_like(self._unit)
        self._own = self.filt.begin_step(y) + (self._unit,)
        self._round_started = self._clock()
        if self.L > 0:
            self._send_round(step, 0, self._own)

    def _mix(self, key, slot):
        """
        Mix the round `key` from `slot`; refuse (and count) pairs tagged with other rounds.

        A neighbour not awaited (absent, or late at a deadline of this step) is replaced by the
        sensor's own triple: its weight is folded into the self weight, for U, V and c alike.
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
        c = None
        weights = self.filt.weights
        for j in sorted(weights):
            item = received[j]
            if len(item) < 3:
                self._c_known = False
                continue
            term = weights[j] * item[2]
            c = term if c is None else c + term
        self._own = self.filt.mix_round({j: item[:2] for j, item in received.items()}) + (c,)
        self.rnd += 1
        self.counters.inc('rounds')
        self._round_started = self._clock()
        if self.rnd < self.L:
            self._send_round(self.step, self.rnd, self._own)
        return True

    def _finish(self):
        x, P = self.filt.finish(*self._own[:2])
        c = self._own[2]
        self.coefficients = (np.array(c, dtype=float) if self._c_known and c is not None
                             else np.zeros_like(self._unit))
        self.missed = self._missed
        self.busy = False
        self.finished = self.step
        self._own = None
        self._send_estimate(self.step, x, P, self.counters.as_dict())


class EndpointBarrier:
    """
    The start barrier over matched DDS endpoints.

    Each expectation is a description, a callable returning the current matched count (e.g.
    ``pub.get_subscription_count``) and the count required.
    """

    def __init__(self):
        """Start with no expectations (an empty barrier is ready)."""
        self._checks = []

    def expect(self, description, count, required):
        """Require count() >= required for the endpoint `description`."""
        self._checks.append((description, count, int(required)))

    def missing(self):
        """Return 'description (have/need)' for every endpoint not yet matched."""
        out = []
        for description, count, required in self._checks:
            have = count()
            if have < required:
                out.append(f'{description} ({have}/{required})')
        return out

    def ready(self):
        """Tell whether every endpoint is matched."""
        return all(count() >= required for _, count, required in self._checks)


class ReadyFlags:
    """The ready flags the plant waits for: one per sensor id, and the monitor's."""

    def __init__(self, sensor_ids, monitor=True):
        """Expect the given sensor ids, and the monitor when `monitor`."""
        self._expected = {('sensor', int(i)) for i in sensor_ids}
        if monitor:
            self._expected.add(('monitor', 0))
        self._seen = set()

    def add(self, role, sender):
        """Record a flag ('sensor', id) or ('monitor', 0); return True if it was new."""
        key = (role, int(sender))
        if key not in self._expected or key in self._seen:
            return False
        self._seen.add(key)
        return True

    def complete(self):
        """Tell whether every expected flag is in."""
        return self._seen == self._expected

    def missing(self):
        """Return the names of the flags still missing, e.g. ['monitor', 'sensor 3']."""
        return sorted(role if role == 'monitor' else f'{role} {i}'
                      for role, i in self._expected - self._seen)


class _Evidence:
    """
    Since when each step's missing senders have all been gone without (the evidence rule).

    Shared by the plant's `StepCollector` and the monitor's `StepAssembler`: the evidence
    must hold for ``grace`` seconds before the missing senders count as down.
    """

    def __init__(self):
        """No step has evidence yet."""
        self._since = {}

    def __contains__(self, step):
        """Tell whether `step` has evidence that has not yet been acted on."""
        return step in self._since

    def held(self, step, accounted, now, grace):
        """Note whether every missing sender of `step` is `accounted` for; True after grace."""
        if not accounted:
            self._since.pop(step, None)
            return False
        return now - self._since.setdefault(step, now) >= grace

    def forget(self, step):
        """Drop `step`'s evidence."""
        self._since.pop(step, None)


class StepCollector:
    """
    Which senders have reported which steps (the plant's lockstep).

    `add` takes the ids the sender says it went without (``estimate.missed``); `settle` marks
    absent, and so completes, a step whose missing senders have all been gone without by
    senders that reported, for ``grace`` seconds (the evidence rule of `StepAssembler`).
    """

    def __init__(self, ids):
        """Expect every id in `ids` at every step."""
        self.ids = frozenset(int(i) for i in ids)
        self._seen = {}
        self._without = {}        # step -> ids some reporter went without
        self._evidence = _Evidence()
        self.absent = set()       # ids not waited for (silent past the estimate deadline)

    def add(self, step, sender, went_without=()):
        """Record `sender` at `step`; return True exactly when this completes the step."""
        if sender not in self.ids:
            return False
        # Any estimate brings an absent sensor back: it is waited for again.
        self.absent.discard(sender)
        got = self._seen.setdefault(step, set())
        if sender in got:
            return False
        got.add(sender)
        if went_without:
            self._without.setdefault(step, set()).update(went_without)
        return self.complete(step)

    def settle(self, step, now, grace):
        """
        Mark absent the senders missing from `step` once the evidence has held for `grace` s.

        Returns the ids marked absent (empty when there is no evidence yet, or not for long
        enough, or nobody is missing).
        """
        missing = self.ids - self.absent - self._seen.get(step, set())
        accounted = bool(missing) and missing <= self._without.get(step, set())
        if not self._evidence.held(step, accounted, now, grace):
            return set()
        self.mark_absent(missing)
        return missing

    def mark_absent(self, ids):
        """Stop waiting for `ids` until they report again; return True if `ids` was not empty."""
        ids = set(ids) & self.ids
        self.absent |= ids
        return bool(ids)

    def complete(self, step):
        """Tell whether every id that is not absent has reported `step`."""
        return (self.ids - self.absent).issubset(self._seen.get(step, ()))

    def missing(self, step):
        """Return the ids (absent ones included) that have not reported `step`, ascending."""
        return sorted(self.ids - self._seen.get(step, set()))

    def forget_through(self, step):
        """Drop the records of every step <= `step`."""
        for table in (self._seen, self._without):
            for k in [k for k in table if k <= step]:
                del table[k]
                self._evidence.forget(k)


class StepAssembler:
    """
    Join the truth and every sensor's estimate of each step, in step order (the monitor).

    A step is handed out when it is complete; or *settled*: its truth is in and every sensor
    missing from it is one that a sensor which did report says it went without
    (``left_out(estimate)``, the ids an estimate's sender replaced by its own pair at a round
    deadline, so the evidence is the sensors' own deadline), and that has stayed so for
    ``grace`` seconds (a neighbour of a dead sensor is itself late by about one deadline,
    and its own neighbours may give up on it a moment before it comes); or, with a timeout,
    when it has waited longer than the timeout since its first estimate arrived. The missing
    sensors are then absent. The truth does not start the clock: in rate mode the plant may
    run far ahead of the sensors, and a step is late only when some sensor has reported it and
    another has not.
    """

    def __init__(self, ids, left_out=None):
        """Expect estimates from every id in `ids`; `left_out` maps an estimate to ids."""
        self.ids = tuple(sorted(int(i) for i in ids))
        self._left_out = left_out
        self._evidence = _Evidence()
        self.next_step = 1
        self._truth = {}
        self._estimates = {}
        self._first = {}
        # id -> None (absent: not waited for) or the first step it is waited for again.
        self.absent = {}

    def _expected(self, step):
        return [i for i in self.ids
                if i not in self.absent or (self.absent[i] is not None
                                            and self.absent[i] <= step)]

    def _touch(self, step, now):
        self._first.setdefault(step, now)

    def add_truth(self, step, truth, now):
        """Store the truth of `step`; return 'ok', 'stale' or 'duplicate'."""
        if step < self.next_step:
            return 'stale'
        if step in self._truth:
            return 'duplicate'
        self._truth[step] = truth
        return 'ok'

    def add_estimate(self, step, sender, estimate, now):
        """Store a sensor's estimate of `step`; return 'ok', 'stale', 'duplicate', 'foreign'."""
        if sender not in self.ids:
            return 'foreign'
        if step < self.next_step:
            return 'stale'
        got = self._estimates.setdefault(step, {})
        if sender in got:
            return 'duplicate'
        got[sender] = estimate
        if sender in self.absent:
            back = self.absent[sender]
            self.absent[sender] = step if back is None else min(back, step)
        self._touch(step, now)
        return 'ok'

    def _settled(self, k, ests, now, grace):
        if self._left_out is None or k not in self._truth or not ests or now is None:
            return False
        missing = {i for i in self._expected(k) if i not in ests}
        return self._evidence.held(k, not missing - self.went_without(ests), now, grace)

    def settling(self):
        """Tell whether the next step waits only for the grace of its evidence to pass."""
        return self.next_step in self._evidence

    def went_without(self, ests):
        """Return the ids that some estimate of `ests` says its sender went without."""
        out = set()
        if self._left_out is not None:
            for est in ests.values():
                out.update(self._left_out(est))
        return out

    def pending_steps(self):
        """Return the steps with some estimate in, not yet handed out, ascending."""
        return sorted(self._first)

    def has_truth(self, step):
        """Tell whether the truth of `step` is in and the step not yet handed out."""
        return step in self._truth

    def pop_ready(self, now=None, timeout=None, grace=0.0):
        """Return [(step, truth or None, {sender: estimate})] ready in order, and forget them."""
        out = []
        while True:
            k = self.next_step
            ests = self._estimates.get(k, {})
            complete = k in self._truth and all(i in ests for i in self._expected(k))
            # Overdue when the oldest part waiting (of k or of a later step) is too old, so
            # that a step whose parts all went missing does not block the ones after it.
            overdue = (timeout is not None and now is not None and bool(self._first)
                       and now - min(self._first.values()) > timeout)
            if not complete and not overdue and not self._settled(k, ests, now, grace):
                return out
            if not complete:
                # Whoever is missing from an overdue step is not waited for any more, until
                # it reports again (then from the step it reported): one timeout, not one
                # per step, for a dead sensor.
                for i in self._expected(k):
                    if i not in ests:
                        self.absent[i] = None
            out.append((k, self._truth.pop(k, None), self._estimates.pop(k, {})))
            self._first.pop(k, None)
            self._evidence.forget(k)
            self.next_step += 1
            for i in [i for i, back in self.absent.items()
                      if back is not None and back < self.next_step]:
                del self.absent[i]


class ErrorStats:
    """
    Running error statistics of N sensors at once: MSE, NEES and empirical error covariance.

    Batched over the sensors so that the monitor pays one numpy call per step, not N.
    """

    def __init__(self, N, n):
        """Start empty for N sensors of state size n."""
        self.count = np.zeros(N, dtype=int)
        self._sum_sq = np.zeros(N)
        self._sum_nees = np.zeros(N)
        self._sum_nees_t = np.zeros(N)
        self._outer = np.zeros((N, n, n))

    def add(self, index, errors, sigma_f, sigma_t):
        """
        Add one step's errors e = x - x_hat of the sensors at 0-based `index` (M,).

        errors (M, n), sigma_f and sigma_t (M, n, n); returns the squared norms |e|^2 (M,).
        """
        index = np.asarray(index, dtype=int)
        e = np.asarray(errors, dtype=float)
        sq = np.einsum('ma,ma->m', e, e)
        nees = np.einsum('ma,ma->m', e, np.linalg.solve(sigma_f, e[..., None])[..., 0])
        nees_t = np.einsum('ma,ma->m', e, np.linalg.solve(sigma_t, e[..., None])[..., 0])
        self.count[index] += 1
        self._sum_sq[index] += sq
        self._sum_nees[index] += nees
        self._sum_nees_t[index] += nees_t
        self._outer[index] += np.einsum('ma,mb->mab', e, e)
        return sq

    def _mean(self, total):
        with np.errstate(invalid='ignore', divide='ignore'):
            return np.where(self.count > 0, total / np.maximum(self.count, 1), np.nan)

    @property
    def mse(self):
        """Return the mean |e|^2 of each sensor over its steps so far (NaN before the first)."""
        return self._mean(self._sum_sq)

    @property
    def nees(self):
        """Return the mean NEES e^T (Sigma^f)^-1 e (n for a consistent filter), per sensor."""
        return self._mean(self._sum_nees)

    @property
    def nees_t(self):
        """Return the mean e^T (Sigma^t)^-1 e (n when Sigma^t is the true error covariance)."""
        return self._mean(self._sum_nees_t)

    @property
    def empirical(self):
        """Return the time-averaged e e^T of each sensor (N, n, n)."""
        return self._mean(self._outer.reshape(len(self.count), -1).T).T.reshape(
            self._outer.shape)


class RateMeter:
    """Events per second over a sliding window."""

    def __init__(self, window=2.0):
        """Average over the last `window` seconds."""
        self.window = float(window)
        self._times = deque()

    def tick(self, now):
        """Record one event at time `now`."""
        self._times.append(now)
        self._trim(now)

    def _trim(self, now):
        while self._times and now - self._times[0] > self.window:
            self._times.popleft()

    def rate(self, now):
        """Return the events per second in the window ending at `now`."""
        self._trim(now)
        if len(self._times) < 2:
            return 0.0
        span = max(now - self._times[0], 1e-9)
        return (len(self._times) - 1) / span


def verdict(silent, sigma_f_error, sigma_f_rtol, overconfident, faults, relation='',
            health=''):
    """
    Return (level, message) of one sensor for /diagnostics.

    ERROR when silent (`silent` True, or a string saying why), numerically unhealthy
    (`health`: the problems found in its covariance or its indices) or when its reported
    Sigma^f differs from the analytic one by more than `sigma_f_rtol` (a consensus fault);
    WARN when the filter is overconfident (Sigma^t is not <= Sigma^f) or degraded (protocol
    fault counters not zero); else OK.
    """
    if silent:
        return ERROR, 'silent: ' + (silent if isinstance(silent, str)
                                    else 'no estimate within the timeout')
    if health:
        return ERROR, f'numerical: {health}'
    if sigma_f_error is not None and not sigma_f_error <= sigma_f_rtol:
        return ERROR, (f'inconsistent: reported Sigma^f differs from the analytic one by '
                       f'{sigma_f_error:.3g} (relative, tolerance {sigma_f_rtol:g})')
    if faults:
        shown = ', '.join(f'{k}={v}' for k, v in sorted(faults.items()))
        return WARN, f'degraded: {shown}'
    if overconfident:
        return WARN, f'overconfident: Sigma^t is not <= Sigma^f ({relation})'
    return OK, f'ok ({relation})' if relation else 'ok'


HEALTH_BITS = ('not finite', 'lost symmetry', 'not positive definite', 'growing without bound')
"""Bits of the ``health`` value a sensor sends with its estimate (bit 0 first; 0 = ok)."""

GROWTH_FACTOR = 2.0
"""
With an undetectable nominal model, Tr(P) above this factor times its smallest value so far
counts as growing without bound (the model says it will never stop).
"""


_HEALTH_KEYS = (('NaN', 1), ('square', 1), ('symmetry', 2), ('positive definite', 4),
                ('without bound', 8))


def health_text(bits):
    """Return the problems of a ``health`` bit mask joined by ', ' ('' for 0)."""
    return ', '.join(name for b, name in enumerate(HEALTH_BITS) if int(bits) >> b & 1)


class CovarianceWatch:
    """
    The numerical health of one covariance sequence (a sensor's P, or one analytic index).

    Each step `check` runs core.health.check_covariance (finite, symmetric, positive
    definite, Tr(P) / `reference_trace` below core.health.GROWTH_LIMIT) and, when the nominal
    model is known to be undetectable (`unseen`: the unseen unstable modes of F, from
    core.steady.unobservable_modes), reports growth as soon as Tr(P) exceeds `GROWTH_FACTOR`
    times its minimum so far: such a covariance never stops growing, and waiting for the
    absolute limit would take thousands of steps.
    """

    def __init__(self, reference_trace, unseen=(), name='P'):
        """Watch a covariance whose scale is `reference_trace` (e.g. Tr(P0))."""
        self.reference_trace = float(reference_trace)
        self.unseen = tuple(unseen)
        self.name = name
        self.min_trace = float('inf')

    def check(self, P):
        """Return (bits, text) for P: 0 and '' when healthy."""
        from .core.health import check_covariance

        h = check_covariance(P, reference_trace=self.reference_trace, name=self.name)
        bits = 0
        problems = list(h.problems)
        for text in problems:
            for key, bit in _HEALTH_KEYS:
                if key in text:
                    bits |= bit
        if bits & 1:
            return bits, '; '.join(problems)
        trace = float(np.trace(P))
        self.min_trace = min(self.min_trace, trace)
        if (self.unseen and not bits & 8 and trace > GROWTH_FACTOR * self.min_trace):
            shown = ', '.join(f'{m.real:g}' if abs(m.imag) < 1e-12 else f'{m:g}'
                              for m in self.unseen)
            problems.append(f'{self.name}: growing without bound (trace {trace:.4g}, '
                            f'{trace / self.min_trace:.3g} times its minimum; mode {shown} '
                            'of F is not seen by the fused measurements: Assumption 4 fails)')
            bits |= 8
        return bits, '; '.join(problems)
