"""
Which sensors have reported which steps: the plant's lockstep and the monitor's join.

`StepCollector` (the plant) and `StepAssembler` (the monitor) share the evidence rule
(`_Evidence`): a step missing only sensors that the reporting sensors say they went without
is settled once that has held for a grace period.
"""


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
        # id -> None: not waited for (silent past the deadline) until it reports again; the
        # same meaning as `absent` of StepAssembler and ConsensusDriver, where a value can
        # also be the step from which the id is waited for again.
        self.absent = {}

    def add(self, step, sender, went_without=()):
        """Record `sender` at `step`; return True exactly when this completes the step."""
        if sender not in self.ids:
            return False
        # Any estimate brings an absent sensor back: it is waited for again.
        self.absent.pop(sender, None)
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
        missing = self.ids - self.absent.keys() - self._seen.get(step, set())
        accounted = bool(missing) and missing <= self._without.get(step, set())
        if not self._evidence.held(step, accounted, now, grace):
            return set()
        self.mark_absent(missing)
        return missing

    def finished_rounds(self, step, neighbours):
        """
        Return the senders missing from `step` whose every neighbour has reported it.

        Without going without them, those neighbours had all their rounds: such a sender got
        as far as its correction, and a live one's estimate follows at once (one that died
        there leaves no other trace in `step`). `neighbours` maps an id to its neighbours.
        """
        seen = self._seen.get(step, set())
        return {i for i in self.ids - self.absent.keys() - seen
                if neighbours.get(i) and set(neighbours[i]) <= seen}

    def mark_absent(self, ids):
        """Stop waiting for `ids` until they report again; return True if `ids` was not empty."""
        ids = set(ids) & self.ids
        self.absent.update(dict.fromkeys(ids))
        return bool(ids)

    def complete(self, step):
        """Tell whether every id that is not absent has reported `step`."""
        return (self.ids - self.absent.keys()).issubset(self._seen.get(step, ()))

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

    def __init__(self, ids, left_out=None, truth=True):
        """
        Expect estimates from every id in `ids`; `left_out` maps an estimate to ids.

        With ``truth=False`` (real sensors: there is no plant) a step needs no truth.
        """
        self.ids = tuple(sorted(int(i) for i in ids))
        self._left_out = left_out
        self._needs_truth = bool(truth)
        self._evidence = _Evidence()
        self.next_step = 1
        self._truth = {}
        self._estimates = {}
        # step -> the ids its estimates went without, kept as they come: one left_out per
        # estimate, not one per estimate every time one comes (O(N^2) a step at N = 100).
        self._without = {}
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
        if self._left_out is not None:
            left = self._left_out(estimate)
            if left:
                self._without.setdefault(step, set()).update(left)
        if sender in self.absent:
            back = self.absent[sender]
            self.absent[sender] = step if back is None else min(back, step)
        self._touch(step, now)
        return 'ok'

    def _settled(self, k, ests, now, grace):
        if self._left_out is None or not self.has_truth(k) or not ests or now is None:
            return False
        if not self._without:
            # Nobody went without anyone (normal operation): the missing sensors (some are,
            # the step is not complete) are unexplained. Asked at every estimate that comes,
            # so not the O(N) set of them each time (O(N^2) a step at N = 100).
            return self._evidence.held(k, False, now, grace)
        missing = {i for i in self._expected(k) if i not in ests}
        unexplained = missing - self._without.get(k, set())
        if unexplained:
            # A sensor that died after its last round of k but before its estimate left no
            # trace in k; its neighbours go without it in k + 1: evidence for k too.
            for later, left in self._without.items():
                if later > k:
                    unexplained -= left
        return self._evidence.held(k, not unexplained, now, grace)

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
        """Tell whether the truth of `step` is in (or not needed) and the step not handed out."""
        return step in self._truth or not self._needs_truth

    def begin(self, step):
        """Start at `step` (a time-triggered network's first step): nothing before it counts."""
        self.next_step = int(step)
        for table in (self._truth, self._estimates, self._without, self._first):
            for k in [k for k in table if k < step]:
                del table[k]

    def pop_ready(self, now=None, timeout=None, grace=0.0):
        """Return [(step, truth or None, {sender: estimate})] ready in order, and forget them."""
        out = []
        while True:
            k = self.next_step
            ests = self._estimates.get(k, {})
            # Fewer estimates than sensors waited for at least: not complete (no O(N) check
            # on every estimate that comes).
            complete = (len(ests) >= len(self.ids) - len(self.absent) and self.has_truth(k)
                        and all(i in ests for i in self._expected(k)))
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
            self._without.pop(k, None)
            self._evidence.forget(k)
            self.next_step += 1
            for i in [i for i, back in self.absent.items()
                      if back is not None and back < self.next_step]:
                del self.absent[i]
