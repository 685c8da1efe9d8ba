"""
core.repeat: covariance results looked up by their inputs' bytes change no bit of anything.

Each test runs the same arithmetic twice over a run long enough for the covariances to
converge (so that they repeat and the look-ups hit), with events after convergence that make
new inputs (missed measurements; for the monitor also other coefficients, a rejoin and a
catch-up): once as the package runs it, once with nothing kept (tables of size 0, every
step computed). Both must agree bit for bit, and the look-ups must have been used.
"""

import os

from cmdf_ros import codec
from cmdf_ros.core.cmdf import correct
from cmdf_ros.core.cmdf import predict
from cmdf_ros.core.cmdf import SensorFilter
from cmdf_ros.core.indices import index_recursion
from cmdf_ros.core.indices import phi_terms
from cmdf_ros.core.repeat import key_of
from cmdf_ros.core.repeat import Repeats
from cmdf_ros.core.repeat import STACKED_SIZE
from cmdf_ros.core.repeat import StackedRepeats
from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.core.simulate import simulate
from cmdf_ros.protocol.health import CovarianceWatch
from cmdf_ros.protocol import record
from cmdf_ros.protocol.monitoring import MonitorCore
import numpy as np
import pytest

SCENARIOS = os.path.join(os.path.dirname(__file__), '..', 'config', 'scenarios')
STEPS = 230
MISSING = {(160, 2), (161, 2), (190, 5)}
"""(step, sensor) without a measurement: after the covariances have converged (cv2d: 62)."""


def _cv2d():
    return load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml'))


def test_repeats_hands_back_the_kept_result_of_the_same_bytes_read_only():
    """Same bytes: the kept object, no call; new bytes: computed; the oldest goes first."""
    calls = []
    rep = Repeats(size=2)

    def compute(value):
        def run():
            calls.append(value)
            return {'P': np.full((2, 2), value)}
        return run

    a, b, c = np.eye(2), 2 * np.eye(2), 3 * np.eye(2)
    first = rep.get(key_of(a), compute(1.0))
    assert rep.get(key_of(a.copy()), compute(9.0)) is first and calls == [1.0]
    with pytest.raises(ValueError):
        first['P'][0, 0] = 5.0          # handed out again: must not change under anyone
    rep.get(key_of(b), compute(2.0))
    rep.get(key_of(c), compute(3.0))    # size 2: a's result goes
    assert rep.get(key_of(a), compute(4.0))['P'][0, 0] == 4.0
    assert calls == [1.0, 2.0, 3.0, 4.0] and (rep.hits, rep.misses) == (1, 4)
    # Another shape or dtype with the same bytes is another key.
    assert key_of(np.zeros(4)) != key_of(np.zeros((2, 2)))
    assert key_of(np.zeros(2)) != key_of(np.zeros(2, dtype=np.int64))
    none = Repeats(0)
    none.get(key_of(a), compute(5.0))
    none.get(key_of(a), compute(6.0))
    assert calls[-2:] == [5.0, 6.0] and none.hits == 0


def test_stacked_repeats_assemble_the_items_kept_one_by_one():
    """A stack is looked up when every item's inputs were kept at its place, from any stack."""
    calls = []

    def compute(X, Y):
        def run():
            calls.append(1)
            return 2 * X + Y, X[:, 0] > 2, [f'item {v}' for v in X[:, 0]]
        return run

    def get(rep, X, Y):
        return rep.get((X, Y), compute(X, Y))

    rep = StackedRepeats(3, size=4)
    a, b = np.array([[1.0], [2.0], [3.0]]), np.array([[4.0], [5.0], [6.0]])
    Y = np.ones((3, 1))
    for X in (a, b):
        get(rep, X, Y)
    mixed = np.array([[1.0], [5.0], [3.0]])         # never seen whole, every item kept
    out, big, texts = get(rep, mixed, Y)
    assert len(calls) == 2 and (rep.hits, rep.misses) == (1, 2)
    assert out.tolist() == [[3.0], [11.0], [7.0]] and not out.flags.writeable
    assert big.tolist() == [False, True, True] and big.dtype == bool
    assert texts == ('item 1.0', 'item 5.0', 'item 3.0')
    get(rep, a[::-1], Y)                            # 3.0 was never at place 0: computed
    assert len(calls) == 3
    get(rep, mixed, 2 * Y)                          # the second input is part of the key
    assert len(calls) == 4
    get(rep, mixed.astype(np.float32), Y)           # another layout: new, empty tables
    assert len(calls) == 5
    first = get(rep, mixed, Y)                      # ... so the float64 stack is new again
    assert len(calls) == 6 and first[2] == texts    # (a miss also gives tuples)
    with pytest.raises(ValueError, match='3 items along axis 0'):
        rep.get((np.ones(4),), compute(a, Y))


def _filters(s, keep):
    filters = [SensorFilter(s, i) for i in range(1, s.N + 1)]
    if not keep:
        for f in filters:
            f._repeats_prior, f._repeats_post = Repeats(0), Repeats(0)
    return filters


def _step(filters, ys):
    pairs = {f.sensor_id: f.begin_step(y) for f, y in zip(filters, ys)}
    for _ in range(filters[0].L):
        pairs = {f.sensor_id: f.mix_round({j: pairs[j] for j in f.weights}) for f in filters}
    return [f.finish(*pairs[f.sensor_id]) for f in filters]


def test_a_sensor_filter_that_looks_up_its_covariances_changes_no_bit():
    """Every sensor's x, P and innovation at every step: bit for bit those of one keeping none."""
    s = _cv2d()
    _, meas = simulate(s, STEPS, 11)
    kept, computed = _filters(s, True), _filters(s, False)
    for k in range(1, STEPS + 1):
        ys = [None if (k, i) in MISSING else meas[k - 1][i - 1] for i in range(1, s.N + 1)]
        a, b = _step(kept, ys), _step(computed, ys)
        for i, ((xa, Pa), (xb, Pb)) in enumerate(zip(a, b)):
            assert xa.tobytes() == xb.tobytes() and Pa.tobytes() == Pb.tobytes(), (k, i + 1)
            # The innovation's S comes with P_{k|k-1} from the same table.
            for u, v in zip(kept[i].innovation(), computed[i].innovation()):
                assert (u is None and v is None) or u.tobytes() == v.tobytes(), (k, i + 1)
    hits = [(f._repeats_prior.hits, f._repeats_post.hits) for f in kept]
    assert min(min(h) for h in hits) > STEPS // 4, f'converged steps not looked up: {hits}'
    # Each sensor computes its steps before convergence (cv2d: 62) and after the events.
    assert min(f._repeats_post.misses for f in kept) > 30


def test_the_looked_up_correction_is_the_information_form_update():
    """A converged sensor's looked-up step equals predict + correct computed afresh."""
    s = _cv2d()
    _, meas = simulate(s, 120, 4)
    filters = _filters(s, True)
    for k in range(1, 120):
        _step(filters, meas[k - 1])
    f = filters[2]
    x_prev, P_prev = f.x.copy(), f.P.copy()
    before = f._repeats_post.hits
    pairs = {g.sensor_id: g.begin_step(y) for g, y in zip(filters, meas[119])}
    for _ in range(f.L):
        pairs = {g.sensor_id: g.mix_round({j: pairs[j] for j in g.weights}) for g in filters}
    U, V = pairs[f.sensor_id][0], pairs[f.sensor_id][1]
    x, P = f.finish(*pairs[f.sensor_id])
    assert f._repeats_post.hits == before + 1       # this step was a look-up
    x_ref, P_ref = correct(*predict(s.F, s.Q_nominal, x_prev, P_prev), U, V)
    assert x.tobytes() == x_ref.tobytes() and P.tobytes() == P_ref.tobytes()


def _estimate(s, k, i, x, P, y=True, missed=(), rejoin=(0, 0), coefficients=None):
    m = s.sensors[i - 1].m
    used = (np.zeros(m), 0.0, np.zeros(m), np.eye(m)) if y else (None,) * 4
    miss = np.zeros(s.N)
    miss[[j - 1 for j in missed]] = 1
    c = phi_terms(s).WL[i - 1] if coefficients is None else np.asarray(coefficients, float)
    return codec.Estimate(k, i, 0.0, np.array(x), np.array(P),
                          dict.fromkeys(codec.COUNTER_NAMES, 0), c, tuple(rejoin), 0, miss,
                          *used)


def _monitor(s, size):
    core = MonitorCore(s, STEPS, grace=0.1, silence_timeout=60.0, record=True,
                       wall=lambda: 0.0)
    core._repeats, core._order = StackedRepeats(s.N, size), StackedRepeats(s.N, size)
    core.start(0.0)
    return core


REJOIN = (70, 3, (0, 69))
"""
Step, sensor and rejoin field (source, since): sensor 3 restarted from x0, P0. Its indices
converge again into the cycle they had: a kept entry that the rejoin changed would be found.
"""
LATE = (4, (210, 211))
"""Sensor 4's estimates of these steps come after the steps went out without it."""
COEFFICIENTS = (200, 1)
"""Step and sensor reporting other fusion coefficients (it went without everyone: e_1)."""


def _estimates(s, k, posts, ys):
    """Yield (now, estimate) of step k with the events above, the late ones last."""
    late, steps = LATE
    for i, (x, P) in enumerate(posts, start=1):
        if i == late and k in steps:
            continue
        extra = {}
        if (k, i) == REJOIN[:2]:
            extra['rejoin'] = REJOIN[2]
        if (k, i) == COEFFICIENTS:
            extra['coefficients'] = np.eye(s.N)[i - 1]
        if k in steps and late in s.in_neighbours(i):
            extra['missed'] = (late,)
        yield float(k), _estimate(s, k, i, x, P, y=ys[i - 1] is not None, **extra)


def test_a_monitor_that_looks_up_its_indices_changes_no_bit():
    """
    Every index and record row as with nothing kept, through events after convergence.

    Missed measurements, other coefficients, a rejoin and a catch-up over late estimates
    change the indices (so new bytes, computed) and replace entries of the monitor's state;
    with a table that keeps everything an entry changed by them would be found again.
    """
    s = _cv2d()
    truth, meas = simulate(s, STEPS, 8)
    filters = _filters(s, True)
    sizes = (STACKED_SIZE, 100000, 0)      # the default, everything kept, nothing kept
    cores = {size: _monitor(s, size) for size in sizes}
    out = {size: [] for size in sizes}
    misses = {}
    for k in range(1, STEPS + 1):
        ys = [None if (k, i) in MISSING else meas[k - 1][i - 1] for i in range(1, s.N + 1)]
        posts = _step(filters, ys)
        for size, core in cores.items():
            out[size] += core.add_truth(codec.Truth(k, truth[k], tuple(meas[k - 1])), float(k))
            for now, est in _estimates(s, k, posts, ys):
                out[size] += core.add_estimate(est, now)
            if k in LATE[1]:
                out[size] += core.settle(k + 0.5)
            if k == LATE[1][-1]:
                for t in LATE[1]:
                    x, P = filters[LATE[0] - 1].x, filters[LATE[0] - 1].P
                    out[size] += core.add_estimate(_estimate(s, t, LATE[0], x, P), k + 0.6)
        misses[k] = (cores[STACKED_SIZE]._repeats.hits + cores[STACKED_SIZE]._repeats.misses,
                     cores[STACKED_SIZE]._repeats.misses)
    for size in sizes:
        assert [r.k for r in out[size]] == list(range(1, STEPS + 1)), size
    assert cores[STACKED_SIZE].sensors[LATE[0]].late_count == len(LATE[1])
    for size in sizes[:2]:
        for a, b in zip(out[size], out[0]):
            for name in ('sigma', 'sigma_f', 'sigma_t'):
                assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), (a.k, name)
            assert record.dumps(a.row) == record.dumps(b.row), a.k
        assert cores[size]._repeats.hits > 20 and cores[size]._order.hits > 20
    ref = index_recursion(s, 69)        # the steps before the first event
    for r in out[STACKED_SIZE][:69]:
        np.testing.assert_allclose(r.sigma_t, ref.sigma_t[r.k - 1], rtol=1e-12, atol=0)
        np.testing.assert_allclose(r.sigma_f, ref.sigma_f[r.k - 1], rtol=1e-12, atol=0)
    # Converged before the rejoin: looked up. At a missed measurement: other terms, computed
    # without the table; after it: new bytes, computed and kept.
    assert misses[69][1] == misses[65][1] and misses[69][0] == misses[65][0] + 4
    assert misses[160][0] == misses[159][0] and misses[163][1] > misses[162][1]


def test_a_watch_gives_a_repeated_covariance_the_verdict_it_gave_before():
    """Healthy and unhealthy P, asked twice: looked up, the verdict a fresh watch gives."""
    bad = np.array([[1.0, 2.0], [2.0, 1.0]])           # symmetric, not positive definite
    for P in (np.eye(2), bad, np.full((2, 2), np.nan)):
        w = CovarianceWatch(2.0)
        first = w.check(P)
        assert w.check(P.copy()) == first == CovarianceWatch(2.0).check(P)
        assert (w._repeats.hits, w._repeats.misses) == (1, 1)
    assert CovarianceWatch(2.0).check(bad)[0] != 0


def test_a_watch_for_growth_checks_a_covariance_it_has_seen_again():
    """With unseen modes the verdict depends on the minimum so far: never looked up."""
    w = CovarianceWatch(2.0, unseen=(1.5,))
    assert w.check(3 * np.eye(2))[0] == 0
    assert w.check(np.eye(2))[0] == 0
    bits, text = w.check(3 * np.eye(2))      # 3 times the minimum trace now: growth
    assert bits & 8 and 'growing without bound' in text
    assert w._repeats.hits == 0
