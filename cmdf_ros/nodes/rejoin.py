"""
How a sensor node (re)joins a running network: from an in-neighbour's posterior.

A restarted sensor (its first measurement is of a step > 1) or one left behind (the driver
skips its backlog, protocol.consensus) listens to its in-neighbours' estimates until the
driver has taken one of a recent enough step, or falls back to x0, P0 after
`rejoin_timeout`; see docs/NETWORK.md, Rejoin. A mixin of nodes.sensor.SensorNode: it uses
the node's driver, neighbours, codecs and parameters.
"""

from std_msgs.msg import Float64MultiArray

from . import common
from .. import codec


class RejoinMixin:
    """The rejoin part of SensorNode."""

    def _after_measurement(self):
        """
        While the driver is rejoining, listen to the in-neighbours' estimates; time it out.

        Called at every measurement (the first one tells a restart), at the release of the
        start barrier and at a catch-up. The readers are dropped as the rejoin ends
        (`_drop_neighbour_estimates`), so nothing is left to do when it is not rejoining.
        """
        driver = self.driver
        if driver.joining is not None:
            # Subscribed only now, not at every start (one reader per in-neighbour, created
            # and dropped again by every fresh start: at N = 100 a seventh of the start's
            # CPU), but already while held, so that they match while the start barrier opens.
            self._listen_to_neighbours()
            if self._rejoin_timer is None and not driver.hold:
                self.get_logger().info(
                    f'rejoining at step {driver.joining}: waiting for an estimate of '
                    f'in-neighbours {list(self.neighbours)}')
                self._rejoin_timer = self.wall_timer(max(self.cfg.rejoin_timeout, 0.01),
                                                     self._rejoin_fallback)

    def _listen_to_neighbours(self):
        if not self.subs_neighbour_estimate:
            self.subs_neighbour_estimate = [
                self.create_subscription(Float64MultiArray, common.sensor_topic(j, 'estimate'),
                                         self._neighbour_estimate_callback(j),
                                         common.RELIABLE_ALL, raw=True)
                for j in self.neighbours]

    def _on_catch_up(self, finished, joining):
        """Left behind, the driver skips its backlog: rejoin, as a restarted sensor does."""
        self.get_logger().warning(
            f'left behind: finished step {finished} while the network is beyond step '
            f'{finished + self.driver.catch_up}; skipping to step {joining} and rejoining')
        self._after_measurement()

    def _neighbour_estimate_callback(self, j):
        topic = self.resolve_topic_name(common.sensor_topic(j, 'estimate'))

        def callback(msg):
            if self.driver.joining is None:
                return
            if not self.authentic(topic, msg):
                self.driver.counters.inc('forged')
                return
            try:
                est = self._neighbour_estimate[j].decode(msg, j)
            except codec.CodecError as err:
                self._malformed(err)
                return
            if self.driver.on_neighbour_estimate(est.step, j, est.x, est.sigma_f):
                self.get_logger().info(f'rejoined: started from sensor {j}\'s estimate of '
                                       f'step {est.step}')
                self._drop_neighbour_estimates()
        return callback

    def _rejoin_fallback(self):
        if self.driver.rejoin_fallback():
            self.get_logger().warning(
                f'rejoin: no in-neighbour estimate within {self.cfg.rejoin_timeout:g} s; '
                f'started from x0, P0 at step {self.driver.rejoined[1]}')
        self._drop_neighbour_estimates()

    def _drop_neighbour_estimates(self):
        for sub in self.subs_neighbour_estimate:
            self.destroy_subscription(sub)
        self.subs_neighbour_estimate = []
        if self._rejoin_timer is not None:
            self.destroy_timer(self._rejoin_timer)
            self._rejoin_timer = None
