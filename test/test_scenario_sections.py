"""
The scenario sections for real sensors.

Timing, constant_velocity, optional actual covariances, sensor inputs and the output
(core.timing, core.models, core.actual, core.interfaces). Rejections each have a file in
test/scenarios_broken (mapped in test_scenario.py); here are the accepted forms, what they are
stored as, the exact step windows and the round trips.
"""

import copy
import dataclasses
from decimal import Decimal
from fractions import Fraction
import json
import pathlib
import pickle
import subprocess
import sys

from cmdf_ros.core.actual import ActualCovariancesUnknown, describe_missing
from cmdf_ros.core.errors import ScenarioError
from cmdf_ros.core.interfaces import field_path, topic_problem
from cmdf_ros.core.scenario import Input, load_scenario, Output, parse_scenario, Timing
import numpy as np
import pytest
from test_scenario import EXAMPLE1

ROOT = pathlib.Path(__file__).resolve().parents[1]
ROBOTS = ROOT / 'config' / 'scenarios' / 'robots_gps.yaml'

POINT = {'topic': '/robot1/gps', 'type': 'geometry_msgs/msg/PointStamped',
         'fields': ['point.x', 'point.y']}


def cv_scenario(**changes):
    """Return a 2-D constant-velocity scenario dict (two sensors seeing both positions)."""
    H = [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    data = {
        'name': 'cv',
        'timing': {'period': 0.1},
        'model': {'constant_velocity': {'dims': 2, 'dt': 0.1, 'q': 1.0, 'q_actual': 2.0}},
        'initial': {'x0': [0.0] * 4, 'P0': 1.0},
        'sensors': [{'H': H, 'R': 1.0, 'R_nominal': 1.2, 'input': dict(POINT)},
                    {'H': H, 'R': 0.5, 'R_nominal': 0.4}],
        'topology': {'edges': [[1, 2]], 'weights': 'metropolis'},
        'consensus_rounds': 1,
        'output': {'frame_id': 'map', 'position': [0, 2], 'velocity': [1, 3]},
    }
    data.update(changes)
    return data


def without_actual(data):
    """Return a copy of a scenario dict with model.Q, q_actual and every R removed."""
    data = copy.deepcopy(data)
    data['model'].pop('Q', None)
    data['model'].get('constant_velocity', {}).pop('q_actual', None)
    for sensor in data['sensors']:
        sensor.pop('R', None)
    return data


def _error(data):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data)
    return info.value


# timing ------------------------------------------------------------------------------------

def test_timing_is_stored_and_defaults_epoch_to_zero():
    s = parse_scenario(cv_scenario())
    assert s.timing == Timing(0.1, 0.0)
    assert (s.timing.period, s.timing.epoch) == (0.1, 0.0)
    assert type(s.timing.epoch) is float
    s = parse_scenario(cv_scenario(timing={'period': 1, 'epoch': 1700000000}))
    assert s.timing == Timing(1.0, 1.7e9)
    assert parse_scenario(EXAMPLE1).timing is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.timing.period = 2.0


@pytest.mark.parametrize('timing, field, problem', [
    ({'period': -0.5}, 'timing.period', 'must be > 0, got -0.5'),
    ({'period': 1e-10}, 'timing.period', 'must be at least 1 ns (1e-9), got 1e-10'),
    ({'period': float('inf')}, 'timing.period', 'must be finite'),
    ({'period': '0.1'}, 'timing.period', "expected a number, got string '0.1'"),
    ({'period': True}, 'timing.period', 'got bool true'),
    ({'epoch': 0.0}, 'timing.period', 'missing required field'),
    ({'period': 0.1, 'epoch': None}, 'timing.epoch', 'expected a number, got null'),
    ([0.1], 'timing', 'expected a mapping with keys period'),
])
def test_timing_rejections(timing, field, problem):
    err = _error(cv_scenario(timing=timing))
    assert (err.field, str(err).startswith(f'{field}: ')) == (field, True)
    assert problem in str(err)


class _Stamp:
    """Like builtin_interfaces/msg/Time (a header stamp)."""

    def __init__(self, sec, nanosec):
        self.sec, self.nanosec = sec, nanosec


class _RclpyTime:
    """Like rclpy.time.Time: integer nanoseconds."""

    def __init__(self, nanoseconds):
        self.nanoseconds = nanoseconds


def test_step_windows_at_the_boundaries():
    t = Timing(0.1)
    # (t0 + (k-1)T, t0 + kT]: the end belongs to step k, the next nanosecond to k + 1.
    assert t.step_of(0.1) == 1
    assert t.step_of((0, 100_000_000)) == 1
    assert t.step_of((0, 100_000_001)) == 2
    assert t.step_of(_Stamp(0, 1)) == 1
    assert t.step_of(0.0) == 0
    assert t.step_of(-0.05) == 0
    assert t.step_of(-0.1) == -1
    assert t.step_of(0.3) == 3
    assert 3 * 0.1 != 0.3 and t.step_of(3 * 0.1) == 3       # float noise below 0.5 ns
    assert t.step_of(0.300000001) == 4                       # a real nanosecond after
    assert t.step_of(Fraction(3, 10)) == 3
    assert t.step_of(Decimal('0.3')) == 3
    assert t.step_of(_RclpyTime(300_000_000)) == 3
    assert t.step_of(_RclpyTime(300_000_001)) == 4
    assert t.step_of(np.float64(0.25)) == 3
    assert t.step_of(2) == 20 and t.step_of(np.int64(2)) == 20
    assert t.window(3) == (0.2, 0.3) and t.end(3) == 0.3
    assert t.window(1) == (0.0, 0.1) and t.end(0) == 0.0
    assert t.exact_end(7) == Fraction(7, 10)


def test_step_windows_on_a_unix_epoch():
    t = Timing(0.1, 1700000000.0)
    assert t.step_of(_Stamp(1700000000, 300_000_000)) == 3
    assert t.step_of(_Stamp(1700000000, 300_000_001)) == 4
    assert t.step_of(1700000000.3) == 3
    assert t.step_of(_Stamp(1700000000, 0)) == 0
    assert t.end(3) == 1700000000.3
    assert t.window(10) == (1700000000.9, 1700000001.0)


@pytest.mark.parametrize('period, epoch', [(0.1, 0.0), (0.05, 12.5), (1 / 3, 0.0),
                                           (0.02, 1700000000.0), (2.5, -7.25)])
def test_step_of_matches_exact_windows(period, epoch):
    """Against the definition in whole nanoseconds: the smallest k with stamp <= t0 + kT."""
    t = Timing(period, epoch)
    T = round(Fraction(repr(period)) * 10 ** 9)
    t0 = round(Fraction(repr(epoch)) * 10 ** 9)
    assert (t.period_ns, t.epoch_ns) == (T, t0)
    rng = np.random.default_rng(5)
    for k in list(range(-3, 40)) + [int(v) for v in rng.integers(40, 10 ** 6, 200)]:
        end_ns = t0 + k * T
        assert t.exact_end(k) == Fraction(end_ns, 10 ** 9)
        assert t.step_of(divmod(end_ns, 10 ** 9)) == k
        assert t.step_of(divmod(end_ns + 1, 10 ** 9)) == k + 1
        assert t.step_of(Fraction(end_ns, 10 ** 9) + Fraction(1, 10 ** 12)) == k + 1
        if abs(end_ns) < 2 ** 40:       # floats hold these to well below a nanosecond
            assert t.step_of(t.end(k)) == k
            start, end = t.window(k)
            assert (start, end) == (t.end(k - 1), t.end(k))
            assert t.step_of(start) == k - 1
        assert t.step_of(_RclpyTime(end_ns - T // 2)) == k


def test_timing_refuses_bad_stamps_and_values():
    t = Timing(0.1)
    for bad in (True, 'x', None, (1, 2.5), (1.0, 2)):
        with pytest.raises(TypeError):
            t.step_of(bad)
    for bad in (float('nan'), float('inf'), Decimal('NaN')):
        with pytest.raises(ValueError):
            t.step_of(bad)
    with pytest.raises(TypeError):
        t.window(1.5)
    with pytest.raises(ValueError):
        Timing(0.0)
    with pytest.raises(ValueError):
        Timing(4e-10)                   # rounds to 0 ns
    assert Timing(6e-10).period_ns == 1
    with pytest.raises(ValueError):
        Timing(0.1, float('nan'))
    with pytest.raises(TypeError):
        Timing('0.1')


# constant_velocity ---------------------------------------------------------------------------

def test_constant_velocity_matrices():
    """F and the white-noise-acceleration Q, element by element, state (p1, v1, p2, v2)."""
    dt, q, qa = 0.1, 1.0, 2.0
    s = parse_scenario(cv_scenario())
    F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1]])
    block = np.array([[dt ** 4 / 4, dt ** 3 / 2], [dt ** 3 / 2, dt ** 2]])
    Q_axis = np.zeros((4, 4))
    Q_axis[:2, :2] = block
    Q_axis[2:, 2:] = block
    np.testing.assert_array_equal(s.F, F)
    np.testing.assert_allclose(s.Q_nominal, q * Q_axis, rtol=1e-15, atol=0)
    np.testing.assert_allclose(s.Q, qa * Q_axis, rtol=1e-15, atol=0)
    # Rank 1 per axis: Q = q G G^T with G = [dt^2/2, dt].
    assert np.linalg.matrix_rank(s.Q_nominal) == 2
    assert (s.n, s.constant_velocity.dims, s.constant_velocity.n) == (4, 2, 4)
    for arr in (s.F, s.Q, s.Q_nominal):
        assert not arr.flags.writeable and arr.dtype == np.float64


def test_constant_velocity_with_Q_beside_and_without_actual():
    data = cv_scenario()
    del data['model']['constant_velocity']['q_actual']
    data['model']['Q'] = {'diag': [1.0, 2.0, 3.0, 4.0]}
    s = parse_scenario(data)
    np.testing.assert_array_equal(s.Q, np.diag([1.0, 2.0, 3.0, 4.0]))
    assert s.constant_velocity.q_actual is None
    three = cv_scenario(initial={'x0': [0.0] * 6, 'P0': 1.0},
                        sensors=[{'H': [[1.0, 0, 0, 0, 0, 0]], 'R_nominal': 1.0}],
                        topology={'edges': [], 'weights': 'metropolis'})
    three['model']['constant_velocity'].update(dims=3, dt=0.5)
    del three['model']['constant_velocity']['q_actual']
    del three['output']
    s = parse_scenario(three)
    assert s.n == 6 and s.Q is None and not s.has_actual
    np.testing.assert_array_equal(s.F[4:, 4:], [[1.0, 0.5], [0.0, 1.0]])


def test_constant_velocity_sizes_name_their_source():
    err = _error(cv_scenario(initial={'x0': [0.0, 0.0], 'P0': 1.0}))
    assert str(err) == ('initial.x0: expected length 4, got 2 (n = 4 is set by '
                        'model.constant_velocity.dims)')
    data = cv_scenario()
    data['sensors'][1]['H'] = [[1.0, 0.0]]
    assert 'set by model.constant_velocity.dims' in str(_error(data))


def test_dt_other_than_the_period_warns():
    s = parse_scenario(cv_scenario(timing={'period': 0.2}))
    assert len(s.warnings) == 1
    assert s.warnings[0].startswith('model.constant_velocity.dt: 0.1 s differs from '
                                    'timing.period 0.2 s')
    assert parse_scenario(cv_scenario()).warnings == ()


# the actual covariances are optional -----------------------------------------------------------

def test_scenario_without_actual_covariances():
    s = parse_scenario(without_actual(EXAMPLE1))
    assert s.Q is None and all(x.R is None for x in s.sensors)
    assert not s.has_actual
    assert s.missing_actual == ('model.Q', 'sensors[1].R', 'sensors[2].R', 'sensors[3].R')
    np.testing.assert_array_equal(s.Q_nominal, [[2.0]])
    assert parse_scenario(EXAMPLE1).has_actual
    assert parse_scenario(EXAMPLE1).missing_actual == ()
    data = s.to_dict()
    assert 'Q' not in data['model'] and all('R' not in x for x in data['sensors'])
    again = parse_scenario(json.loads(json.dumps(data)))
    assert again.to_dict() == data and not again.has_actual


@pytest.mark.parametrize('drop, field', [
    (lambda d: d['model'].pop('Q'), 'model.Q'),
    (lambda d: d['sensors'][2].pop('R'), 'sensors[3].R'),
])
def test_actual_covariances_are_all_or_none(drop, field):
    data = copy.deepcopy(EXAMPLE1)
    drop(data)
    err = _error(data)
    assert err.field == field
    assert str(err).startswith(f'{field}: missing required field (')
    assert 'give model.Q and every sensors[i].R, or leave them all out' in str(err)


def test_describe_missing_and_the_error():
    assert describe_missing(['model.Q', 'sensors[1].R', 'sensors[2].R', 'sensors[4].R']) == (
        'model.Q, sensors[1..2].R and sensors[4].R')
    assert describe_missing(['sensors[3].R']) == 'sensors[3].R'
    err = ActualCovariancesUnknown('simulate', ['model.Q', 'sensors[1].R', 'sensors[2].R'])
    assert str(err) == ('simulate: needs the actual covariances; model.Q and sensors[1..2].R '
                        'are not given')
    again = pickle.loads(pickle.dumps(err))
    assert (str(again), again.what, again.missing) == (str(err), err.what, err.missing)
    assert isinstance(err, ValueError)
    assert str(ActualCovariancesUnknown('x', ['model.Q'])).endswith('model.Q is not given')


# input -------------------------------------------------------------------------------------

def test_input_is_stored():
    s = parse_scenario(cv_scenario())
    sensor = s.sensors[0]
    assert sensor.input == Input('/robot1/gps', 'geometry_msgs/msg/PointStamped',
                                 ('point.x', 'point.y'))
    assert sensor.input.paths == ((('point', None), ('x', None)), (('point', None), ('y', None)))
    assert s.sensors[1].input is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        sensor.input.topic = '/x'


@pytest.mark.parametrize('topic', ['/robot1/gps', 'robot1/gps', 'gps', '~/gps', '~', '/a_b/c1',
                                   '_private/x', '/A/B'])
def test_valid_topic_names(topic):
    assert topic_problem(topic) is None
    data = cv_scenario()
    data['sensors'][0]['input']['topic'] = topic
    assert parse_scenario(data).sensors[0].input.topic == topic


@pytest.mark.parametrize('topic, problem', [
    ('', 'must not be empty'), ('/robot1/', 'must not end with /'), ('/', 'must not end'),
    ('/a//b', 'must not contain //'), ('~gps', '~ must be followed by /'),
    ('/a/~/b', '~ (the private namespace) may only be the first'), ('1gps', 'starts with a digit'),
    ('/a/9b', "name part '9b' starts with a digit"), ('{node}/x', 'substitutions'),
    ('/a-b', "character '-' is not allowed"), ('/gps\u00e9', 'is not allowed'),
    ('/' + 'a' * 247, 'longer than 247 characters'),
])
def test_invalid_topic_names(topic, problem):
    assert problem in topic_problem(topic)
    data = cv_scenario()
    data['sensors'][0]['input']['topic'] = topic
    err = _error(data)
    assert str(err).startswith('sensors[1].input.topic: not a valid ROS 2 topic name: ')


@pytest.mark.parametrize('kind, problem', [
    ('sensor_msgs/msg/NavSatFix', None), ('my_pkg2/msg/Fix2D', None),
    ('geometry_msgs/PointStamped', 'write geometry_msgs/msg/PointStamped'),
    ('PointStamped', 'expected pkg/msg/Name'), ('a/msg/B/C', 'expected pkg/msg/Name'),
    ('Geometry_msgs/msg/Point', "package name 'Geometry_msgs'"),
    ('geometry__msgs/msg/Point', 'package name'), ('geometry_msgs_/msg/Point', 'package name'),
    ('geometry_msgs/msg/point', "message name 'point'"),
    ('geometry_msgs/action/Point', "not 'action'"),
])
def test_message_types(kind, problem):
    data = cv_scenario()
    data['sensors'][0]['input']['type'] = kind
    if problem is None:
        assert parse_scenario(data).sensors[0].input.type == kind
    else:
        err = _error(data)
        assert err.field == 'sensors[1].input.type' and problem in str(err)


def test_field_paths():
    assert field_path('pose.pose.position.x') == (('pose', None), ('pose', None),
                                                  ('position', None), ('x', None))
    assert field_path('data[2]') == (('data', 2),)
    assert field_path('a.b[10].c') == (('a', None), ('b', 10), ('c', None))
    for bad in ('', 'a.', '.a', 'a..b', '1a', 'a[]', 'a[-1]', 'a[1][2]', 'a b', 'a[x]'):
        with pytest.raises(ValueError):
            field_path(bad)
    data = cv_scenario()
    data['sensors'][0]['input']['fields'] = ['data[0]', 'data[1]']
    assert parse_scenario(data).sensors[0].input.fields == ('data[0]', 'data[1]')
    for fields, field in (([], 'sensors[1].input.fields'), ('point.x', 'sensors[1].input.fields'),
                          (['point.x', 3], 'sensors[1].input.fields[2]')):
        data['sensors'][0]['input']['fields'] = fields
        assert _error(data).field == field


# output ------------------------------------------------------------------------------------

def test_output_is_stored():
    s = parse_scenario(cv_scenario())
    assert s.output == Output('map', None, (0, 2), (1, 3))
    data = cv_scenario(output={'frame_id': 'odom', 'child_frame_id': 'target',
                               'velocity': [1.0, 3]})
    out = parse_scenario(data).output
    assert (out.frame_id, out.child_frame_id, out.position, out.velocity) == (
        'odom', 'target', (), (1, 3))
    assert all(type(i) is int for i in out.velocity)
    assert parse_scenario(cv_scenario(output={'frame_id': 'map', 'position': [3]})).output == (
        Output('map', position=(3,)))
    assert parse_scenario(EXAMPLE1).output is None


@pytest.mark.parametrize('output, field', [
    ({'frame_id': 'map', 'position': [True]}, 'output.position[1]'),
    ({'frame_id': 'map', 'position': [0.5]}, 'output.position[1]'),
    ({'frame_id': 'map', 'position': [-1]}, 'output.position[1]'),
    ({'frame_id': 'map', 'position': []}, 'output.position'),
    ({'frame_id': '', 'position': [0]}, 'output.frame_id'),
    ({'frame_id': 3, 'position': [0]}, 'output.frame_id'),
    ({'frame_id': 'map', 'child_frame_id': '/b', 'position': [0]}, 'output.child_frame_id'),
    ({'frame_id': 'map', 'positon': [0]}, 'output.positon'),
    ('map', 'output'),
])
def test_output_rejections(output, field):
    assert _error(cv_scenario(output=output)).field == field


# copies keep the new fields --------------------------------------------------------------------

def test_copies_keep_the_new_fields():
    s = parse_scenario(cv_scenario())
    for copy_ in (s.with_L(4), pickle.loads(pickle.dumps(s)), dataclasses.replace(s, seed=3),
                  parse_scenario(json.loads(json.dumps(s.to_dict())))):
        assert copy_.timing == s.timing and copy_.output == s.output
        assert copy_.constant_velocity == s.constant_velocity
        assert [x.input for x in copy_.sensors] == [x.input for x in s.sensors]
        np.testing.assert_array_equal(copy_.Q, s.Q)
        assert copy_.to_dict()['model'] == s.to_dict()['model']
    assert s.with_L(4).L == 4
    real = parse_scenario(without_actual(cv_scenario()))
    assert real.with_L(0).missing_actual == real.missing_actual
    again = parse_scenario(real.to_dict())
    assert again.to_dict() == real.to_dict() and not again.has_actual


def test_to_dict_writes_the_new_sections():
    data = parse_scenario(cv_scenario()).to_dict()
    assert data['timing'] == {'period': 0.1, 'epoch': 0.0}
    assert data['model'] == {'constant_velocity': {'dims': 2, 'dt': 0.1, 'q': 1.0,
                                                   'q_actual': 2.0}}
    assert data['sensors'][0]['input'] == POINT
    assert 'input' not in data['sensors'][1]
    assert data['output'] == {'frame_id': 'map', 'position': [0, 2], 'velocity': [1, 3]}
    assert set(parse_scenario(EXAMPLE1).to_dict()) == {
        'name', 'description', 'seed', 'steps', 'model', 'initial', 'sensors', 'topology',
        'consensus_rounds'}


# the shipped example ---------------------------------------------------------------------------

def test_robots_gps():
    s = load_scenario(ROBOTS)
    assert (s.N, s.n, s.L, s.steps) == (4, 4, 3, 60)
    assert s.edges == ((1, 2), (2, 3), (3, 4))
    assert s.timing == Timing(0.1, 0.0)
    cv = s.constant_velocity
    assert (cv.dims, cv.dt) == (2, 0.1) and cv.q_actual is not None
    assert s.has_actual and s.warnings == ()
    assert s.output == Output('map', None, (0, 2), (1, 3))
    R_nominal = []
    for sensor in s.sensors:
        np.testing.assert_array_equal(sensor.H, [[1, 0, 0, 0], [0, 0, 1, 0]])
        assert sensor.input == Input(f'/robot{sensor.id}/target',
                                     'geometry_msgs/msg/PointStamped', ('point.x', 'point.y'))
        R_nominal.append(float(sensor.R_nominal[0, 0]))
        np.testing.assert_array_equal(sensor.R_nominal, R_nominal[-1] * np.eye(2))
    assert all(0.8 <= r <= 1.25 for r in R_nominal) and len(set(R_nominal)) > 1
    assert 'real deployment' in s.description


def test_robots_gps_passes_check():
    proc = subprocess.run([sys.executable, '-m', 'cmdf_ros.tools.analyze', 'check', str(ROBOTS)],
                          capture_output=True, text=True, cwd=ROOT, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ''
    assert 'Assumption 4 at L=3: holds' in proc.stdout
