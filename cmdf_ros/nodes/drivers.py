"""
Simulated sensor drivers for a time-triggered network (``cmdf-launch --simulate``).

For a scenario with ``timing`` and a per-sensor ``input``, this node plays the part of every
sensor's real driver: each step k it draws the truth and the measurements (core.simulate.Plant,
under the actual covariances, seeded), and publishes each sensor's measurement as the
scenario's message type on its input topic, stamped inside the step's window
(t0 + (k - 1/2) T, moved by up to ``jitter`` seconds either way, never out of the window) and
sent at the earliest stamp of the step on the ROS clock; with probability ``dropout`` a
measurement is not sent, as a lossy sensor would. The truth goes out on ``truth`` for the
monitor's MSE and NEES. It stops after the sensors' last step (it learns their start from the
ready flags).
"""

from dataclasses import dataclass

import numpy as np
from std_msgs.msg import Float64MultiArray

from . import common
from .common import param
from .. import codec
from ..codec.inputs import build_input
from ..codec.inputs import message_class
from ..core.simulate import Plant


@dataclass(frozen=True)
class DriversParams(common.NodeParams):
    """The simulated drivers' parameters, read once at start."""

    seed: int = param(-1, 'Seed of the noise generator; -1 = the scenario value.',
                      common.at_least(-1))
    jitter: float = param(0.02, 'Seconds by which a stamp may differ from the middle of its '
                          'window (kept inside the window).', common.at_least(0.0))
    dropout: float = param(0.0, 'Probability that a measurement is not sent.',
                           common.at_least(0.0))


class DriversNode(common.CmdfNode):
    """Every sensor's driver, simulated."""

    def __init__(self):
        """Declare parameters, load the scenario, create one publisher per input topic."""
        super().__init__('drivers', DriversParams)
        cfg, scenario = self.cfg, self.scenario
        if cfg.dropout > 1.0:
            raise common.ParamError('dropout', f'must be a probability <= 1, got {cfg.dropout}')
        self.timing = timing = scenario.timing
        missing = [s.id for s in scenario.sensors if s.input is None]
        if timing is None or missing:
            raise common.ParamError('scenario', 'simulated drivers need timing and an input '
                                    f'for every sensor (none for sensors {missing})'
                                    if missing else 'simulated drivers need timing')
        if not scenario.has_actual:
            raise common.ParamError('scenario', 'simulated drivers need the actual '
                                    'covariances (model.Q and every sensors[i].R)')
        self.steps = common.resolve_steps(cfg.steps, scenario)
        seed = scenario.seed if cfg.seed < 0 else cfg.seed
        self.seed = seed
        self.rng = np.random.default_rng([seed, 1])     # not the plant's stream: the drops
        self.plant = Plant(scenario, np.random.default_rng(seed))
        self.first = None
        self.inputs = [s.input for s in scenario.sensors]
        self.pubs = [self.create_publisher(message_class(inp.type), inp.topic,
                                           common.RELIABLE_ALL) for inp in self.inputs]
        self.pub_truth = self.create_publisher(Float64MultiArray, common.TRUTH_TOPIC,
                                               common.RELIABLE_ALL)
        self._truth = codec.TruthCodec(scenario.n, [s.m for s in scenario.sensors])
        self.flushed = (self.pub_truth, *self.pubs)
        for inp, pub in zip(self.inputs, self.pubs):
            self.barrier.expect(inp.topic, pub.get_subscription_count, 1)
        self.barrier.expect(common.TRUTH_TOPIC, self.pub_truth.get_subscription_count, 1,
                            self.absent_readers(common.TRUTH_TOPIC, [common.MONITOR_ROLE]))
        from .timed import ros_now
        from .timed import StartFlags
        self._now = lambda: ros_now(self)
        self.flags = StartFlags(self, timing, scenario.N, None, self._on_decided)
        self.last = None
        self.k = None
        self._timer = None
        self.sent = 0
        self.wait_for_start(cfg.ready_timeout)
        self.get_logger().info(f'simulated drivers of {scenario.name}: N={scenario.N}, '
                               f'period {timing.period:g} s, seed {seed}, jitter '
                               f'{cfg.jitter:g} s, dropout {cfg.dropout:g}')

    def on_start(self, now):
        """Begin with the next window (the sensors start a few steps later)."""
        self.k = self.timing.step_of(self._now()) + 1
        self._schedule()

    def _on_decided(self, start):
        self.first = start.network
        if self.steps:
            self.last = start.network + self.steps - 1

    def _stamp(self, k):
        """Return a stamp inside step k's window, near its middle."""
        T = self.timing.period
        half = 0.5 * T * (1 - 1e-6)
        shift = float(np.clip(self.rng.uniform(-1.0, 1.0) * self.cfg.jitter, -half, half))
        return self.timing.end(k) - 0.5 * T + shift

    def _schedule(self):
        self._stamps = [self._stamp(self.k) for _ in self.inputs]
        wait = max(min(self._stamps) - self._now(), 1e-4)
        self._timer = self.create_timer(wait, self._publish_step)

    def _publish_step(self):
        self.destroy_timer(self._timer)
        if self.k == self.first:
            # The truth starts where the filters do: x_0 ~ N(x0, P0) just before their first
            # step, from the seed alone (so a run is reproducible whatever discovery took).
            self.plant = Plant(self.scenario, np.random.default_rng(self.seed))
        x, ys = self.plant.step()
        for inp, pub, stamp, y in zip(self.inputs, self.pubs, self._stamps, ys):
            if self.rng.uniform() >= self.cfg.dropout:
                pub.publish(build_input(inp, stamp, y))
                self.sent += 1
        self.pub_truth.publish(self._truth.encode_raw(self.k, x, ys))
        if self.last is not None and self.k >= self.last:
            self.get_logger().info(f'done after step {self.k}: {self.sent} measurements sent')
            self.stop(0)
            return
        self.k += 1
        self._schedule()


def main(args=None):
    """Run the simulated drivers (ros2 run cmdf_ros drivers --ros-args -p scenario:=...)."""
    return common.run(DriversNode, 'drivers', args)


if __name__ == '__main__':
    raise SystemExit(main())
