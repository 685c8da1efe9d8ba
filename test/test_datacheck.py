"""
The monitor's truth-free checks (protocol.datacheck, in MonitorCore), without ROS.

The estimates fed here are those of real CMDF filters (core.cmdf.SensorFilter, the code the
sensor nodes run) on simulated measurements with known actual covariances, so every check
compares with the known truth: the actual Q and R_i, and the steady Sigma^t they give.
"""

from dataclasses import replace
import os

from cmdf_ros import codec
from cmdf_ros.core import lti
from cmdf_ros.core.cmdf import run_network
from cmdf_ros.core.identify import min_steps
from cmdf_ros.core.indices import phi_terms
from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.core.scenario import parse_scenario
from cmdf_ros.core.simulate import simulate
from cmdf_ros.core.steady import steady_state
from cmdf_ros.protocol.datacheck import DataCheck
from cmdf_ros.protocol.monitoring import MonitorCore
from cmdf_ros.protocol.record import identified_row
import numpy as np
import pytest
from test_identify import rel
from test_identify import system

SCENARIOS = os.path.join(os.path.dirname(__file__), '..', 'config', 'scenarios')
ZERO_COUNTERS = dict.fromkeys(codec.COUNTER_NAMES, 0)


def estimates(s, steps, seed):
    """Return {k: {id: codec.Estimate}} of a simulated run, innovations as the sensors send."""
    _, ys = simulate(s, steps, seed)
    x, P = run_network(s, ys)
    WL = phi_terms(s).WL
    out = {}
    prev = np.broadcast_to(s.x0, (s.N, s.n))
    prior_P = np.broadcast_to(s.P0, (s.N, s.n, s.n))
    for k in range(1, steps + 1):
        row = {}
        for a, sen in enumerate(s.sensors):
            y = np.asarray(ys[k - 1][a], dtype=float)
            # What the sensor computes: y - H F x_{k-1|k-1}, H (F P F^T + Q^u) H^T + R^u.
            Pp = s.F @ prior_P[a] @ s.F.T + s.Q_nominal
            row[a + 1] = codec.Estimate(
                k, a + 1, 0.0, x[k - 1, a], P[k - 1, a], dict(ZERO_COUNTERS), WL[a], (0, 0), 0,
                np.zeros(s.N), y, 0.0, y - sen.H @ s.F @ prev[a],
                sen.H @ Pp @ sen.H.T + sen.R_nominal)
        out[k] = row
        prev, prior_P = x[k - 1], P[k - 1]
    return out


def h0(seed, n=2, N=3, L=1):
    """Return a random scenario whose actual covariances are its nominal ones."""
    s = parse_scenario(system(seed, n, N, L))
    return lti.with_covariances(s, s.Q_nominal, [sen.R_nominal for sen in s.sensors])


def test_identification_online_matches_the_actual_covariances():
    """Every 1500 steps from the monitor's innovations: Q, R_i within 20%, Tr Sigma^t 8%."""
    s = parse_scenario(system(1, 2, 4, 2))
    ests = estimates(s, 4600, 1)
    check = DataCheck(s, window=0, identify_every=1500)
    found = [f for k, row in ests.items() for f in [check.add(k, row)[1]] if f is not None]
    assert [f.k for f in found] == [1500, 3000, 4500]
    last = found[-1].result
    assert last.steps_used == 4500 - check.burn_in
    assert rel(last.Q, s.Q) <= 0.20, (last.Q, s.Q)
    for R, sen in zip(last.R, s.sensors):
        assert rel(R, sen.R) <= 0.20, (R, sen.R)
    truth = np.trace(steady_state(s).sigma_t, axis1=1, axis2=2)
    got = np.trace(last.sigma_t, axis1=1, axis2=2)
    assert np.all(np.abs(got - truth) <= 0.08 * truth), (got, truth)
    level, message, values = check.status()
    assert level in (0, 1) and 'believes Tr Sigma^f' in message
    assert values['steps_used'] == last.steps_used
    row = identified_row(found[-1], check.ids)
    assert row['k'] == 4500 and np.allclose(row['Q'], last.Q)


def test_a_step_without_a_measurement_starts_a_new_stretch():
    """A missing innovation: the steps before it are not mixed with those after."""
    s = parse_scenario(system(2, 2, 3, 1))
    ests = estimates(s, 2600, 2)
    check = DataCheck(s, window=0, identify_every=2600)
    kept = min_steps(check.lags)
    for k, row in ests.items():
        if k == 2600 - kept - check.burn_in:
            row = dict(row)
            row[2] = row[2]._replace(y=None, innovation=None, innovation_cov=None)
        _, found = check.add(k, row)
    assert found is not None and found.result.steps_used == kept


def test_consistency_warns_only_after_confirmed_windows():
    """H0: (almost) never WARN in 3000 steps; R_1 = 4 R^u_1: sensor 1 WARN, 'larger'."""
    s = h0(3)
    check = DataCheck(s, window=20, confirm=3)
    warned = 0
    for k, row in estimates(s, 3000, 3).items():
        check.add(k, row)
        warned += sum(bool(check.warning(i)) for i in check.ids)
    # Each rejection is 5% likely; three in a row pointing one way about 1e-4 per window.
    assert warned <= 20, warned
    bad = lti.with_covariances(s, s.Q, [4 * s.sensors[0].R] + [sen.R for sen in s.sensors[1:]])
    check = DataCheck(bad, window=20, confirm=3)
    said = []
    for k, row in estimates(bad, 400, 4).items():
        if check.add(k, row)[0]:
            said.append((k, check.warning(1)))
    first = next((k for k, text in said if text), None)
    assert first is not None and first <= 200, said
    after = [text for k, text in said if k >= first]
    # Debounced: it stays on while most windows still see the mismatch.
    assert sum(bool(t) for t in after) >= 0.6 * len(after), said
    assert all('larger than predicted' in t for t in after if t), said
    assert not any(check.warning(i) for i in check.ids[1:])


def test_unidentifiable_structure_is_reported():
    """cv2d with a full Q: no identification, and /diagnostics says which entries."""
    s = load_scenario(os.path.join(SCENARIOS, 'cv2d.yaml'))
    check = DataCheck(s, window=0, identify_every=100)
    level, message, _ = check.status()
    assert level == 1 and 'cannot be told apart' in message and 'scaled' in message
    assert check.add(1, {})[1] is None


def test_identified_message_round_trip():
    """The ``identified`` codec: what the monitor latches decodes to the same numbers."""
    s = parse_scenario(system(1, 2, 4, 2))
    ests = estimates(s, 1600, 5)
    check = DataCheck(s, window=0, identify_every=1600)
    for k, row in ests.items():
        _, found = check.add(k, row)
    r = found.result
    cod = codec.IdentifiedCodec(s.n, [sen.m for sen in s.sensors])
    assert cod.decode(cod.encode()) is None
    out = cod.decode(cod.encode(1600, r))
    assert (out['step'], out['steps_used'], out['lags']) == (1600, r.steps_used, r.lags)
    assert np.array_equal(out['Q'][0], r.Q) and np.array_equal(out['Q'][1:], r.Q_ci95)
    assert np.array_equal(out['R3'][0], r.R[2]) and np.array_equal(out['sigma_t'], r.sigma_t)
    assert np.allclose(out['trace_sigma_t'][:, 0], np.trace(r.sigma_t, axis1=1, axis2=2))
    assert codec.identify(cod.encode(1600, r)) == 'identified'


@pytest.mark.parametrize('factor', [1.0, 4.0])
def test_monitor_core_warns_from_the_innovations(factor):
    """The monitor core with a DataCheck: WARN on R_2 = 4 R^u_2 (sensor 2 only), none under H0."""
    s = h0(6)
    s = lti.with_covariances(s, s.Q, [sen.R * (factor if sen.id == 2 else 1.0)
                                      for sen in s.sensors])
    # A real deployment: the monitor knows only the nominal covariances.
    blind = replace(s, Q=None, sensors=tuple(replace(sen, R=None) for sen in s.sensors))
    assert not blind.has_actual
    check = DataCheck(blind, window=20)
    core = MonitorCore(blind, 300, truth=False, record=True, check=check)
    core.begin(1)
    rows = []
    for k, row in estimates(s, 300, 6).items():
        for est in row.values():
            rows += [r.row for r in core.add_estimate(est, 0.0)]
    assert len(rows) == 300 and core.finished
    windows = (300 - check.consistency.burn_in) // 20
    assert sum('consistency' in r for r in rows) == windows
    messages = {st.id: (st.level, st.message) for st in core.statuses(0.0)}
    if factor == 1.0:
        assert all(level == codec.OK for level, _ in messages.values()), messages
    else:
        assert messages[2][0] == codec.WARN and 'larger than predicted' in messages[2][1]
        assert all(messages[i][0] == codec.OK for i in messages if i != 2), messages


def test_the_monitor_refuses_exactly_the_windows_the_consistency_check_cannot_take():
    """consistency_window is checked with the parameters (the checks are made after the start)."""
    from cmdf_ros.core.consistency import ConsistencyMonitor
    from cmdf_ros.nodes.monitor_params import _window

    s = load_scenario(os.path.join(SCENARIOS, 'case1.yaml'))
    for window in range(1, 8):
        try:
            ConsistencyMonitor(s, window=window)
            takes = True
        except ValueError:
            takes = False
        assert (_window(window) is None) == takes, window
    assert _window(0) is None                   # 0: no consistency check at all
