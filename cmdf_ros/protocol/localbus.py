"""
Consensus rounds between the sensors of one process, handed over without DDS (no rclpy).

In a `sensor_group` process several sensors are neighbours of each other (ids next to each
other in a ring). Over DDS each of their round messages costs a serialization, a tag, a
write, a delivery into the executor, a check and a decode, per reader, although reader and
writer share the address space. `LocalBus` hands the `RoundTerms` object itself to the
reader's ``ConsensusDriver.on_round``: the same float64 arrays the wire would carry
bit for bit, and nothing else changes (the driver buffers, orders and counts them as it does
for DDS traffic). What leaves the process still goes over DDS.

Delivery is never synchronous: a driver sends its round from inside its own step, and a
neighbour answering at once would re-enter it. `post` queues and asks the executor (the
`schedule` callable, e.g. ``executor.create_task``) for one `drain`, which delivers in order
until the queue is empty, the rounds the deliveries cause included.
"""

from collections import deque


class LocalBus:
    """The in-process round traffic of the sensors `ids`."""

    def __init__(self, ids):
        """Serve the sensors `ids` (the sensors of this process)."""
        self.ids = frozenset(int(i) for i in ids)
        self._receivers = {}
        self._queue = deque()
        self._pending = False
        self.delivered = 0

    def join(self, sensor_id, on_round):
        """Register sensor `sensor_id`'s ``on_round(step, rnd, sender, terms)``."""
        if sensor_id not in self.ids:
            raise ValueError(f'sensor {sensor_id} is not on this bus ({sorted(self.ids)})')
        self._receivers[sensor_id] = on_round

    def post(self, sender, readers, step, rnd, terms, schedule):
        """Queue `sender`'s round `rnd` of `step` for each of `readers`; drain soon."""
        for j in readers:
            self._queue.append((j, step, rnd, sender, terms))
        if not self._pending and self._queue:
            self._pending = True
            schedule(self.drain)

    def drain(self):
        """Deliver everything queued, in order, including what the deliveries post."""
        try:
            while self._queue:
                j, step, rnd, sender, terms = self._queue.popleft()
                receiver = self._receivers.get(j)
                if receiver is not None:
                    receiver(step, rnd, sender, terms)
                    self.delivered += 1
        finally:
            self._pending = False
