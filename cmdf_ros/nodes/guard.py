"""
What keeps a network to itself: authenticated traffic, one scenario, one node per role.

`NetworkGuard` is mixed into every cmdf_ros node (nodes.common.CmdfNode):

- with ``auth_key_file`` set, `signed` tags what the node publishes and `authentic` checks
  what it receives (codec.auth); what fails is logged (throttled, naming the topic) and
  counted by the caller as forged;
- every ready flag carries core.fingerprint of the node's scenario; `read_flag` compares it
  with its own and, when it differs, `abort` stops every node of the network (a latched
  ``abort`` message naming the sender and the parts that differ);
- at the start barrier, a topic in `exclusive` with more than one publisher (a second
  plant, a second sensor with one id) makes this node refuse to start, naming the nodes;
  and `absent_readers` names the nodes of the network an endpoint still waits for, so that
  a tool reading a topic cannot stand in for the plant, the monitor or a neighbour;
- the plant and the monitor (`gives_up_for_all`) abort the network when they give up, so
  that no sensor waits for ever.
"""

import time

from rclpy._rclpy_pybind11 import RCLError
from std_msgs.msg import String

from ..codec import CodecError
from ..codec import decode_ready
from ..codec.auth import AuthKeyError
from ..codec.auth import load_key
from ..codec.auth import Signer
from ..core.fingerprint import differences
from ..core.fingerprint import fingerprint
from .logthrottle import LogThrottle

NAME_WAIT = 1.0
"""Seconds the two-publisher check waits at most for the node names of the publishers."""

UNKNOWN_NAME = '_NODE_NAME_UNKNOWN_'
"""rmw's node name of an endpoint whose node it has not learnt yet."""

ABORT_TOPIC = 'abort'
ABORT_LINGER = 30.0
"""
Seconds an aborting node waits at most for the others to match its abort message.

It waits only as long as some node of the network has not matched the topic yet: on a
loaded machine the monitor (scipy at start) can come up 10 s after the others.
"""


class NetworkGuard:
    """The guard of one node; `guard_setup` runs once its parameters are read."""

    gives_up_for_all = False
    """Whether this node's start timeout stops every node (the plant, the monitor)."""

    def guard_setup(self):
        """Load the key (ParamError naming the file), create the abort topic's endpoints."""
        from .common import LATCHED, LATCHED_READER, ParamError

        self.signer = None
        if self.cfg.auth_key_file:
            try:
                self.signer = Signer(load_key(self.cfg.auth_key_file), self.cfg.run_id)
            except AuthKeyError as err:
                raise ParamError('auth_key_file', str(err)) from None
        self.throttled = LogThrottle(self.get_logger())
        self._forged_topics = {}
        self._aborting = None
        self._sensors_seen = set()
        self._barrier_open = None
        self._names_since = None
        self._topics = {}                # publisher: its resolved topic name (`signed`)
        # (topic, by_name): topics that must have one publisher at the start; by_name counts
        # node names, not endpoints (a killed sensor's endpoints linger in the graph for
        # seconds, under the name its restart has too).
        self.exclusive = []
        self.pub_abort = self.create_publisher(String, ABORT_TOPIC, LATCHED)
        self.create_subscription(String, ABORT_TOPIC, self._on_abort, LATCHED_READER)

    @property
    def fingerprint(self):
        """Return core.fingerprint of the scenario with the L this node runs (if any)."""
        L = getattr(self, 'L', None)
        return fingerprint(self.scenario if L is None else self.scenario.with_L(L),
                           runs_L=L is not None)

    def read_flag(self, msg):
        """
        Decode a ready flag; None when it is unreadable (logged) or not of this network.

        A flag whose scenario differs (core.fingerprint) stops every node: this one aborts,
        naming the sender and the parts that differ.
        """
        N = self.scenario.N
        try:
            flag = decode_ready(msg, N)
        except CodecError as err:
            if err.field == 'fingerprint':
                self.abort(f'a ready flag from {err.problem}: {self.get_name()} runs '
                           f'{self.cfg.scenario}')
            else:
                self.throttled('flag', 'warning', str(err))
            return None
        differ = differences(self.fingerprint, flag.fingerprint)
        if differ:
            who = f'sensor {flag.sender}' if flag.sender else 'the monitor'
            self.abort(f'the scenario of {who} differs from that of {self.get_name()} '
                       f'({self.cfg.scenario}) in {", ".join(differ)}')
            return None
        return flag

    def abort(self, reason):
        """Stop every node of the network: publish `reason` on `abort`, exit with status 1."""
        if self.done.done() or self._aborting is not None:
            return
        self.get_logger().error(f'stopping the network: {reason}')
        self.pub_abort.publish(String(data=f'{self.get_name()}: {reason}'))
        # Latched, but only while this node lives: it stays until every node of the network
        # has matched the topic, or ABORT_LINGER has passed, so that a node still starting up
        # (the monitor is the slowest) hears it too.
        self._aborting = (time.monotonic(), self.wall_timer(0.05, self._linger))

    def _audience(self):
        """
        Return how many nodes an abort waits for: the sensors there are, monitor and plant.

        A sensor is there once its estimate topic has had a publisher in the graph (one that
        never came, e.g. the reason for a start timeout, is not waited for); the monitor and
        the plant (plant mode) always are: they may be starting still.
        """
        from .common import sensor_topic

        seen = self._sensors_seen
        seen.update(j for j in range(1, self.scenario.N + 1) if j not in seen
                    and self.nodes_on(sensor_topic(j, 'estimate'), publishers=True))
        return len(seen) + 1 + int(self.scenario.timing is None)

    def _linger(self):
        from .common import flush

        began, timer = self._aborting
        if (self.pub_abort.get_subscription_count() >= self._audience()
                or time.monotonic() - began > ABORT_LINGER):
            self.destroy_timer(timer)
            flush(self.pub_abort)
            self.stop(1)

    def _on_abort(self, msg):
        if self.done.done() or msg.data.startswith(f'{self.get_name()}: '):
            return
        self.get_logger().error(f'stopped by {msg.data}')
        # Passed on (latched): a node that has not matched the first sender yet gets it from
        # any of those that did.
        self.pub_abort.publish(msg)
        from .common import flush

        flush(self.pub_abort)
        self.stop(1)

    def give_up(self, text):
        """Stop after a failed start: the plant and the monitor stop every node with them."""
        if self.gives_up_for_all:
            # Without the plant or the monitor the sensors would wait for ever.
            self.abort(text)
        else:
            self.get_logger().error(text)
            self.stop(1)

    exclusive_settle = 0.0
    """Seconds the barrier stays open before the two-publisher check (discovery may lag)."""

    def duplicates_settled(self, now):
        """
        Tell whether `exclusive_settle` s have passed since this node's endpoints all matched.

        From then, not from the start: that this node found every reader it waits for does
        not mean it has found another node's writer (a missed announcement costs about a
        second), so the check gets its own time after that. Nor from the whole barrier's
        opening: the plant's also waits for every node's ready flag, which says nothing of
        another node's writers, and the settle then added its 0.5 s to every start.
        """
        if self.exclusive_settle <= 0:
            return True
        if self._barrier_open is None:
            if not self.barrier.matched():
                return False
            self._barrier_open = now
        return now - self._barrier_open >= self.exclusive_settle

    def names_known(self, now):
        """
        Tell whether every publisher of an exclusive topic has a node name (or NAME_WAIT s passed).

        rmw learns the names after the endpoints (from ros_discovery_info, a transient-local
        topic that a late reader gets on a heartbeat): checked at once, a node's lingering
        writer and its own would count as two nodes, or the refusal could name none (seen in
        CI: both publishers of s1/measurement unnamed in sensor 1's graph).
        """
        if self._names_since is None:
            self._names_since = now
        return now - self._names_since >= NAME_WAIT or not any(
            name.endswith('/' + UNKNOWN_NAME) for topic, _ in self.exclusive
            for name in self.nodes_on(topic, publishers=True))

    def refuse_duplicates(self):
        """At the start: refuse to run (status 1) if an exclusive topic has two publishers."""
        problem = self._two_publishers()
        if problem:
            self.refuse_start(problem)
        return bool(problem)

    def _two_publishers(self):
        """Return the problem of an exclusive topic with more than one publisher, or ''."""
        for topic, by_name in self.exclusive:
            name = self.resolve_topic_name(topic)
            nodes = self.nodes_on(topic, publishers=True)
            if len(set(nodes) if by_name else nodes) > 1:
                return (f'{name} has {len(nodes)} publishers at the start: nodes '
                        f'{" and ".join(sorted(nodes))} (a second node of the same role on '
                        'this domain and namespace?)')
        return ''

    def nodes_on(self, topic, publishers):
        """Return the full names (namespace/name) of the nodes publishing or reading `topic`."""
        name = self.resolve_topic_name(topic)
        infos = (self.get_publishers_info_by_topic(name) if publishers
                 else self.get_subscriptions_info_by_topic(name))
        return ['/' + '/'.join(p for p in (i.node_namespace.strip('/'), i.node_name) if p)
                for i in infos]

    def absent_readers(self, topic, roles):
        """
        Return a callable for EndpointBarrier.expect: the `roles` that do not read `topic`.

        A role is (who, own): the node of the network that alone publishes topic `own` (the
        monitor the indices, the plant s<i>/measurement, sensor j s<j>/estimate; a tuple of
        topics: any of those nodes), whatever it is named; it is there when one of its nodes
        also has a reader on `topic`.
        """
        def absent():
            readers = set(self.nodes_on(topic, publishers=False))
            out = []
            for who, own in roles:
                nodes = {n for t in ((own,) if isinstance(own, str) else own)
                         for n in self.nodes_on(t, publishers=True)}
                if not nodes & readers:
                    out.append(f'{who} ({", ".join(sorted(nodes))})' if nodes else who)
            return out
        return absent

    @property
    def tagged(self):
        """Tell whether this node's cmdf messages carry authentication tags."""
        return self.signer is not None

    def signed(self, publisher, raw):
        """Return serialized `raw` (of a tagged codec) signed for `publisher`'s topic."""
        if self.signer is None:
            return raw
        # The resolved name, asked of rcl once per publisher (the hot path of every round).
        topic = self._topics.get(publisher)
        if topic is None:
            topic = self._topics[publisher] = publisher.topic_name
        return self.signer.sign(topic, raw)

    def send(self, publisher, msg):
        """
        Publish; a failed publish is logged (throttled) and dropped, never a crash.

        Fast DDS refuses a sample when a KEEP_ALL writer's history is full (a reader that
        stopped acknowledging, e.g. a process killed mid-run): the receivers then miss it,
        and their round deadline or the monitor's evidence rule covers the loss.
        """
        try:
            publisher.publish(msg)
        except RCLError as err:
            self.throttled('publish', 'error', f'{publisher.topic_name}: a message could not be '
                           f'published and is lost ({str(err).splitlines()[0]})')

    def authentic(self, topic, raw):
        """
        Tell whether serialized `raw` on the resolved `topic` may be decoded.

        Without a key everything may; with one, a missing or wrong tag is logged (throttled,
        naming the topic) and counted in `forged` (by topic), and the message is not used.
        """
        if self.signer is None or self.signer.verify(topic, raw):
            return True
        self._forged_topics[topic] = self._forged_topics.get(topic, 0) + 1
        self.throttled(
            'forged', 'warning',
            f'{topic}: dropped a message without a valid authentication tag (forged, or '
            f'another key or run id; {self._forged_topics[topic]} so far)')
        return False
