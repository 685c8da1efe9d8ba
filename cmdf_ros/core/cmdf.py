"""
The consensus-on-measurement distributed filter (CMDF), Algorithm 1 of the paper.

One sensor i, at step k, with the nominal covariances Q^u and R^u_j (the only ones a filter
knows):

    prediction   x_{k|k-1} = F x_{k-1|k-1},    P_{k|k-1} = F P_{k-1|k-1} F^T + Q^u
    consensus    U^(0)_i = N H_i^T (R^u_i)^-1 H_i,    V^(0)_i = N H_i^T (R^u_i)^-1 y_i
                 U^(m)_i = sum_j l_ij U^(m-1)_j,     V^(m)_i = sum_j l_ij V^(m-1)_j,  m = 1..L
    correction   P_{k|k} = (P_{k|k-1}^-1 + U^(L)_i)^-1
                 x_{k|k} = P_{k|k} (P_{k|k-1}^-1 x_{k|k-1} + V^(L)_i)

A sensor without a measurement in a step (y = None) predicts as usual and starts the rounds
with U^(0)_i = 0, V^(0)_i = 0 (no information) and c^(0) = e_i; every round still runs, so
its neighbours still receive its mix of theirs.

`SensorFilter` is the per-sensor state machine that the ROS sensor node drives round by round;
`run_network` runs every sensor in one process with the very same arithmetic and is the
reference the distributed network is tested against.
"""

from typing import NamedTuple

import numpy as np

from .linalg import sym
from .repeat import key_of
from .repeat import Repeats


class RoundTerms(NamedTuple):
    """
    What one sensor sends in one consensus round: U^(m), V^(m) and its fusion coefficients.

    c^(m) is mixed with the same weights as U and V (c^(0) = e_i), so that
    U^(m)_i = sum_j [c_i^(m)]_j U^(0)_j whatever was missing; None when not known.
    """

    U: np.ndarray
    V: np.ndarray
    c: np.ndarray = None
    flat: np.ndarray = None
    """
    U (row-major), V and c end to end, when the three are views of this one array (the wire
    layout, and every `SensorFilter` round): a round then mixes one vector per sender, with
    the same products and sums element by element, instead of three arrays. Build such terms
    with `flat_terms` or `split_terms`; terms with another U, V or c must have flat None.
    """


def flat_terms(U, V, c):
    """Return `RoundTerms` whose U, V and c are views of one new flat array (their copy)."""
    flat = np.concatenate((np.ravel(U), V, c))
    return split_terms(flat, len(V))


def split_terms(flat, n):
    """Return the `RoundTerms` viewing `flat` (U row-major, V, c) for state size n."""
    nn = n * n
    return RoundTerms(flat[:nn].reshape(n, n), flat[nn:nn + n], flat[nn + n:], flat)


def local_information(H, R_nominal, y, N):
    """
    Return the round-0 information pair of one sensor.

        U = N H^T R^-1 H,    V = N H^T R^-1 y

    R^-1 is applied through a solve, never an explicit inverse.
    """
    H = np.asarray(H, dtype=float)
    RinvH = np.linalg.solve(R_nominal, H)
    Rinvy = np.linalg.solve(R_nominal, np.asarray(y, dtype=float))
    U = sym(N * (H.T @ RinvH))
    V = N * (H.T @ Rinvy)
    return U, V


def weighted_sum(weights, values, order):
    """
    Return sum_j l_ij X_j, added term by term in `order` (ascending sender id).

    The one place the consensus sum is written: every process adds in the same order, so
    the distributed result equals the in-process one bit for bit where the inputs are equal.
    """
    total = None
    for j in order:
        term = weights[j] * values[j]
        total = term if total is None else total + term
    return total


def mix(weights, values):
    """Return one consensus round, sum_j l_ij X_j (`weighted_sum` in ascending sender id)."""
    missing = sorted(set(weights) - set(values))
    if missing:
        raise KeyError(f'mix: no value from sender(s) {missing}')
    return weighted_sum(weights, values, sorted(weights))


def predict(F, Q_nominal, x, P):
    """Return the prediction x_{k|k-1} = F x, P_{k|k-1} = F P F^T + Q^u."""
    return F @ x, predict_covariance(F, Q_nominal, P)


def predict_covariance(F, Q_nominal, P):
    """Return P_{k|k-1} = F P F^T + Q^u."""
    return sym(F @ P @ F.T + Q_nominal)


def correct(x_prior, P_prior, U, V):
    """
    Return the correction in information form.

        P_{k|k} = (P_{k|k-1}^-1 + U)^-1,    x_{k|k} = P_{k|k} (P_{k|k-1}^-1 x_{k|k-1} + V)
    """
    info_prior, P_post = correct_covariance(P_prior, U)
    return correct_state(info_prior, P_post, x_prior, V), P_post


def correct_covariance(P_prior, U):
    """Return (P_{k|k-1}^-1, P_{k|k} = (P_{k|k-1}^-1 + U)^-1): no data enters them."""
    eye = np.eye(P_prior.shape[0])
    info_prior = sym(np.linalg.solve(P_prior, eye))
    return info_prior, sym(np.linalg.solve(info_prior + U, eye))


def correct_state(info_prior, P_post, x_prior, V):
    """Return x_{k|k} = P_{k|k} (P_{k|k-1}^-1 x_{k|k-1} + V)."""
    return P_post @ (info_prior @ x_prior + V)


class SensorFilter:
    """
    CMDF state of one sensor, driven one consensus round at a time.

    The owner calls `begin_step(y)`, then `mix_round(received)` L times (each time with the
    round-m `RoundTerms` of every sensor in `weights`, itself included), then `finish(U, V)`.
    """

    def __init__(self, scenario, sensor_id, L=None):
        """Start from x_{0|0} = x0 and P_{0|0} = P0 of the scenario."""
        if not 1 <= sensor_id <= scenario.N:
            raise ValueError(f'sensor_id: {sensor_id} is not in 1..{scenario.N}')
        self.scenario = scenario
        self.sensor_id = sensor_id
        self.L = scenario.L if L is None else int(L)
        if self.L < 0:
            raise ValueError(f'L: must be >= 0, got {self.L}')
        self.sensor = scenario.sensors[sensor_id - 1]
        row = scenario.W[sensor_id - 1]
        self.weights = {j + 1: float(row[j]) for j in range(scenario.N)
                        if row[j] > 0.0 or j == sensor_id - 1}
        self._order = tuple(sorted(self.weights))
        self._unit = np.eye(scenario.N)[sensor_id - 1]
        # U^(0)_i depends on H_i and R^u_i only: computed once, by the same formula.
        self._U0 = local_information(self.sensor.H, self.sensor.R_nominal,
                                     np.zeros(self.sensor.m), scenario.N)[0]
        self._no_measurement = flat_terms(np.zeros((scenario.n, scenario.n)),
                                          np.zeros(scenario.n), self._unit)
        for part in self._no_measurement:
            part.setflags(write=False)      # one object, handed to every round that needs it
        self.x = np.array(scenario.x0, dtype=float)
        self.P = np.array(scenario.P0, dtype=float)
        self.k = 0
        self._repeats_prior = Repeats()
        self._repeats_post = Repeats()
        self._prior = None
        self._last = None       # (y, x_{k|k-1}, P_{k|k-1}, S) of the last begin_step

    @property
    def neighbours(self):
        """Return the in-neighbour ids (self excluded) whose pairs each round needs."""
        return tuple(j for j in sorted(self.weights) if j != self.sensor_id)

    def begin_step(self, y):
        """
        Predict, then return the round-0 terms (U^(0)_i, V^(0)_i, e_i) for measurement y.

        y None means no measurement in this step: U^(0)_i = 0, V^(0)_i = 0.
        """
        s = self.scenario
        if y is not None:
            y = np.asarray(y, dtype=float)
            if y.shape != (self.sensor.m,):
                raise ValueError(f'sensor {self.sensor_id}: measurement must have shape '
                                 f'({self.sensor.m},), got {y.shape}')
            if not np.all(np.isfinite(y)):
                raise ValueError(f'sensor {self.sensor_id}: measurement is not finite: {y}')
        # The covariances repeat once they have converged (core.repeat): (P_{k|k-1}, S) and
        # (P_{k|k-1}^-1, P_{k|k}) are then looked up by their inputs' bytes, not recomputed.
        P_prior, S = self._repeats_prior.get(key_of(self.P), self._priors)
        self._prior = (s.F @ self.x, P_prior)
        self._last = (y,) + self._prior + (S,)
        if y is None:
            return self._no_measurement
        H = self.sensor.H
        # V as local_information computes it; U^(0)_i is the same every step.
        V = s.N * (H.T @ np.linalg.solve(self.sensor.R_nominal, y))
        return flat_terms(self._U0, V, self._unit)

    def _priors(self):
        """Return P_{k|k-1} = F P F^T + Q^u and S = H_i P_{k|k-1} H_i^T + R^u_i."""
        P_prior = predict_covariance(self.scenario.F, self.scenario.Q_nominal, self.P)
        H = self.sensor.H
        return P_prior, sym(H @ P_prior @ H.T + self.sensor.R_nominal)

    def innovation(self):
        """
        Return (nu, S) of the step begun last: nu = y - H_i x_{k|k-1}, S = H_i P H_i^T + R^u_i.

        P is P_{k|k-1}; both are None when that step had no measurement. Still available
        after `finish`, until the next `begin_step` or `reset`. S is read-only (core.repeat:
        the same object in every converged step).
        """
        if self._last is None:
            raise RuntimeError('innovation() called before begin_step()')
        y, x_prior, _, S = self._last
        if y is None:
            return None, None
        return y - self.sensor.H @ x_prior, S

    def mix_round(self, received):
        """
        Return the next round's `RoundTerms` from `received[j]` (self included).

        U, V and c are each `weighted_sum`s in ascending sender id; c is None when some
        sender's c is not known. When every sender's terms are `flat`, the three sums are one
        (the same numbers: each element is the same products added in the same order).
        """
        missing = [j for j in self._order if j not in received]
        if missing:
            raise KeyError(f'mix: no value from sender(s) {missing}')
        w, order = self.weights, self._order
        terms = [received[j] for j in order]
        if all(getattr(t, 'flat', None) is not None for t in terms):
            out = split_terms(weighted_sum(w, {j: t.flat for j, t in zip(order, terms)}, order),
                              self.scenario.n)
            out.U[...] = sym(out.U)
            return out
        U = weighted_sum(w, {j: t[0] for j, t in zip(order, terms)}, order)
        V = weighted_sum(w, {j: t[1] for j, t in zip(order, terms)}, order)
        c = None
        if all(len(t) > 2 and t[2] is not None for t in terms):
            c = weighted_sum(w, {j: t[2] for j, t in zip(order, terms)}, order)
        return RoundTerms(sym(U), V, c)

    def finish(self, U, V, c=None, flat=None):
        """
        Correct with the round-L U, V, store and return (x_{k|k}, P_{k|k}).

        c and flat (the rest of a `RoundTerms`, so that ``finish(*terms)`` works) are unused.
        """
        if self._prior is None:
            raise RuntimeError('finish() called before begin_step()')
        x_prior, P_prior = self._prior
        info_prior, P_post = self._repeats_post.get(
            key_of(P_prior, U), lambda: correct_covariance(P_prior, U))
        self.x, self.P = correct_state(info_prior, P_post, x_prior, V), P_post
        self._prior = None
        self.k += 1
        return self.x, self.P

    def reset(self, x, P, k):
        """Restart from a given posterior (used when a sensor rejoins a running network)."""
        self.x = np.array(x, dtype=float)
        self.P = np.array(P, dtype=float)
        self.k = int(k)
        self._prior = None
        self._last = None


def run_network(scenario, measurements, L=None):
    """
    Run CMDF for every sensor in one process; return (x_hat (K, N, n), P (K, N, n, n)).

    `measurements[k-1][i-1]` is y_{i,k}, or None when sensor i has no measurement at step k.
    The arithmetic is exactly that of `SensorFilter`, round by round, which is what each ROS
    sensor node executes.
    """
    N, n = scenario.N, scenario.n
    filters = [SensorFilter(scenario, i + 1, L) for i in range(N)]
    K = len(measurements)
    x_hat = np.empty((K, N, n))
    P_hat = np.empty((K, N, n, n))
    for k, ys in enumerate(measurements):
        if len(ys) != N:
            raise ValueError(f'measurements[{k}]: expected {N} sensors, got {len(ys)}')
        pairs = {f.sensor_id: f.begin_step(ys[f.sensor_id - 1]) for f in filters}
        for _ in range(filters[0].L):
            pairs = {f.sensor_id: f.mix_round({j: pairs[j] for j in f.weights})
                     for f in filters}
        for f in filters:
            x_hat[k, f.sensor_id - 1], P_hat[k, f.sensor_id - 1] = f.finish(*pairs[f.sensor_id])
    return x_hat, P_hat
