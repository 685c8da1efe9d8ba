"""
Every cmdf_ros message layout: packing, unpacking and validation, in one place.

All filter traffic is ``std_msgs/Float64MultiArray``. ``layout.data_offset`` is 0 and
``layout.dim`` is a list of labelled *segments* that cut ``data`` into consecutive pieces, in
order, so a generic reader can split any message without knowing the layout::

    dim[s].label   segment name ('header', 'U', 'V', ...)
    dim[s].size    number of values in the segment: the product of its shape below
    dim[s].stride  row length: the last axis of its shape (for a vector, stride == size;
                   0 for an empty segment)

The sizes add up to ``len(data)``. The first segment is always ``header``: small integers
(and one time stamp) stored as float64, which holds integers up to 2^53 exactly. Sensor ids
are 1-based, steps k count from 1, rounds m from 0 (round m carries U^(m), V^(m)).
Matrices are row-major; ``n`` is the state size, ``N`` the number of sensors, ``m_i`` sensor
i's measurement size, ``C`` = len(`COUNTER_NAMES`), ``S`` = len(`STATS_NAMES`). Each layout
is declared once, in `layouts`; this table is `layout_table()`, which a test checks:

============  ================================================  ==================================
layout        segments (label: shape)                           header fields (bounds)
============  ================================================  ==================================
consensus     header: 3, U: n x n, V: n, c: N                   step >= 1, round >= 0, sender 0..N
measurement   header: 2, y: m_i                                 step >= 1, sender >= 0
truth         header: 2, x: n, y1: m_1, ..., yN: m_N            step >= 1, sensors = N
estimate      header: 3, x: n, sigma_f: n x n, counters: C,     step >= 1, sender 0..N, stamp
              coefficients: N, rejoin: 2, health: 1,
              missed: N, y: m_i, used: 2, innovation: m_i,
              innovation_cov: m_i x m_i
indices       header: 2, sigma, sigma_f, sigma_t: n x n each,   step >= 1, sender 0..N
              stats: S
steady        header: 3, sigma_prior, sigma, sigma_f_prior,     sensors = N, n, available 0..1
              sigma_f, sigma_t_prior, sigma_t: N x n x n each,
              trace_bound: N x 2
identified    header: 6, Q: 3 x n x n, sigma_f,                 sensors = N, n, available 0..1,
              sigma_t: N x n x n each, trace_sigma_t: N x 3,    step >= 0, steps_used >= 0,
              R1: 3 x m_1 x m_1, ..., RN: 3 x m_N x m_N         lags >= 0
ready         header: 4, fingerprint: P                         role 1..2, sender 0..N,
                                                                ready_step >= 0, started >= 0
============  ================================================  ==================================

- ``consensus.c`` is the sender's fusion coefficient vector c^(m) (c^(0) = e_sender), mixed
  with the same effective weights as U and V.
- ``measurement.sender`` must also be the sensor whose topic carries it.
- ``estimate.stamp`` is the sender's wall clock (seconds since the epoch) when it published.
- ``estimate.coefficients`` is c_i^(L): U^(L)_i = sum_j c_j U^(0)_j (all zeros: unknown).
- ``estimate.rejoin`` is (source, s) on the first estimate after a rejoin: the sensor started
  from in-neighbour source's posterior of step s (source 0: from x0, P0); (0, 0) otherwise.
- ``estimate.health`` is a bit mask of `HEALTH_BITS` (0 = healthy); `health_bits` maps the
  problem codes of core.health (``Health.codes``) to it.
- ``estimate.missed`` counts, per sensor id - 1, the rounds of this step in which that
  in-neighbour's pair did not come in time (or it was absent) and the sender's own pair stood
  in for it; the monitor takes it as evidence that the neighbour is down.
- ``estimate.counters`` are the sensor's protocol counters, in the order of `COUNTER_NAMES`.
- ``estimate.y`` is the measurement y_{i,k} the step used (the m_i values of the sender's
  measurement), ``estimate.used`` is (1, the measurement's header stamp in seconds, 0 when
  it had none) when a measurement was used and (0, 0) when none was,
  ``estimate.innovation`` is y - H x_{k|k-1} and ``estimate.innovation_cov`` is
  H Sigma^f_{k|k-1} H^T + R^u (row-major); without a measurement y, innovation and
  innovation_cov are all zeros. The sizes are the sender's m_i, so a receiver needs one
  codec per sender (`EstimateCodec` (n, N, m)); m = 0 leaves the three segments empty.
- ``indices.stats`` are, in the order of `STATS_NAMES`: the relative Frobenius error of the
  reported Sigma^f against the analytic one, the squared error |x - x_hat|^2 of this step,
  the running mean squared error, the running mean NEES against the reported Sigma^f and
  against the analytic Sigma^t, and the diagnostic level (0 OK, 1 WARN, 2 ERROR).
- ``steady.available`` is 0 when no steady state exists (then every segment after the
  header is empty).
- ``identified`` (latched ``monitor/identified``) is the monitor's online identification
  of Q and every R_i from the innovations (protocol.datacheck): ``Q`` and ``R<i>`` are
  (estimate, 95% lower, 95% upper), ``trace_sigma_t`` per sensor (value, lower, upper),
  ``step`` the step it was made at, ``available`` 0 before the first (segments empty).
- ``ready.fingerprint`` is core.fingerprint of the sender's scenario (one 48-bit hash per
  part: model, initial, topology, consensus_rounds, timing, sensors[1..N]; empty when the
  sender does not check): a receiver names the parts that differ.
- ``ready.role`` is 1 for a sensor (sender = its id), 2 for the monitor (sender = 0).
- ``ready.ready_step`` is the earliest step the sender could start at in a time-triggered
  network (0 otherwise); ``ready.started`` is the step the network started at as the sender
  knows it (0 before it started; in plant mode a sensor's first measured step, which it
  sends again once it has one). `decode_ready` returns a `Ready`.

Decoding validates the number and labels of the segments, their sizes against the receiver's
scenario, the header values, the expected sender and that every value is finite, and raises
`CodecError` ('<layout>.<field> from sender <id>: <problem>') rather than a numpy error.

Each codec has ``encode`` (a message object), ``encode_raw`` (the same message serialized, as
XCDR1 little endian with zero padding, for ``Publisher.publish(bytes)``) and ``decode``, which
takes a message object or serialized bytes (a ``raw=True`` subscription). For bytes, one
comparison with the layout's serialized prefix replaces building the message and its dims
objects; bytes that do not match it (another writer's padding, a malformed message) are
deserialized and checked field by field, so the error still names the field. That slow path
is the only one that imports rclpy: the codec itself does not need it.

Beyond our own layouts, the codec translates the messages of other software: `inputs`
reads a sensor's measurement from a real driver's header-stamped message (`check_input`,
`Extractor`, `build_input`), `odometry` writes an estimate as nav_msgs/msg/Odometry, and
`stamps` converts float seconds to builtin_interfaces/msg/Time and back for both.

Modules: `names` (the named values on the wire), `wire` (a layout at given sizes, the shared
checks, the generic splitter), `layouts` (the declarations), `messages` (one codec per
layout), `estimate` (the estimate's codec), `inputs`, `odometry`, `stamps`. Everything
public is re-exported here: use ``cmdf_ros.codec.<name>``.
"""

from .estimate import Estimate
from .estimate import EstimateCodec
from .inputs import build_input
from .inputs import check_input
from .inputs import check_inputs
from .inputs import Extractor
from .inputs import message_class
from .layouts import describe
from .layouts import Field
from .layouts import HEADERS
from .layouts import identify
from .layouts import Layout
from .layouts import layout_table
from .layouts import LAYOUTS
from .layouts import Segment
from .messages import Consensus
from .messages import ConsensusCodec
from .messages import decode_ready
from .messages import encode_ready
from .messages import IdentifiedCodec
from .messages import Indices
from .messages import IndicesCodec
from .messages import Measurement
from .messages import MeasurementCodec
from .messages import Ready
from .messages import SteadyCodec
from .messages import Truth
from .messages import TruthCodec
from .names import COUNTER_NAMES
from .names import ERROR
from .names import FAULT_COUNTERS
from .names import HEALTH_BITS
from .names import health_bits
from .names import HEALTH_CODES
from .names import health_text
from .names import LEVEL_NAMES
from .names import OK
from .names import ROLE_MONITOR
from .names import ROLE_SENSOR
from .names import STATS_NAMES
from .names import STEADY_KEYS
from .names import WARN
from .odometry import odometry
from .odometry import odometry_values
from .odometry import UNKNOWN_VARIANCE
from .stamps import seconds_to_time
from .stamps import split_seconds
from .stamps import time_to_seconds
from .wire import CodecError
from .wire import labels
from .wire import split
from .wire import Wire

__all__ = [
    'build_input', 'check_input', 'check_inputs', 'CodecError', 'Consensus', 'ConsensusCodec',
    'COUNTER_NAMES', 'decode_ready', 'describe', 'encode_ready', 'ERROR', 'Estimate',
    'EstimateCodec', 'Extractor', 'FAULT_COUNTERS', 'Field', 'HEADERS', 'HEALTH_BITS',
    'health_bits', 'HEALTH_CODES', 'health_text', 'identify', 'IdentifiedCodec', 'Indices',
    'IndicesCodec', 'labels', 'Layout', 'layout_table', 'LAYOUTS', 'LEVEL_NAMES', 'Measurement',
    'MeasurementCodec', 'message_class', 'odometry', 'odometry_values', 'OK', 'Ready',
    'ROLE_MONITOR', 'ROLE_SENSOR', 'seconds_to_time', 'Segment', 'split', 'split_seconds',
    'STATS_NAMES', 'STEADY_KEYS', 'SteadyCodec', 'time_to_seconds', 'Truth', 'TruthCodec',
    'UNKNOWN_VARIANCE', 'WARN', 'Wire',
]
