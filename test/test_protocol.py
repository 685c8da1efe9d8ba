"""The protocol classes of cmdf_ros.protocol, driven without ROS."""

import os

from cmdf_ros import codec
from cmdf_ros.protocol import consensus
from cmdf_ros.protocol import health
from cmdf_ros.protocol import joins
from cmdf_ros.protocol import localbus
from cmdf_ros.protocol import reporting
from cmdf_ros.protocol import startup
from cmdf_ros.core.cmdf import run_network
from cmdf_ros.core.cmdf import SensorFilter
from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.core.simulate import simulate
import numpy as np
import pytest

SCENARIOS = os.path.join(os.path.dirname(__file__), '..', 'config', 'scenarios')


def _scenario(name, L=None):
    s = load_scenario(os.path.join(SCENARIOS, f'{name}.yaml'))
    return s if L is None else s.with_L(L)


class Bus:
    """An in-process network of ConsensusDrivers whose messages are delivered in random order."""

    def __init__(self, scenario, seed, deadline=0.0, clock=None):
        """Make one driver per sensor; every message goes into one pending pool."""
        self.scenario = scenario
        self.rng = np.random.default_rng(seed)
        self.pool = []
        self.estimates = {}
        self.drivers = {}
        for i in range(1, scenario.N + 1):
            f = SensorFilter(scenario, i)
            kwargs = {} if clock is None else {'clock': clock}
            self.drivers[i] = consensus.ConsensusDriver(
                f, scenario.L, self._sender(i), self._estimator(i), deadline=deadline, **kwargs)
        self.readers = {i: [j for j in self.drivers if i in self.drivers[j].neighbours]
                        for i in self.drivers}

    def _sender(self, i):
        def send(step, rnd, pair):
            for j in self.readers[i]:
                self.pool.append((j, step, rnd, i, pair))
        return send

    def _estimator(self, i):
        def estimate(step, x, P, counters):
            self.estimates[(step, i)] = (x.copy(), P.copy(), counters)
        return estimate

    def deliver(self, count=None):
        """Deliver pending messages in random order (all of them, or `count`)."""
        done = 0
        while self.pool and (count is None or done < count):
            j, step, rnd, sender, pair = self.pool.pop(int(self.rng.integers(len(self.pool))))
            self.drivers[j].on_round(step, rnd, sender, pair)
            done += 1


def _run_bus(scenario, measurements, seed, burst):
    """Run every step through the bus; burst=True hands out all measurements at once."""
    bus = Bus(scenario, seed)
    N = scenario.N
    if burst:
        # Measurements of later steps arrive while earlier steps still run (rate mode).
        for k, ys in enumerate(measurements, start=1):
            for i in bus.rng.permutation(N) + 1:
                bus.drivers[int(i)].on_measurement(k, ys[int(i) - 1])
                bus.deliver(count=3)
        bus.deliver()
    else:
        for k, ys in enumerate(measurements, start=1):
            for i in bus.rng.permutation(N) + 1:
                bus.drivers[int(i)].on_measurement(k, ys[int(i) - 1])
                bus.deliver(count=2)
            bus.deliver()
    return bus


@pytest.mark.parametrize('name, L', [('case5', 5), ('cv2d', 3), ('cv2d', 0), ('example1', 2)])
@pytest.mark.parametrize('burst', [False, True])
def test_random_delivery_order_matches_core_runner(name, L, burst):
    """Whatever order the messages come in, every estimate equals run_network bit for bit."""
    s = _scenario(name, L)
    _, meas = simulate(s, 15, seed=3)
    x_ref, P_ref = run_network(s, meas)
    bus = _run_bus(s, meas, seed=11, burst=burst)
    for k in range(1, 16):
        for i in range(1, s.N + 1):
            x, P, _ = bus.estimates[(k, i)]
            assert np.array_equal(x, x_ref[k - 1, i - 1])
            assert np.array_equal(P, P_ref[k - 1, i - 1])
    for d in bus.drivers.values():
        assert d.counters.faults() == {}
        assert d.counters['rounds'] == 15 * L
        assert d.buffered() == 0
    if L and burst:
        assert sum(d.counters['future'] for d in bus.drivers.values()) > 0


def _single(L=2):
    """Return a driver for sensor 2 of example1 (neighbours 1 and 3) and its records."""
    s = _scenario('example1', L)
    sent, estimates = [], []
    now = [0.0]
    d = consensus.ConsensusDriver(SensorFilter(s, 2), s.L,
                                  lambda step, rnd, pair: sent.append((step, rnd)),
                                  lambda step, x, P, c: estimates.append(step),
                                  deadline=1.0, clock=lambda: now[0])
    return d, sent, estimates, now


def _pair():
    return (np.eye(1), np.ones(1))


def test_rounds_wait_for_every_neighbour_and_are_never_mixed():
    """Round m+1 is computed only when both neighbours' round-m pairs are in."""
    d, sent, estimates, _ = _single()
    d.on_measurement(1, np.array([0.5]))
    assert sent == [(1, 0)]
    d.on_round(1, 1, 1, _pair())          # neighbour 1 already in round 1: buffered
    assert d.counters['future'] == 1 and sent == [(1, 0)]
    d.on_round(1, 0, 1, _pair())
    assert sent == [(1, 0)]               # still missing 3's round 0
    d.on_round(1, 0, 3, _pair())
    assert sent == [(1, 0), (1, 1)]
    d.on_round(1, 1, 3, _pair())
    assert estimates == [1] and d.collecting == (2, 0)
    assert d.counters.faults() == {}


def test_auto_deadline_follows_the_slowest_recent_round():
    """AutoDeadline: 20 x the slowest of the window, within [floor, cap]; it forgets."""
    a = consensus.AutoDeadline(2.0, cap=5.0, factor=20.0, window=3)
    assert a.value == 2.0
    assert a.observe(0.001) == 2.0                  # fast rounds: the floor
    assert a.observe(0.15) == pytest.approx(3.0)    # 20 x 0.15
    assert a.observe(1.0) == 5.0                    # capped
    for _ in range(3):
        a.observe(0.01)
    assert a.value == 2.0                           # the slow rounds are out of the window


@pytest.mark.parametrize('window', [1, 2, 7, 50])
def test_auto_deadline_is_the_maximum_of_its_window(window):
    """Against the definition: factor x max of the last `window` rounds, clipped."""
    rng = np.random.default_rng(window)
    a = consensus.AutoDeadline(0.01, cap=1e9, factor=3.0, window=window)
    times = rng.exponential(1.0, 500) * (rng.random(500) < 0.9)   # ties at 0 included
    for k, t in enumerate(times):
        expect = max(0.01, 3.0 * max(times[max(0, k + 1 - window):k + 1]))
        assert a.observe(t) == expect


def test_driver_with_an_auto_deadline_drops_only_after_it():
    """A driver stretches its deadline with its measured rounds, then drops at it."""
    s = _scenario('example1', 2)
    now = [0.0]
    sent = []
    d = consensus.ConsensusDriver(SensorFilter(s, 2), s.L,
                                  lambda step, rnd, pair: sent.append((step, rnd)),
                                  lambda step, x, P, c: None,
                                  deadline=consensus.AutoDeadline(0.5, factor=10.0),
                                  clock=lambda: now[0])
    assert d.deadline == 0.5
    d.on_measurement(1, np.array([0.5]))
    now[0] = 0.2                                    # round 0 took 0.2 s: deadline 2.0
    d.on_round(1, 0, 1, _pair())
    d.on_round(1, 0, 3, _pair())
    assert d.deadline == pytest.approx(2.0) and sent[-1] == (1, 1)
    d.on_round(1, 1, 1, _pair())                    # neighbour 3 is silent in round 1
    now[0] = 0.2 + 1.9
    assert not d.check_deadline()
    now[0] = 0.2 + 2.1
    assert d.check_deadline() and d.counters['dropped'] == 1
    # A round completed at its deadline does not stretch it.
    assert d.deadline == pytest.approx(2.0)


def test_duplicate_stale_foreign_counted():
    """Duplicates, messages for finished rounds, strangers and impossible rounds are counted."""
    d, sent, _, _ = _single()
    d.on_measurement(1, np.array([0.5]))
    d.on_round(1, 0, 1, _pair())
    d.on_round(1, 0, 1, _pair())
    assert d.counters['duplicate'] == 1
    d.on_round(1, 0, 3, _pair())
    d.on_round(1, 0, 3, _pair())          # round 0 is done: stale
    assert d.counters['stale'] == 1
    d.on_round(1, 1, 5, _pair())          # not a neighbour
    d.on_round(1, 2, 1, _pair())          # L = 2: round 2 is never sent
    d.on_round(10 ** 6, 0, 1, _pair())    # implausibly far ahead
    assert d.counters['foreign'] == 3
    d.on_measurement(1, np.array([0.5]))  # the same step again
    assert d.counters['stale'] == 2
    assert sent == [(1, 0), (1, 1)]


def test_measurements_queue_behind_the_running_step():
    """A measurement of step k+1 that arrives during step k starts right after k finishes."""
    d, sent, estimates, _ = _single(L=1)
    d.on_measurement(1, np.array([0.5]))
    d.on_measurement(2, np.array([0.7]))
    assert sent == [(1, 0)]
    d.on_round(2, 0, 1, _pair())          # a neighbour is already in step 2
    d.on_round(1, 0, 1, _pair())
    d.on_round(1, 0, 3, _pair())
    assert estimates == [1] and sent == [(1, 0), (2, 0)]
    d.on_round(2, 0, 3, _pair())
    assert estimates == [1, 2]
    d.on_measurement(5, np.array([0.1]))  # 3 and 4 never came
    assert d.counters['dropped'] == 2


def test_deadline_completes_a_round_without_the_late_neighbour():
    """At the deadline the missing pair is replaced by the sensor's own; late ones are stale."""
    d, sent, estimates, now = _single(L=1)
    d.on_measurement(1, np.array([0.5]))
    d.on_round(1, 0, 1, _pair())
    now[0] = 0.5
    assert not d.check_deadline()
    now[0] = 1.5
    assert d.check_deadline()
    assert estimates == [1]
    assert d.counters['dropped'] == 1 and d.counters['degraded'] == 1
    d.on_round(1, 0, 3, _pair())
    assert d.counters['stale'] == 1


def test_deadline_weighting_equals_moving_the_weight_to_self():
    """A degraded round is l_ii' = l_ii + l_ij of the missing j: still a convex combination."""
    d, _, _, now = _single(L=1)
    f = d.filt
    d.on_measurement(1, np.array([0.5]))
    own = d._own
    U1, V1 = np.array([[3.0]]), np.array([2.0])
    d.on_round(1, 0, 1, (U1, V1))
    now[0] = 5.0
    prior = f._prior
    d.check_deadline()
    w = f.weights
    U = (w[2] + w[3]) * own[0] + w[1] * U1
    V = (w[2] + w[3]) * own[1] + w[1] * V1
    from cmdf_ros.core.cmdf import correct
    x, P = correct(*prior, U, V)
    assert np.allclose(f.x, x, rtol=1e-12) and np.allclose(f.P, P, rtol=1e-12)


def test_endpoint_barrier_and_ready_flags():
    """The barrier lists what is unmatched; the flags list who has not reported."""
    counts = {'a': 0}
    b = startup.EndpointBarrier()
    b.expect('s1/consensus', lambda: counts['a'], 2)
    assert not b.ready() and b.missing() == ['s1/consensus (0/2)']
    counts['a'] = 2
    assert b.ready() and b.missing() == []
    assert startup.EndpointBarrier().ready()
    # Enough readers, but not the named peer: not ready, and the peer is named. The peers
    # are asked for only when the counts are met, at most every names_period.
    now = [0.0]
    b = startup.EndpointBarrier(clock=lambda: now[0])
    counts['a'] = 1
    absent, asked = ['the monitor'], []
    b.expect('s1/consensus', lambda: counts['a'], 2)
    b.expect('s1/estimate', lambda: 2, 2, lambda: asked.append(1) or absent)
    assert not b.ready() and not b.matched() and asked == []
    counts['a'] = 2
    assert b.matched() and asked == []                # counts only: no graph query
    assert not b.ready() and len(asked) == 1
    assert b.missing() == ['s1/estimate (2/2; not yet the monitor)']
    absent.clear()
    asked.clear()
    assert not b.ready() and asked == []              # asked 0 s ago
    now[0] = b.names_period
    assert b.ready() and b.missing() == []
    flags = startup.ReadyFlags([1, 2], monitor=True)
    assert flags.add('sensor', 1) and not flags.add('sensor', 1)
    assert not flags.add('sensor', 7)
    assert flags.missing() == ['monitor', 'sensor 2']
    flags.add('sensor', 2)
    flags.add('monitor', 0)
    assert flags.complete()


def test_step_collector():
    """The plant's lockstep: True exactly once, when the last sensor of a step reports."""
    c = joins.StepCollector([1, 2, 3])
    assert not c.add(1, 1) and not c.add(1, 3) and not c.add(1, 3)
    assert c.missing(1) == [2]
    assert c.add(1, 2) and c.complete(1)
    assert not c.add(1, 9)
    c.forget_through(1)
    assert not c.complete(1)


def test_step_collector_names_who_finished_its_rounds_and_went_silent():
    """Path 1-2-3: 2 is missing; only when both its neighbours reported did it finish rounds."""
    c = joins.StepCollector([1, 2, 3])
    path = {1: (2,), 2: (1, 3), 3: (2,)}
    c.add(4, 1)
    assert c.finished_rounds(4, path) == set()           # 3 may still be waiting for 2
    c.add(4, 3)
    assert c.finished_rounds(4, path) == {2}
    assert c.mark_absent({2}) and c.complete(4) and c.finished_rounds(4, path) == set()
    alone = joins.StepCollector([1, 2, 3])
    alone.add(4, 1)
    alone.add(4, 3)
    assert alone.finished_rounds(4, {2: ()}) == set()    # no neighbours: no sign of it


def test_step_assembler_orders_and_times_out():
    """Steps come out in order when complete, or with the missing parts absent when overdue."""
    a = joins.StepAssembler([1, 2])
    assert a.add_estimate(2, 1, 'e21', now=0.0) == 'ok'
    assert a.add_truth(2, 't2', now=0.0) == 'ok'
    assert a.add_estimate(2, 2, 'e22', now=0.0) == 'ok'
    assert a.pop_ready(now=0.1, timeout=5.0) == []        # step 1 not there yet
    assert a.add_truth(1, 't1', now=0.2) == 'ok'
    assert a.add_estimate(1, 1, 'e11', now=0.2) == 'ok'
    assert a.add_estimate(1, 1, 'again', now=0.2) == 'duplicate'
    assert a.add_estimate(1, 3, 'x', now=0.2) == 'foreign'
    assert a.pop_ready(now=1.0, timeout=5.0) == []
    out = a.pop_ready(now=6.0, timeout=5.0)
    assert out == [(1, 't1', {1: 'e11'}), (2, 't2', {1: 'e21', 2: 'e22'})]
    assert a.add_estimate(1, 2, 'late', now=7.0) == 'stale'
    assert a.add_truth(3, 't3', now=7.0) == 'ok'
    a.add_estimate(3, 1, 'e31', now=7.0)
    a.add_estimate(3, 2, 'e32', now=7.0)
    assert a.pop_ready() == [(3, 't3', {1: 'e31', 2: 'e32'})]
    # A truth far ahead of every estimate (rate mode) does not make its step overdue.
    assert a.add_truth(4, 't4', now=8.0) == 'ok' and a.has_truth(4)
    assert a.pop_ready(now=100.0, timeout=5.0) == []


def test_error_stats():
    """MSE, NEES and the empirical covariance of known error sequences, per sensor."""
    st = reporting.ErrorStats(3, 2)
    assert np.isnan(st.mse).all()
    P = np.diag([1.0, 4.0])
    both = np.stack([P, P])
    sq = st.add([0, 2], [[1.0, 2.0], [0.0, 2.0]], both, 2 * both)
    assert sq.tolist() == [5.0, 4.0]
    st.add([0], [[-1.0, 0.0]], P[None], 2 * P[None])
    assert st.count.tolist() == [2, 0, 1]
    assert st.mse[0] == pytest.approx((5.0 + 1.0) / 2) and np.isnan(st.mse[1])
    assert st.nees[0] == pytest.approx((2.0 + 1.0) / 2)
    assert st.nees[2] == pytest.approx(1.0)
    assert st.nees_t[0] == pytest.approx(st.nees[0] / 2)
    assert np.allclose(st.empirical[0], [[1.0, 1.0], [1.0, 2.0]])
    assert np.isnan(st.empirical[1]).all()


def test_rate_meter():
    """Events per second over the window."""
    r = reporting.RateMeter(window=1.0)
    assert r.rate(0.0) == 0.0
    for t in np.arange(0.0, 2.0, 0.1):
        r.tick(float(t))
    assert r.rate(1.9) == pytest.approx(10.0, rel=0.01)
    assert r.rate(10.0) == 0.0


def test_verdict_levels():
    """ERROR for silent or inconsistent, WARN for degraded or overconfident, else OK."""
    assert reporting.verdict(silent='no estimate', sigma_f_rtol=1e-6)[0] == codec.ERROR
    level, text = reporting.verdict(sigma_f_error=1e-3, sigma_f_rtol=1e-6)
    assert level == codec.ERROR and 'inconsistent' in text
    assert reporting.verdict(sigma_f_error=float('nan'), sigma_f_rtol=1e-6)[0] == codec.ERROR
    level, text = reporting.verdict(sigma_f_error=1e-12, sigma_f_rtol=1e-6,
                                    faults={'dropped': 2})
    assert level == codec.WARN and 'dropped=2' in text
    assert reporting.verdict(sigma_f_error=0.0, sigma_f_rtol=1e-6,
                             overconfident=True)[0] == codec.WARN
    assert reporting.verdict(sigma_f_error=0.0, sigma_f_rtol=1e-6,
                             relation='Sigma <= Sigma^f') == (
        codec.OK, 'ok (Sigma <= Sigma^f)')
    normal = {'rounds', 'future', 'superseded'}
    assert set(codec.FAULT_COUNTERS) == set(codec.COUNTER_NAMES) - normal


def test_coefficients_follow_the_weights_actually_used():
    """c_i^(L) mixes like U: W^L rows normally, the self-folded weights at a deadline."""
    s = _scenario('example1', 2)
    _, meas = simulate(s, 3, seed=1)
    bus = _run_bus(s, meas, seed=4, burst=False)
    WL = np.linalg.matrix_power(s.W, s.L)
    for i, d in bus.drivers.items():
        assert np.allclose(d.coefficients, WL[i - 1], rtol=0, atol=1e-15)
    d, sent, estimates, now = _single(L=1)
    d.on_measurement(1, np.array([0.5]))
    d.on_round(1, 0, 1, (np.eye(1), np.ones(1), np.array([1.0, 0.0, 0.0])))
    now[0] = 5.0
    assert d.check_deadline()
    w = d.filt.weights
    assert np.allclose(d.coefficients, [w[1], w[2] + w[3], 0.0])


def test_absent_neighbour_is_not_waited_for_until_it_speaks_again():
    """After a deadline without any message of the step, a neighbour is absent (no waiting)."""
    d, sent, estimates, now = _single(L=2)
    d.on_measurement(1, np.array([0.5]))
    d.on_round(1, 0, 1, _pair())
    now[0] = 2.0
    assert d.check_deadline()                 # 3 sent nothing in step 1: absent
    assert d.absent == {3: None} and sent[-1] == (1, 1)
    d.on_round(1, 1, 1, _pair())              # round 1 completes without waiting for 3
    assert estimates == [1] and d.counters['dropped'] == 1
    assert d.counters['degraded'] == 2
    d.on_measurement(2, np.array([0.4]))
    d.on_round(2, 0, 1, _pair())
    d.on_round(2, 0, 3, _pair())              # 3 is alive: waited for from step 3 on
    assert d.absent == {3: 3}
    d.on_round(2, 1, 1, _pair())
    assert estimates == [1, 2]
    d.on_measurement(3, np.array([0.3]))
    d.on_round(3, 0, 1, _pair())
    assert sent[-1] == (3, 0)                 # waits for 3 again
    d.on_round(3, 0, 3, _pair())
    assert sent[-1] == (3, 1) and d.absent == {}


def test_neighbour_late_mid_step_costs_one_deadline_and_is_reported_as_missed():
    """
    A neighbour that sent round 0 and then went quiet: one deadline in the step, not L - 1.

    Round 1 waits for 3 until the deadline; round 2 is mixed as soon as 1's pair is in (3 is
    not waited for again in this step); `missed` counts the rounds 3 was left out of. It is
    absent: if it said nothing more it would not be waited for in step 2 either (one
    deadline, once, for a sensor that died mid-step); its late round-1 pair brings it back
    from step 2 on.
    """
    d, sent, estimates, now = _single(L=3)
    d.on_measurement(1, np.array([0.5]))
    d.on_round(1, 0, 1, _pair())
    d.on_round(1, 0, 3, _pair())
    assert sent[-1] == (1, 1)
    d.on_round(1, 1, 1, _pair())
    assert sent[-1] == (1, 1)                 # waiting for 3's round 1
    now[0] = 1.5
    assert d.check_deadline() and sent[-1] == (1, 2)
    d.on_round(1, 2, 1, _pair())              # no second deadline
    assert estimates == [1] and d.absent == {3: None}
    d.on_round(1, 1, 3, _pair())              # late, not dead: stale, but it is back
    assert d.counters['stale'] == 1 and d.absent == {3: 2}
    assert d.missed.tolist() == [0.0, 0.0, 2.0]
    assert d.counters['dropped'] == 1 and d.counters['degraded'] == 2
    d.on_measurement(2, np.array([0.4]))
    d.on_round(2, 0, 1, _pair())
    assert sent[-1] == (2, 0)                 # 3 is waited for again
    d.on_round(2, 0, 3, _pair())
    for rnd in (1, 2):
        d.on_round(2, rnd, 1, _pair())
        d.on_round(2, rnd, 3, _pair())
    assert estimates == [1, 2] and d.missed.tolist() == [0.0, 0.0, 0.0]


def test_rejoin_starts_from_a_neighbour_estimate():
    """A first measurement of step > 1 holds until a neighbour's posterior is handed over."""
    s = _scenario('example1', 1)
    got = []
    d = consensus.ConsensusDriver(SensorFilter(s, 2), 1, lambda *a: None,
                                  lambda step, x, P, c: got.append(step), rejoin=True, hold=True)
    d.on_measurement(7, np.array([0.5]))
    assert d.joining == 7 and d.collecting == (7, 0)
    d.on_round(70, 0, 1, _pair())             # beyond step 1 + 64, not beyond step 7 + 64
    assert d.counters['foreign'] == 0 and d.buffered() == 1
    assert not d.on_neighbour_estimate(6, 1, np.zeros(1), np.eye(1))   # held: not yet
    d.release()
    assert not d.on_neighbour_estimate(5, 1, np.zeros(1), np.eye(1))   # too old
    assert d.on_neighbour_estimate(7, 3, np.ones(1), 2 * np.eye(1))
    assert d.rejoined == (3, 7) and d.finished == 7 and d.collecting == (8, 0)
    assert np.array_equal(d.filt.P, 2 * np.eye(1))
    d.on_measurement(8, np.array([0.1]))
    d.on_round(8, 0, 1, _pair())
    d.on_round(8, 0, 3, _pair())
    assert got == [8]


def test_a_sensor_left_behind_skips_its_backlog_and_rejoins():
    """
    A sensor left behind (a paused process) skips its backlog; a burst does not make it skip.

    Left behind: more than catch_up steps queued and a neighbour as far ahead. It drops the
    backlog, rejoins at its newest measurement from a neighbour's posterior and runs on from
    there; a burst backlog with the neighbours in step does not.
    """
    s = _scenario('example1', 1)
    got, calls = [], []
    d = consensus.ConsensusDriver(SensorFilter(s, 2), 1, lambda *a: None,
                                  lambda step, x, P, c: got.append(step), rejoin=True,
                                  catch_up=4, on_catch_up=lambda *a: calls.append(a))
    y = np.array([0.5])
    d.on_measurement(1, y)
    d.on_round(1, 0, 1, _pair())
    d.on_round(1, 0, 3, _pair())
    assert got == [1]
    for k in range(2, 9):            # a burst: 7 steps queued, step 2 running
        d.on_measurement(k, y)
    d.on_round(2, 0, 1, _pair())     # the neighbours in step with it: it works through them
    assert d.joining is None and d.busy and d.step == 2 and calls == []
    d.on_round(6, 0, 3, _pair())     # 5 ahead of its last finished step, more than 4
    assert calls == [] and d.busy    # but neighbour 1 is in step: both catch up on buffers
    d.on_round(7, 0, 1, _pair())     # now every neighbour is that far ahead
    # It joins at the neighbours' step 6 (not at its newest measurement, 8: the neighbours
    # may be behind the plant too), keeping the measurements from there.
    assert calls == [(1, 6)] and d.joining == 6 and not d.busy
    assert d.counters['dropped'] == 4 and d.collecting == (6, 0)   # steps 2 (running) to 5
    assert not d.on_neighbour_estimate(4, 1, np.zeros(1), np.eye(1))   # older than step 5
    assert d.on_neighbour_estimate(6, 1, np.ones(1), 3 * np.eye(1))
    assert d.rejoined == (1, 6) and d.finished == 6 and np.array_equal(d.filt.P, 3 * np.eye(1))
    for k in (7, 8):                 # its queued measurements, with the neighbours
        d.on_round(k, 0, 1, _pair())
        d.on_round(k, 0, 3, _pair())
    assert got == [1, 7, 8]
    # A neighbour far ahead but no backlog (e.g. this sensor's measurements are late): no skip.
    d.on_measurement(9, y)
    d.on_round(20, 0, 3, _pair())
    assert d.joining is None and len(calls) == 1


def test_covariance_watch_reports_growth_of_an_undetectable_model():
    """Growth beyond twice the minimum trace is reported when the model says it never stops."""
    w = health.CovarianceWatch(2.0, unseen=(1.0,), name='P')
    assert w.check(np.eye(2)) == (0, '')
    bits, text = w.check(3 * np.eye(2))
    assert bits == 8 and 'growing without bound' in text and codec.health_text(bits) == (
        'growing without bound')
    assert health.CovarianceWatch(2.0).check(3 * np.eye(2))[0] == 0
    assert health.CovarianceWatch(2.0).check(np.array([[1.0, np.nan], [0.0, 1.0]]))[0] & 1
    assert reporting.verdict(sigma_f_error=0.0, sigma_f_rtol=1e-6, health='P: x')[0] == codec.ERROR


def test_step_collector_and_assembler_skip_absent_sensors():
    """The plant and the monitor wait for a dead sensor once, then not until it reports."""
    c = joins.StepCollector([1, 2, 3])
    c.add(1, 1)
    c.add(1, 2)
    assert not c.complete(1) and c.mark_absent([3]) and c.complete(1)
    assert c.add(2, 1) is False and c.add(2, 2) is True
    c.add(5, 3)                                # back: waited for again
    assert not c.complete(6)
    a = joins.StepAssembler([1, 2])
    for k in (1, 2, 3):
        a.add_truth(k, f't{k}', now=0.0)
    a.add_estimate(1, 1, 'e11', now=0.0)
    assert a.pop_ready(now=1.0, timeout=5.0) == []
    assert a.pop_ready(now=6.0, timeout=5.0) == [(1, 't1', {1: 'e11'})]
    a.add_estimate(2, 1, 'e21', now=6.1)
    assert a.pop_ready(now=6.1, timeout=5.0) == [(2, 't2', {1: 'e21'})]
    a.add_estimate(4, 2, 'e42', now=6.2)       # 2 comes back at step 4: not waited for at 3
    a.add_estimate(3, 1, 'e31', now=6.2)
    assert a.pop_ready(now=6.2, timeout=5.0) == [(3, 't3', {1: 'e31'})]
    a.add_truth(4, 't4', now=6.3)
    assert a.pop_ready(now=6.3, timeout=5.0) == []   # step 4 waits for both again


def test_step_assembler_settles_a_step_on_the_neighbours_evidence():
    """
    A step missing sensor 3 goes out when a sensor that reported went without it.

    It goes out after the grace. Without evidence (or with evidence about someone else) it
    waits for the timeout; a sensor that is merely slow, with nobody reporting it missed, is
    waited for; and one that comes within the grace makes the step complete.
    """
    def left_out(est):
        return est[1]

    a = joins.StepAssembler([1, 2, 3], left_out=left_out)
    a.add_truth(1, 't1', now=0.0)
    a.add_estimate(1, 1, ('e11', ()), now=0.0)
    a.add_estimate(1, 2, ('e12', (1,)), now=0.0)          # evidence about 1, who is here
    assert a.pop_ready(now=0.1, timeout=5.0) == []
    assert [k for k, _, _ in a.pop_ready(now=5.1, timeout=5.0)] == [1]   # the timeout
    assert a.absent == {3: None}
    # Evidence from the next step: 3 died after its last round of step 1, before its
    # estimate, so nobody went without it in step 1; in step 2 sensor 2 does.
    d = joins.StepAssembler([1, 2, 3], left_out=left_out)
    for k in (1, 2):
        d.add_truth(k, f't{k}', now=0.0)
        d.add_estimate(k, 1, (f'e{k}1', ()), now=0.0)
    d.add_estimate(1, 2, ('e12', ()), now=0.0)
    assert d.pop_ready(now=0.1, timeout=5.0, grace=0.1) == []
    d.add_estimate(2, 2, ('e22', (3,)), now=0.2)
    assert d.pop_ready(now=0.2, timeout=5.0, grace=0.1) == []          # the grace
    assert [k for k, _, _ in d.pop_ready(now=0.35, timeout=5.0, grace=0.1)] == [1, 2]
    assert d.absent == {3: None}
    b = joins.StepAssembler([1, 2, 3], left_out=left_out)
    b.add_estimate(1, 2, ('e12', (3,)), now=0.0)
    assert b.pop_ready(now=0.0, timeout=5.0) == []         # 1 is slow: nobody missed it
    b.add_estimate(1, 1, ('e11', ()), now=0.0)
    assert b.pop_ready(now=0.0, timeout=5.0) == []         # no truth yet
    b.add_truth(1, 't1', now=0.0)
    assert b.pop_ready(now=0.0, timeout=5.0, grace=0.1) == [] and b.settling()
    out = b.pop_ready(now=0.1, timeout=5.0, grace=0.1)
    assert [k for k, _, _ in out] == [1] and sorted(out[0][2]) == [1, 2]
    assert not b.settling()
    assert b.absent == {3: None} and b.went_without(out[0][2]) == {3}
    assert joins.StepAssembler([1, 2]).went_without({1: 'x'}) == set()
    c = joins.StepAssembler([1, 2, 3], left_out=left_out)
    c.add_truth(1, 't1', now=0.0)
    c.add_estimate(1, 1, ('e11', (2,)), now=0.0)
    c.add_estimate(1, 3, ('e13', (2,)), now=0.0)
    assert c.pop_ready(now=0.05, timeout=5.0, grace=0.1) == []
    c.add_estimate(1, 2, ('e12', ()), now=0.08)           # late, not dead
    out = c.pop_ready(now=0.08, timeout=5.0, grace=0.1)
    assert len(out[0][2]) == 3 and c.absent == {}


def test_step_collector_settles_on_evidence_after_the_grace():
    """The plant goes on without 3 once 2 went without it for the grace; a late 3 is back."""
    c = joins.StepCollector([1, 2, 3])
    c.add(1, 1)
    c.add(1, 2, went_without=[3])
    assert c.settle(1, now=0.0, grace=0.1) == set() and not c.complete(1)
    assert c.settle(1, now=0.1, grace=0.1) == {3} and c.complete(1)
    c.forget_through(1)
    c.add(2, 1, went_without=[2])             # about someone who is here: no evidence for 3
    c.add(2, 2)
    assert c.complete(2) and c.settle(2, now=0.0, grace=0.0) == set()
    c.add(3, 3)                               # 3 is back: waited for again
    c.add(3, 1)
    assert c.settle(3, now=5.0, grace=0.0) == set() and not c.complete(3)


def test_a_leaf_whose_only_neighbour_is_gone_runs_its_rounds_alone():
    """Nobody left to wait for (and nothing buffered): the rounds run at once, no crash."""
    s = _scenario('example1', 3)
    sent, estimates = [], []
    now = [0.0]
    d = consensus.ConsensusDriver(SensorFilter(s, 1), 3,
                                  lambda step, rnd, pair: sent.append((step, rnd)),
                                  lambda step, x, P, c: estimates.append(step),
                                  deadline=1.0, clock=lambda: now[0])
    assert d.neighbours == (2,)
    d.on_measurement(1, np.array([0.5]))
    d.on_round(1, 0, 2, _pair())
    now[0] = 2.0
    assert d.check_deadline()                 # 2 sent round 0, then went quiet
    assert estimates == [1] and sent == [(1, 0), (1, 1), (1, 2)]
    assert d.missed.tolist() == [0.0, 2.0, 0.0]
    assert d.absent == {2: None}              # one deadline, once
    d.on_measurement(2, np.array([0.4]))      # 2 absent: step 2 runs through at once
    assert estimates == [1, 2] and d.missed.tolist() == [0.0, 3.0, 0.0]
    d.on_measurement(3, np.array([0.3]))
    assert estimates == [1, 2, 3] and d.missed.tolist() == [0.0, 3.0, 0.0]


def test_local_bus_delivers_in_order_and_never_re_enters_a_driver():
    """Sensors 1 and 2 over a LocalBus: delivered later, in order, what they post included."""
    tasks = []
    bus = localbus.LocalBus([1, 2])
    got = {1: [], 2: []}
    depth = [0]

    def receiver(i):
        def on_round(step, rnd, sender, terms):
            assert depth[0] == 0            # never called from inside another delivery
            depth[0] += 1
            got[i].append((step, rnd, sender, terms))
            if i == 2 and rnd == 0:
                bus.post(2, (1,), step, 1, 'answer', tasks.append)   # posted while draining
            depth[0] -= 1
        return on_round

    bus.join(1, receiver(1))
    bus.join(2, receiver(2))
    with pytest.raises(ValueError, match='sensor 3 is not on this bus'):
        bus.join(3, receiver(1))
    bus.post(1, (2,), 5, 0, 'a', tasks.append)
    bus.post(1, (2,), 6, 0, 'b', tasks.append)
    assert got == {1: [], 2: []} and len(tasks) == 1    # nothing synchronous; one drain
    tasks.pop()()
    assert got[2] == [(5, 0, 1, 'a'), (6, 0, 1, 'b')]
    assert got[1] == [(5, 1, 2, 'answer'), (6, 1, 2, 'answer')] and not tasks
    assert bus.delivered == 4


def test_a_neighbour_steps_behind_is_not_revived_by_its_old_rounds():
    """Its rounds of long-finished steps do not make it waited for (a deadline every step)."""
    d, sent, estimates, now = _single(L=1)
    d.on_measurement(1, np.array([0.5]))
    d.on_round(1, 0, 1, _pair())
    now[0] = 1.5
    assert d.check_deadline() and d.absent == {3: None}
    for k in (2, 3, 4):
        d.on_measurement(k, np.array([0.5]))
        d.on_round(k, 0, 1, _pair())
    assert estimates == [1, 2, 3, 4]
    d.on_round(2, 0, 3, _pair())              # 3 is two steps behind: still not waited for
    assert d.absent == {3: None}
    d.on_round(4, 0, 3, _pair())              # of the step just finished: back from step 5
    assert d.absent == {3: 5}
