"""
Scenarios: a plant, its sensors and their network, read from YAML and validated once.

A scenario file looks like this (Example 1 of the paper)::

    name: example1
    model:
      F: [[1.0]]
      Q: [[1.0]]           # actual process noise covariance
      Q_nominal: [[2.0]]   # what the filters are told (Q^u)
    initial:
      x0: [0.0]
      P0: [[4.0]]          # Sigma_{0|0}, shared by the three indices
    sensors:               # sensor ids are 1..N, in this order
      - {H: [[1.0]], R: [[1.0]], R_nominal: [[1.0]]}
      - {H: [[1.0]], R: [[1.0]], R_nominal: [[1.0]]}
      - {H: [[1.0]], R: [[0.1]], R_nominal: [[0.11]]}
    topology:
      edges: [[1, 2], [2, 3]]   # undirected links between sensor ids
      weights: metropolis       # or an explicit N x N matrix
    consensus_rounds: 2         # L

Conveniences: a covariance (``Q``, ``Q_nominal``, ``P0``, ``R``, ``R_nominal``) may be
written as a plain number ``s``, meaning ``s * I`` of the size fixed by ``F`` (for ``Q``,
``Q_nominal``, ``P0``) or by the rows of that sensor's ``H`` (for ``R``, ``R_nominal``), or as
``{diag: [d1, d2, ...]}`` for a diagonal matrix. ``F``, ``H`` and explicit weights are
always written as lists of rows, ``x0`` as a list. Integer literals are read as floats, and
exponent notation without a dot (``1e-3``) is read as a number, not as a string as plain
YAML 1.1 would. Optional top-level keys: ``description`` (a string), ``seed`` (an integer,
default 0) and ``steps`` (an integer, default 50). ``weights`` is ``metropolis``
(``l_ij = 1 / max(|N_i|, |N_j|)`` with ``|N_i|`` = degree + 1) or an explicit ``N x N``
matrix whose row i holds the weights sensor i gives to each sensor. Duplicate edges and
either orientation of an edge are accepted and mean the same link.

For a network of real sensors (each section has its own module):

- ``model: {constant_velocity: {dims, dt, q, q_actual}}`` in place of ``F`` and ``Q_nominal``
  (core.models);
- the actual covariances ``model.Q`` and every ``sensors[i].R`` may be left out, all of them
  together (core.actual): then ``Scenario.Q`` and ``Sensor.R`` are None and
  ``Scenario.has_actual`` is False;
- ``timing: {period, epoch}``, the step windows of header stamps (core.timing);
- ``sensors[i].input: {topic, type, fields}`` and ``output: {frame_id, child_frame_id,
  position, velocity}`` (core.interfaces).

Everything else is rejected with one ``ScenarioError`` whose message starts with the path of
the offending field, for example ``sensors[2].R: not positive definite (smallest eigenvalue
-0.5)``. List positions in these paths count from 1, so ``sensors[2]`` is sensor 2 and
``topology.edges[1]`` is the first edge. Rejected are: unknown keys at any level (with a
suggestion for near misses), duplicate keys, missing fields, values of the wrong type
(strings or booleans where numbers are expected), ragged lists, NaN or infinite values,
wrong shapes, covariances that are not symmetric or not positive definite, an empty sensor
list, malformed edges, self loops, unknown sensor ids, a disconnected graph, explicit
weights that are negative, not row-stochastic, positive between sensors without an edge, or
whose positive entries do not form a strongly connected network, and a negative or
fractional ``consensus_rounds``. Explicit weights that are not doubly stochastic or have a
zero diagonal entry are accepted, but ``Scenario.warnings`` says that the paper's theory
does not cover them. Nothing given is silently changed, apart from integers read as floats.
"""

from collections.abc import Mapping
from dataclasses import dataclass, replace
import functools

import numpy as np

from .actual import actual_source, all_or_none, missing_actual
from .errors import ScenarioError
from .fields import check_keys, covariance, describe, frozen, integer, matrix, string
from .fields import SYMMETRY_RTOL, vector
from .interfaces import Input, Output, parse_input, parse_output
from .locate import find_scenario
from .models import ConstantVelocity, parse_model
from .timing import parse_timing, Timing
from . import yamltext
from .topology_section import parse_topology, STOCHASTIC_TOL

__all__ = ['ConstantVelocity', 'Input', 'load_scenario', 'Output', 'parse_scenario', 'Scenario',
           'ScenarioError', 'Sensor', 'STOCHASTIC_TOL', 'SYMMETRY_RTOL', 'Timing']

_TOP_REQUIRED = ('name', 'model', 'initial', 'sensors', 'topology', 'consensus_rounds')
_TOP_OPTIONAL = ('description', 'seed', 'steps', 'timing', 'output')


# eq=False: the generated __eq__ would compare numpy arrays and raise on truth testing.
@dataclass(frozen=True, eq=False)
class Sensor:
    """
    One sensor: its measurement model, its actual and nominal noise, where y comes from.

    ``R`` (the actual covariance) is None when the scenario does not give it; ``input`` (an
    `Input`: topic, type, fields) is None when the file has none.
    """

    id: int  # noqa: A003 (the name the API contract gives)
    H: np.ndarray
    R: np.ndarray
    R_nominal: np.ndarray
    input: Input = None  # noqa: A003 (the name the scenario file uses)

    def __post_init__(self):
        """Store the matrices as read-only float64 arrays."""
        object.__setattr__(self, 'id', int(self.id))
        _freeze(self, ('H', 'R', 'R_nominal'))

    @property
    def m(self):
        """Return the measurement size (rows of H)."""
        return self.H.shape[0]


def _freeze(obj, names):
    for name in names:
        value = getattr(obj, name)
        if value is not None:
            object.__setattr__(obj, name, frozen(value))


@dataclass(frozen=True, eq=False)
class Scenario:
    """
    A validated scenario; build it with ``load_scenario`` or ``parse_scenario``.

    ``W[i - 1, j - 1]`` is ``l_ij``, the weight sensor i gives to sensor j. ``edges`` are
    1-based pairs with ``i < j``, sorted and without duplicates. All arrays are read-only
    float64. ``Q`` is None when the actual covariances are not given (`has_actual`);
    ``timing`` (a `Timing`), ``output`` (an `Output`) and ``constant_velocity`` (the
    `ConstantVelocity` that gave F and Q_nominal) are None when the file has none.
    """

    name: str
    F: np.ndarray
    Q: np.ndarray
    Q_nominal: np.ndarray
    x0: np.ndarray
    P0: np.ndarray
    sensors: tuple[Sensor, ...]
    edges: tuple[tuple[int, int], ...]
    W: np.ndarray
    weights_rule: str
    L: int
    warnings: tuple[str, ...]
    source: str
    seed: int = 0
    steps: int = 50
    description: str = ''
    timing: Timing = None
    output: Output = None
    constant_velocity: ConstantVelocity = None

    def __post_init__(self):
        """Store arrays read-only and sequences as tuples."""
        _freeze(self, ('F', 'Q', 'Q_nominal', 'x0', 'P0', 'W'))
        object.__setattr__(self, 'sensors', tuple(self.sensors))
        object.__setattr__(self, 'edges', tuple((int(i), int(j)) for i, j in self.edges))
        object.__setattr__(self, 'warnings', tuple(self.warnings))

    @property
    def N(self):
        """Return the number of sensors."""
        return len(self.sensors)

    @property
    def n(self):
        """Return the state size."""
        return self.F.shape[0]

    @property
    def has_actual(self):
        """Tell whether the actual covariances (Q and every sensor's R) are given."""
        return not self.missing_actual

    @property
    def missing_actual(self):
        """Return the paths of the actual covariances not given, e.g. ('model.Q', ...)."""
        return missing_actual(self)

    def sensor_index(self, i):
        """Return the 0-based index of sensor id i; ValueError unless i is in 1..N."""
        if isinstance(i, bool) or int(i) != i or not 1 <= i <= self.N:
            raise ValueError(f'sensor id must be in 1..{self.N}, got {i!r}')
        return int(i) - 1

    def in_neighbours(self, i):
        """Return the 1-based ids j != i with ``W[i - 1, j - 1] > 0``, ascending."""
        a = self.sensor_index(i)
        return tuple(j + 1 for j in range(self.N) if j != a and self.W[a, j] > 0)

    def out_neighbours(self, i):
        """Return the 1-based ids k != i with ``W[k - 1, i - 1] > 0`` (who uses i), ascending."""
        a = self.sensor_index(i)
        return tuple(k + 1 for k in range(self.N) if k != a and self.W[k, a] > 0)

    def with_L(self, L):
        """Return a copy with ``consensus_rounds`` set to L (an integer >= 0), all else kept."""
        return replace(self, L=integer(L, 'consensus_rounds', minimum=0))

    def to_dict(self):
        """Return plain lists and dicts that ``parse_scenario`` turns back into this."""
        if self.weights_rule == 'metropolis':
            weights = 'metropolis'
        else:
            weights = self.W.tolist()
        if self.constant_velocity is not None:
            model = {'constant_velocity': self.constant_velocity.to_dict()}
            if self.Q is not None and self.constant_velocity.q_actual is None:
                model['Q'] = self.Q.tolist()
        else:
            model = {'F': self.F.tolist()}
            if self.Q is not None:
                model['Q'] = self.Q.tolist()
            model['Q_nominal'] = self.Q_nominal.tolist()
        out = {
            'name': self.name,
            'description': self.description,
            'seed': self.seed,
            'steps': self.steps,
            'model': model,
            'initial': {'x0': self.x0.tolist(), 'P0': self.P0.tolist()},
            'sensors': [_sensor_dict(s) for s in self.sensors],
            'topology': {'edges': [[i, j] for i, j in self.edges], 'weights': weights},
            'consensus_rounds': self.L,
        }
        if self.timing is not None:
            out['timing'] = self.timing.to_dict()
        if self.output is not None:
            out['output'] = self.output.to_dict()
        return out


def _sensor_dict(sensor):
    out = {'H': sensor.H.tolist()}
    if sensor.R is not None:
        out['R'] = sensor.R.tolist()
    out['R_nominal'] = sensor.R_nominal.tolist()
    if sensor.input is not None:
        out['input'] = sensor.input.to_dict()
    return out


def load_scenario(path):
    """
    Read and validate a scenario YAML file; raise ScenarioError on any problem.

    A bare name that is not a file here is one of the installed scenarios (core.locate).
    """
    path = find_scenario(path)
    source = str(path)
    try:
        with open(path, encoding='utf-8') as stream:
            text = stream.read()
    except OSError as err:
        raise _with_source(ScenarioError(
            source, f'cannot read the file ({err.strerror or err})'), source) from None
    except UnicodeDecodeError as err:
        raise _with_source(ScenarioError(
            source, f'not UTF-8 text ({err.reason} at byte {err.start})'), source) from None
    return _load_text(source, text)


@functools.lru_cache(maxsize=8)
def _load_text(source, text):
    """
    Return the scenario of file `source` with contents `text`, parsed once (of 8 files).

    Keyed by the contents, so an edited file is parsed again. The 10 sensors of a
    sensor_group each load the same file (at N = 100 an 11 kB file, about 10 ms to parse,
    a quarter of the group's start in py-spy); a Scenario is frozen and its arrays are
    read-only, so they can share one. Errors are not cached (each load raises again).
    """
    try:
        data = yamltext.load(text)
    except yamltext.YamlProblem as err:
        raise _with_source(ScenarioError(source, str(err)), source) from None
    if data is None:
        raise _with_source(ScenarioError(source, 'the file is empty'), source)
    return parse_scenario(data, source)


def parse_scenario(data, source='<dict>'):
    """Validate a scenario given as nested dicts and lists (as YAML loads it)."""
    source = str(source)
    try:
        return _parse(data, source)
    except ScenarioError as err:
        err.source = source
        raise


def _with_source(err, source):
    err.source = source
    return err


def _parse(data, source):
    if not isinstance(data, Mapping):
        raise ScenarioError(source, f'expected a mapping at the top level, got {describe(data)}')
    check_keys(data, '', _TOP_REQUIRED, _TOP_OPTIONAL)
    name = string(data['name'], 'name')
    if not name:
        raise ScenarioError('name', 'must not be empty')
    description = string(data.get('description', ''), 'description')
    seed = integer(data.get('seed', 0), 'seed', minimum=0)
    steps = integer(data.get('steps', 50), 'steps', minimum=1)
    timing = parse_timing(data['timing']) if 'timing' in data else None

    actual = actual_source(data)
    F, Q, Q_nominal, cv = parse_model(data['model'], actual)
    n = F.shape[0]
    n_from = 'model.F' if cv is None else 'model.constant_velocity.dims'
    by_F = f'(n = {n} is set by {n_from})'

    initial = data['initial']
    check_keys(initial, 'initial', ('x0', 'P0'))
    x0 = vector(initial['x0'], 'initial.x0')
    if x0.shape != (n,):
        raise ScenarioError('initial.x0', f'expected length {n}, got {x0.shape[0]} {by_F}')
    P0 = covariance(initial['P0'], 'initial.P0', n, by_F)

    sensors = _sensors(data['sensors'], n, n_from, actual)
    N = len(sensors)

    edges, W, rule, warnings = parse_topology(data['topology'], N)

    L = integer(data['consensus_rounds'], 'consensus_rounds', minimum=0)
    output = parse_output(data['output'], n) if 'output' in data else None
    if cv is not None and timing is not None and cv.dt != timing.period:
        warnings += (f'model.constant_velocity.dt: {cv.dt:g} s differs from timing.period '
                     f'{timing.period:g} s, but the model advances one step per period',)
    return Scenario(name=name, F=F, Q=Q, Q_nominal=Q_nominal, x0=x0, P0=P0,
                    sensors=sensors, edges=edges, W=W, weights_rule=rule, L=L,
                    warnings=warnings, source=source, seed=seed, steps=steps,
                    description=description, timing=timing, output=output,
                    constant_velocity=cv)


def _sensors(value, n, n_from, actual):
    """Read the sensor list; `actual` is the first field giving an actual covariance."""
    if not isinstance(value, (list, tuple)):
        raise ScenarioError('sensors', f'expected a list of sensors, got {describe(value)}')
    if not value:
        raise ScenarioError('sensors', 'must list at least one sensor')
    required = ('H', 'R', 'R_nominal') if actual else ('H', 'R_nominal')
    sensors = []
    for k, entry in enumerate(value, start=1):
        path = f'sensors[{k}]'
        check_keys(entry, path, required, order=('H', 'R', 'R_nominal', 'input'),
                   expected='H, R, R_nominal', hints={'R': actual and all_or_none(actual)})
        H = matrix(entry['H'], f'{path}.H')
        if H.shape[1] != n:
            raise ScenarioError(f'{path}.H', f'expected {n} columns (the state size n = {n} '
                                f'set by {n_from}), got shape {H.shape}')
        m = H.shape[0]
        by_H = f'(m = {m} is set by the rows of {path}.H)'
        R = covariance(entry['R'], f'{path}.R', m, by_H) if 'R' in entry else None
        R_nominal = covariance(entry['R_nominal'], f'{path}.R_nominal', m, by_H)
        sensor_input = None
        if 'input' in entry:
            sensor_input = parse_input(entry['input'], f'{path}.input', m)
        sensors.append(Sensor(id=k, H=H, R=R, R_nominal=R_nominal, input=sensor_input))
    return tuple(sensors)
