"""
MonitorCore, the monitor's logic, driven without ROS (and without rclpy).

The expected indices come from independent computations: core.indices.index_recursion for a
normal run, and the information-form recursion written out below for a sensor whose indices
must be carried over steps (catch-up) or restarted from a neighbour's (rejoin).
"""

import os
import subprocess
import sys

from cmdf_ros import codec
from cmdf_ros.core.cmdf import run_network
from cmdf_ros.core.indices import index_recursion
from cmdf_ros.core.indices import phi_terms
from cmdf_ros.core.relations import loewner
from cmdf_ros.core.relations import relation
from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.core.simulate import simulate
from cmdf_ros.protocol.monitoring import MonitorCore
import numpy as np

SCENARIOS = os.path.join(os.path.dirname(__file__), '..', 'config', 'scenarios')
ZERO_COUNTERS = dict.fromkeys(codec.COUNTER_NAMES, 0)


def _cv2d():
    return load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml'))


def _estimate(s, k, i, x, P, missed=(), rejoin=(0, 0), coefficients=None, health=0,
              y=True):
    """Return a decoded estimate; `y` True: a measurement was used (its value is not read)."""
    miss = np.zeros(s.N)
    for j in missed:
        miss[j - 1] = 1
    WL = phi_terms(s).WL
    c = WL[i - 1] if coefficients is None else np.asarray(coefficients, dtype=float)
    m = s.sensors[i - 1].m
    used = (np.zeros(m), 0.0, np.zeros(m), np.eye(m)) if y is True else (None,) * 4
    return codec.Estimate(k, i, 0.0, np.array(x), np.array(P), dict(ZERO_COUNTERS), c,
                          tuple(rejoin), health, miss, *used)


class Run:
    """A simulated cv2d run: truth, measurements, and every sensor's estimate."""

    def __init__(self, steps=8, seed=3):
        """Simulate and filter `steps` steps in process (the core's reference)."""
        self.s = _cv2d()
        self.truth, self.meas = simulate(self.s, steps, seed)
        self.x, self.P = run_network(self.s, self.meas)

    def truth_msg(self, k):
        """Return the plant's truth of step k as decoded."""
        return codec.Truth(k, self.truth[k - 1], tuple(self.meas[k - 1]))

    def est(self, k, i, **kwargs):
        """Return sensor i's estimate of step k as decoded."""
        return _estimate(self.s, k, i, self.x[k - 1, i - 1], self.P[k - 1, i - 1], **kwargs)


def _posterior(s, a, sigma_f, L=None):
    """One step of sensor a's Sigma^f written out: (F S F^T + Q^u)^-1 + Phi^f, inverted."""
    phi_f = phi_terms(s, L).phi_f[a]
    prior = s.F @ sigma_f @ s.F.T + s.Q_nominal
    return np.linalg.inv(np.linalg.inv(prior) + phi_f)


def test_monitor_core_needs_no_rclpy():
    """Importing the protocol layer (MonitorCore included) loads no rclpy."""
    code = ('import sys\n'
            'import cmdf_ros.protocol.monitoring, cmdf_ros.protocol.consensus\n'
            'import cmdf_ros.protocol.joins, cmdf_ros.protocol.startup\n'
            'import cmdf_ros.protocol.record\n'
            "assert 'rclpy' not in sys.modules, sorted(m for m in sys.modules if 'rcl' in m)\n")
    subprocess.run([sys.executable, '-c', code], check=True,
                   cwd=os.path.join(os.path.dirname(__file__), '..'))


def test_a_normal_run_gives_the_index_recursion_in_any_arrival_order():
    """Steps come out in order, complete, with indices equal to index_recursion."""
    run = Run(steps=8)
    s = run.s
    core = MonitorCore(s, 8, record=True, source='cv2d.yaml')
    core.start(0.0)
    rng = np.random.default_rng(5)
    msgs = [('truth', k, None) for k in range(1, 9)]
    msgs += [('est', k, i) for k in range(1, 9) for i in range(1, s.N + 1)]
    out = []
    for n in rng.permutation(len(msgs)):
        kind, k, i = msgs[n]
        if kind == 'truth':
            out += core.add_truth(run.truth_msg(k), 0.1)
        else:
            out += core.add_estimate(run.est(k, i), 0.1)
    assert [r.k for r in out] == list(range(1, 9)) and core.finished
    ref = index_recursion(s, 8)
    for r in out:
        np.testing.assert_allclose(r.sigma, ref.sigma[r.k - 1], rtol=1e-12, atol=0)
        np.testing.assert_allclose(r.sigma_f, ref.sigma_f[r.k - 1], rtol=1e-12, atol=0)
        np.testing.assert_allclose(r.sigma_t, ref.sigma_t[r.k - 1], rtol=1e-12, atol=0)
        # The sensors report what the core's filters computed: consistent to rounding.
        assert np.nanmax(r.stats['sigma_f_rel_err']) < 1e-12
        err = run.truth[r.k - 1] - run.x[r.k - 1]
        np.testing.assert_allclose(r.stats['sq_err'], (err ** 2).sum(axis=1), rtol=1e-12)
        assert r.present == tuple(range(1, s.N + 1))
        assert set(r.row['estimates']) == {str(i) for i in range(1, s.N + 1)}
        np.testing.assert_array_equal(r.row['estimates']['2']['x'], run.x[r.k - 1, 1])
    assert out[0].row['run']['N'] == s.N and 'run' not in out[1].row
    # MSE is the mean of the squared errors so far.
    sq = np.array([r.stats['sq_err'] for r in out])
    np.testing.assert_allclose(out[-1].stats['mse'], sq.mean(axis=0), rtol=1e-12)
    beyond = codec.Truth(9, run.truth[0], tuple(run.meas[0]))
    assert core.add_truth(beyond, 0.2) == []                  # after the last step


def test_record_status_of_an_overconfident_sensor_names_its_relation():
    """
    The record's status of an overconfident sensor ends with its Loewner relation.

    As does every sensor's message on /diagnostics. cv2d's filters are overconfident (Sigma^t
    not <= Sigma^f) from the first steps; the monitor writes every relation of a step in one
    stacked call, and each must be the text core.relations.relation gives for that sensor's
    three indices on their own.
    """
    run = Run(steps=6)
    s = run.s
    core = MonitorCore(s, 6, record=True)
    core.start(0.0)
    out = []
    for k in range(1, 7):
        out += core.add_truth(run.truth_msg(k), 0.1)
        for i in range(1, s.N + 1):
            out += core.add_estimate(run.est(k, i), 0.1)
    ref = index_recursion(s, 6)
    seen = 0
    for r in out:
        for i in range(1, s.N + 1):
            mats = (ref.sigma[r.k - 1, i - 1], ref.sigma_f[r.k - 1, i - 1],
                    ref.sigma_t[r.k - 1, i - 1])
            text = r.row['status'][str(i)]
            proud = str(loewner(mats[2], mats[1])) not in ('<=', '=')
            assert text.startswith('overconfident') == proud, (r.k, i, text)
            if proud:
                seen += 1
                assert text.endswith(f'({relation(*mats)})'), (r.k, i, text)
    assert seen >= 3 * s.N
    # /diagnostics: every sensor's relation at the last step, however it is ordered.
    for st in core.statuses(0.2):
        mats = (ref.sigma[-1, st.id - 1], ref.sigma_f[-1, st.id - 1], ref.sigma_t[-1, st.id - 1])
        assert st.message.endswith(f'({relation(*mats)})'), (st.id, st.message)


def test_silent_sensor_is_settled_on_evidence_after_the_grace_and_frozen():
    """
    A step missing sensor 3 goes out once its neighbours say they went without it.

    Only after the grace; 3 is ERROR (silent, with the reason), its indices stay those of the
    last step it reported, and the others go on exactly.
    """
    run = Run(steps=6)
    s = run.s
    core = MonitorCore(s, 6, grace=0.5, silence_timeout=60.0)
    core.start(0.0)
    out = []
    for k in (1, 2):
        out += core.add_truth(run.truth_msg(k), 0.0)
        for i in range(1, s.N + 1):
            out += core.add_estimate(run.est(k, i), 0.0)
    assert [r.k for r in out] == [1, 2]
    core.add_truth(run.truth_msg(3), 1.0)
    for i in (1, 2, 4, 5, 6):
        missed = (3,) if i in (2, 4) else ()
        assert core.add_estimate(run.est(3, i, missed=missed), 1.0) == []
    assert core.settle(1.2) == []                        # evidence, but not for the grace
    [r3] = core.settle(1.6)
    assert r3.k == 3 and r3.present == (1, 2, 4, 5, 6)
    ref = index_recursion(s, 3)
    np.testing.assert_array_equal(r3.sigma_f[2], out[1].sigma_f[2])      # frozen at step 2
    np.testing.assert_allclose(r3.sigma_f[0], ref.sigma_f[2][0], rtol=1e-12)
    assert r3.stats['level'][2] == codec.ERROR and np.isnan(r3.stats['sigma_f_rel_err'][2])
    [st3] = [st for st in core.statuses(1.6) if st.id == 3]
    assert st3.level == codec.ERROR and 'neighbours went on without it' in st3.message
    assert r3.worse
    # From now on 3 is not waited for: step 4 is complete without it.
    core.add_truth(run.truth_msg(4), 2.0)
    got = []
    for i in (1, 2, 4, 5, 6):
        got += core.add_estimate(run.est(4, i, missed=(3,) if i in (2, 4) else ()), 2.0)
    assert [r.k for r in got] == [4]


def test_without_evidence_a_missing_sensor_waits_for_the_silence_timeout():
    """Nobody says they went without 3: the step waits for silence_timeout, not the grace."""
    run = Run(steps=3)
    s = run.s
    core = MonitorCore(s, 3, grace=0.1, silence_timeout=5.0)
    core.start(0.0)
    core.add_truth(run.truth_msg(1), 0.0)
    for i in (1, 2, 4, 5, 6):
        core.add_estimate(run.est(1, i), 0.0)
    assert core.settle(1.0) == [] and core.on_timer(4.0) == []
    [r] = core.on_timer(5.5)
    assert r.k == 1
    [st3] = [st for st in core.statuses(5.5) if st.id == 3]
    assert st3.level == codec.ERROR and 'within the timeout' in st3.message


def test_a_slow_sensor_is_caught_up_from_its_late_estimates():
    """
    Steps 3 and 4 go out without a slow sensor 3; its late estimates carry it over them.

    At step 5 its indices equal the uninterrupted recursion (its own coefficient rows were
    W^L), not the values frozen at step 2; the record lists the late estimates.
    """
    run = Run(steps=5)
    s = run.s
    core = MonitorCore(s, 5, grace=0.1, silence_timeout=60.0, record=True)
    core.start(0.0)
    out = []
    for k in range(1, 6):
        out += core.add_truth(run.truth_msg(k), float(k))
        for i in range(1, s.N + 1):
            if i == 3 and k in (3, 4):
                continue
            out += core.add_estimate(run.est(k, i, missed=(3,) if k in (3, 4)
                                             and i in (2, 4) else ()), float(k))
        if k in (3, 4):
            out += core.settle(k + 0.5)
        if k == 4:
            # Now 3's estimates of steps 3 and 4 come, after their steps were handed out.
            for t in (3, 4):
                assert core.add_estimate(run.est(t, 3), 4.6) == []
    assert [r.k for r in out] == [1, 2, 3, 4, 5]
    ref = index_recursion(s, 5)
    np.testing.assert_array_equal(out[3].sigma_f[2], out[1].sigma_f[2])   # frozen at 3, 4
    for key in ('sigma', 'sigma_f', 'sigma_t'):
        np.testing.assert_allclose(getattr(out[4], key)[2], getattr(ref, key)[4][2],
                                   rtol=1e-12)
    assert [e['k'] for e in out[4].row['late_estimates']['3']] == [3, 4]
    assert out[4].stats['sigma_f_rel_err'][2] < 1e-12
    assert core.sensors[3].late_count == 2


def test_a_rejoined_sensor_starts_from_the_indices_of_the_sensor_it_copied():
    """
    Sensor 3 dies after step 2 and rejoins at step 6 from sensor 2's posterior of step 5.

    Its Sigma^f at step 6 is one step of its own recursion from sensor 2's Sigma^f of step 5
    (written out independently), and the analytic value matches what it reports.
    """
    run = Run(steps=7)
    s = run.s
    core = MonitorCore(s, 7, grace=0.1, silence_timeout=60.0)
    core.start(0.0)
    out = []
    for k in range(1, 6):
        out += core.add_truth(run.truth_msg(k), float(k))
        for i in range(1, s.N + 1):
            if i == 3 and k >= 3:
                continue
            out += core.add_estimate(run.est(k, i, missed=(3,) if k >= 3 and i in (2, 4)
                                             else ()), float(k))
        out += core.settle(k + 0.5)
    assert [r.k for r in out] == [1, 2, 3, 4, 5]
    sf2_at5 = out[4].sigma_f[1]
    expected = _posterior(s, 2, sf2_at5)
    core.add_truth(run.truth_msg(6), 6.0)
    got = []
    for i in range(1, s.N + 1):
        if i == 3:
            est = _estimate(s, 6, 3, run.x[5, 2], expected, rejoin=(2, 5))
        else:
            est = run.est(6, i)
        got += core.add_estimate(est, 6.0)
    [r6] = got
    np.testing.assert_allclose(r6.sigma_f[2], expected, rtol=1e-10)
    assert r6.stats['sigma_f_rel_err'][2] < 1e-10
    [st3] = [st for st in core.statuses(6.0) if st.id == 3]
    assert st3.level != codec.ERROR and st3.message.startswith(('ok', 'overconfident'))


def test_statuses_before_the_first_step_and_numerical_health():
    """STALE (level None) before any step; a sensor reporting a sick P is ERROR (numerical)."""
    run = Run(steps=2)
    s = run.s
    core = MonitorCore(s, 2)
    st = core.statuses(0.0, started=False)
    assert [x.level for x in st] == [None] * s.N
    assert st[0].message == 'waiting for the start barrier'
    assert list(st[0].values)[:3] == ['step', 'rate_steps_per_s', 'late_estimates']
    assert set(codec.COUNTER_NAMES) <= set(st[0].values)
    core.start(0.0)
    core.add_truth(run.truth_msg(1), 0.0)
    for i in range(1, s.N + 1):
        core.add_estimate(run.est(1, i, health=4 if i == 5 else 0), 0.0)
    levels = {x.id: (x.level, x.message) for x in core.statuses(0.0)}
    assert levels[5][0] == codec.ERROR and 'not positive definite' in levels[5][1]
    assert levels[1][0] in (codec.OK, codec.WARN)


def test_fault_counters_make_a_sensor_degraded_only_while_they_move():
    """WARN (degraded) while the counters moved within fault_hold, OK again after."""
    run = Run(steps=3)
    s = run.s
    core = MonitorCore(s, 3, fault_hold=10.0)
    core.start(0.0)
    core.add_truth(run.truth_msg(1), 0.0)
    for i in range(1, s.N + 1):
        est = run.est(1, i)
        if i == 4:
            est = est._replace(counters=dict(ZERO_COUNTERS, dropped=2, degraded=1))
        core.add_estimate(est, 0.0)
    [st4] = [st for st in core.statuses(1.0) if st.id == 4]
    assert st4.level == codec.WARN and 'dropped=2' in st4.message
    assert st4.values['dropped'] == 2
    [st4] = [st for st in core.statuses(11.0) if st.id == 4]
    assert 'degraded' not in st4.message


def test_a_step_without_a_measurement_removes_that_sensors_terms():
    """
    Sensor 2 has no measurement at steps 2 and 4, sensor 5 none at step 3 (timing mode).

    Every sensor's Sigma^f equals the P of the core's filters run on the same measurements
    with None in those places; the network starts at step 101 (truth not needed).
    """
    s = _cv2d()
    _, meas = simulate(s, 5, 11)
    gaps = {(2, 2), (4, 2), (3, 5)}
    meas = [[None if (k, i) in gaps else y for i, y in enumerate(ys, start=1)]
            for k, ys in enumerate(meas, start=1)]
    x, P = run_network(s, meas)
    core = MonitorCore(s, 5, truth=False, record=True)
    core.begin(101)
    core.start(0.0)
    out = []
    for k in range(1, 6):
        for i in range(1, s.N + 1):
            out += core.add_estimate(_estimate(s, 100 + k, i, x[k - 1, i - 1], P[k - 1, i - 1],
                                               y=(k, i) not in gaps), 0.0)
    assert [r.k for r in out] == [101, 102, 103, 104, 105] and core.finished
    for r in out:
        np.testing.assert_allclose(r.sigma_f, P[r.k - 101], rtol=1e-10, atol=1e-14)
        assert np.nanmax(r.stats['sigma_f_rel_err']) < 1e-10
        assert r.row['truth'] is None and np.isnan(r.stats['sq_err']).all()
    assert out[1].row['estimates']['2']['y'] is None
    assert out[1].row['estimates']['1']['y'] is not None
    # The terms really changed: the uninterrupted recursion differs at step 2.
    ref = index_recursion(s, 2)
    assert np.abs(out[1].sigma_f[1] - ref.sigma_f[1][1]).max() > 1e-6


def test_without_the_actual_covariances_only_sigma_f_is_computed():
    """A scenario without Q and R: Sigma^f as index_recursion gives it, Sigma and Sigma^t None."""
    from cmdf_ros.core.scenario import parse_scenario

    s = _cv2d()
    data = s.to_dict()
    data['model'].pop('Q', None)
    for sensor in data['sensors']:
        sensor.pop('R', None)
    bare = parse_scenario(data)
    assert not bare.has_actual
    run = Run(steps=3)
    core = MonitorCore(bare, 3, record=True)
    core.start(0.0)
    out = []
    for k in (1, 2, 3):
        out += core.add_truth(run.truth_msg(k), 0.0)
        for i in range(1, s.N + 1):
            out += core.add_estimate(run.est(k, i), 0.0)
    ref = index_recursion(s, 3)
    for r in out:
        assert r.sigma is None and r.sigma_t is None
        np.testing.assert_allclose(r.sigma_f, ref.sigma_f[r.k - 1], rtol=1e-12)
        assert r.row['indices']['1']['sigma'] is None
        assert np.isnan(r.stats['nees_t']).all() and np.isfinite(r.stats['nees']).all()
    st = core.statuses(0.0)
    assert all(x.level in (codec.OK, codec.WARN) for x in st)
    assert np.isnan(st[0].values['trace_sigma']) and st[0].values['trace_sigma_f'] > 0
