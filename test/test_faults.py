"""
Faults over real DDS: a sensor killed and restarted by cmdf-launch, and numerical health.

The faults are injected with cmdf-launch's own --kill I@K and --restart-after T, as a user
would. Every check of the estimates and indices is offline, from the record: the reported
fusion coefficient rows C (one per sensor and step) must explain both the estimates (a CMDF
step with U^(L) = sum_j c_j U^(0)_j) and the monitor's indices (index_step with
phi_terms_from_coefficients), so a fault changes the weights but never the bookkeeping.
"""

import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

from cmdf_ros.core.cmdf import correct
from cmdf_ros.core.cmdf import local_information
from cmdf_ros.core.cmdf import predict
from cmdf_ros.core.indices import index_step
from cmdf_ros.core.indices import phi_terms_from_coefficients
from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.tools.launch import report
import netutil
from netutil import assert_close
import numpy as np
import pytest

pytestmark = pytest.mark.network

TIMEOUT = 120.0
DEADLINE = 0.3
SILENCE = 1.5
FAULT_HOLD = 1.0
PARAMS = ('/**:\n  ros__parameters:\n'
          f'    round_deadline: {DEADLINE}\n    silence_timeout: {SILENCE}\n'
          '    estimate_deadline: 1.0\n    diagnostics_period: 0.5\n    rejoin_timeout: 3.0\n'
          f'    fault_hold: {FAULT_HOLD}\n')


def _launch(tmp_path, name, steps, extra, echo_diagnostics=False):
    """Run cmdf-launch with the fault parameters; return (rc, out, err, records, diags)."""
    params = tmp_path / 'faults.yaml'
    params.write_text(PARAMS)
    record = tmp_path / 'rec.jsonl'
    diag_path = tmp_path / 'diagnostics.yaml'
    echo = None
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        env['TMPDIR'] = str(tmp_path)               # a run folder kept (--keep-logs) lands here
        try:
            if echo_diagnostics:
                # To a file, not a pipe: nobody reads a pipe while the run goes on, and a
                # full one would stall the echo and lose the last diagnostics.
                with open(diag_path, 'w') as diag_file:
                    echo = subprocess.Popen(
                        [sys.executable, '-m', 'cmdf_ros.tools.echo', '/diagnostics',
                         '--domain-id', str(dom), '--timeout', str(TIMEOUT)],
                        env=env, stdout=diag_file, stderr=subprocess.DEVNULL)
            # The echo must be listening before the first step: a short lockstep run can be
            # over before a late echo matches.
            waits = ['--diagnostics-subscribers', '1'] if echo_diagnostics else []
            argv = netutil.launch_argv(name, steps, record, dom, timeout=TIMEOUT,
                                       extra=['--params-file', str(params)] + waits
                                       + list(extra))
            rc, out, err = netutil.finish(netutil.start(argv, env), TIMEOUT + 30)
        finally:
            if echo is not None:
                netutil.stop(echo)
        diags = netutil.yaml_docs(diag_path.read_text()) if echo is not None else []
    if diags:
        # The last status is the monitor's final one, of the last step.
        last = diags[-1]['status'][0]['values']
        assert str(last['step']) == str(steps), last
    assert rc == 0, f'cmdf-launch failed ({rc}):\n{out}\n{err}'
    return rc, out, err, netutil.read_record(record), diags


def _offline(scenario, records):
    """
    Replay the run from the record: every estimate and every index, from the reported C.

    Checks each reported estimate against one CMDF step from the previous posterior (its own,
    or on rejoin the source's, or x0, P0) with U^(L), V^(L) from the reported coefficients and
    the recorded measurements; returns the offline indices {(k, i): (sigma, sigma_f, sigma_t)}.
    """
    N, n = scenario.N, scenario.n
    WL = np.linalg.matrix_power(scenario.W, scenario.L)
    state = {key: np.broadcast_to(scenario.P0, (N, n, n)).copy()
             for key in ('sigma', 'sigma_f', 'sigma_t')}
    out = {}
    prev = {}
    for r in records:
        k = r['k']
        ests = {int(key): e for key, e in r['estimates'].items()}
        ys = [np.array(r['measurements'][str(j)]) for j in range(1, N + 1)]
        pairs = [local_information(s.H, s.R_nominal, ys[j], N)
                 for j, s in enumerate(scenario.sensors)]
        C = WL.copy()
        for i, e in ests.items():
            c = np.array(e['coefficients'])
            assert np.all(np.isfinite(c)) and abs(c.sum() - 1.0) < 1e-9, (k, i, c)
            C[i - 1] = c
            source, since = e['rejoin']
            if since:
                assert since == k - 1, (k, i, e['rejoin'])
                for key in state:
                    state[key][i - 1] = (state[key][source - 1] if source else scenario.P0)
                prev[i] = (prev[source] if source else (scenario.x0, scenario.P0))
            x_prev, P_prev = prev.get(i, (scenario.x0, scenario.P0))
            U = sum(c[j] * pairs[j][0] for j in range(N))
            V = sum(c[j] * pairs[j][1] for j in range(N))
            x, P = correct(*predict(scenario.F, scenario.Q_nominal, x_prev, P_prev), U, V)
            assert_close(e['x'], x, f'x_hat k={k} sensor {i}', rtol=1e-8)
            assert_close(e['sigma_f'], P, f'Sigma^f k={k} sensor {i}', rtol=1e-8)
        for i, e in ests.items():
            prev[i] = (np.array(e['x']), np.array(e['sigma_f']))
        res = index_step(scenario, phi_terms_from_coefficients(scenario, C), state['sigma'],
                         state['sigma_f'], state['sigma_t'])
        for key in state:
            for i in ests:
                state[key][i - 1] = res[key][i - 1]
        for i in ests:
            out[(k, i)] = tuple(state[key][i - 1].copy() for key in state)
    return out


def _merge_late(records):
    """
    Return the records with each late estimate put back at its own step.

    (A rejoined sensor's first estimates may reach the monitor after it handed those steps out;
    it carries the indices over them and writes them under ``late_estimates``.)
    """
    merged = [dict(r, estimates=dict(r['estimates'])) for r in records]
    for r in records:
        for key, late in r.get('late_estimates', {}).items():
            for e in late:
                merged[e['k'] - 1]['estimates'][key] = e
    return merged


def _check_indices(records, offline):
    for r in records:
        for key in r['estimates']:
            got = r['indices'][key]
            for name, want in zip(('sigma', 'sigma_f', 'sigma_t'), offline[(r['k'], int(key))]):
                assert_close(got[name], want, f'{name} k={r["k"]} sensor {key}')


def _stamp(d):
    st = d['header']['stamp']
    return st['sec'] + 1e-9 * st['nanosec']


def _run_dir(err):
    """Return the run directory cmdf-launch names on its first line (children's output)."""
    match = re.search(r'logs in (\S+)', err)
    assert match, err
    return pathlib.Path(match.group(1))


def _time_to_error(err, diags, sensor):
    """Return seconds from the kill (cmdf-launch's wall-clock report) to the first ERROR."""
    match = re.search(rf'killed sensor {sensor} \(SIGKILL.* at ([0-9.]+)\)?', err)
    assert match, err
    killed_at = float(match.group(1))
    mine = [(d, s) for d in diags for s in d['status'] if s['hardware_id'] == f'sensor_{sensor}']
    errors = [_stamp(d) for d, s in mine if s['level'] == 'ERROR' and _stamp(d) > killed_at]
    assert errors, [s for _, s in mine][-3:]
    assert 'silent' in mine[-1][1]['message'], mine[-1][1]
    return min(errors) - killed_at


def test_killed_sensor_survivors_go_on_and_the_monitor_follows_the_weights(tmp_path):
    """
    cv2d (ring of 6), --kill 3@10 in lockstep: the run finishes, sensor 3 ERROR, 2 and 4 WARN.

    The survivors' estimates are finite at every step and equal a CMDF replay with the
    coefficients they report (none of which uses sensor 3 after its death); the monitor's
    indices equal index_step on those coefficients.
    """
    name, steps = 'cv2d', 30
    scenario = load_scenario(netutil.scenario_path(name))
    _, out, err, records, diags = _launch(tmp_path, name, steps,
                                          ['--kill', '3@10', '--keep-logs'],
                                          echo_diagnostics=True)
    assert 'killed sensor 3' in err
    # The lockstep plant went on on the survivors' evidence, not after estimate_deadline.
    plant_log = _run_dir(err) / 'plant.stderr'
    assert 'step 10: sensor(s) [3] missing, and their neighbours went on' in (
        plant_log.read_text()), plant_log.read_text()[-2000:]
    assert [r['k'] for r in records] == list(range(1, steps + 1))
    for r in records:
        present = sorted(int(key) for key in r['estimates'])
        expect = [1, 2, 3, 4, 5, 6] if r['k'] < 10 else [1, 2, 4, 5, 6]
        assert present == expect, (r['k'], present)
        for e in r['estimates'].values():
            assert np.all(np.isfinite(e['x'])) and np.all(np.isfinite(e['sigma_f']))
            if r['k'] >= 10:
                assert e['coefficients'][2] == 0.0      # nobody mixes the dead sensor's data
    _check_indices(records, _offline(scenario, records))
    last = records[-1]['estimates']
    assert last['2']['counters']['degraded'] > 0 and last['4']['counters']['degraded'] > 0
    # The dead sensor is waited for once (one deadline), not in every round after that.
    assert last['4']['counters']['dropped'] <= 2, last['4']['counters']
    table = json.loads(out)
    status = {row['id']: row['status'] for row in table['sensors']}
    assert status[3].startswith('ERROR') and 'killed@10' in status[3]
    # ERROR (silent) within two round deadlines of the kill: the neighbours' deadline is the
    # evidence, not the monitor's much longer silence timeout.
    delay = _time_to_error(err, diags, 3)
    assert delay < 2 * DEADLINE, delay
    final = {s['hardware_id']: s for s in diags[-1]['status']}
    for key in ('sensor_2', 'sensor_4'):
        assert final[key]['level'] == 'WARN' and 'degraded' in final[key]['message'], final[key]
    for key in ('sensor_1', 'sensor_5', 'sensor_6'):
        assert final[key]['level'] in ('OK', 'WARN'), final[key]
    # The table gives each WARN and ERROR the monitor's own final /diagnostics message.
    rows = {row['id']: row for row in table['sensors']}
    for i in (2, 3, 4):
        assert rows[i]['reason'] == final[f'sensor_{i}']['message'], (rows[i], final)
    assert rows[3]['reason'].startswith('silent: no estimate of step 10; its neighbours')
    for i, row in rows.items():
        assert row['nees_expected'] == scenario.n
        if row['reason'] not in ('', report.UNEXPLAINED):
            assert row['reason'] == final[f'sensor_{i}']['message'], (row, final)
    print(f'time to ERROR after the kill: {delay:.3f} s (round deadline {DEADLINE} s)')


@pytest.mark.parametrize('steps, extra', [
    (100, ['--restart-after', '1.0', '--mode', 'rate', '--rate', '10']),
    # Lockstep runs as fast as the network: the restart (a new process: imports, discovery,
    # start barrier) lands some hundred steps later, and the plant does not wait for it.
    (1500, ['--restart-after', '0.5']),
], ids=['rate', 'lockstep'])
def test_restarted_sensor_rejoins_and_full_consensus_returns(tmp_path, steps, extra):
    """
    cv2d, --kill 2@8 --restart-after T, in rate mode and in lockstep: sensor 2 rejoins.

    Its first estimate names the neighbour it started from; within 3 steps of its first
    estimate that the monitor gets in time every sensor reports C = W^L again and no degraded
    counter moves any more, except in at most 3 stretches of under 5 steps, each begun by a
    degraded round (a stall over the round deadline on a starved host: _off_consensus);
    estimates and indices equal the offline replay throughout, the restarted sensor's included.
    """
    name = 'cv2d'
    scenario = load_scenario(netutil.scenario_path(name))
    WL = np.linalg.matrix_power(scenario.W, scenario.L)
    _, out, err, records, diags = _launch(tmp_path, name, steps, ['--kill', '2@8'] + extra,
                                          echo_diagnostics=True)
    assert 'restarted sensor 2' in err
    assert [r['k'] for r in records] == list(range(1, steps + 1))
    merged = _merge_late(records)
    has2 = [r['k'] for r in merged if '2' in r['estimates']]
    back = [k for k in has2 if k > 8]
    assert back, f'sensor 2 never rejoined:\n{err}'
    assert [k for k in has2 if k < back[0]] == list(range(1, 8))
    # Every stretch of its estimates after the kill starts with an exact rejoin from a
    # neighbour: the restart's, and, on a starved machine, a catch-up's (a rejoined sensor
    # that fell more than catch_up steps behind the others skips to them: NETWORK.md, Left
    # behind; seen once in CI). The checks below count from the last one.
    starts = [k for a, k in enumerate(back) if a == 0 or back[a - 1] != k - 1]
    for k in starts:
        rejoin = merged[k - 1]['estimates']['2']['rejoin']
        assert rejoin[0] in (1, 3) and rejoin[1] == k - 1, (k, rejoin)
    first = starts[-1]
    assert back[back.index(first):] == list(range(first, steps + 1))
    for r in merged:                # the neighbours' estimates of step 8 may come late
        for key, e in r['estimates'].items():
            assert np.all(np.isfinite(e['x'])) and np.all(np.isfinite(e['sigma_f']))
            if key != '2' or r['k'] != 8:
                assert set(r['estimates']) >= {'1', '3', '4', '5', '6'}
    _check_indices(records, _offline(scenario, merged))
    # Its first estimates may come after the monitor handed their steps out (in lockstep the
    # network runs on while it initialises, and it catches up from its buffers): count from
    # the first one in time.
    live = min(r['k'] for r in records if r['k'] >= first and '2' in r['estimates'])
    bound = live + 3
    stretches = _off_consensus(merged[bound - 2:], WL)
    # Its neighbours were degraded while it was away, and are not any more: no WARN for good
    # (unless a stall came less than fault_hold before the end).
    assert merged[bound - 1]['estimates']['1']['counters']['degraded'] > 0
    final_diag = {s['hardware_id']: s for s in diags[-1]['status']}
    if not stretches or records[stretches[-1][1] - 1]['stamp'] + FAULT_HOLD + 1.0 < (
            records[-1]['stamp']):
        for key in ('sensor_1', 'sensor_3'):
            assert not final_diag[key]['message'].startswith('degraded'), final_diag[key]
    assert any(s['message'].startswith('degraded') for d in diags for s in d['status']
               if s['hardware_id'] == 'sensor_1')
    print(f'sensor 2 back at steps {starts}, in time from step {live}; '
          f'full consensus by step {bound}; later stalls over the deadline: {stretches}')


def _off_consensus(records, WL):
    """
    Return the [first, last] steps after records[0] that are off full consensus (C != W^L).

    Full consensus and no degraded counter moving, except in short stretches that a missed
    round deadline explains: on a starved host a sensor can stall for longer than the 0.3 s
    deadline (CI: once at step 319 of 1500, in lockstep); its neighbours then go without it
    (their degraded counters move in that step: NETWORK.md, Liveness) and are back in full
    consensus within a few steps. Asserts that each stretch begins with a counter moving,
    that it is short, and that they are rare (not a drift back into degradation).
    """
    stretches = []
    prev = records[0]['estimates']
    for r in records[1:]:
        est = r['estimates']
        full = all(np.abs(np.array(e['coefficients']) - WL[int(key) - 1]).max() < 1e-12
                   for key, e in est.items())
        moved = sorted(key for key, e in est.items() if key in prev and e['counters'][
            'degraded'] != prev[key]['counters']['degraded'])
        if not full or moved:
            if stretches and stretches[-1][1] >= r['k'] - 3:
                stretches[-1][1] = r['k']
            else:
                assert moved, (r['k'], 'off W^L without a degraded round', est)
                stretches.append([r['k'], r['k']])
        prev = est
    assert all(last - first < 5 for first, last in stretches), stretches
    assert len(stretches) <= 3, stretches
    return stretches


@pytest.mark.parametrize('rnd', [1, 2], ids=['mid-step', 'after-its-last-round'])
def test_sensor_killed_mid_step(tmp_path, rnd):
    """
    cv2d (L = 3), --kill 3@10:R: sensor 3 dies right after its round-R pair of step 10.

    Its neighbours 2 and 4 mixed its rounds 0..R of step 10 (their C rows still weigh sensor
    3 there) and went on without it for the rest; from step 11 nobody uses it. Estimates and
    indices equal the offline replay from the reported coefficients; sensor 3 is ERROR within
    two round deadlines of its death (R = 1), and the run finishes in lockstep. After its last
    round (R = 2) nothing in step 10 shows the death: the plant goes on one round deadline
    after the neighbours' estimates, not after estimate_deadline.
    """
    name, steps = 'cv2d', 30
    scenario = load_scenario(netutil.scenario_path(name))
    _, out, err, records, diags = _launch(tmp_path, name, steps,
                                          ['--kill', f'3@10:{rnd}', '--keep-logs'],
                                          echo_diagnostics=True)
    assert 'killed sensor 3' in err and f'after round {rnd} of step 10' in err, err
    plant_log = (_run_dir(err) / 'plant.stderr').read_text()
    if rnd == 2:
        assert ('step 10: no estimate from sensor(s) [3] one round deadline after its '
                'neighbours') in plant_log, plant_log[-2000:]
        assert 'within 1 s' not in plant_log, plant_log[-2000:]
    assert [r['k'] for r in records] == list(range(1, steps + 1))
    # As in the SIGKILL test below: the neighbours' estimates of step 10 may come late.
    merged = _merge_late(records)
    for r in merged:
        present = sorted(int(key) for key in r['estimates'])
        assert present == ([1, 2, 3, 4, 5, 6] if r['k'] < 10 else [1, 2, 4, 5, 6]), r['k']
        for key, e in r['estimates'].items():
            assert np.all(np.isfinite(e['x'])) and np.all(np.isfinite(e['sigma_f']))
            if r['k'] > 10:
                assert e['coefficients'][2] == 0.0, (r['k'], key)
    at10 = merged[9]['estimates']
    for key in ('2', '4'):
        assert at10[key]['coefficients'][2] > 0.0, at10[key]['coefficients']
    _check_indices(records, _offline(scenario, merged))
    delay = _time_to_error(err, diags, 3)
    # After the last round: the plant's deadline, then the neighbours' in step 11.
    assert delay < (2 if rnd == 1 else 4) * DEADLINE, delay
    status = {row['id']: row['status'] for row in json.loads(out)['sensors']}
    assert status[3].startswith('ERROR') and f'killed@10:{rnd}' in status[3], status[3]
    print(f'time to ERROR after a mid-step kill: {delay:.3f} s (round deadline {DEADLINE} s)')


def test_undetectable_model_is_reported_not_nan(tmp_path):
    """cv2d at L = 0: no sensor sees both axes; the growth is in diagnostics and table, no NaN."""
    _, out, err, records, _ = _launch(tmp_path, 'cv2d', 40, ['--L', '0'])
    assert len(records) == 40
    for r in records:
        for e in r['estimates'].values():
            assert np.all(np.isfinite(e['x'])) and np.all(np.isfinite(e['sigma_f']))
    health = records[-1].get('health', {})
    assert sorted(health, key=int) == [str(i) for i in range(1, 7)], health
    for text in health.values():
        assert 'growing without bound' in text and 'Assumption 4' in text, text
    assert all(e['health'] & 8 for e in records[-1]['estimates'].values())
    table = json.loads(out)
    assert all(row['status'].startswith('ERROR') for row in table['sensors']), table


def _act_on_sensor_3(name, steps, record, extra, tmp_path, after, act):
    """
    Run cmdf-launch; once `after` steps are recorded, call act(pid of sensor_3) from outside.

    Return (rc, out, err, the number of steps recorded when `act` began).
    """
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        proc = netutil.start(netutil.launch_argv(name, steps, record, dom, timeout=TIMEOUT,
                                                 extra=extra), env)
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and (
                    not record.exists() or len(record.read_text().splitlines()) < after):
                time.sleep(0.05)
            pid = netutil.node_pid('sensor_3', proc.pid)
            assert pid is not None, 'sensor_3 not found'
            at = len(record.read_text().splitlines())
            act(pid)
            rc, out, err = netutil.finish(proc, TIMEOUT + 30)
        finally:
            netutil.stop(proc)
    return rc, out, err, at


@pytest.mark.parametrize('restart', [False, True], ids=['gone', 'restarted'])
def test_a_sensor_killed_from_outside_is_a_fault_not_the_end(tmp_path, restart):
    """
    A SIGKILL of sensor 3 by someone else, mid-run: reported, the run goes on to the end.

    The record is complete (every step), sensor 3 is absent after its death (or back after the
    restart), and every estimate of the survivors is finite and equal to the offline replay.
    """
    name, steps = 'cv2d', 150 if restart else 60
    scenario = load_scenario(netutil.scenario_path(name))
    params = tmp_path / 'faults.yaml'
    params.write_text(PARAMS)
    record = tmp_path / 'rec.jsonl'
    # At 10 steps/s the run lasts long enough for the kill to land mid-run (a lockstep run
    # of 60 steps can be over first) and for a new process to start and rejoin.
    extra = ['--params-file', str(params), '--mode', 'rate', '--rate', '10']
    if restart:
        extra += ['--restart-after', '0.5']

    def kill(pid):
        os.kill(pid, signal.SIGKILL)

    rc, out, err, killed_at = _act_on_sensor_3(name, steps, record, extra, tmp_path, 15, kill)
    assert rc == 0, err
    assert 'sensor 3 (pid' in err and 'died by signal SIGKILL' in err
    # cmdf-launch removed the shared memory its killed child left (shm.clean_shm).
    shm = netutil.shm_clean()
    assert '0 zombie ports cleaned' in shm, shm
    records = netutil.read_record(record)
    assert [r['k'] for r in records] == list(range(1, steps + 1))
    missing = [r['k'] for r in records if '3' not in r['estimates']]
    assert missing and min(missing) >= killed_at - 1
    if not restart:
        assert missing == list(range(min(missing), steps + 1))
    else:
        assert 'restarted sensor 3' in err
        assert '3' in records[-1]['estimates'], 'sensor 3 did not come back'
    # The dead sensor's neighbours are late by about a deadline in the step of the kill; on a
    # loaded host the step can be handed out before they report (seen in CI), and their
    # estimates are then in the record as late ones (NETWORK.md, A dead sensor is ERROR).
    merged = _merge_late(records)
    for r in merged:
        for e in r['estimates'].values():
            assert np.all(np.isfinite(e['x'])) and np.all(np.isfinite(e['sigma_f']))
        assert set(r['estimates']) >= {'1', '2', '4', '5', '6'}, r['k']
    _check_indices(records, _offline(scenario, merged))
    table = json.loads(out)
    row3 = next(row for row in table['sensors'] if row['id'] == 3)
    assert 'died' in row3['faults']


def test_a_paused_sensor_skips_its_backlog_and_rejoins(tmp_path):
    """
    Sensor 3 stopped (SIGSTOP) for 4 s at 25 steps/s, then continued: 100 steps behind.

    Working through its backlog it would run degraded for ever on a starved machine (its
    neighbours' messages of those steps are gone); it skips to its neighbours' step and
    rejoins from a neighbour's estimate, and the record shows it, exact throughout. When every
    message of the paused steps still came and the host is fast enough, it catches up on its
    backlog instead, and the record must show that.
    """
    name, steps, rate = 'cv2d', 400, 25
    scenario = load_scenario(netutil.scenario_path(name))
    WL = np.linalg.matrix_power(scenario.W, scenario.L)
    params = tmp_path / 'faults.yaml'
    params.write_text(PARAMS)
    record = tmp_path / 'rec.jsonl'
    extra = ['--params-file', str(params), '--mode', 'rate', '--rate', str(rate)]

    def pause(pid):
        os.kill(pid, signal.SIGSTOP)
        time.sleep(4.0)
        os.kill(pid, signal.SIGCONT)

    rc, out, err, paused_at = _act_on_sensor_3(name, steps, record, extra, tmp_path, 40, pause)
    assert rc == 0, err
    records = netutil.read_record(record)
    assert [r['k'] for r in records] == list(range(1, steps + 1))
    merged = _merge_late(records)
    has3 = [r['k'] for r in merged if '3' in r['estimates']]
    gaps = [k for k in range(has3[0], has3[-1]) if k not in has3]
    assert has3[-1] == steps
    if gaps:
        assert min(gaps) >= paused_at - 5, (paused_at, gaps[:5])
        first = max(gaps) + 1
        rejoin = merged[first - 1]['estimates']['3']['rejoin']
        assert rejoin[0] in scenario.in_neighbours(3) and rejoin[1] == first - 1, rejoin
    else:
        # Every sample of the paused steps was still delivered (reliable, KEEP_ALL) and the
        # host worked through them faster than the rate: nothing had to be skipped (4 runs
        # in 47 on a quiet host; usually the transport's queues overflow during the pause,
        # the repairs come late and the backlog is left). Exact all the same.
        assert has3 == list(range(1, steps + 1)), has3
        # Caught up: from some step on its estimates are in time again, well before the end.
        first = next(k for k in range(paused_at, steps + 1)
                     if all('3' in r['estimates'] for r in records[k - 1:]))
        # The pause left it behind (4 s at 25 steps/s), and it came back well before the end.
        assert paused_at + 25 <= first <= steps - 50, (paused_at, first)
    # Back in full consensus soon after the rejoin (or the backlog), for good.
    for r in records[first + 10:]:
        e = r['estimates']['3']
        assert np.abs(np.array(e['coefficients']) - WL[2]).max() < 1e-12, (r['k'], e)
    _check_indices(records, _offline(scenario, merged))


def test_default_deadline_costs_one_floor_not_five_seconds(tmp_path):
    """
    With the default (auto) round deadline a dead sensor costs about 2 s, not 5 s.

    A sensor killed in rate mode stalls its neighbours for about AUTO_DEADLINE_FLOOR.

    The record's stamps (the monitor's wall clock as it writes each step) show the stall.
    """
    from cmdf_ros.nodes.params import AUTO_DEADLINE_FLOOR

    name, steps = 'cv2d', 80
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        argv = netutil.launch_argv(name, steps, record, dom, timeout=TIMEOUT,
                                   extra=['--mode', 'rate', '--rate', '20', '--kill', '3@30'])
        rc, out, err = netutil.finish(netutil.start(argv, env), TIMEOUT + 30)
    assert rc == 0, err
    records = netutil.read_record(record)
    assert [r['k'] for r in records] == list(range(1, steps + 1))
    stamps = np.array([r['stamp'] for r in records])
    gaps = np.diff(stamps)
    worst = float(gaps.max())
    print(f'longest gap between two recorded steps: {worst:.2f} s (period 0.05 s)')
    # One floor for the dead neighbour plus the monitor's grace, with room for a slow machine.
    assert worst < 2 * AUTO_DEADLINE_FLOOR, gaps
    assert any('3' not in r['estimates'] for r in records[30:])
    dropped = sum(r['estimates'][k]['counters']['dropped'] for r in records[-1:]
                  for k in r['estimates'])
    assert dropped > 0


def test_a_sensor_wedged_at_exit_is_stopped_once_the_run_is_complete(tmp_path):
    """
    A sensor whose teardown holds the GIL for good does not fail a complete run.

    Seen once in CI: a sensor_group, done after its last step, stuck in
    Publisher.wait_for_all_acked with the GIL taken; its exit watchdog (a Python thread)
    could not run, faulthandler ended it 25 s later with status 1, and cmdf-launch failed a
    run whose record was complete (a single sensor's such death passed as a fault, after
    27 s). Here sensor 2, in a sensor_group with sensor 1, holds the GIL 60 s once done
    (wedge_at_exit): cmdf-launch stops the group LINGER_S after the record is complete and
    the other nodes have ended, says so, and exits 0; every step is in the record.
    """
    from cmdf_ros.nodes.common import EXIT_GRACE
    from cmdf_ros.tools.launch.runner import LINGER_S

    # Its own watchdog gets the first chance; faulthandler (2 EXIT_GRACE + 5 s) comes later.
    assert EXIT_GRACE < LINGER_S < 2 * EXIT_GRACE + 5.0
    name, steps = 'case5', 10
    params = tmp_path / 'wedge.yaml'
    params.write_text('sensor_2:\n  ros__parameters:\n    wedge_at_exit: 60.0\n')
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        argv = netutil.launch_argv(name, steps, record, dom, timeout=TIMEOUT,
                                   extra=['--params-file', str(params),
                                          '--sensors-per-process', '2'])
        began = time.monotonic()
        rc, out, err = netutil.finish(netutil.start(argv, env), TIMEOUT + 30)
        took = time.monotonic() - began
    assert rc == 0, err
    assert 'warning: sensors_1-2 still running' in err and 'the run is complete' in err, err
    assert took < 45.0, took                    # not the wedge's 60 s, nor faulthandler's end
    records = netutil.read_record(record)
    assert [r['k'] for r in records] == list(range(1, steps + 1))
    assert all(len(r['estimates']) == 5 for r in records)
