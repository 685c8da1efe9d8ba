"""Tests for cmdf_ros.core.scenario: shipped files, conveniences, validation errors."""

import copy
import dataclasses
import json
import pathlib
import pickle
import subprocess
import sys

from cmdf_ros.core.errors import ScenarioError
from cmdf_ros.core.scenario import load_scenario, parse_scenario, Scenario
from cmdf_ros.core.topology import is_doubly_stochastic, metropolis_weights
import numpy as np
import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / 'config' / 'scenarios'
BROKEN = pathlib.Path(__file__).resolve().parent / 'scenarios_broken'
SHIPPED = ('example1', 'case1', 'case2', 'case3a', 'case3b', 'case4', 'case5', 'cv2d',
           'robots_gps')
ARRAYS = ('F', 'Q', 'Q_nominal', 'x0', 'P0', 'W')

EXAMPLE1 = {
    'name': 'example1',
    'model': {'F': [[1.0]], 'Q': [[1.0]], 'Q_nominal': [[2.0]]},
    'initial': {'x0': [0.0], 'P0': [[4.0]]},
    'sensors': [
        {'H': [[1.0]], 'R': [[1.0]], 'R_nominal': [[1.0]]},
        {'H': [[1.0]], 'R': [[1.0]], 'R_nominal': [[1.0]]},
        {'H': [[1.0]], 'R': [[0.1]], 'R_nominal': [[0.11]]},
    ],
    'topology': {'edges': [[1, 2], [2, 3]], 'weights': 'metropolis'},
    'consensus_rounds': 2,
}

# A field of None stands for the file path: problems with the file rather than a field.
BROKEN_EXPECTED = {
    'missing_name': ('name', 'missing required field'),
    'name_not_string': ('name', 'expected a string, got int 42'),
    'unknown_top_key': ('consensus_round', "did you mean 'consensus_rounds'?"),
    'typo_q_nominal': ('model.Q_nomnal', "unknown key 'Q_nomnal' (did you mean 'Q_nominal'?)"),
    'duplicate_key': (None, "duplicate key 'Q'"),
    'missing_topology': ('topology', 'missing required field'),
    'f_not_square': ('model.F', 'must be square, got shape (2, 3)'),
    'f_scalar': ('model.F', 'expected a matrix (a list of rows), got float 1.0'),
    'f_ragged': ('model.F', 'ragged matrix: row 1 has 2 entries but row 2 has 1'),
    'q_wrong_shape': ('model.Q', 'expected shape (2, 2), got (2, 3)'),
    'q_nominal_string': ('model.Q_nominal', "expected a number, got string '2.0'"),
    'q_not_positive_definite': ('model.Q', 'not positive definite (smallest eigenvalue -1)'),
    'q_diag_wrong_length': ('model.Q.diag', 'expected 2 entries, got 3'),
    'q_diag_unknown_key': ('model.Q.diagonal', "did you mean 'diag'?"),
    'x0_wrong_length': ('initial.x0', 'expected length 2, got 3'),
    'p0_nan': ('initial.P0', 'row 2, column 2: must be finite, got nan'),
    'p0_not_symmetric': ('initial.P0', 'not symmetric'),
    'h_wrong_columns': ('sensors[3].H', 'expected 2 columns'),
    'h_bool': ('sensors[1].H', 'expected a number, got bool true'),
    'r_not_positive_definite': ('sensors[2].R', 'not positive definite (smallest eigenvalue 0)'),
    'r_inf': ('sensors[3].R', 'must be finite, got inf'),
    'r_nominal_wrong_shape': ('sensors[3].R_nominal', 'expected shape (1, 1), got (2, 2)'),
    'sensor_unknown_key': ('sensors[2].Rnominal', "did you mean 'R_nominal'?"),
    'sensor_missing_r': ('sensors[1].R', 'missing required field'),
    'sensors_empty': ('sensors', 'must list at least one sensor'),
    'edge_not_pair': ('topology.edges[2]', 'expected a pair [i, j] of sensor ids'),
    'edge_self_loop': ('topology.edges[1]', 'self loop on sensor 2'),
    'edge_unknown_sensor': ('topology.edges[2]', 'unknown sensor id 4 (the sensors are 1..3)'),
    'edge_float_id': ('topology.edges[2]', 'expected integer sensor ids, got float 2.5'),
    'disconnected': ('topology.edges', 'not connected: sensor 3 cannot be reached'),
    'weights_unknown_rule': ('topology.weights', "unknown weight rule 'metroplis'"),
    'weights_wrong_shape': ('topology.weights', 'expected shape (3, 3), got (2, 2)'),
    'weights_negative': ('topology.weights', 'negative weight -0.2 at row 1, column 2'),
    'weights_not_row_stochastic': ('topology.weights', 'row 2 sums to 0.9'),
    'weights_without_edge': ('topology.weights', 'sensors 1 and 3 are not linked by an edge'),
    'weights_not_strongly_connected': ('topology.weights', 'not form a strongly connected'),
    'l_negative': ('consensus_rounds', 'must be >= 0, got -1'),
    'l_fractional': ('consensus_rounds', 'expected an integer >= 0, got 2.5'),
    'l_bool': ('consensus_rounds', 'got bool true'),
    'steps_zero': ('steps', 'must be >= 1, got 0'),
    'seed_string': ('seed', "got string '7'"),
    'model_not_mapping': ('model', 'expected a mapping with keys F, Q, Q_nominal, got list'),
    'top_level_list': (None, 'expected a mapping at the top level, got list'),
    'invalid_syntax': (None, 'invalid YAML at line 16'),
    # The sections for real sensors: timing, constant_velocity, optional actual covariances,
    # input, output.
    'timing_period_zero': ('timing.period', 'must be > 0, got 0'),
    'timing_epoch_nan': ('timing.epoch', 'must be finite, got nan'),
    'timing_unknown_key': ('timing.epock', "did you mean 'epoch'?"),
    'cv_with_f': ('model.F', 'not allowed with model.constant_velocity, which sets F'),
    'cv_with_q_nominal': ('model.Q_nominal',
                          'not allowed with model.constant_velocity, which sets Q_nominal'),
    'cv_q_given_twice': ('model.Q', 'the actual Q is given twice'),
    'cv_dims_zero': ('model.constant_velocity.dims', 'must be >= 1, got 0'),
    'cv_dt_negative': ('model.constant_velocity.dt', 'must be > 0, got -0.1'),
    'cv_q_zero': ('model.constant_velocity.q', 'must be > 0, got 0'),
    'cv_unknown_key': ('model.constant_velocity.qactual', "did you mean 'q_actual'?"),
    'actual_q_missing': ('model.Q', 'missing required field (sensors[1].R gives an actual '
                         'covariance'),
    'actual_r_missing': ('sensors[2].R', 'missing required field '
                         '(model.constant_velocity.q_actual gives an actual covariance'),
    'input_topic_invalid': ('sensors[1].input.topic',
                            "not a valid ROS 2 topic name: character ' ' is not allowed"),
    'input_topic_digit': ('sensors[2].input.topic', "name part '2d_target' starts with a digit"),
    'input_type_short': ('sensors[1].input.type', 'write geometry_msgs/msg/PointStamped'),
    'input_type_service': ('sensors[2].input.type', "a topic carries messages, not 'srv'"),
    'input_field_invalid': ('sensors[2].input.fields[2]', 'not a field path'),
    'input_fields_count': ('sensors[2].input.fields',
                           'expected 2 fields, one per row of sensors[2].H (m = 2), got 3'),
    'input_unknown_key': ('sensors[1].input.topc', "did you mean 'topic'?"),
    'output_index_out_of_range': ('output.position[2]', 'state index 4 out of range'),
    'output_index_twice': ('output.velocity[2]', 'state index 1 is listed twice'),
    'output_index_overlap': ('output.velocity[1]', 'state index 2 is also in output.position'),
    'output_too_many': ('output.position', 'expected a list of 1 to 3 state indices'),
    'output_no_indices': ('output', 'expected position or velocity (or both)'),
    'output_frame_missing': ('output.frame_id', 'missing required field'),
    'output_frame_slash': ('output.frame_id', 'tf2 frame ids have no leading slash'),
    'output_child_same_frame': ('output.child_frame_id', "equals frame_id 'map'"),
}


def _example(**changes):
    """Return a deep copy of EXAMPLE1 with top-level keys replaced."""
    data = copy.deepcopy(EXAMPLE1)
    data.update(changes)
    return data


def _assert_same(a, b):
    """Assert two scenarios hold the same data."""
    assert a.to_dict() == b.to_dict()
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a.weights_rule, a.warnings, a.edges) == (b.weights_rule, b.warnings, b.edges)


# Shipped scenarios

def test_shipped_scenarios_are_all_present():
    assert {p.stem for p in SCENARIOS.glob('*.yaml')} >= set(SHIPPED)


@pytest.mark.parametrize('path', sorted(SCENARIOS.glob('*.yaml')), ids=lambda p: p.stem)
def test_shipped_scenario_loads(path):
    s = load_scenario(path)
    assert isinstance(s, Scenario)
    assert s.name == path.stem
    assert s.source == str(path)
    assert s.warnings == ()
    assert s.weights_rule == 'metropolis'
    assert is_doubly_stochastic(s.W)
    np.testing.assert_array_equal(s.W, metropolis_weights(s.N, s.edges))


def test_example1_matches_the_paper():
    s = load_scenario(SCENARIOS / 'example1.yaml')
    _assert_same(s, parse_scenario(EXAMPLE1))
    assert (s.N, s.n, s.L, s.seed, s.steps) == (3, 1, 2, 0, 50)
    assert s.edges == ((1, 2), (2, 3))
    assert [float(x.R_nominal[0, 0]) for x in s.sensors] == [1.0, 1.0, 0.11]
    assert [s.in_neighbours(i) for i in (1, 2, 3)] == [(2,), (1, 3), (2,)]


@pytest.mark.parametrize('name, Q_nominal, R_nominal, L', [
    ('case1', 10, [10, 12, 10, 10, 5], 5),
    ('case2', 10, [10, 20, 10, 20, 10], 9),
    ('case3a', 20, [10, 10, 10, 10, 10], 5),
    ('case3b', 5, [10, 10, 10, 10, 10], 5),
    ('case4', 20, [10, 20, 10, 20, 10], 9),
    ('case5', 20, [20, 20, 20, 20, 20], 5),
])
def test_section_vi_cases(name, Q_nominal, R_nominal, L):
    s = load_scenario(SCENARIOS / f'{name}.yaml')
    # case5 runs 30 steps by default: F = 2 outgrows float64 resolution beyond ~40.
    assert (s.N, s.n, s.L, s.steps) == (5, 1, L, 30 if name == 'case5' else 50)
    assert (s.F[0, 0], s.Q[0, 0], s.P0[0, 0], s.x0[0]) == (2.0, 10.0, 20.0, 0.0)
    assert s.Q_nominal[0, 0] == Q_nominal
    assert [x.H[0, 0] for x in s.sensors] == [1.0] * 5
    assert [x.R[0, 0] for x in s.sensors] == [10.0] * 5
    assert [x.R_nominal[0, 0] for x in s.sensors] == R_nominal
    assert s.edges == ((1, 2), (2, 4), (3, 4), (4, 5))
    assert 'Case' in s.description


def _observable(F, H):
    n = F.shape[0]
    blocks = [H @ np.linalg.matrix_power(F, k) for k in range(n)]
    return np.linalg.matrix_rank(np.vstack(blocks)) == n


def test_cv2d_needs_the_network_to_observe_the_state():
    s = load_scenario(SCENARIOS / 'cv2d.yaml')
    dt, q = 0.5, 0.5
    block = np.array([[1.0, dt], [0.0, 1.0]])
    np.testing.assert_array_equal(s.F, np.kron(np.eye(2), block))
    Q_axis = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    np.testing.assert_allclose(s.Q, np.kron(np.eye(2), Q_axis), rtol=1e-15)
    np.testing.assert_allclose(s.Q_nominal, 0.5 * s.Q, rtol=1e-15)
    np.testing.assert_array_equal(s.P0, np.diag([10.0, 4.0, 10.0, 4.0]))
    np.testing.assert_array_equal(s.x0, [0.0, 1.0, 0.0, -1.0])
    assert (s.N, s.n, s.L) == (6, 4, 3)
    assert s.edges == ((1, 2), (1, 6), (2, 3), (3, 4), (4, 5), (5, 6))
    for sensor in s.sensors:
        assert not _observable(s.F, sensor.H)
    assert _observable(s.F, np.vstack([x.H for x in s.sensors]))
    R = [x.R[0, 0] for x in s.sensors]
    R_nominal = [x.R_nominal[0, 0] for x in s.sensors]
    assert min(R) == 0.5 and max(R) == 2.0 and len(set(R)) == 6
    assert any(u < r for u, r in zip(R_nominal, R)) and any(u > r for u, r in zip(R_nominal, R))


# The data model

@pytest.mark.parametrize('path', sorted(SCENARIOS.glob('*.yaml')), ids=lambda p: p.stem)
def test_round_trip_through_to_dict(path):
    s = load_scenario(path)
    data = s.to_dict()
    again = parse_scenario(json.loads(json.dumps(data)))
    _assert_same(s, again)
    assert again.source == '<dict>'
    assert (again.seed, again.steps, again.description) == (s.seed, s.steps, s.description)


def test_round_trip_keeps_explicit_weights_and_warnings():
    W = [[0.5, 0.5, 0.0], [0.25, 0.5, 0.25], [0.0, 0.5, 0.5]]
    s = parse_scenario(_example(topology={'edges': [[1, 2], [2, 3]], 'weights': W}))
    again = parse_scenario(s.to_dict())
    _assert_same(s, again)
    assert again.weights_rule == 'explicit'
    np.testing.assert_array_equal(again.W, W)


def test_integer_literals_become_floats():
    data = _example(model={'F': [[1]], 'Q': [[1]], 'Q_nominal': [[2]]},
                    initial={'x0': [0], 'P0': [[4]]})
    data['sensors'][0] = {'H': [[1]], 'R': [[1]], 'R_nominal': [[1]]}
    s = parse_scenario(data)
    for name in ARRAYS:
        assert getattr(s, name).dtype == np.float64
    assert s.sensors[0].H.dtype == np.float64 and s.sensors[0].R.dtype == np.float64
    assert all(type(v) is float for v in s.to_dict()['model']['F'][0])
    _assert_same(s, parse_scenario(EXAMPLE1))


def test_scalar_and_diag_conveniences():
    data = {
        'name': 'short forms',
        'model': {'F': [[1.0, 1.0], [0.0, 1.0]], 'Q': 0.5, 'Q_nominal': {'diag': [1, 2]}},
        'initial': {'x0': [0, 0], 'P0': 3},
        'sensors': [{'H': [[1, 0], [0, 1]], 'R': 2, 'R_nominal': {'diag': [1.5, 2.5]}}],
        'topology': {'edges': [], 'weights': 'metropolis'},
        'consensus_rounds': 0,
    }
    s = parse_scenario(data)
    np.testing.assert_array_equal(s.Q, 0.5 * np.eye(2))
    np.testing.assert_array_equal(s.Q_nominal, np.diag([1.0, 2.0]))
    np.testing.assert_array_equal(s.P0, 3.0 * np.eye(2))
    np.testing.assert_array_equal(s.sensors[0].R, 2.0 * np.eye(2))
    np.testing.assert_array_equal(s.sensors[0].R_nominal, np.diag([1.5, 2.5]))
    assert s.sensors[0].m == 2
    _assert_same(s, parse_scenario(s.to_dict()))


def test_short_forms_must_still_be_positive_definite():
    with pytest.raises(ScenarioError, match=r'^model\.Q: not positive definite'):
        parse_scenario(_example(model={'F': [[1.0]], 'Q': -1, 'Q_nominal': 1}))
    with pytest.raises(ScenarioError, match=r'^model\.Q_nominal: not positive definite'):
        parse_scenario(_example(model={'F': [[1.0]], 'Q': 1, 'Q_nominal': {'diag': [0]}}))


def test_exponent_without_dot_is_a_number(tmp_path):
    path = tmp_path / 'exp.yaml'
    path.write_text(yaml.safe_dump(EXAMPLE1).replace('0.11', '1.1e-1'))
    assert '1.1e-1' in path.read_text()
    assert load_scenario(path).sensors[2].R_nominal[0, 0] == pytest.approx(0.11)
    # Quoted, it stays a string and is rejected like any other string.
    path.write_text(yaml.safe_dump(EXAMPLE1).replace('0.11', "'1.1e-1'"))
    with pytest.raises(ScenarioError, match=r"^sensors\[3\]\.R_nominal: .*string '1.1e-1'"):
        load_scenario(path)


def test_arrays_are_read_only_and_scenario_is_frozen():
    s = parse_scenario(EXAMPLE1)
    sensor = s.sensors[0]
    arrays = [getattr(s, name) for name in ARRAYS] + [sensor.H, sensor.R, sensor.R_nominal]
    for arr in arrays:
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[...] = 0.0
        with pytest.raises(ValueError):
            arr.setflags(write=True)     # nor made writable again (shared by a process's nodes)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.L = 5
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.sensors[0].R = np.eye(1)
    assert isinstance(s.sensors, tuple) and isinstance(s.edges, tuple)


def test_a_file_is_parsed_once_per_contents(tmp_path):
    # The nodes of a sensor_group share one Scenario (frozen, read-only arrays); an edited
    # file must give the new contents, and a broken one raise at every load.
    path = tmp_path / 'shared.yaml'
    path.write_text(yaml.safe_dump(EXAMPLE1))
    first = load_scenario(path)
    assert load_scenario(str(path)) is first
    path.write_text(yaml.safe_dump(dict(EXAMPLE1, seed=first.seed + 1)))
    edited = load_scenario(path)
    assert edited is not first and edited.seed == first.seed + 1
    path.write_text(yaml.safe_dump(EXAMPLE1).replace('0.11', "'0.11'"))
    for _ in range(2):
        with pytest.raises(ScenarioError, match=r"^sensors\[3\]\.R_nominal: .*string"):
            load_scenario(path)
    path.write_text(yaml.safe_dump(EXAMPLE1))
    assert load_scenario(path) is first


def test_input_is_not_aliased():
    data = _example()
    F = np.array([[1.0]])
    data['model']['F'] = F
    s = parse_scenario(data)
    F[0, 0] = 7.0
    assert s.F[0, 0] == 1.0


def test_defaults_and_optional_fields():
    s = parse_scenario(_example(description='text', seed=3, steps=7))
    assert (s.description, s.seed, s.steps) == ('text', 3, 7)
    s = parse_scenario(EXAMPLE1)
    assert (s.description, s.seed, s.steps) == ('', 0, 50)


def test_integral_float_counts_are_accepted():
    s = parse_scenario(_example(consensus_rounds=3.0, steps=10.0))
    assert s.L == 3 and type(s.L) is int
    assert s.steps == 10 and type(s.steps) is int


def test_duplicate_and_reversed_edges_are_normalised():
    s = parse_scenario(_example(topology={'edges': [[3, 2], [1, 2], [2, 1], [2, 3]],
                                          'weights': 'metropolis'}))
    assert s.edges == ((1, 2), (2, 3))
    np.testing.assert_array_equal(s.W, parse_scenario(EXAMPLE1).W)


def test_single_sensor_without_edges():
    data = _example(sensors=[EXAMPLE1['sensors'][0]],
                    topology={'edges': [], 'weights': 'metropolis'})
    s = parse_scenario(data)
    assert (s.N, s.edges, s.in_neighbours(1)) == (1, (), ())
    np.testing.assert_array_equal(s.W, [[1.0]])


def test_numpy_input_is_accepted():
    data = _example()
    data['model']['F'] = np.eye(1)
    data['sensors'][2]['R'] = np.array([[0.1]])
    data['consensus_rounds'] = np.int64(2)
    _assert_same(parse_scenario(data), parse_scenario(EXAMPLE1))


def test_in_neighbours_and_with_L():
    s = parse_scenario(EXAMPLE1)
    assert s.in_neighbours(2) == (1, 3)
    for bad in (0, 4, 1.5, True):
        with pytest.raises(ValueError):
            s.in_neighbours(bad)
    t = s.with_L(7)
    assert (t.L, s.L) == (7, 2)
    _assert_same(s, t.with_L(2))
    assert s.with_L(0).L == 0
    for bad in (-1, 2.5, True, '3', None):
        with pytest.raises(ScenarioError, match='^consensus_rounds: '):
            s.with_L(bad)


# Explicit weights

def test_explicit_doubly_stochastic_weights_have_no_warning():
    W = [[0.5, 0.5, 0.0], [0.5, 0.25, 0.25], [0.0, 0.25, 0.75]]
    s = parse_scenario(_example(topology={'edges': [[1, 2], [2, 3]], 'weights': W}))
    assert s.weights_rule == 'explicit'
    assert s.warnings == ()
    np.testing.assert_array_equal(s.W, W)


def test_explicit_row_stochastic_weights_load_with_a_warning():
    W = [[0.5, 0.5, 0.0], [0.25, 0.5, 0.25], [0.0, 0.5, 0.5]]
    s = parse_scenario(_example(topology={'edges': [[1, 2], [2, 3]], 'weights': W}))
    np.testing.assert_array_equal(s.W, W)
    assert len(s.warnings) == 1
    assert s.warnings[0].startswith('topology.weights: not doubly stochastic')
    assert 'column 1 sums to 0.75' in s.warnings[0]
    assert "paper's theory" in s.warnings[0]


def test_explicit_zero_diagonal_loads_with_a_warning():
    W = [[0.0, 1.0, 0.0], [0.5, 0.0, 0.5], [0.0, 1.0, 0.0]]
    s = parse_scenario(_example(topology={'edges': [[1, 2], [2, 3]], 'weights': W}))
    assert any('zero diagonal weight for sensors 1, 2, 3' in w for w in s.warnings)
    assert all("paper's theory" in w for w in s.warnings)
    assert s.in_neighbours(1) == (2,)


def test_out_neighbours_are_who_uses_a_sensor_in_a_directed_network():
    # A directed cycle: 1 listens to 2, 2 to 3, 3 to 1; so 1's rounds go to 3 only.
    W = [[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]]
    s = parse_scenario(_example(topology={'edges': [[1, 2], [2, 3], [1, 3]], 'weights': W}))
    assert [s.out_neighbours(i) for i in (1, 2, 3)] == [(3,), (1,), (2,)]
    for i in (1, 2, 3):
        assert s.out_neighbours(i) == tuple(k for k in (1, 2, 3)
                                            if k != i and i in s.in_neighbours(k))
    undirected = parse_scenario(EXAMPLE1)
    assert [undirected.out_neighbours(i) for i in (1, 2, 3)] == [(2,), (1, 3), (2,)]
    for bad in (0, 4, 1.5, True):
        with pytest.raises(ValueError):
            s.out_neighbours(bad)


def test_explicit_weights_may_leave_an_edge_unused():
    # A zero weight on a listed edge only means that link is not used by the filter.
    W = [[0.5, 0.5, 0.0], [0.5, 0.25, 0.25], [0.0, 0.25, 0.75]]
    s = parse_scenario(_example(topology={'edges': [[1, 2], [2, 3], [1, 3]], 'weights': W}))
    assert s.in_neighbours(1) == (2,)
    assert s.edges == ((1, 2), (1, 3), (2, 3))


# Broken files

def test_there_are_enough_broken_files_and_all_are_mapped():
    names = {p.stem for p in BROKEN.glob('*.yaml')}
    assert len(names) >= 20
    assert names == set(BROKEN_EXPECTED)
    for path in BROKEN.glob('*.yaml'):
        assert path.read_text().startswith('# Broken: ')


@pytest.mark.parametrize('name', sorted(BROKEN_EXPECTED))
def test_broken_file_is_rejected(name):
    path = BROKEN / f'{name}.yaml'
    field, problem = BROKEN_EXPECTED[name]
    field = str(path) if field is None else field
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert type(err) is ScenarioError
    assert err.field == field
    assert str(err).startswith(f'{field}: ')
    assert problem in str(err)
    assert err.source == str(path)


def test_unreadable_paths_name_the_file(tmp_path):
    missing = tmp_path / 'nope.yaml'
    with pytest.raises(ScenarioError) as info:
        load_scenario(missing)
    assert str(info.value).startswith(f'{missing}: cannot read the file')
    assert info.value.field == str(missing)
    with pytest.raises(ScenarioError, match='cannot read the file'):
        load_scenario(tmp_path)


def test_invalid_yaml_and_odd_files_name_the_file(tmp_path):
    cases = {
        'tabs.yaml': ('name: x\n\tmodel: 1\n', 'invalid YAML at line 2'),
        'empty.yaml': ('', 'the file is empty'),
        'scalar.yaml': ('42\n', 'expected a mapping at the top level, got int 42'),
    }
    for file_name, (text, problem) in cases.items():
        path = tmp_path / file_name
        path.write_text(text)
        with pytest.raises(ScenarioError) as info:
            load_scenario(path)
        assert str(info.value).startswith(f'{path}: ')
        assert problem in str(info.value)
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe\x00name')
    with pytest.raises(ScenarioError, match='not UTF-8'):
        load_scenario(binary)


def test_parse_scenario_names_dict_source():
    with pytest.raises(ScenarioError) as info:
        parse_scenario(['not', 'a', 'mapping'])
    assert str(info.value).startswith('<dict>: expected a mapping')
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_example(consensus_rounds=-2), source='from-topic')
    assert info.value.source == 'from-topic'


def test_scenario_error_pickles():
    err = ScenarioError('sensors[2].R', 'not symmetric')
    err.source = 'x.yaml'
    again = pickle.loads(pickle.dumps(err))
    assert (str(again), again.field, again.problem, again.source) == (
        'sensors[2].R: not symmetric', 'sensors[2].R', 'not symmetric', 'x.yaml')
    assert isinstance(again, ValueError)


def _leaf_paths(node, prefix=()):
    """Yield key/index paths of every value in a nested dict/list."""
    yield prefix
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaf_paths(value, prefix + (key,))
    elif isinstance(node, list):
        for k, value in enumerate(node):
            yield from _leaf_paths(value, prefix + (k,))


GARBAGE = [None, 'x', True, [], {}, [[1.0, 2.0], [3.0]], [[]], -1, 0, 1.5, float('nan'),
           float('inf'), [1.0], [[1.0]], [[1.0, 0.0], [0.0, 1.0]], {'diag': [1.0]},
           {'foo': 1}, 10 ** 400, [[True]], [None], [[1, 2]], ['a']]


def test_any_corruption_gives_scenario_error_or_a_scenario():
    base = parse_scenario(EXAMPLE1).to_dict()
    for path in list(_leaf_paths(base))[1:]:
        for junk in GARBAGE:
            data = copy.deepcopy(base)
            node = data
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = copy.deepcopy(junk)
            try:
                parse_scenario(data)
            except ScenarioError as err:
                assert str(err).startswith(f'{err.field}: ')
    for key in base:
        data = copy.deepcopy(base)
        del data[key]
        if key in ('description', 'seed', 'steps'):
            parse_scenario(data)
        else:
            with pytest.raises(ScenarioError, match=f'^{key}: missing required field'):
                parse_scenario(data)


def test_core_does_not_import_rclpy():
    code = ('import sys, cmdf_ros.core, cmdf_ros.core.scenario, cmdf_ros.core.topology\n'
            "assert 'rclpy' not in sys.modules\n")
    subprocess.run([sys.executable, '-c', code], check=True, cwd=ROOT)
