"""
The ``model`` section: F and Q_nominal written out, or a constant-velocity target.

    model:
      constant_velocity: {dims: d, dt: T, q: s, q_actual: s2}   # q_actual optional

The state is (p_1, v_1, p_2, v_2, ..., p_d, v_d) (as in cv2d.yaml). Per axis

    F = [[1, dt], [0, 1]],    Q(s) = s * [[dt^4/4, dt^3/2], [dt^3/2, dt^2]],

the discrete white-noise-acceleration model (Bar-Shalom, Li, Kirubarajan, sec. 6.3.3): an
acceleration of variance s, constant over each step, enters as G a with G = [dt^2/2, dt], so
Q(s) = s G G^T has rank 1 per axis (positive semidefinite, not definite). ``q`` gives
Q_nominal, ``q_actual`` the actual Q; the actual Q may instead be written as ``model.Q``
beside ``constant_velocity`` (then it must be positive definite like any written covariance).
"""

from dataclasses import dataclass

import numpy as np

from .actual import all_or_none
from .errors import ScenarioError
from .fields import check_keys, covariance, frozen, integer, matrix, positive

MODEL_KEYS = ('F', 'Q', 'Q_nominal', 'constant_velocity')
CV_KEYS = ('dims', 'dt', 'q', 'q_actual')
_OR_CV = 'or write model.constant_velocity'


def cv_transition(dims, dt):
    """Return F of a constant-velocity target in `dims` axes, state (p_1, v_1, ...)."""
    return np.kron(np.eye(dims), np.array([[1.0, dt], [0.0, 1.0]]))


def white_acceleration(dims, dt, q):
    """Return the discrete white-noise-acceleration Q = q [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]."""
    block = q * np.array([[dt ** 4 / 4.0, dt ** 3 / 2.0], [dt ** 3 / 2.0, dt ** 2]])
    return np.kron(np.eye(dims), block)


@dataclass(frozen=True)
class ConstantVelocity:
    """A constant-velocity target: `dims` axes, step `dt`, acceleration variances q (nominal)."""

    dims: int
    dt: float
    q: float
    q_actual: float = None

    @property
    def n(self):
        """Return the state size 2 * dims."""
        return 2 * self.dims

    @property
    def F(self):
        """Return the transition matrix (read-only)."""
        return frozen(cv_transition(self.dims, self.dt))

    @property
    def Q_nominal(self):
        """Return Q(q), what the filters are told (read-only)."""
        return frozen(white_acceleration(self.dims, self.dt, self.q))

    @property
    def Q_actual(self):
        """Return Q(q_actual) (read-only), or None when q_actual is not given."""
        if self.q_actual is None:
            return None
        return frozen(white_acceleration(self.dims, self.dt, self.q_actual))

    def to_dict(self):
        """Return the plain ``constant_velocity`` section that reads back as this."""
        out = {'dims': self.dims, 'dt': self.dt, 'q': self.q}
        if self.q_actual is not None:
            out['q_actual'] = self.q_actual
        return out


def parse_constant_velocity(value, path='model.constant_velocity'):
    """Read ``constant_velocity``: dims >= 1 integer, dt > 0, q > 0, optional q_actual > 0."""
    check_keys(value, path, CV_KEYS[:3], CV_KEYS[3:])
    dims = integer(value['dims'], f'{path}.dims', minimum=1)
    dt = positive(value['dt'], f'{path}.dt')
    q = positive(value['q'], f'{path}.q')
    q_actual = None
    if 'q_actual' in value:
        q_actual = positive(value['q_actual'], f'{path}.q_actual')
    return ConstantVelocity(dims=dims, dt=dt, q=q, q_actual=q_actual)


def parse_model(value, source):
    """
    Read the ``model`` section; return (F, Q, Q_nominal, constant_velocity).

    `source` is the first field of the scenario that gives an actual covariance (None when
    none does); then Q is required, else it may be left out and comes back None.
    """
    check_keys(value, 'model', (), order=MODEL_KEYS, expected='F, Q, Q_nominal')
    if 'constant_velocity' not in value:
        required = ('F', 'Q', 'Q_nominal') if source else ('F', 'Q_nominal')
        check_keys(value, 'model', required, order=MODEL_KEYS,
                   hints={'F': _OR_CV, 'Q_nominal': _OR_CV, 'Q': source and all_or_none(source)})
        F = matrix(value['F'], 'model.F')
        if F.shape[0] != F.shape[1]:
            raise ScenarioError('model.F', f'must be square, got shape {F.shape}')
        why = f'(n = {F.shape[0]} is set by model.F)'
        Q = covariance(value['Q'], 'model.Q', F.shape[0], why) if 'Q' in value else None
        return F, Q, covariance(value['Q_nominal'], 'model.Q_nominal', F.shape[0], why), None
    for key in ('F', 'Q_nominal'):
        if key in value:
            raise ScenarioError(f'model.{key}', f'not allowed with model.constant_velocity, '
                                f'which sets {key}; write one or the other')
    cv = parse_constant_velocity(value['constant_velocity'])
    Q = cv.Q_actual
    if 'Q' in value:
        if Q is not None:
            raise ScenarioError('model.Q', 'the actual Q is given twice, by model.Q and by '
                                'model.constant_velocity.q_actual; keep one')
        Q = covariance(value['Q'], 'model.Q', cv.n,
                       f'(n = {cv.n} is set by model.constant_velocity.dims)')
    elif Q is None and source:
        raise ScenarioError('model.Q', f'missing required field ({all_or_none(source)}; '
                            'model.constant_velocity.q_actual may give it)')
    return cv.F, Q, cv.Q_nominal, cv
