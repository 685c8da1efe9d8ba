"""
A hostile participant for the bad-input test: floods a running CMDF network with bad traffic.

    python test/injector.py SCENARIO --count 3000 [--per-step M] [--seed S] [--timeout T]
        [--resume FILE]

It waits for the latched ready flag of every sensor before it subscribes (an extra reader on
a sensor's topic would otherwise satisfy that sensor's start barrier in place of the real
peer) and for the first real message before it creates its writers (a second writer on a
topic at the start is refused), then, on every new step it sees on the consensus topics,
publishes a batch of bad messages on ``s<i>/consensus`` and ``s<i>/measurement`` (RELIABLE +
KEEP_ALL, as the nodes subscribe) until `count` are out (replays of real traffic, sent on
top, are not counted). Every message is built with the
codecs of cmdf_ros.codec and then mutated, so a layout change flows through.

Only messages that a correct node must drop are sent (see docs/NETWORK.md, Bad input):
stale steps, replays of real messages (exact bytes), rounds >= L, steps far beyond the
plausible window, a sender that does not match the topic, NaN / Inf, wrong dims and labels,
truncated and padded bytes, garbage bytes, absurd sizes, topics of sensors that do not exist.
A well-formed message for a current or future step on a real sensor's topic is not sent in
that mode: without authentication it cannot be told from the real one.

    python test/injector.py SCENARIO --forge ...

sends exactly those to an authenticated network (codec.auth): well-formed consensus,
measurement and estimate messages of the current and next steps with plausible values
(U = N H^T (R^u)^-1 H, V and y near the real ones), on the real sensors' topics, untagged,
with a zero tag, tagged with another key, and real tagged messages moved to another sensor's
topic. An authenticated node must drop every one (counted forged).

With ``--resume FILE`` it creates FILE once its spies have matched every sensor's writers:
the test holds the plant before an early step (hold_steps) until then, so that a network
which starts sooner than this process cannot run its steps before the spies see any.

Prints one JSON object: the number of messages published per kind, and 'total'.
"""

import argparse
import array
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_msgs.msg import MultiArrayDimension  # noqa: E402

from cmdf_ros import codec  # noqa: E402
from cmdf_ros.codec.auth import Signer  # noqa: E402
from cmdf_ros.core.scenario import load_scenario  # noqa: E402
from cmdf_ros.nodes import common  # noqa: E402


class Injector(Node):
    """Publish bad traffic into the network of one scenario."""

    def __init__(self, scenario, count, seed, per_step, forge=False):
        """Wait for the sensors' ready flags; the endpoints come after."""
        super().__init__('injector', start_parameter_services=False)
        self.s = scenario
        self.forge = forge
        self.N, self.n, self.L = scenario.N, scenario.n, scenario.L
        self.count = count
        self.per_step = per_step
        self.only = ()
        self._next_sensor = 0
        self.rng = np.random.default_rng(seed)
        self.sent = {}
        self.k_seen = 0
        self.done = False
        # Forging: the real traffic is tagged; the spy reads it with tagged codecs.
        self.cons = codec.ConsensusCodec(self.n, self.N, tagged=forge)
        self.cons_plain = codec.ConsensusCodec(self.n, self.N)
        self.est = {s.id: codec.EstimateCodec(self.n, self.N, s.m, tagged=True)
                    for s in scenario.sensors}
        self.meas_tagged = {s.id: codec.MeasurementCodec(s.m, s.id, tagged=True)
                            for s in scenario.sensors}
        self.other_key = Signer(self.rng.bytes(32), 'not the run')
        self.real_last = {}
        self._own = set()       # our own messages come back to the spy: never take them as real
        self.cons_wide = codec.ConsensusCodec(self.n + 1, self.N)
        self.meas = {s.id: codec.MeasurementCodec(s.m, s.id) for s in scenario.sensors}
        self.meas_wide = {s.id: codec.MeasurementCodec(s.m + 1, s.id) for s in scenario.sensors}
        self.ready = set()
        self.ready_since = None
        self.sub_ready = self.create_subscription(Float64MultiArray, common.READY_TOPIC,
                                                  self._on_ready, common.LATCHED_READER)
        self.pubs_cons = {}
        self.pubs_meas = {}
        self.replay = []

    # Set-up ---------------------------------------------------------------------------------

    def _on_ready(self, msg):
        try:
            role, sender = codec.decode_ready(msg, self.N)[:2]
        except codec.CodecError:
            return
        if role == codec.ROLE_SENSOR:
            self.ready.add(sender)
        if len(self.ready) == self.N and not hasattr(self, 'subs'):
            self.ready_since = time.monotonic()
            self._create_spies()

    def _create_spies(self):
        qos = common.RELIABLE_ALL
        ids = range(1, self.N + 1)
        self.subs = [self.create_subscription(
            Float64MultiArray, common.sensor_topic(i, 'consensus'), self._spy(i, 'consensus'),
            qos, raw=True) for i in ids]
        self.subs += [self.create_subscription(
            Float64MultiArray, common.sensor_topic(i, 'measurement'),
            self._spy(i, 'measurement'), qos, raw=True) for i in ids]

    def spies_matched(self):
        """Tell whether every spy has found its sensor's (or the plant's) writer."""
        return bool(getattr(self, 'subs', None)) and all(
            sub.get_publisher_count() >= 1 for sub in self.subs)

    def _create_publishers(self):
        # Only once the network runs: every start barrier has passed, so these writers
        # cannot stand in for a real peer, nor count as a second plant or sensor there.
        qos = common.RELIABLE_ALL
        ids = range(1, self.N + 1)
        # N + 1 and N + 7: topics of sensors that do not exist (no node subscribes them).
        for i in list(ids) + [self.N + 1, self.N + 7]:
            self.pubs_cons[i] = self.create_publisher(
                Float64MultiArray, common.sensor_topic(i, 'consensus'), qos)
        for i in ids:
            self.pubs_meas[i] = self.create_publisher(
                Float64MultiArray, common.sensor_topic(i, 'measurement'), qos)
        self.pubs_est = {i: self.create_publisher(
            Float64MultiArray, common.sensor_topic(i, 'estimate'), qos) for i in ids}

    def _spy(self, i, leaf):
        def callback(raw):
            # Real traffic: remember it for replays, follow the step. Our own messages come
            # back too (same participant): those we sent (by their bytes) do not count; nor
            # what cannot be real (round >= L). The spies may match after the first steps.
            if hash(raw) in self._own:
                return
            if not self.pubs_cons:
                self._create_publishers()
            try:
                if leaf == 'consensus':
                    m = self.cons.decode(raw, i)
                    step, ok = m.step, m.rnd < self.L
                else:
                    step, ok = self.meas[i].decode(raw).step, True
            except codec.CodecError:
                return
            if not ok:
                return
            self.real_last[(leaf, i)] = raw
            if len(self.replay) < 4096:
                self.replay.append((leaf, i, raw))
            if leaf == 'consensus' and not self.done and self.pubs_cons:
                # At once: it often reaches a sensor still collecting that round (duplicate).
                self._send('replay_now', self.pubs_cons[i], raw)
            if step > self.k_seen:
                self.k_seen = step
                self._burst()
        return callback

    # Bad messages ---------------------------------------------------------------------------

    def _pair(self, n=None):
        n = self.n if n is None else n
        return self.rng.normal(size=(n, n)) * 1e3, self.rng.normal(size=n) * 1e3

    def _send(self, kind, pub, msg):
        if self.only and not any(kind.startswith(o) for o in self.only):
            return
        pub.publish(msg)
        if isinstance(msg, bytes):
            self._own.add(hash(msg))
        self.sent[kind] = self.sent.get(kind, 0) + 1

    def _consensus_kinds(self, j):
        """Yield (kind, message) of bad consensus traffic on the topic of sensor j."""
        k, L, N = self.k_seen, self.L, self.N
        U, V = self._pair()
        enc = self.cons.encode_raw
        if k >= 2:
            # Every sensor has finished step k - 1 (the plant only sent step k after that).
            yield 'stale', enc(int(self.rng.integers(1, k)), int(self.rng.integers(0, L)), j,
                               U, V)
        yield 'round_ge_L', enc(k, L + int(self.rng.integers(0, 3)), j, U, V)
        yield 'round_huge', enc(k, 10 ** 9, j, U, V)
        yield 'step_far_ahead', enc(k + 10 ** 6, 0, j, U, V)
        yield 'step_huge', enc(2.0 ** 60, 0, j, U, V)
        yield 'wrong_sender', enc(k + 1, 0, j % N + 1, U, V)
        yield 'sender_out_of_range', enc(k + 1, 0, N + 3, U, V)
        yield 'sender_zero', enc(k + 1, 0, 0, U, V)
        bad = U.copy()
        bad[0, 0] = np.nan
        yield 'nan', enc(k + 1, 0, j, bad, V)
        badv = V.copy()
        badv[-1] = np.inf
        yield 'inf', enc(k + 1, 0, j, U, badv)
        yield 'step_nan', enc(np.nan, 0, j, U, V)
        yield 'step_zero', enc(0, 0, j, U, V)
        yield 'step_fractional', enc(k + 1.5, 0, j, U, V)
        yield 'round_negative', enc(k + 1, -1, j, U, V)
        yield 'round_fractional', enc(k + 1, 0.5, j, U, V)
        yield 'sender_nan', enc(k + 1, 0, np.nan, U, V)
        wide = self.cons_wide.encode_raw(k + 1, 0, j, *self._pair(self.n + 1))
        yield 'wrong_dims', wide
        # Cut or padded bytes of a message that would be dropped anyway (round L), so that
        # even a lenient deserializer cannot turn them into a usable pair.
        raw = enc(k, L, j, U, V)
        yield 'truncated', raw[:-8]
        yield 'truncated_header', raw[:len(raw) // 3]
        yield 'padded', raw + b'\0' * 8
        msg = self.cons.encode(k + 1, 0, j, U, V)
        msg.layout.dim[1].label = 'X'
        yield 'wrong_label', msg
        msg = self.cons.encode(k + 1, 0, j, U, V)
        msg.layout.dim[1].size = 2 ** 31
        yield 'absurd_dim_size', msg
        msg = self.cons.encode(k + 1, 0, j, U, V)
        msg.layout.dim.append(MultiArrayDimension(label='extra', size=0, stride=0))
        yield 'extra_segment', msg
        msg = Float64MultiArray()
        yield 'empty', msg
        size = int(self.rng.integers(1, 400))
        yield 'garbage', self.rng.integers(0, 256, size=size, dtype=np.uint8).tobytes()
        yield 'garbage_cdr_header', (b'\x00\x01\x00\x00'
                                     + self.rng.integers(0, 256, size=size,
                                                         dtype=np.uint8).tobytes())
        if self.rng.random() < 0.05:
            # 100000 values where the layout says 3 + n*n + n + N (bytes appended after a
            # complete message would be ignored by the deserializer: a valid message).
            msg = self.cons.encode(k + 1, 0, j, U, V)
            msg.data = array.array('d', bytes(8 * 100000))
            yield 'absurd_size', msg

    def _measurement_kinds(self, i):
        """Yield (kind, message) of bad measurement traffic on the topic of sensor i."""
        k, N = self.k_seen, self.N
        m = self.s.sensors[i - 1].m
        y = self.rng.normal(size=m) * 1e3
        enc = self.meas[i].encode_raw
        if k >= 2:
            yield 'm_stale', enc(int(self.rng.integers(1, k)), y)
        yield 'm_step_far_ahead', enc(k + 10 ** 6, y)
        raw = bytearray(enc(k + 1, y))
        # The sender is header[1]: the double just after the prefix and the step.
        at = len(raw) - 8 * (m + 1)
        raw[at:at + 8] = np.float64(i % N + 1).tobytes()
        yield 'm_wrong_sender', bytes(raw)
        bad = y.copy()
        bad[0] = np.nan
        yield 'm_nan', enc(k + 1, bad)
        yield 'm_step_zero', enc(0, y)
        yield 'm_wrong_dims', self.meas_wide[i].encode_raw(k + 1, np.append(y, 1.0))
        yield 'm_truncated', enc(k + 10 ** 6, y)[:-4]
        size = int(self.rng.integers(1, 200))
        yield 'm_garbage', self.rng.integers(0, 256, size=size, dtype=np.uint8).tobytes()

    def _forged_kinds(self, j):
        """Yield (kind, topic leaf, message) of well-formed forged traffic for sensor j."""
        k, s = self.k_seen, self.s
        sen = s.sensors[j - 1]
        Rinv = np.linalg.inv(sen.R_nominal)
        U = s.N * sen.H.T @ Rinv @ sen.H
        y = sen.H @ self.rng.normal(size=self.n) * 3.0
        V = s.N * sen.H.T @ Rinv @ y
        topic = '/' + common.sensor_topic(j, 'consensus')
        for step in (k, k + 1):
            rnd = int(self.rng.integers(0, max(1, self.L)))
            tagged = self.cons.encode_raw(step, rnd, j, U, V)
            yield 'forged_untagged', 'consensus', self.cons_plain.encode_raw(step, rnd, j, U, V)
            yield 'forged_zero_tag', 'consensus', tagged
            yield 'forged_other_key', 'consensus', self.other_key.sign(topic, tagged)
            meas = self.meas_tagged[j].encode_raw(step + 1, y)
            yield 'forged_measurement', 'measurement', self.other_key.sign(
                '/' + common.sensor_topic(j, 'measurement'), meas)
            est = self.est[j].encode_raw(step, j, time.time(), np.zeros(self.n),
                                         s.P0, dict.fromkeys(codec.COUNTER_NAMES, 0))
            yield 'forged_estimate', 'estimate', self.other_key.sign(
                '/' + common.sensor_topic(j, 'estimate'), est)
        real = self.real_last.get(('consensus', j % self.N + 1))
        if real is not None:
            # A real message, valid on its own topic, moved to sensor j's.
            yield 'forged_moved', 'consensus', real

    def _burst(self):
        """Send one batch of every kind on every topic, and replays of real traffic."""
        if self.done:
            return
        if self.forge:
            pubs = {'consensus': self.pubs_cons, 'measurement': self.pubs_meas,
                    'estimate': self.pubs_est}
            for j in range(1, self.N + 1):
                for kind, leaf, msg in self._forged_kinds(j):
                    self._send(kind, pubs[leaf][j], msg)
            if self._bad() >= self.count:
                self.done = True
            return
        batch = self._bad() + self.per_step
        for _ in range(self.N * max(1, self.per_step)):
            if self._bad() >= batch:
                break
            j = self._next_sensor % self.N + 1
            self._next_sensor += 1
            for kind, msg in self._consensus_kinds(j):
                self._send(kind, self.pubs_cons[j], msg)
            for kind, msg in self._measurement_kinds(j):
                self._send(kind, self.pubs_meas[j], msg)
        U, V = self._pair()
        for i in (self.N + 1, self.N + 7):
            self._send('unknown_sensor_topic', self.pubs_cons[i],
                       self.cons.encode_raw(self.k_seen + 1, 0, min(i, self.N), U, V))
        # Replays: the exact bytes of real messages (duplicates or stale, never different).
        for leaf, i, raw in self.replay[-4 * self.N:]:
            pubs = self.pubs_cons if leaf == 'consensus' else self.pubs_meas
            self._send('replay_' + leaf, pubs[i], raw)
        if self._bad() >= self.count:
            self.done = True

    def _bad(self):
        """Return the number of bad messages sent so far (replays not counted)."""
        return sum(v for kind, v in self.sent.items() if not kind.startswith('replay'))


def main():
    """Run the injector until `count` messages are out or the network goes quiet."""
    ap = argparse.ArgumentParser()
    ap.add_argument('scenario')
    ap.add_argument('--count', type=int, default=3000)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--only', default='', help='comma-separated kind prefixes (debugging)')
    ap.add_argument('--per-step', type=int, default=60,
                    help='messages per step of the network (at least one sensor batch)')
    ap.add_argument('--timeout', type=float, default=120.0)
    ap.add_argument('--forge', action='store_true',
                    help='well-formed forged traffic for an authenticated network')
    ap.add_argument('--resume', default='',
                    help='file to create once the spies have matched (the plant\'s hold)')
    a = ap.parse_args()
    scenario = load_scenario(a.scenario)
    rclpy.init()
    node = Injector(scenario, a.count, a.seed, a.per_step, forge=a.forge)
    node.only = tuple(k for k in a.only.split(',') if k)
    executor = common.make_executor()
    executor.add_node(node)
    end = time.monotonic() + a.timeout
    last_step, last_change = 0, time.monotonic()
    try:
        while time.monotonic() < end and not node.done:
            executor.spin_once(timeout_sec=0.1)
            if a.resume and node.spies_matched():
                open(a.resume, 'w').close()
                a.resume = ''
            if node.k_seen != last_step:
                last_step, last_change = node.k_seen, time.monotonic()
            elif last_step and time.monotonic() - last_change > 5.0:
                break                               # the network has finished
            elif not last_step and node.ready_since is not None and (
                    time.monotonic() - node.ready_since > 30.0):
                break                               # ready, but no traffic ever seen
        for pub in (list(node.pubs_cons.values()) + list(node.pubs_meas.values())
                    + list(getattr(node, 'pubs_est', {}).values())):
            pub.wait_for_all_acked(rclpy.duration.Duration(seconds=2.0))
    finally:
        print(json.dumps({'total': sum(node.sent.values()), 'k_seen': node.k_seen,
                          'kinds': node.sent}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
