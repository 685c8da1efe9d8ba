"""
Bags: cmdf-launch --bag, their read-back, cmdf-replay, and cmdf-analyze on a bag.

The network tests run real processes (marked ``network``); each reads the bag with readers
that are not the package's own (rosbags' AnyReader with the Jazzy type store, and
mcap-ros2-support's decoder), decodes the estimates with the package's codec and
compares them with the JSONL record the monitor wrote, which reached the disk on another
path (the monitor's own subscriptions and json). The other tests need no ROS traffic: the
message definitions against the installed packages, a written bag read back, and one-line
errors for bags that cannot be used.
"""

import array
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import time

from cmdf_ros import codec
from cmdf_ros.codec import msgdefs
from cmdf_ros.protocol.bag import BagWriter
import netutil
import numpy as np
import pytest

REPO = netutil.REPO
CASE5 = netutil.scenario_path('case5')
STEPS = 30
SEED = 3
FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'


def _any_reader(path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores

    return AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY))


def _mcap_ros2_messages(path, topics=None):
    """Yield (schema, channel, message, decoded) through mcap-ros2-support's decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        yield from reader.iter_decoded_messages(topics=topics)


def _package_version():
    with open(os.path.join(REPO, 'package.xml'), encoding='utf-8') as f:
        return re.search(r'<version>([^<]+)</version>', f.read()).group(1).strip()


def _run(argv, env, timeout=60):
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=timeout)
    return proc.returncode, proc.stdout, proc.stderr


def _env(tmp_path, dom):
    # The tests without the network marker start no node; their environment is confined all
    # the same (this host, a domain held for the test).
    return netutil.ros_env(dom, tmp_path / 'log')


# Message definitions ------------------------------------------------------------------------

@pytest.mark.parametrize('type_name', [FLOAT64_ARRAY, 'diagnostic_msgs/msg/DiagnosticArray',
                                       'nav_msgs/msg/Odometry', 'geometry_msgs/msg/PointStamped'])
def test_definitions_are_the_installed_files_and_give_the_installed_hash(type_name):
    """The schema is the .msg file with its dependencies; rosbags hashes it as installed."""
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores

    text = msgdefs.definition(type_name)
    package, name = type_name.split('/msg/')
    own = msgdefs.msg_file(package, name)
    assert text.startswith(own)
    parts = text.split('=' * 80 + '\n')
    assert all(p.startswith('MSG: ') for p in parts[1:])
    # rosbags parses the text on its own and computes the type description hash from it;
    # the installed package wrote its hash at build time (rosidl).
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert store.hash_rihs01(type_name) == msgdefs.type_hash(type_name)
    assert msgdefs.type_hash(type_name).startswith('RIHS01_')


# A bag written without ROS ------------------------------------------------------------------

def _estimate_raw(k, sender, x):
    enc = codec.EstimateCodec(1, 5, 1)
    counters = {name: 0 for name in codec.COUNTER_NAMES}
    return enc.encode_raw(k, sender, 1.0, [x], [[2.0]], counters)


def _write_bag(path, scenario_file=CASE5, topics=('/s1/estimate',), steps=3):
    with open(scenario_file, encoding='utf-8') as f:
        text = f.read()
    bag = BagWriter(str(path), {'scenario': text, 'seed': 1, 'L': 5, 'version': 'test',
                                'namespace': '/'})
    for name in topics:
        bag.add_topic(name, FLOAT64_ARRAY)
    for k in range(1, steps + 1):
        for name in topics:
            bag.write(name, _estimate_raw(k, 1, 0.5 * k), 1000 + k)
    bag.close()
    return path


def test_a_written_bag_reads_back_with_rosbags_mcap_ros2_and_the_package(tmp_path):
    """Bytes, log times, metadata and schema survive; three readers agree."""
    from cmdf_ros.protocol.bag import open_bag

    path = _write_bag(tmp_path / 'b')
    assert sorted(os.listdir(path)) == ['b_0.mcap', 'metadata.yaml']
    expected = [(1000 + k, _estimate_raw(k, 1, 0.5 * k)) for k in (1, 2, 3)]
    with _any_reader(path) as reader:
        (conn,) = reader.connections
        assert (conn.topic, conn.msgtype, conn.msgcount) == ('/s1/estimate', FLOAT64_ARRAY, 3)
        got = [(t, bytes(raw)) for _, t, raw in reader.messages()]
        decoded = [codec.EstimateCodec(1, 5, 1).decode(reader.deserialize(raw, conn.msgtype), 1)
                   for _, _, raw in reader.messages()]
    assert got == expected
    assert [e.x[0] for e in decoded] == [0.5, 1.0, 1.5]
    msgs = list(_mcap_ros2_messages(path / 'b_0.mcap'))
    assert [(m.log_time, list(ros.data)[3]) for _, _, m, ros in msgs] == [
        (1001, 0.5), (1002, 1.0), (1003, 1.5)]
    schema, channel = msgs[0][:2]
    assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
    with open_bag(path) as bag:
        assert [(t, d) for _, t, d in bag.messages()] == expected
        assert bag.meta['seed'] == '1' and bag.meta['L'] == '5'


# Bad input: one line naming the file --------------------------------------------------------

def _bad_bags(tmp_path):
    good = _write_bag(tmp_path / 'good')
    magic = b'\x89MCAP0\r\n'
    text = tmp_path / 'text.mcap'
    text.write_text('not a bag\n')
    damaged = tmp_path / 'damaged.mcap'
    damaged.write_bytes(magic + bytes(range(256)) * 2 + magic)
    cut = tmp_path / 'cut'
    cut.mkdir()
    data = (good / 'good_0.mcap').read_bytes()
    (cut / 'cut_0.mcap').write_bytes(data[:len(data) // 2])
    empty = tmp_path / 'empty'
    empty.mkdir()
    wrong = _write_bag(tmp_path / 'wrong', topics=('/elsewhere',))
    return {'missing': (tmp_path / 'nope.mcap', 'no such bag'),
            'text': (text, 'not a readable MCAP bag .not an MCAP file'),
            'damaged': (damaged, 'not a readable MCAP bag'),
            'truncated': (cut, 'not a readable MCAP bag .truncated'),
            'no storage': (empty, 'expected one .mcap file'),
            'no topics': (wrong, 'no estimate topic of case5|no /s1/measurement')}


@pytest.mark.parametrize('tool', ['identify', 'replay'])
def test_bad_bags_give_one_line_naming_the_file(tmp_path, tool):
    """A missing, corrupt, truncated, empty or foreign bag: exit 2, one line, no traceback."""
    with netutil.domain() as dom:
        _check_bad_bags(tmp_path, tool, _env(tmp_path, dom))


def _check_bad_bags(tmp_path, tool, env):
    for what, (path, text) in _bad_bags(tmp_path).items():
        if tool == 'identify':
            argv = [sys.executable, '-m', 'cmdf_ros.tools.analyze', 'identify', CASE5,
                    str(path)]
        else:
            argv = [sys.executable, '-m', 'cmdf_ros.tools.replay', str(path)]
        rc, out, err = _run(argv, env)
        lines = err.strip().splitlines()
        assert rc == 2, (what, rc, err)
        assert len(lines) == 1 and 'Traceback' not in err, (what, err)
        assert str(path) in lines[0] and re.search(text, lines[0]), (what, lines[0])


def test_launch_refuses_a_bag_that_exists_and_a_replay_of_another_scenario(tmp_path):
    """--bag into an existing directory, --replay of an example1 bag for case5: one line."""
    (tmp_path / 'taken').mkdir()
    other = _write_bag(tmp_path / 'ex1', scenario_file=netutil.scenario_path('example1'))
    launch = [sys.executable, '-m', 'cmdf_ros.tools.launch', CASE5]
    for extra, text in ((['--bag', str(tmp_path / 'taken')], 'already exists'),
                        (['--replay', str(other)], 'is a run of example1'),
                        (['--replay', str(tmp_path / 'nope')], 'no such bag')):
        with netutil.domain() as dom:
            rc, out, err = _run(launch + extra, _env(tmp_path, dom))
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert text in err and 'Traceback' not in err, err


# The network --------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def case5_bag(tmp_path_factory):
    """Run case5 with --record and --bag; return (record, bag, ns before, ns after)."""
    tmp = tmp_path_factory.mktemp('case5_bag')
    record, bag = tmp / 'run.jsonl', tmp / 'run_bag'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp / 'log')
        before = time.time_ns()
        rc, out, err = netutil.finish(netutil.start(netutil.launch_argv(
            'case5', STEPS, record, dom, seed=SEED, extra=['--bag', str(bag)]), env), 200)
        after = time.time_ns()
    assert rc == 0, f'cmdf-launch --bag failed ({rc}):\n{out}\n{err}'
    return record, bag, before, after


def _as_ros(msg):
    """Return an mcap_ros2 Float64MultiArray as the rclpy message type (for the codec)."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    out = Float64MultiArray()
    out.layout.dim = [MultiArrayDimension(label=d.label, size=d.size, stride=d.stride)
                      for d in msg.layout.dim]
    out.layout.data_offset = msg.layout.data_offset
    out.data = array.array('d', msg.data)
    return out


def _decode_estimate(msg, i):
    """Decode a deserialized case5 estimate of sensor i (tagged when the run authenticated)."""
    tagged = msg.layout.dim[-1].label == 'tag'
    return codec.EstimateCodec(1, 5, 1, tagged=tagged).decode(msg, i)


def _anyreader_estimates(bag):
    """Return {(k, i): Estimate} decoded from rosbags' deserialized messages."""
    out = {}
    with _any_reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith('/estimate')]
        for conn, _, raw in reader.messages(connections=conns):
            i = int(conn.topic.split('/')[1][1:])
            est = _decode_estimate(reader.deserialize(raw, conn.msgtype), i)
            assert (est.step, i) not in out, f'two estimates of sensor {i} at step {est.step}'
            out[est.step, i] = est
    return out


def _mcap_ros2_estimates(bag):
    out = {}
    topics = [f'/s{i}/estimate' for i in range(1, 6)]
    for _, channel, _, ros in _mcap_ros2_messages(next(bag.glob('*.mcap')), topics):
        i = int(channel.topic.split('/')[1][1:])
        est = _decode_estimate(_as_ros(ros), i)
        out[est.step, i] = est
    return out


def _record_estimates(record):
    return {(r['k'], int(i)): e for r in netutil.read_record(record)
            for i, e in r['estimates'].items()}


def _assert_same_estimates(decoded, recorded, what):
    assert sorted(decoded) == sorted(recorded), what
    assert sorted(decoded) == [(k, i) for k in range(1, STEPS + 1) for i in range(1, 6)]
    for key, est in decoded.items():
        rec = recorded[key]
        # Exact: JSON keeps every double (repr round trip), the bag the bytes.
        assert np.array_equal(est.x, np.array(rec['x'])), (what, key, est.x, rec['x'])
        assert np.array_equal(est.sigma_f, np.array(rec['sigma_f'])), (what, key)


@pytest.mark.network
def test_bag_estimates_equal_the_record_through_rosbags_and_mcap_ros2(case5_bag):
    """Every estimate x and Sigma^f per sensor and step: bag (two readers) == JSONL record."""
    record, bag, _, _ = case5_bag
    recorded = _record_estimates(record)
    _assert_same_estimates(_anyreader_estimates(bag), recorded, 'rosbags AnyReader')
    _assert_same_estimates(_mcap_ros2_estimates(bag), recorded, 'mcap_ros2')


@pytest.mark.network
def test_bag_has_every_topic_schema_metadata_and_receive_times(case5_bag):
    """Topics and counts, ros2msg schemas, cdr, the run's metadata, log times in the run."""
    from mcap.reader import make_reader
    import yaml

    _, bag, before, after = case5_bag
    with open(CASE5, encoding='utf-8') as f:
        scenario_text = f.read()
    with _any_reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for c in reader.connections:
            # Definitions embedded (rosbags built its types from them, and checked their
            # hashes against metadata.yaml's type_description_hash).
            assert c.msgdef.data and c.msgdef.format.name == 'MSG', c.topic
        times = [t for _, t, _ in reader.messages()]
        flags = {(m.layout.dim and tuple(m.data[:2])) for c, _, raw in reader.messages()
                 if c.topic == '/ready'
                 for m in [reader.deserialize(raw, c.msgtype)]}
    # One flag of every sensor and of the monitor (a latched sample may be delivered twice
    # when a reader and a writer rematch on a starved machine).
    assert flags == {(1.0, float(i)) for i in range(1, 6)} | {(2.0, 0.0)}, flags
    for i in range(1, 6):
        assert counts[f'/s{i}/measurement'] == STEPS and counts[f'/s{i}/estimate'] == STEPS
        assert counts[f'/s{i}/consensus'] == STEPS * 5     # L = 5 rounds
    assert counts['/truth'] == STEPS and counts['/monitor/indices'] == STEPS * 5
    assert 6 <= counts['/ready'] and counts['/monitor/steady'] == 1
    assert counts['/diagnostics'] >= 1
    assert before < min(times) and max(times) < after
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        schema = next(s for s in summary.schemas.values() if s.name == FLOAT64_ARRAY)
        assert b'MSG: std_msgs/MultiArrayLayout' in schema.data
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    with open(bag / 'metadata.yaml', encoding='utf-8') as f:
        info = yaml.safe_load(f)['rosbag2_bagfile_information']
    for found in (meta['cmdf_ros'], info['custom_data']):
        assert found['scenario'] == scenario_text
        assert (found['seed'], found['L'], found['steps']) == (str(SEED), '5', str(STEPS))
        assert found['version'] == _package_version()
    assert info['version'] >= 5 and info['storage_identifier'] == 'mcap'
    assert info['message_count'] == len(times)


@pytest.mark.network
def test_bag_rows_equal_the_record_rows(case5_bag):
    """cmdf-analyze's bag reader gives the record's rows (indices and stats included)."""
    from cmdf_ros.protocol.bagrecord import read_rows

    record, bag, _, _ = case5_bag
    rows, recorded = read_rows(str(bag)), netutil.read_record(record)
    assert [r['k'] for r in rows] == [r['k'] for r in recorded] == list(range(1, STEPS + 1))
    for got, want in zip(rows, recorded):
        for key in ('truth', 'measurements', 'indices', 'stats'):
            assert got[key] == want[key], (got['k'], key)
        for i, est in want['estimates'].items():
            assert {key: got['estimates'][i][key] for key in est} == est, (got['k'], i)
    assert {k: rows[0]['run'][k] for k in recorded[0]['run']} == recorded[0]['run']


def _replay(case5_bag, tmp_path, extra=()):
    _, bag, _, _ = case5_bag
    record = tmp_path / 'replayed.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        argv = netutil.launch_argv('case5', STEPS, record, dom,
                                   extra=['--replay', str(bag), *extra])
        rc, out, err = netutil.finish(netutil.start(argv, env), 200)
    assert rc == 0, f'cmdf-launch --replay failed ({rc}):\n{out}\n{err}'
    return netutil.read_record(record)


@pytest.mark.network
def test_replay_into_fresh_sensors_is_bit_identical(case5_bag, tmp_path):
    """No plant: cmdf-replay's measurements give every recorded estimate bit for bit."""
    rows = _replay(case5_bag, tmp_path)
    replayed = {(r['k'], int(i)): e for r in rows for i, e in r['estimates'].items()}
    _assert_same_estimates(_anyreader_estimates(case5_bag[1]), replayed, 'replay')
    # The truth the monitor got is the recorded one too (no plant drew anything).
    recorded = netutil.read_record(case5_bag[0])
    assert [r['truth'] for r in rows] == [r['truth'] for r in recorded]


@pytest.mark.network
def test_replay_with_another_L_gives_other_estimates(case5_bag, tmp_path):
    """The control: the same measurements at L = 2 do not reproduce the L = 5 estimates."""
    rows = _replay(case5_bag, tmp_path, extra=['--L', '2'])
    recorded = _record_estimates(case5_bag[0])
    assert len(rows) == STEPS
    differ = [(r['k'], i) for r in rows for i, e in r['estimates'].items()
              if e['x'] != recorded[r['k'], int(i)]['x']]
    assert len(differ) > STEPS


@pytest.mark.network
def test_identify_says_the_same_for_the_record_and_the_bag(tmp_path):
    """cmdf-analyze identify on a 300-step example1 run: the record and its bag agree."""
    record, bag = tmp_path / 'run.jsonl', tmp_path / 'run_bag'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        rc, out, err = netutil.finish(netutil.start(netutil.launch_argv(
            'example1', 300, record, dom, seed=5, extra=['--bag', str(bag)]), env), 200)
    assert rc == 0, f'cmdf-launch failed ({rc}):\n{out}\n{err}'
    results = []
    for source in (record, bag):
        rc, out, err = _run([sys.executable, '-m', 'cmdf_ros.tools.analyze', 'identify',
                             netutil.scenario_path('example1'), str(source), '--lags', '2',
                             '--json'], env, timeout=120)
        assert rc == 0, err
        res = json.loads(out)
        assert res.pop('record') == str(source)
        results.append(res)
    assert results[0] == results[1]
    assert results[0]['steps_used'] > 250


@pytest.mark.network
def test_the_recorder_runs_standalone_and_refuses_without_a_bag(tmp_path):
    """The recorder module runs on its own; without -p bag:= it says so in one line."""
    with netutil.domain() as dom:
        rc, out, err = _run([sys.executable, '-m', 'cmdf_ros.nodes.recorder', '--ros-args',
                             '-p', f'scenario:={CASE5}'], _env(tmp_path, dom))
    assert rc == 2 and 'bag: required' in err and 'Traceback' not in err, err


@pytest.mark.network
def test_a_timing_run_replays_bit_identical_on_a_simulated_clock(tmp_path):
    """
    robots_gps with simulated drivers and dropouts, recorded; replayed on /clock: the same.

    cmdf-replay publishes each step's measurement (none where the recording had none) on the
    drivers' topics and steps the sensors (use_sim_time) with /clock; every estimate, and
    which steps had a measurement, equal the recording's. The recorded run's clock was the
    wall clock, the replay's is simulated: the replay took its own time.
    """
    steps = 30
    record, bag, replayed = tmp_path / 'run.jsonl', tmp_path / 'timing_bag', tmp_path / 'r.jsonl'
    # A replay does not replay faults: the recording must not drop a round on a starved
    # machine (the auto deadline is one period), so its deadline is long.
    params = tmp_path / 'long.yaml'
    params.write_text('/**:\n  ros__parameters:\n    round_deadline: 5.0\n')
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        argv = netutil.launch_argv('robots_gps', steps, record, dom, seed=3,
                                   extra=['--simulate', '--dropout', '0.15', '--bag', str(bag),
                                          '--params-file', str(params)])
        rc, out, err = netutil.finish(netutil.start(argv, env), 200)
        assert rc == 0, f'cmdf-launch --simulate --bag failed ({rc}):\n{out}\n{err}'
        argv = netutil.launch_argv('robots_gps', steps, replayed, dom,
                                   extra=['--replay', str(bag)])
        rc, out, err = netutil.finish(netutil.start(argv, env), 200)
        assert rc == 0, f'cmdf-launch --replay failed ({rc}):\n{out}\n{err}'
    a, b = netutil.read_record(record), netutil.read_record(replayed)
    assert [r['k'] for r in a] == [r['k'] for r in b] and len(a) == steps
    assert a[0]['k'] > 10 ** 9                  # the steps of the recorded wall clock
    without = 0
    for ra, rb in zip(a, b):
        for i, ea in ra['estimates'].items():
            eb = rb['estimates'][i]
            assert (ea['x'], ea['sigma_f'], ea['y']) == (eb['x'], eb['sigma_f'], eb['y']), \
                (ra['k'], i)
            without += ea['y'] is None
    assert without > 0                          # the dropouts were replayed as dropouts
