"""
The monitor node: the three performance indices of every sensor, live, and its health.

It decodes the truth and every sensor's estimate, feeds them to
`cmdf_ros.protocol.monitoring.MonitorCore` (which joins each step, advances Sigma, Sigma^f and
Sigma^t, checks each reported Sigma^f and keeps the error statistics) and publishes what that
hands back: the indices on ``monitor/indices`` (when someone subscribes), one
diagnostic_msgs/DiagnosticStatus per sensor on /diagnostics every ``diagnostics_period``
seconds, at once when a sensor gets worse, and at the end (OK; WARN when overconfident or
degraded; ERROR when silent, inconsistent or numerically unhealthy; STALE before the first
step), and, with ``record`` set, one JSON line per step (protocol.record). The steady states
and trace bounds of core.steady go out once, at the start, on the latched ``monitor/steady``.

From the innovations alone (no truth, no actual covariances; protocol.datacheck) it checks
every ``consistency_window`` steps whether each sensor's innovations agree with its nominal
covariances (WARN, saying which way, after ``consistency_confirm`` windows in a row) and, with
``identify_every`` > 0, identifies Q and every R_i every that many steps: latched on
``monitor/identified`` and summarised as the ``.../cmdf/identification`` status.
"""

import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from std_msgs.msg import Float64MultiArray

from . import common
from . import diagnostics
from .monitor_params import MonitorParams
from .. import codec
from ..core.errors import NotStabilisableError
from ..core.steady import steady_state
from ..protocol.monitoring import MonitorCore


class MonitorNode(common.CmdfNode):
    """The live performance monitor."""

    gives_up_for_all = True

    def __init__(self):
        """Declare parameters, load the scenario, compute the steady states, wait for data."""
        super().__init__('monitor', MonitorParams)
        cfg = self.cfg
        self.L = common.resolve_L(cfg.consensus_rounds, self.scenario)
        self.scenario = scenario = self.scenario.with_L(self.L)
        self.steps = common.resolve_steps(cfg.steps, scenario)
        N, n = scenario.N, scenario.n
        self._record = cfg.record_writer()
        self.core = MonitorCore(
            scenario, self.steps, sigma_f_rtol=cfg.sigma_f_rtol,
            silence_timeout=cfg.silence_timeout,
            grace=common.round_deadline(cfg.round_deadline, scenario) / 4,
            fault_hold=cfg.fault_hold, record=self._record is not None, source=cfg.scenario,
            log=self._log, truth=scenario.timing is None)
        self._truth = codec.TruthCodec(n, [s.m for s in scenario.sensors])
        self._estimates = {s.id: codec.EstimateCodec(n, N, s.m, tagged=self.tagged)
                           for s in scenario.sensors}
        self._indices = codec.IndicesCodec(n, N)
        self._unknown = np.full((N, n, n), np.nan)
        self._check_due = True
        qos = common.RELIABLE_ALL
        self.pub_indices = self.create_publisher(Float64MultiArray, common.INDICES_TOPIC, qos)
        self.pub_steady = self.create_publisher(Float64MultiArray, common.STEADY_TOPIC,
                                                common.LATCHED)
        self._identified = codec.IdentifiedCodec(n, [s.m for s in scenario.sensors])
        self.pub_identified = self.create_publisher(Float64MultiArray, common.IDENTIFIED_TOPIC,
                                                    common.LATCHED)
        self.pub_identified.publish(self._identified.encode())
        self.pub_diag = self.create_publisher(DiagnosticArray, common.DIAGNOSTICS_TOPIC,
                                              common.DIAGNOSTICS_QOS)
        self.pub_ready = self.create_publisher(Float64MultiArray, common.READY_TOPIC,
                                               common.LATCHED)
        self.flushed = (self.pub_indices, self.pub_diag)
        # raw=True: the codec cuts the serialized bytes (no per-sample message objects).
        sub_truth = self.create_subscription(Float64MultiArray, common.TRUTH_TOPIC,
                                             self._on_truth, qos, raw=True)
        subs = [self.create_subscription(Float64MultiArray, common.sensor_topic(i, 'estimate'),
                                         self._estimate_callback(i), qos, raw=True)
                for i in self.core.ids]
        self._steady_msg = self._steady_message()
        self.exclusive = [(common.sensor_topic(i, 'estimate'), True) for i in self.core.ids]
        if scenario.timing is None:
            self.barrier.expect(common.TRUTH_TOPIC, sub_truth.get_publisher_count, 1)
        else:
            # Real sensors: the truth is optional (a simulation may publish it), the start
            # is what the sensors agree on.
            from .timed import StartFlags
            self.start_flags = StartFlags(self, scenario.timing, N, 0, self._on_decided)
        for i, sub in zip(self.core.ids, subs):
            self.barrier.expect(common.sensor_topic(i, 'estimate'), sub.get_publisher_count, 1)
        for pub, count in ((self.pub_indices, cfg.indices_subscribers), (self.pub_steady,
                           cfg.steady_subscribers), (self.pub_diag, cfg.diagnostics_subscribers)):
            self.barrier.expect(pub.topic_name + ' readers', pub.get_subscription_count, count)
        self.wait_for_start(cfg.ready_timeout)
        self.wall_timer(cfg.diagnostics_period, self._on_diag_timer)
        # A step settled on the neighbours' evidence goes out when its grace has passed, even
        # if no further message comes to trigger it.
        self.wall_timer(max(0.01, self.core.grace / 2), self._on_settle_timer)
        self.get_logger().info(f'monitor of {scenario.name}: N={N}, n={n}, L={self.L}, '
                               f'steps={self.steps or "unbounded"}')

    def _log(self, level, text):
        if level == 'warning':
            return self.throttled('core', 'warning', text)
        self.get_logger().info(text)

    def _steady_message(self):
        try:
            result = steady_state(self.scenario)
        except NotStabilisableError as err:
            self.get_logger().warning(f'no steady state: {err}')
            result = None
        return codec.SteadyCodec(self.scenario.N, self.scenario.n).encode(result)

    def on_start(self, now):
        """Tell the plant (or the timing sensors) the monitor is ready; count silence from now."""
        # Sent only now: a steady_subscribers reader that took it would leave the barrier shut.
        self.pub_steady.publish(self._steady_msg)
        if self.scenario.timing is None:
            self.pub_ready.publish(codec.encode_ready(codec.ROLE_MONITOR, 0,
                                                      fingerprint=self.fingerprint))
            self._make_check()
        else:
            self._make_check()      # before its ready step: timing keeps up with the clock
            self.start_flags.ready()
        self.core.start(time.monotonic())

    def _make_check(self):
        # After the ready flag (scipy: MonitorParams.data_check), or at a sample before it.
        if not self._check_due:
            return
        self._check_due = False
        try:
            self.core.check = self.cfg.data_check(self.scenario, self._log)
        except (ValueError, ImportError) as err:
            self.abort(f'cannot make the truth-free checks: {err}')

    def _on_decided(self, start):
        if start.kind == 'join':
            self.get_logger().warning(
                f'the sensors started at step {start.network}; joining at step {start.first}: '
                'the indices start from P0 there, not from the sensors\' state (not exact)')
        else:
            self.get_logger().info(f'the sensors start at step {start.network}')
        self.core.begin(start.first, start.network)

    # Input ----------------------------------------------------------------------------------

    def _on_truth(self, msg):
        self._make_check()
        try:
            truth = self._truth.decode(msg)
        except codec.CodecError as err:
            self.throttled('truth', 'warning', str(err))
            return
        self._publish(self.core.add_truth(truth, time.monotonic()))

    def _estimate_callback(self, i):
        topic = self.resolve_topic_name(common.sensor_topic(i, 'estimate'))

        def callback(msg):
            self._make_check()
            if not self.authentic(topic, msg):
                self.core.add_forged(i, time.monotonic())
                return
            try:
                est = self._estimates[i].decode(msg, i)
            except codec.CodecError as err:
                self.throttled('estimate', 'warning', str(err))
                return
            self._publish(self.core.add_estimate(est, time.monotonic()))
        return callback

    def _on_diag_timer(self):
        if self.started:
            self._publish(self.core.on_timer(time.monotonic()))
        if not self.done.done():
            self._publish_diagnostics()

    def _on_settle_timer(self):
        if self.started:
            self._publish(self.core.settle(time.monotonic()))

    # Output ---------------------------------------------------------------------------------

    def _publish(self, results):
        for res in results:
            # Nobody listening (the usual case of a recorded run): skip N serializations.
            if self.pub_indices.get_subscription_count() > 0:
                # Without the actual covariances Sigma and Sigma^t are unknown: NaN.
                mats = [m if m is not None else self._unknown
                        for m in (res.sigma, res.sigma_f, res.sigma_t)]
                for i in self.core.ids:
                    a = i - 1
                    self.send(self.pub_indices, self._indices.encode_raw(
                        res.k, i, *(m[a] for m in mats),
                        {name: v[a] for name, v in res.stats.items()}))
            if self._record is not None:
                self._record.write(res.row)
            if res.identified is not None:
                self._on_identified(res.identified)
            if res.worse and not self.done.done():
                # A sensor got worse (e.g. went silent): say so now, not at the next period.
                self._publish_diagnostics()
        if results and self.core.finished:
            self._finish()

    def _on_identified(self, found):
        if found.result is None:
            self.throttled('identify', 'warning', found.summary(self.core.ids), period=30.0)
            return
        self.pub_identified.publish(self._identified.encode(found.k, found.result))
        self.get_logger().info(f'identified: {found.summary(self.core.ids)}')

    def _publish_diagnostics(self):
        # /diagnostics is global: the namespace tells two networks of one domain apart.
        prefix = '/'.join(p for p in (self.get_namespace().strip('/'), 'cmdf') if p)
        self.send(self.pub_diag, diagnostics.array(
            self.get_clock().now().to_msg(), prefix,
            self.core.statuses(time.monotonic(), self.started),
            self.core.check.status() if self.core.check else None))

    def _finish(self):
        self._publish_diagnostics()
        self._close_record()
        stats = self.core.stats
        summary = ', '.join(f'{i}: mse {stats.mse[i - 1]:.4g} nees {stats.nees[i - 1]:.3g}'
                            for i in self.core.ids)
        self.get_logger().info(f'done: {self.core.k} steps; {summary}')
        self.stop(0)

    def _close_record(self):
        if self._record is not None:
            self._record.close()
            self._record = None

    def destroy_node(self):
        """Close the record file (it is flushed after every line) and destroy the node."""
        self._close_record()
        return super().destroy_node()


def main(args=None):
    """Run the monitor node (ros2 run cmdf_ros monitor --ros-args -p scenario:=...)."""
    return common.run(MonitorNode, 'monitor', args)


if __name__ == '__main__':
    raise SystemExit(main())
