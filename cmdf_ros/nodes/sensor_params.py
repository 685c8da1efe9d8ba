"""The sensor node's parameters (``--ros-args -p name:=value``), declared once."""

from dataclasses import dataclass

from . import common
from .common import param


@dataclass(frozen=True)
class SensorParams(common.NodeParams):
    """The sensor's parameters, read once at start."""

    sensor_id: int = param(0, '1-based id of this sensor in the scenario (required).',
                           common.sensor_id)
    consensus_rounds: int = param(-1, 'Consensus rounds L per step; -1 = the scenario value.',
                                  common.at_least(-1))
    estimate_subscribers: int = param(
        -1, 'Subscribers the estimate topic must have matched before this sensor reports ready; '
            '-1 = 2 in plant mode (lockstep plant and monitor), 1 with timing (the monitor).',
        common.at_least(-1))
    extra_readers: int = param(
        0, 'Readers besides the network\'s own (a recorder: 1) that the estimate and consensus '
           'topics must have matched before this sensor reports ready.', common.at_least(0))
    rejoin_timeout: float = param(
        3.0, 'Rejoin (first measurement of a step > 1): seconds to wait for an in-neighbour '
             'estimate to start from before starting from x0, P0.', common.at_least(0.0))
    catch_up: int = param(
        32, 'Steps: a running sensor with more queued measurements than this while a neighbour '
            'is as far ahead skips the backlog and rejoins from a neighbour\'s estimate (at most '
            '32; 0 = never).', common.at_least(0))
    transport_delay: float = param(
        0.005, 'Timing mode: seconds after a step window closes before the step starts (the '
               'allowance for the driver\'s transport delay); measurements arriving later are '
               'counted late.', common.at_least(0.0))
    wait_for_input: bool = param(
        True, 'Timing mode: the start barrier also waits for a publisher on the input topic '
              '(the driver); false = start without it (its steps run without measurements).')
    input_reliable: bool = param(
        False, 'Timing mode: read the driver topic reliably (nothing lost; matches only a '
               'reliable driver) instead of best effort (matches any driver).')
    kill_at: str = param(
        '', "Fault injection (cmdf-launch --kill I@K:R): 'K:R' makes this sensor SIGKILL "
            "itself right after its round-R pair of step K was acknowledged, mid-step; "
            "empty = never.")
    wedge_at_exit: float = param(
        0.0, 'Fault injection (tests): once done, hold the GIL this many seconds before '
             'shutting down, as a teardown stuck in a C call did (no thread of the node can '
             'run; cmdf-launch stops it when the rest of the run is complete); 0 = never.',
        common.at_least(0.0))
