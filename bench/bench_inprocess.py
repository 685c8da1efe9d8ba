#!/usr/bin/env python3
"""
The Python of a network's step without DDS: the sensors' and the monitor's, in one process.

    python bench/bench_inprocess.py [--steps 2000] [--ring N] [--no-check] [--profile]

case5's network (N = 5, L = 5; F = 0.9 so that any number of steps stays finite), or with
``--ring N`` bench_scale's N-sensor ring (test_scale's generator, L = 2), run in this
process with the classes the nodes use, called as the nodes call them: per sensor and step
the measurement verified and decoded, the rounds encoded, signed, verified and decoded
(codec, codec.auth), the driver and filter (protocol.consensus, core.cmdf), the covariance
check and the estimate encoded and signed (the plant's messages are made before the clock
runs); per step the monitor verifies and decodes every
estimate, decodes the truth and runs MonitorCore with the consistency check (protocol.datacheck,
as the monitor's defaults; `--no-check`: without) and writes the record row (to /dev/null).
What DDS and rclpy add (taking, dispatching and publishing each sample) is not here: that
is the difference to bench_network's CPU per step. Prints microseconds per sensor and step
and per monitor step; `--profile` adds cProfile's top functions of both.
"""

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

from bench_flood import stable_case5  # noqa: E402
from cmdf_ros import codec  # noqa: E402
from cmdf_ros.codec.auth import Signer  # noqa: E402
from cmdf_ros.core.cmdf import SensorFilter  # noqa: E402
from cmdf_ros.core.indices import phi_f_of  # noqa: E402
from cmdf_ros.core.scenario import load_scenario  # noqa: E402
from cmdf_ros.core.simulate import simulate  # noqa: E402
from cmdf_ros.nodes.monitor_params import MonitorParams  # noqa: E402
from cmdf_ros.nodes.params import AUTO_DEADLINE_CAP, round_deadline  # noqa: E402
from cmdf_ros.nodes.sensor_params import SensorParams  # noqa: E402
from cmdf_ros.protocol.consensus import ConsensusDriver  # noqa: E402
from cmdf_ros.protocol.deadline import AutoDeadline  # noqa: E402
from cmdf_ros.protocol.health import covariance_watch  # noqa: E402
from cmdf_ros.protocol.monitoring import MonitorCore  # noqa: E402
from cmdf_ros.protocol.record import RecordWriter  # noqa: E402


def verified(signer, topic, raw):
    """Return `raw` if its tag is right for `topic` (as the nodes check, not an assert)."""
    if not signer.verify(topic, raw):
        raise RuntimeError(f'{topic}: a message failed authentication')
    return raw


def deadline(s):
    """Return the sensor's default round deadline, as nodes.sensor builds it (auto)."""
    setting = SensorParams().round_deadline
    seconds = round_deadline(setting, s)
    return AutoDeadline(seconds, cap=max(AUTO_DEADLINE_CAP, seconds)) if setting < 0 else seconds


class Network:
    """The sensors and the monitor of one scenario, their messages passed as signed bytes."""

    def __init__(self, s, steps, check, seed=1):
        """Build every sensor's driver and codecs and the monitor; simulate the steps."""
        self.s, N, n = s, s.N, s.n
        self.truth, self.meas = simulate(s, steps, seed)
        self.signer = Signer(bytes(range(32)), 'bench')
        self.consensus = codec.ConsensusCodec(n, N, tagged=True)
        m = [sen.m for sen in s.sensors]
        self.estimate = {i: codec.EstimateCodec(n, N, m[i - 1], tagged=True)
                         for i in range(1, N + 1)}
        self.measurement = {i: codec.MeasurementCodec(m[i - 1], i, tagged=True)
                            for i in range(1, N + 1)}
        self.truth_codec = codec.TruthCodec(n, m)       # the truth carries no tag
        # The plant's side, encoded and signed before the clock runs.
        self.measured = [[self.signer.sign(f'/s{i}/measurement', self.measurement[i].encode_raw(
            k, self.meas[k - 1][i - 1])) for i in range(1, N + 1)] for k in range(1, steps + 1)]
        self.truths = [self.truth_codec.encode_raw(k, self.truth[k], self.meas[k - 1])
                       for k in range(1, steps + 1)]
        self.last_good, self.faults_logged = {}, {}
        self.drivers, self.watches, self.queue, self.out = {}, {}, [], []
        for i in range(1, N + 1):
            f = SensorFilter(s, i, s.L)
            self.drivers[i] = ConsensusDriver(f, s.L, self._sender(i), self._estimator(i),
                                              deadline=deadline(s), rejoin=True)
            self.watches[i] = covariance_watch(s, phi_f_of(s, i, s.L), 'P')
        self.readers = {i: [j for j in self.drivers if i in self.drivers[j].neighbours]
                        for i in self.drivers}
        datacheck = MonitorParams().data_check(s, lambda *a: None) if check else None
        self.monitor = MonitorCore(s, steps, record=True, check=datacheck)
        self.monitor.start(0.0)
        self.record = RecordWriter(os.devnull)
        self.t_sensors = self.t_monitor = 0.0

    def _sender(self, i):
        topic = f'/s{i}/consensus'

        def send(step, rnd, terms):
            raw = self.signer.sign(topic, self.consensus.encode_raw(step, rnd, i, *terms))
            self.queue.extend((j, i, topic, raw) for j in self.readers[i])
        return send

    def _estimator(self, i):
        topic = f'/s{i}/estimate'

        def send(step, x, P, counters):
            driver = self.drivers[i]
            health, _ = self.watches[i].check(P)
            health |= 0 if np.all(np.isfinite(x)) else 1
            self.last_good[i] = (np.array(x), np.array(P))
            y, nu, S = driver.used
            self.out.append((i, topic, self.signer.sign(topic, self.estimate[i].encode_raw(
                step, i, time.time(), x, P, counters, driver.coefficients, (0, 0), health,
                driver.missed, y=y, y_stamp=None, innovation=nu, innovation_cov=S))))
            faults = driver.counters.faults()
            if faults != self.faults_logged.get(i):
                self.faults_logged[i] = faults
        return send

    def run(self, first, last):
        """Run steps first..last; add the seconds of each side to t_sensors, t_monitor."""
        for k in range(first, last + 1):
            t0 = time.perf_counter()
            for i in range(1, self.s.N + 1):
                raw = verified(self.signer, f'/s{i}/measurement', self.measured[k - 1][i - 1])
                got = self.measurement[i].decode(raw)
                self.drivers[i].on_measurement(got.step, got.y)
            while self.queue:
                j, i, topic, raw = self.queue.pop(0)
                m = self.consensus.decode(verified(self.signer, topic, raw), i)
                self.drivers[j].on_round(m.step, m.rnd, m.sender, (m.U, m.V, m.c, m.flat))
            t1 = time.perf_counter()
            rows = self.monitor.add_truth(self.truth_codec.decode(self.truths[k - 1]), 0.0)
            for i, topic, raw in self.out:
                rows += self.monitor.add_estimate(
                    self.estimate[i].decode(verified(self.signer, topic, raw), i), 0.0)
            self.out.clear()
            for res in rows:
                self.record.write(res.row)
            t2 = time.perf_counter()
            self.t_sensors += t1 - t0
            self.t_monitor += t2 - t1


def main():
    """Run the benchmark; print microseconds per sensor step and per monitor step."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--steps', type=int, default=2000)
    ap.add_argument('--ring', type=int, default=0, metavar='N',
                    help="bench_scale's N-sensor ring at L = 2 instead of case5")
    ap.add_argument('--no-check', action='store_true', help='the monitor without datacheck')
    ap.add_argument('--profile', action='store_true', help='cProfile the second half')
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if a.ring:
            sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'test'))
            from test_scale import scale_scenario

            s = load_scenario(scale_scenario(os.path.join(tmp, 'ring.yaml'), a.ring, 2,
                                             a.steps))
        else:
            s = load_scenario(stable_case5(os.path.join(tmp, 'case5_stable.yaml'))).with_L(5)
    net = Network(s, a.steps, not a.no_check)
    warm = min(100, a.steps // 4)
    half = a.steps // 2
    net.run(1, warm)
    net.t_sensors = net.t_monitor = 0.0
    net.run(warm + 1, half)
    steps = half - warm
    print(f'N = {s.N}, L = {s.L}, {steps} steps: sensors {1e6 * net.t_sensors / steps / s.N:.0f}'
          f' us per sensor and step, monitor {1e6 * net.t_monitor / steps:.0f} us per step '
          f'({"without" if a.no_check else "with"} the consistency check)')
    if a.profile:
        prof = cProfile.Profile()
        prof.enable()
        net.run(half + 1, a.steps)
        prof.disable()
        pstats.Stats(prof).sort_stats('tottime').print_stats(25)
    return 0


if __name__ == '__main__':
    sys.exit(main())
