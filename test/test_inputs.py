"""Sensor inputs from real drivers: checking field paths, reading (stamp, y), building messages."""

import math
import os
import subprocess
import sys
from types import SimpleNamespace

from cmdf_ros import codec
from cmdf_ros.codec import inputs
from cmdf_ros.core.errors import ScenarioError
from geometry_msgs.msg import PointStamped
import numpy as np
import pytest
from sensor_msgs.msg import JointState


def _input(type_name, fields, topic='/gps/fix'):
    return SimpleNamespace(topic=topic, type=type_name, fields=list(fields))


ROUND_TRIPS = [
    ('geometry_msgs/msg/PointStamped', ['point.x', 'point.y']),
    ('geometry_msgs/msg/PoseStamped', ['pose.position.x', 'pose.position.y']),
    ('geometry_msgs/msg/PoseWithCovarianceStamped', ['pose.pose.position.x']),
    ('sensor_msgs/msg/NavSatFix', ['latitude', 'longitude']),
    ('sensor_msgs/msg/Range', ['range']),
    ('geometry_msgs/msg/PoseWithCovarianceStamped', ['pose.covariance[35]', 'pose.pose.position.z',
                                                     'pose.covariance[0]']),
    ('sensor_msgs/msg/JointState', ['position[2]', 'velocity[0]']),
    ('geometry_msgs/msg/PoseArray', ['poses[1].position.y', 'poses[0].orientation.w']),
]


@pytest.mark.parametrize('type_name, fields', ROUND_TRIPS)
def test_extract_gives_back_what_build_input_wrote(type_name, fields):
    """The values come back bit for bit, the stamp within 1 ns, for each type and path."""
    inp = _input(type_name, fields)
    inputs.check_input(inp, 'sensors[1].input')
    ex = codec.Extractor(inp)
    rng = np.random.default_rng(len(fields))
    for stamp in (0.0, 1e-9, 12.345678901, 1797073999.123456, 1797073999.9999999999):
        y = rng.standard_normal(len(fields)) * 1e3
        msg = codec.build_input(inp, stamp, y, frame_id='gps')
        assert type(msg) is codec.message_class(type_name) and msg.header.frame_id == 'gps'
        got_stamp, got_y = ex.extract(msg)
        assert got_y.dtype == np.float64 and got_y.tolist() == y.tolist()
        assert abs(got_stamp - stamp) <= 1e-9 or got_stamp == stamp


def test_build_input_pads_sequences_and_sets_only_the_fields():
    """An index past a sequence's end pads it with zeros; other fields keep their defaults."""
    inp = _input('sensor_msgs/msg/JointState', ['position[2]'])
    msg = codec.build_input(inp, 5.5, [1.25])
    assert msg.position.tolist() == [0.0, 0.0, 1.25] and len(msg.velocity) == 0
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (5, 500000000)
    msg = codec.build_input(_input('sensor_msgs/msg/NavSatFix', ['status.status']), 1.0, [1.6])
    assert msg.status.status == 2         # an integer field gets the rounded value
    with pytest.raises(ValueError, match='1 fields, got 2 values'):
        codec.build_input(inp, 1.0, [1.0, 2.0])
    with pytest.raises(ValueError, match='>= 0'):
        codec.build_input(inp, -0.5, [1.0])


def test_stamps_split_exactly_and_carry():
    """Float seconds to (sec, nanosec): nearest nanosecond, 1e9 ns carried into sec."""
    assert codec.split_seconds(0.0) == (0, 0)
    assert codec.split_seconds(1.5) == (1, 500000000)
    assert codec.split_seconds(2.9999999999) == (3, 0)
    assert codec.split_seconds(1797073999.25) == (1797073999, 250000000)
    assert codec.split_seconds(0.1) == (0, 100000000)
    t = codec.seconds_to_time(12.000000001)
    assert (t.sec, t.nanosec) == (12, 1) and codec.time_to_seconds(t) == 12.000000001
    for bad in (-1e-9, math.nan, math.inf, 2.0 ** 31):
        with pytest.raises(ValueError):
            codec.seconds_to_time(bad)


PROBLEMS = """
geometry_msgs/msg/PointStamped: point.x point.w
  fields[2]: 'point.w': geometry_msgs/msg/Point has no field 'w' (fields: x, y, z)
geometry_msgs/msg/PointStamped: header.frame_id
  fields[1]: 'header.frame_id' is a string, not a number
geometry_msgs/msg/PointStamped: point
  fields[1]: 'point' is a geometry_msgs/msg/Point message, not a number (fields: x, y, z)
geometry_msgs/msg/PointStamped: point.x.y
  fields[1]: 'point.x.y': 'point.x' is a double, not a message
geometry_msgs/msg/PointStamped: point[0]
  fields[1]: 'point[0]': 'point' is a geometry_msgs/msg/Point, not an array
geometry_msgs/msg/PointStamped: point..x
  fields[1]: 'point..x': '' is not a field name or name[index]
geometry_msgs/msg/PointStamped: point.x[-1]
  fields[1]: 'point.x[-1]': 'x[-1]' is not a field name or name[index]
geometry_msgs/msg/PoseWithCovarianceStamped: pose.covariance
  fields[1]: 'pose.covariance' is an array (double[36]): pick one value with [i], e.g. 'pose.cova
geometry_msgs/msg/PoseWithCovarianceStamped: pose.covariance[36]
  fields[1]: 'pose.covariance[36]': index 36 out of range: double[36] has 36 values (0..35)
sensor_msgs/msg/JointState: position[0] name[0]
  fields[2]: 'name[0]' is a string, not a number
sensor_msgs/msg/BatteryState: present
  fields[1]: 'present' is a boolean, not a number
geometry_msgs/msg/Point: x
  type: has no header: geometry_msgs/msg/Point is not stamped (fields: x, y, z)
nav_msgs/msg/Nothing: x
  type: 'nav_msgs/msg/Nothing': nav_msgs.msg has no message 'Nothing' (it has: Goals,
no_such_msgs/msg/Fix: x
  type: 'no_such_msgs/msg/Fix': no message package 'no_such_msgs' (import no_such_msgs.msg
geometry_msgs/Point: x
  type: 'geometry_msgs/Point' is not a message type of the form 'package/msg/Name' (e.g.
"""
"""Pairs of lines: 'type: fields...', then 'field the error names: how its problem starts'."""


def _problems():
    lines = PROBLEMS.strip().splitlines()
    for head, error in zip(lines[::2], lines[1::2]):
        type_name, fields = head.split(': ')
        field, problem = error.strip().split(': ', 1)
        yield pytest.param(type_name, fields.split(), field, problem, id=head)


def _refused(type_name, fields, field, problem):
    inp = SimpleNamespace(topic='/x', type=type_name, fields=fields)
    with pytest.raises(ScenarioError) as info:
        inputs.check_input(inp, 'sensors[2].input')
    assert info.value.field == f'sensors[2].input.{field}'
    assert info.value.problem.startswith(problem), info.value.problem
    assert str(info.value) == f'{info.value.field}: {info.value.problem}'
    with pytest.raises(ScenarioError):
        codec.Extractor(inp)


@pytest.mark.parametrize('type_name, fields, field, problem', list(_problems()))
def test_check_input_names_the_field_and_the_problem(type_name, fields, field, problem):
    """Every path that does not end at a number is refused with where and why."""
    _refused(type_name, fields, field, problem)


def test_check_input_refuses_what_is_no_list_of_paths():
    """The type must be a name, the fields a list of strings, at least one."""
    point = 'geometry_msgs/msg/PointStamped'
    _refused(point, [''], 'fields[1]', "'' is not a field path")
    _refused(point, ['point.x', 3], 'fields[2]', '3 is not a field path')
    _refused(point, 'point.x', 'fields', 'must be a list of field paths')
    _refused(point, [], 'fields', 'no fields')
    _refused(None, ['x'], 'type', 'must be a message type name, got None')


def test_bounded_sequences_are_indexed_within_their_bound():
    """A bounded sequence (shape_msgs/SolidPrimitive.dimensions: at most 3) allows 0..2."""
    from shape_msgs.msg import SolidPrimitive

    name = 'shape_msgs/msg/SolidPrimitive'
    steps, scalar = inputs._resolve(SolidPrimitive, name, 'dimensions[2]')
    assert scalar == 'double' and [(s.name, s.index) for s in steps] == [('dimensions', 2)]
    with pytest.raises(inputs._Problem, match=r'index 3 out of range: sequence<double, 3> '
                       r'holds at most 3 values \(0\.\.2\)'):
        inputs._resolve(SolidPrimitive, name, 'dimensions[3]')


def test_message_class_reports_what_it_tried():
    """A type name gives its class, or an error that says what was looked for."""
    assert codec.message_class('geometry_msgs/msg/PointStamped') is PointStamped
    with pytest.raises(ScenarioError, match=r"^sensors\[1\]\.input\.type: 'std_msgs/msg/Nope'"):
        codec.message_class('std_msgs/msg/Nope', 'sensors[1].input.type')


def test_check_inputs_walks_every_sensor_and_checks_m():
    """Sensors without an input are skipped; the field count must be the sensor's m."""
    good = SimpleNamespace(m=2, input=_input('geometry_msgs/msg/PointStamped',
                                             ['point.x', 'point.y']))
    simulated = SimpleNamespace(m=1, input=None)
    inputs.check_inputs(SimpleNamespace(sensors=(good, simulated)))
    bad = SimpleNamespace(m=3, input=good.input)
    with pytest.raises(ScenarioError, match=r'^sensors\[3\]\.input\.fields: 2 fields for a '
                       r'measurement of size m = 3'):
        inputs.check_inputs(SimpleNamespace(sensors=(good, simulated, bad)))
    nested = SimpleNamespace(m=1, input=_input('sensor_msgs/msg/Range', ['radiation_type.x']))
    with pytest.raises(ScenarioError, match=r'^sensors\[2\]\.input\.fields\[1\]: '
                       r"'radiation_type\.x': 'radiation_type' is a uint8, not a message"):
        inputs.check_inputs(SimpleNamespace(sensors=(good, nested)))
    uint8 = SimpleNamespace(m=1, input=_input('sensor_msgs/msg/Range', ['radiation_type']))
    inputs.check_inputs(SimpleNamespace(sensors=(uint8,)))     # an integer is a number


def test_extract_refuses_no_reading_and_short_sequences():
    """A driver's NaN or Inf, or a sequence shorter than the index, is a CodecError."""
    ex = codec.Extractor(_input('sensor_msgs/msg/Range', ['range']))
    msg = codec.build_input(_input('sensor_msgs/msg/Range', ['range']), 3.0, [2.0])
    msg.range = math.inf
    with pytest.raises(codec.CodecError, match=r"^input\.fields\[1\]: 'range' is not finite"):
        ex.extract(msg)
    ex = codec.Extractor(_input('sensor_msgs/msg/JointState', ['velocity[0]', 'position[3]']))
    with pytest.raises(codec.CodecError, match=r"^input\.fields\[2\]: 'position\[3\]': the "):
        ex.extract(JointState(velocity=[1.0], position=[1.0, 2.0]))
    assert ex.extract(JointState(velocity=[1.0], position=[0, 1, 2, 3.5]))[1].tolist() == [1, 3.5]


def test_extract_is_fast():
    """Reading a PointStamped with two fields takes a few microseconds (measured)."""
    import timeit

    inp = _input('geometry_msgs/msg/PointStamped', ['point.x', 'point.y'])
    ex = codec.Extractor(inp)
    msg = codec.build_input(inp, 1797073999.5, [1.0, 2.0])
    per_call = min(timeit.repeat(lambda: ex.extract(msg), number=2000, repeat=5)) / 2000
    print(f'Extractor.extract, PointStamped, 2 fields: {per_call * 1e6:.2f} us')
    assert per_call < 50e-6     # loose: a shared CI machine; measured about 1.5 us


def test_inputs_import_without_rclpy():
    """Checking, reading and building inputs and odometry load no rclpy."""
    code = ('import sys\nfrom types import SimpleNamespace as S\nfrom cmdf_ros import codec\n'
            "i = S(topic='t', type='sensor_msgs/msg/NavSatFix', fields=['latitude'])\n"
            'codec.check_input(i)\ncodec.Extractor(i).extract(codec.build_input(i, 1.0, [2.0]))\n'
            "codec.odometry(1.0, [1.0], [[1.0]], S(frame_id='map', child_frame_id=None, "
            'position=(0,), velocity=()))\n'
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'))\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                         check=True, timeout=60).stdout.split()
    assert out == ['[]'], out
