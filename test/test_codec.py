"""Round trips and rejections of every message layout in cmdf_ros.codec (no DDS needed)."""

import array
import os
import subprocess
import sys

from cmdf_ros import codec
from cmdf_ros.codec import COUNTER_NAMES
import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import MultiArrayDimension


def _rng():
    return np.random.default_rng(7)


def _mutated(msg, dims=None, data=None, offset=None):
    """Return a copy of msg with some dims (list of (label, size, stride)) or data replaced."""
    out = Float64MultiArray()
    src = dims if dims is not None else [(d.label, d.size, d.stride) for d in msg.layout.dim]
    out.layout.dim = [MultiArrayDimension(label=lab, size=size, stride=stride)
                      for lab, size, stride in src]
    out.layout.data_offset = msg.layout.data_offset if offset is None else offset
    out.data = array.array('d', msg.data if data is None else data)
    return out


def test_consensus_round_trip_is_exact():
    """U and V come back bit for bit, with step, round and sender."""
    n = 4
    U = _rng().standard_normal((n, n))
    V = _rng().standard_normal(n)
    c = codec.ConsensusCodec(n, max_sender=6)
    msg = c.encode(12, 3, 5, U, V)
    assert isinstance(msg.data, array.array)
    assert [d.label for d in msg.layout.dim] == ['header', 'U', 'V', 'c']
    assert [d.size for d in msg.layout.dim] == [3, 16, 4, 6]
    assert [d.stride for d in msg.layout.dim] == [3, 4, 4, 6]
    m = c.decode(msg, expect_sender=5)
    assert (m.step, m.rnd, m.sender) == (12, 3, 5)
    assert np.array_equal(m.U, U) and np.array_equal(m.V, V)
    assert m.c.tolist() == [0.0, 0.0, 0.0, 0.0, 1.0, 0.0]      # c^(0) = e_sender by default
    coeffs = np.array([0.1, 0.2, 0.3, 0.0, 0.4, 0.0])
    raw = c.encode_raw(12, 3, 5, U, V, coeffs)
    assert np.array_equal(c.decode(raw, 5).c, coeffs)
    assert np.array_equal(c.decode(c.encode(12, 3, 5, U, V, coeffs), 5).c, coeffs)
    assert codec.identify(msg) == 'consensus'


def test_generic_split_uses_labels_and_strides():
    """A reader that knows nothing of the layouts can still cut a message into its parts."""
    U = np.arange(9.0).reshape(3, 3)
    msg = codec.ConsensusCodec(3, 3).encode(1, 0, 2, U, np.ones(3))
    parts = codec.split(msg)
    assert list(parts) == ['header', 'U', 'V', 'c']
    assert parts['U'].shape == (3, 3) and np.array_equal(parts['U'], U)
    assert parts['header'].tolist() == [1.0, 0.0, 2.0]


@pytest.mark.parametrize('ms', [(1, 1, 1), (2, 1, 3)])
def test_truth_and_measurement_round_trip(ms):
    """Truth carries x and every y_i; a measurement carries its sensor's y."""
    n = 2
    x = np.array([1.5, -2.0])
    ys = [np.arange(m, dtype=float) + i for i, m in enumerate(ms)]
    t = codec.TruthCodec(n, ms)
    msg = t.encode(4, x, ys)
    assert codec.identify(msg) == 'truth'
    got = t.decode(msg)
    assert got.step == 4 and np.array_equal(got.x, x)
    assert all(np.array_equal(a, b) for a, b in zip(got.ys, ys))
    mc = codec.MeasurementCodec(ms[1], sender=2)
    got = mc.decode(mc.encode(9, ys[1]))
    assert (got.step, got.sender) == (9, 2) and np.array_equal(got.y, ys[1])


def test_estimate_round_trip_with_counters():
    """The estimate carries the stamp, x, Sigma^f and every named counter."""
    n = 3
    e = codec.EstimateCodec(n, 5)
    counters = {c: i for i, c in enumerate(COUNTER_NAMES)}
    P = np.eye(n) * 2.5
    msg = e.encode(7, 4, 1234.5, np.arange(3.0), P, counters)
    got = e.decode(msg, 4)
    assert (got.step, got.sender, got.stamp) == (7, 4, 1234.5)
    assert np.array_equal(got.sigma_f, P) and got.counters == counters
    described = codec.describe(msg)
    assert described['layout'] == 'estimate' and described['counters'] == counters
    assert described['sigma_f'] == P.tolist()
    assert got.coefficients.tolist() == [0.0] * 5 and got.rejoin == (0, 0) and got.health == 0
    coeffs = np.array([0.2, 0.0, 0.3, 0.5, 0.0])
    assert got.missed.tolist() == [0.0] * 5
    raw = e.encode_raw(7, 4, 1.0, np.arange(3.0), P, counters, coeffs, (2, 6), 8,
                       [0, 0, 2, 0, 1])
    got = e.decode(raw, 4)
    assert np.array_equal(got.coefficients, coeffs) and got.rejoin == (2, 6)
    assert got.health == 8 and got.missed.tolist() == [0, 0, 2, 0, 1]
    assert got.went_without() == [3, 5] and e.decode_liveness(raw, 4) == (7, 4, [3, 5])
    bad = e.encode_raw(7, 4, 1.0, np.arange(3.0), P, counters, coeffs, (2, 6), 8,
                       [0, 0, 0.5, 0, 1])
    for decode in (e.decode, e.decode_liveness):
        with pytest.raises(codec.CodecError, match=r'^estimate\.missed from sender 4: not all'):
            decode(bad, 4)


def test_indices_round_trip_allows_nan_stats():
    """Stats may be NaN (no estimate yet); Sigma, Sigma^t all NaN are unknown (None)."""
    n = 2
    ic = codec.IndicesCodec(n, 3)
    stats = dict.fromkeys(codec.STATS_NAMES, float('nan'))
    stats['level'] = 2
    mats = [np.eye(n) * v for v in (1.0, 2.0, 3.0)]
    got = ic.decode(ic.encode(5, 3, *mats, stats), 3)
    assert np.array_equal(got.sigma_t, mats[2]) and got.stats['level'] == 2
    unknown = ic.decode(ic.encode(5, 3, mats[0] * np.nan, mats[1], mats[2] * np.nan, stats), 3)
    assert unknown.sigma is None and unknown.sigma_t is None
    assert np.array_equal(unknown.sigma_f, mats[1])
    partly = mats[0].copy()
    partly[0, 1] = np.nan
    for bad in (ic.encode(5, 3, partly, mats[1], mats[2], stats),
                ic.encode(5, 3, mats[0], mats[1] * np.nan, mats[2], stats)):
        with pytest.raises(codec.CodecError, match='from sender 3'):
            ic.decode(bad, 3)


def test_steady_available_and_not():
    """The latched steady message carries all sensors, or says that no steady state exists."""
    N, n = 3, 2

    class Fake:
        pass

    s = Fake()
    for i, key in enumerate(codec.STEADY_KEYS):
        setattr(s, key, np.full((N, n, n), float(i)))
    s.trace_bound = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    sc = codec.SteadyCodec(N, n)
    got = sc.decode(sc.encode(s))
    assert np.array_equal(got['sigma_t'], np.full((N, n, n), 5.0))
    assert np.array_equal(got['trace_bound'], s.trace_bound)
    assert sc.decode(sc.encode(None)) is None
    assert codec.describe(sc.encode(None))['available'] == 0


def test_ready_flag():
    """Role and sender of a ready flag; a sensor must have an id, the monitor 0."""
    assert codec.decode_ready(codec.encode_ready(codec.ROLE_SENSOR, 4), 5) == (1, 4, 0, 0, ())
    assert codec.decode_ready(codec.encode_ready(codec.ROLE_MONITOR, 0), 5) == (2, 0, 0, 0, ())
    # The fingerprint of a 5-sensor network has 5 + 5 parts; another size is named.
    parts = tuple(float(v) for v in range(1, 11))
    assert codec.decode_ready(codec.encode_ready(1, 4, fingerprint=parts), 5).fingerprint == parts
    with pytest.raises(codec.CodecError, match=r'^ready\.fingerprint: 9 values, expected 10 '
                                               r'\(a node of a network of 4 sensors, not 5\)'):
        codec.decode_ready(codec.encode_ready(1, 4, fingerprint=parts[:9]), 5)
    got = codec.decode_ready(codec.encode_ready(codec.ROLE_SENSOR, 4, ready_step=12, started=9),
                             5)
    assert got == codec.Ready(role=1, sender=4, ready_step=12, started=9)
    assert (got.ready_step, got.started) == (12, 9)
    for bad, field in (({'ready_step': -1}, 'ready_step'), ({'started': 2.5}, 'started')):
        with pytest.raises(codec.CodecError, match=rf'^ready\.header\.{field}'):
            codec.decode_ready(codec.encode_ready(codec.ROLE_SENSOR, 4, **bad), 5)
    with pytest.raises(codec.CodecError, match='ready.header.sender'):
        codec.decode_ready(codec.encode_ready(codec.ROLE_MONITOR, 3), 5)
    with pytest.raises(codec.CodecError, match='ready.header.sender'):
        codec.decode_ready(codec.encode_ready(codec.ROLE_SENSOR, 9), 5)


def _consensus_msg():
    return codec.ConsensusCodec(2, 4).encode(3, 1, 2, np.eye(2), np.ones(2))


@pytest.mark.parametrize('change, field', [
    (dict(dims=[('header', 3, 3), ('U', 4, 2)]), 'consensus.layout'),
    (dict(dims=[('header', 3, 3), ('W', 4, 2), ('V', 2, 2), ('c', 4, 4)]), 'consensus.U'),
    (dict(dims=[('header', 3, 3), ('U', 3, 2), ('V', 3, 2), ('c', 4, 4)]), 'consensus.U'),
    (dict(data=[3.0, 1.0, 2.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0]), 'consensus.data'),
    (dict(data=[3.5, 1.0, 2.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0]),
     'consensus.header.step'),
    (dict(data=[0.0, 1.0, 2.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0]),
     'consensus.header.step'),
    (dict(data=[3.0, -1.0, 2.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0]),
     'consensus.header.round'),
    (dict(data=[3.0, 1.0, 3.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0]),
     'consensus.header.sender'),
    (dict(data=[3.0, 1.0, 2.0, 1.0, 0.0, 0.0, 1.0, float('inf'), 1.0, 0.0, 1.0, 0.0, 0.0]),
     'consensus.U/V/c'),
    (dict(data=[3.0, 1.0, 2.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, float('nan'), 0.0, 0.0]),
     'consensus.U/V/c'),
    (dict(offset=1), 'consensus.layout.data_offset'),
])
def test_consensus_rejects_malformed(change, field):
    """Every malformed consensus message raises a CodecError naming the field and sender."""
    with pytest.raises(codec.CodecError) as info:
        codec.ConsensusCodec(2, 4).decode(_mutated(_consensus_msg(), **change), expect_sender=2)
    assert str(info.value).startswith(field), str(info.value)
    assert 'sender' in str(info.value)


def test_decoders_reject_another_layout():
    """A message of one layout fed to another decoder fails cleanly, never with numpy noise."""
    msg = _consensus_msg()
    decoders = [codec.EstimateCodec(2, 4).decode, codec.IndicesCodec(2, 4).decode,
                codec.MeasurementCodec(1, 2).decode, codec.TruthCodec(2, (1, 1)).decode,
                codec.SteadyCodec(4, 2).decode, lambda m: codec.decode_ready(m, 4)]
    for decode in decoders:
        with pytest.raises(codec.CodecError):
            decode(msg)


def test_split_rejects_inconsistent_sizes():
    """The generic splitter checks that the segments cover the data exactly."""
    msg = _mutated(_consensus_msg(), dims=[('header', 3, 3), ('U', 4, 2), ('V', 7, 7)])
    with pytest.raises(codec.CodecError, match='V: segment of 7 values runs past'):
        codec.split(msg)
    msg = _mutated(_consensus_msg(), dims=[('header', 3, 3), ('U', 4, 2)])
    with pytest.raises(codec.CodecError, match='segments cover 7 values but data has 13'):
        codec.split(msg)


def test_describe_unknown_array():
    """A Float64MultiArray that is not ours is shown by its labels, or as plain data."""
    msg = Float64MultiArray()
    msg.data = array.array('d', [1.0, 2.0])
    assert codec.describe(msg) == {'layout': None, 'data': [1.0, 2.0]}
    msg.layout.dim = [MultiArrayDimension(label='a', size=2, stride=2)]
    assert codec.describe(msg) == {'layout': None, 'a': [1.0, 2.0]}
    assert codec.identify(msg) is None


def test_raw_bytes_are_the_serialized_message():
    """encode_raw is the CDR form of encode (padding aside); decode takes either."""
    from rclpy.serialization import deserialize_message
    from rclpy.serialization import serialize_message

    n = 4
    c = codec.ConsensusCodec(n, 6)
    U, V = _rng().standard_normal((n, n)), _rng().standard_normal(n)
    raw = c.encode_raw(5, 2, 3, U, V)
    assert deserialize_message(raw, Float64MultiArray) == c.encode(5, 2, 3, U, V)
    m = c.decode(raw, expect_sender=3)
    assert (m.step, m.rnd, m.sender) == (5, 2, 3) and np.array_equal(m.U, U)
    # rclpy's own serialization leaves garbage in the padding: the slow path still decodes.
    ser = serialize_message(c.encode(5, 2, 3, U, V))
    assert np.array_equal(c.decode(ser, expect_sender=3).V, V)
    e = codec.EstimateCodec(2, 4)
    counters = dict.fromkeys(COUNTER_NAMES, 0)
    raw = e.encode_raw(1, 2, 0.5, np.ones(2), np.eye(2), counters)
    assert e.decode(raw, 2).counters == counters and e.decode_header(raw, 2) == (1, 2)


@pytest.mark.parametrize('raw, field', [
    (b'\x00\x01\x00\x00junk', 'consensus.data'),
    (b'', 'consensus.data'),
])
def test_raw_garbage_is_a_codec_error(raw, field):
    """Bytes that are no Float64MultiArray raise CodecError naming the layout and sender."""
    with pytest.raises(codec.CodecError) as info:
        codec.ConsensusCodec(2, 4).decode(raw, expect_sender=2)
    assert str(info.value).startswith(field + ' from sender 2')


def test_raw_with_wrong_content_names_the_field():
    """A well-formed message of the right size with a bad header fails on the slow path."""
    c = codec.ConsensusCodec(1, 4)
    with pytest.raises(codec.CodecError, match='consensus.header.sender'):
        c.decode(c.encode_raw(1, 0, 3, np.eye(1), np.ones(1)), expect_sender=2)
    with pytest.raises(codec.CodecError, match='consensus.U/V'):
        c.decode(c.encode_raw(1, 0, 2, np.eye(1) * np.nan, np.ones(1)), expect_sender=2)
    with pytest.raises(codec.CodecError, match='consensus.header.step'):
        c.decode(c.encode_raw(0, 0, 2, np.eye(1), np.ones(1)), expect_sender=2)
    with pytest.raises(codec.CodecError, match='consensus.U/V'):
        c.encode_raw(1, 0, 2, np.eye(2), np.ones(1))


# The declarations against independent statements of the layouts ------------------------------

def _by_hand(*segments):
    """Return a Float64MultiArray built without the codec from (label, values, stride)."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(values), stride=stride)
                      for label, values, stride in segments]
    msg.data = array.array('d', [float(v) for _, values, _ in segments for v in values])
    return msg


def _same_wire(msg, raw, hand):
    """Check a codec's message and bytes against the hand-built message (and rclpy's bytes)."""
    from rclpy.serialization import deserialize_message
    from rclpy.serialization import serialize_message

    assert msg == hand, (codec.describe(msg), codec.describe(hand))
    assert deserialize_message(raw, Float64MultiArray) == hand
    ser = serialize_message(hand)
    assert len(raw) == len(ser)     # rclpy's padding bytes may differ, never the sizes
    return ser


def test_consensus_offsets_match_a_hand_built_message():
    """Each consensus segment is decoded from where a hand-built message put it."""
    hand = _by_hand(('header', [4, 1, 2], 3), ('U', [1, 2, 3, 4], 2), ('V', [5, 6], 2),
                    ('c', [0.25, 0.75, 0], 3))
    c = codec.ConsensusCodec(2, 3)
    U, V, cs = np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([5.0, 6.0]), [0.25, 0.75, 0.0]
    ser = _same_wire(c.encode(4, 1, 2, U, V, cs), c.encode_raw(4, 1, 2, U, V, cs), hand)
    for msg in (hand, ser, c.encode_raw(4, 1, 2, U, V, cs)):
        got = c.decode(msg, 2)
        assert (got.step, got.rnd, got.sender) == (4, 1, 2)
        assert got.U.tolist() == U.tolist() and got.V.tolist() == [5, 6]
        assert got.c.tolist() == cs
    assert codec.identify(hand) == 'consensus'


def test_measurement_and_truth_offsets_match_hand_built_messages():
    """y, x and every y_i are decoded from where a hand-built message put them."""
    hand = _by_hand(('header', [6, 3], 2), ('y', [1.5, 2.5], 2))
    mc = codec.MeasurementCodec(2, 3)
    ser = _same_wire(mc.encode(6, [1.5, 2.5]), mc.encode_raw(6, [1.5, 2.5]), hand)
    for msg in (hand, ser):
        assert mc.decode(msg)[:2] == (6, 3) and mc.decode(msg).y.tolist() == [1.5, 2.5]
    hand = _by_hand(('header', [5, 2], 2), ('x', [1, 2], 2), ('y1', [3], 1), ('y2', [4, 5], 2))
    tc = codec.TruthCodec(2, (1, 2))
    ys = [[3.0], [4.0, 5.0]]
    ser = _same_wire(tc.encode(5, [1, 2], ys), tc.encode_raw(5, [1, 2], ys), hand)
    for msg in (hand, ser):
        got = tc.decode(msg)
        assert got.step == 5 and got.x.tolist() == [1, 2]
        assert [y.tolist() for y in got.ys] == ys
    assert codec.identify(hand) == 'truth'


def test_estimate_offsets_match_a_hand_built_message():
    """Every estimate segment, counters to missed, is decoded from its hand-built place."""
    C = len(COUNTER_NAMES)
    hand = _by_hand(('header', [7, 2, 12.5], 3), ('x', [1, 2], 2), ('sigma_f', [3, 4, 5, 6], 2),
                    ('counters', range(10, 10 + C), C), ('coefficients', [0.1, 0.2, 0.7], 3),
                    ('rejoin', [1, 5], 2), ('health', [4], 1), ('missed', [0, 2, 0], 3),
                    ('y', [], 0), ('used', [0, 0], 2), ('innovation', [], 0),
                    ('innovation_cov', [], 0))
    e = codec.EstimateCodec(2, 3)
    counters = dict(zip(COUNTER_NAMES, range(10, 10 + C)))
    args = (7, 2, 12.5, [1, 2], [[3, 4], [5, 6]], counters, [0.1, 0.2, 0.7], (1, 5), 4,
            [0, 2, 0])
    ser = _same_wire(e.encode(*args), e.encode_raw(*args), hand)
    for msg in (hand, ser, e.encode_raw(*args)):
        got = e.decode(msg, 2)
        assert (got.step, got.sender, got.stamp) == (7, 2, 12.5)
        assert got.x.tolist() == [1, 2] and got.sigma_f.tolist() == [[3, 4], [5, 6]]
        assert got.counters == counters and got.coefficients.tolist() == [0.1, 0.2, 0.7]
        assert got.rejoin == (1, 5) and got.health == 4 and got.went_without() == [2]
        assert e.decode_header(msg, 2) == (7, 2) and e.decode_liveness(msg, 2) == (7, 2, [2])
        assert got.y is got.y_stamp is got.innovation is got.innovation_cov is None


def _measured_estimate():
    """Return (codec with m = 2, positional args, measurement keywords, hand-built message)."""
    C = len(COUNTER_NAMES)
    e = codec.EstimateCodec(2, 3, m=2)
    args = (7, 2, 12.5, [1, 2], [[3, 4], [5, 6]], dict.fromkeys(COUNTER_NAMES, 1),
            [0.1, 0.2, 0.7], (0, 0), 0, [0, 0, 0])
    kw = dict(y=[0.5, -1.5], y_stamp=1797073999.25, innovation=[0.25, -0.75],
              innovation_cov=[[2.0, 0.5], [0.5, 3.0]])
    hand = _by_hand(('header', [7, 2, 12.5], 3), ('x', [1, 2], 2), ('sigma_f', [3, 4, 5, 6], 2),
                    ('counters', [1] * C, C), ('coefficients', [0.1, 0.2, 0.7], 3),
                    ('rejoin', [0, 0], 2), ('health', [0], 1), ('missed', [0, 0, 0], 3),
                    ('y', [0.5, -1.5], 2), ('used', [1, 1797073999.25], 2),
                    ('innovation', [0.25, -0.75], 2), ('innovation_cov', [2, 0.5, 0.5, 3], 2))
    return e, args, kw, hand


def test_estimate_measurement_segments_match_a_hand_built_message():
    """y, used, innovation and innovation_cov of the sender's m are where the layout says."""
    e, args, kw, hand = _measured_estimate()
    ser = _same_wire(e.encode(*args, **kw), e.encode_raw(*args, **kw), hand)
    for msg in (hand, ser, e.encode_raw(*args, **kw)):
        got = e.decode(msg, 2)
        assert got.y.tolist() == [0.5, -1.5] and got.y_stamp == 1797073999.25
        assert got.innovation.tolist() == [0.25, -0.75]
        assert got.innovation_cov.tolist() == [[2.0, 0.5], [0.5, 3.0]]
        assert got.x.tolist() == [1, 2] and got.went_without() == []
    described = codec.describe(hand)
    assert described['used'] == [1.0, 1797073999.25]
    assert described['innovation_cov'] == [[2.0, 0.5], [0.5, 3.0]]
    unused = e.decode(e.encode_raw(*args), 2)
    assert unused.y is unused.y_stamp is unused.innovation is unused.innovation_cov is None
    assert codec.describe(e.encode(*args))['used'] == [0.0, 0.0]
    assert e.decode(e.encode_raw(*args, **{**kw, 'y_stamp': None}), 2).y_stamp == 0.0


def test_estimate_raw_bytes_take_the_fast_path(monkeypatch):
    """The codec's own bytes, measurement included, are read without deserializing."""
    e, args, kw, _ = _measured_estimate()
    raw = e.encode_raw(*args, **kw)

    def refuse(*_):
        raise AssertionError('the slow path was taken')

    monkeypatch.setattr('cmdf_ros.codec.wire._deserialize', refuse)
    assert e.decode(raw, 2).y.tolist() == [0.5, -1.5]
    with pytest.raises(AssertionError, match='slow path'):
        codec.EstimateCodec(2, 3, m=1).decode(raw, 2)


def test_estimate_measurement_rejects_inconsistent_values():
    """Flag, stamp, sizes and the zeros of 'no measurement' are checked both ways."""
    e, args, kw, hand = _measured_estimate()

    def with_data(**values):
        data = list(hand.data)
        for label, seg in values.items():
            start = sum(d.size for d in hand.layout.dim[:labels.index(label)])
            data[start:start + len(seg)] = seg
        return _mutated(hand, data=data)

    labels = [d.label for d in hand.layout.dim]
    for values, problem in (({'used': [2, 0]}, r'used from sender 2: 2 not in 0\.\.1'),
                            ({'used': [0, 0]}, r'used from sender 2: 0 \(no measurement\)'),
                            ({'used': [1, -3.0]}, r'used from sender 2: stamp -3\.0 < 0'),
                            ({'rejoin': [0.5, 0]}, r'rejoin from sender 2: not an integer'),
                            ({'header': [7, 2, np.nan]}, r'header\.stamp from sender 2: con'),
                            ({'innovation': [np.inf]}, 'innovation from sender 2: contains NaN')):
        with pytest.raises(codec.CodecError, match=rf'^estimate\.{problem}'):
            e.decode(with_data(**values), 2)
    for decode in (codec.EstimateCodec(2, 3).decode, codec.EstimateCodec(2, 3, m=3).decode):
        with pytest.raises(codec.CodecError, match=r'^estimate\.y from sender 2: expected'):
            decode(hand, 2)
    # header, x, sigma_f, counters, coefficients, rejoin, health, missed, y, used,
    # innovation, innovation_cov: for n = 2, N = 3, m = 2, and one value of y short.
    full = 3 + 2 + 4 + len(codec.COUNTER_NAMES) + 3 + 2 + 1 + 3 + 2 + 2 + 2 + 4
    for encode in (e.encode, e.encode_raw):
        with pytest.raises(codec.CodecError, match=rf'^estimate\.data from sender 2: {full - 1} '
                           rf'values for n = 2, N = 3, m = 2 \(expected {full}\)'):
            encode(*args, **{**kw, 'y': [1.0]})
        with pytest.raises(ValueError, match='y needs its innovation'):
            encode(*args, y=[1.0, 2.0])
        with pytest.raises(ValueError, match='an innovation without the measurement'):
            encode(*args, innovation=[1.0, 2.0])


def test_indices_and_steady_offsets_match_hand_built_messages():
    """The three matrices, the stats and every steady segment come from their hand places."""
    S = len(codec.STATS_NAMES)
    hand = _by_hand(('header', [3, 1], 2), ('sigma', [1, 2, 3, 4], 2),
                    ('sigma_f', [5, 6, 7, 8], 2), ('sigma_t', [9, 10, 11, 12], 2),
                    ('stats', range(S), S))
    ic = codec.IndicesCodec(2, 3)
    mats = [np.arange(4.0).reshape(2, 2) + k for k in (1, 5, 9)]
    stats = dict(zip(codec.STATS_NAMES, map(float, range(S))))
    ser = _same_wire(ic.encode(3, 1, *mats, stats), ic.encode_raw(3, 1, *mats, stats), hand)
    for msg in (hand, ser):
        got = ic.decode(msg, 1)
        assert [m.tolist() for m in (got.sigma, got.sigma_f, got.sigma_t)] == [
            m.tolist() for m in mats]
        assert got.stats == stats
    keys = codec.STEADY_KEYS
    hand = _by_hand(('header', [2, 1, 1], 3), *((key, [k, -k], 1) for k, key in enumerate(keys)),
                    ('trace_bound', [1, 2, 3, 4], 2))
    sc = codec.SteadyCodec(2, 1)

    class Steady:
        trace_bound = np.array([[1.0, 2.0], [3.0, 4.0]])

    for k, key in enumerate(keys):
        setattr(Steady, key, np.array([k, -k], dtype=float).reshape(2, 1, 1))
    assert sc.encode(Steady) == hand
    got = sc.decode(hand)
    assert all(got[key].shape == (2, 1, 1) and got[key].ravel().tolist() == [k, -k]
               for k, key in enumerate(keys))
    assert got['trace_bound'].tolist() == [[1, 2], [3, 4]]
    empty = _by_hand(('header', [2, 1, 0], 3), *((key, [], 0) for key in keys + ('trace_bound',)))
    assert sc.encode(None) == empty and sc.decode(empty) is None
    assert codec.identify(hand) == codec.identify(empty) == 'steady'


def test_ready_matches_a_hand_built_message():
    """The ready flag: role, sender, ready_step, started, then the fingerprint."""
    hand = _by_hand(('header', [1, 4, 0, 0], 4), ('fingerprint', [], 0))
    assert codec.encode_ready(codec.ROLE_SENSOR, 4) == hand
    assert codec.decode_ready(hand, 5) == (1, 4, 0, 0, ()) and codec.identify(hand) == 'ready'
    hand = _by_hand(('header', [2, 0, 30, 25], 4), ('fingerprint', [7.0] * 8, 8))
    assert codec.encode_ready(codec.ROLE_MONITOR, 0, 30, 25, (7.0,) * 8) == hand
    assert codec.decode_ready(hand, 3) == (2, 0, 30, 25, (7.0,) * 8)
    assert codec.describe(hand) == {'layout': 'ready', 'role': 2, 'sender': 0,
                                    'ready_step': 30, 'started': 25,
                                    'fingerprint': [7.0] * 8}


def test_docstring_and_headers_follow_the_declarations():
    """The package docstring's table and HEADERS are what the declarations say."""
    assert codec.layout_table() in codec.__doc__, (
        'the layout table in cmdf_ros/codec/__init__.py is stale; paste codec.layout_table()')
    assert codec.HEADERS == {
        'consensus': ('step', 'round', 'sender'),
        'measurement': ('step', 'sender'),
        'truth': ('step', 'sensors'),
        'estimate': ('step', 'sender', 'stamp'),
        'indices': ('step', 'sender'),
        'steady': ('sensors', 'n', 'available'),
        'identified': ('sensors', 'n', 'available', 'step', 'steps_used', 'lags'),
        'ready': ('role', 'sender', 'ready_step', 'started'),
    }
    for name, layout in codec.LAYOUTS.items():
        assert name in codec.layout_table() and layout.name == name
        assert all(seg.label in codec.layout_table() for seg in layout.segments)


def test_health_codes_map_to_health_bits():
    """Every code of core.health has its bit; the bits are the order of HEALTH_BITS."""
    from cmdf_ros.core import health

    assert set(codec.HEALTH_CODES) == set(health.CODES)
    assert codec.health_bits(()) == 0
    assert codec.health_bits(['not_square']) == codec.health_bits(['not_finite']) == 1
    assert codec.health_bits(['asymmetric', 'not_positive_definite']) == 6
    assert codec.health_text(codec.health_bits(['unbounded'])) == 'growing without bound'
    h = health.check_covariance([[1.0, 2.0], [0.0, -1.0]])
    assert codec.health_text(codec.health_bits(h.codes)) == 'lost symmetry, not positive definite'
    with pytest.raises(ValueError, match='unknown health code'):
        codec.health_bits(['not_a_code'])


def test_codec_imports_without_rclpy():
    """The codec (and so the protocol layer) works where rclpy is not importable."""
    code = ('import sys, cmdf_ros.codec; print(cmdf_ros.codec.__file__); '
            'print(sorted(m for m in sys.modules if m.split(".")[0] == "rclpy"))')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                         check=True, timeout=60).stdout.splitlines()
    assert out == [codec.__file__, '[]'], out
