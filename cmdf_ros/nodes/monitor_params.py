"""The monitor node's parameters (``--ros-args -p name:=value``), declared once."""

from dataclasses import dataclass

from . import common
from .common import param


def _window(value):
    # More steps than core.consistency.ConsistencyMonitor's largest lag (2); checked here, as
    # the monitor makes its checks only after its start (data_check).
    return None if value == 0 or value >= 3 else f'must be 0 (none) or >= 3, got {value}'


@dataclass(frozen=True)
class MonitorParams(common.NodeParams):
    """The monitor's parameters, read once at start."""

    consensus_rounds: int = param(-1, 'Consensus rounds L of the sensors; -1 = the scenario '
                                  'value.', common.at_least(-1))
    record: str = param('', 'JSON Lines file to write, one line per step; empty = none.')
    sigma_f_rtol: float = param(
        1e-6, 'Relative Frobenius mismatch between reported and analytic Sigma^f above which '
              'a sensor is inconsistent.', common.at_least(0.0))
    silence_timeout: float = param(
        5.0, 'Seconds a step may wait for a sensor before the sensor counts as silent.',
        common.at_least(0.0))
    fault_hold: float = param(
        10.0, 'Seconds a sensor stays WARN (degraded) after its fault counters last moved; '
              '0 = for the rest of the run.', common.at_least(0.0))
    diagnostics_period: float = param(1.0, 'Seconds between two /diagnostics messages.',
                                      common.at_least(0.01))
    consistency_window: int = param(
        20, 'Steps per truth-free consistency window (NIS, autocorrelation); 0 = none.',
        _window)
    consistency_confirm: int = param(
        3, 'Rejecting windows in a row, pointing the same way, before a sensor is WARN.',
        common.at_least(1))
    identify_every: int = param(
        0, 'Identify Q and every R_i from the innovations every this many steps; 0 = never.',
        common.at_least(0))
    identify_lags: int = param(10, 'Innovation covariance lags 0..M of the identification.',
                               common.at_least(1))
    identify_Q_structure: str = param('full', 'Free entries of Q: full, diagonal, scalar or '
                                      'scaled.', common.one_of('full', 'diagonal', 'scalar',
                                                               'scaled'))
    identify_R_structure: str = param('full', 'Free entries of every R_i: full, diagonal or '
                                      'scaled.', common.one_of('full', 'diagonal', 'scaled'))
    identify_history: int = param(5000, 'Newest complete steps the identification uses.',
                                  common.at_least(1))
    indices_subscribers: int = param(
        0, 'Subscribers monitor/indices must have matched before the monitor reports ready '
           '(lets a test or recorder see step 1).', common.at_least(0))
    steady_subscribers: int = param(
        0, 'Subscribers monitor/steady must have matched before the monitor reports ready (it '
           'is latched, but a reader that has not found the monitor when a short run ends gets '
           'nothing).', common.at_least(0))
    diagnostics_subscribers: int = param(
        0, 'Subscribers /diagnostics must have matched before the monitor reports ready (a '
           'viewer that must see the statuses of the run; it must stay: one that leaves after '
           'the first status, published while waiting, leaves the barrier shut).',
        common.at_least(0))

    def record_writer(self):
        """Return the protocol.record.RecordWriter of `record`, or None when it is empty."""
        if not self.record:
            return None
        from ..protocol.record import RecordWriter
        try:
            return RecordWriter(self.record)
        except OSError as err:
            raise common.ParamError('record', f'cannot write {self.record}: '
                                    f'{err.strerror or err}') from None

    def data_check(self, scenario, log):
        """
        Return the truth-free checks (protocol.datacheck) these parameters ask for, or None.

        The monitor makes them once its ready flag is out, not at its start: datacheck
        imports scipy (linalg for the closed loop, special for the chi-square bounds), 0.5 CPU
        s that made the monitor the last node to be ready. The first steps' estimates wait in
        its readers (KEEP_ALL) meanwhile; no step is added before this returns.
        """
        if not (self.consistency_window or self.identify_every):
            return None
        from ..protocol.datacheck import DataCheck

        return DataCheck(scenario, self.consistency_window, self.consistency_confirm,
                         self.identify_every, self.identify_lags, self.identify_Q_structure,
                         self.identify_R_structure, self.identify_history, log=log)
