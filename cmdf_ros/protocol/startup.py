"""The start barrier: matched DDS endpoints and latched ready flags (no rclpy)."""

from dataclasses import dataclass
import time


class EndpointBarrier:
    """
    The start barrier over matched DDS endpoints.

    Each expectation is a description, a callable returning the current matched count (e.g.
    ``pub.get_subscription_count``) and the count required; optionally `absent`, a callable
    returning the peers that must be among the endpoint's and are not (yet), e.g. ``['the
    monitor']``: a count alone lets any tool on the topic stand in for a node of the network.
    """

    names_period = 0.25
    """Seconds between two checks of the named peers (graph queries cost, at N = 100)."""

    def __init__(self, clock=time.monotonic):
        """Start with no expectations (an empty barrier is ready)."""
        self._checks = []
        self._clock = clock
        self._named_at = None

    def expect(self, description, count, required, absent=None):
        """Require count() >= required, and no absent() peer, for the endpoint `description`."""
        self._checks.append((description, count, int(required), absent or _nobody))

    def missing(self):
        """Return 'description (have/need)' for every endpoint not yet matched, naming peers."""
        out = []
        for description, count, required, absent in self._checks:
            have = count()
            peers = absent()
            if have < required or peers:
                named = f'; not yet {" and ".join(peers)}' if peers else ''
                out.append(f'{description} ({have}/{required}{named})')
        return out

    def matched(self):
        """Tell whether every endpoint has its count of matches (no graph query)."""
        return all(count() >= required for _, count, required, _ in self._checks)

    def ready(self):
        """
        Tell whether every endpoint is matched, by every peer named.

        The counts are checked every time; the peers (graph queries) only once every count
        is met, and then at most every `names_period` seconds.
        """
        if not self.matched():
            return False
        now = self._clock()
        if self._named_at is not None and now - self._named_at < self.names_period:
            return False
        self._named_at = now
        return not any(absent() for _, _, _, absent in self._checks)


def _nobody():
    return []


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


@dataclass
class StartWait:
    """Progress of a start barrier: when it began and when it was last reported."""

    began: float
    reported: float
    timeout: float

    def overdue(self, now):
        """Tell whether the barrier waited longer than the timeout (0 = never)."""
        return self.timeout > 0 and now - self.began > self.timeout

    def report_due(self, now, every=5.0):
        """Tell (once per `every` seconds) whether the wait should be logged."""
        if now - self.reported >= every:
            self.reported = now
            return True
        return False


def start_wait(timeout):
    """Return a `StartWait` beginning now."""
    now = time.monotonic()
    return StartWait(began=now, reported=now, timeout=float(timeout))
