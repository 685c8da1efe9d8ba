"""
The monitor's truth-free checks on a live network: online identification and consistency.

A cv2d network over DDS (plant, six sensor processes, monitor) runs 1200 steps with
``--identify-every 600 --Q-structure scaled`` (cv2d's full Q is not identifiable; the
monitor's /diagnostics says so otherwise, test_datacheck). cmdf-echo reads the latched
``monitor/identified`` while it runs: the identifications of steps 600 and 1200 come out,
equal to what the record holds, and the last one is close to the plant's actual Q and R_i
(known here, never given to the monitor's identification) and to the steady Sigma^t they give.
"""

import sys

from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.core.steady import steady_state
import netutil
import numpy as np
import pytest
from test_identify import rel

pytestmark = pytest.mark.network

RUN_TIMEOUT = 240.0


def test_monitor_identifies_the_covariances_online(tmp_path):
    """Identifications at steps 600 and 1200 on monitor/identified, in the record, near truth."""
    name, steps, every = 'cv2d', 1200, 600
    s = load_scenario(netutil.scenario_path(name))
    record = tmp_path / 'rec.jsonl'
    with netutil.domain() as dom:
        env = netutil.ros_env(dom, tmp_path / 'log')
        echo = [sys.executable, '-m', 'cmdf_ros.tools.echo', '--domain-id', str(dom),
                '--timeout', str(RUN_TIMEOUT)]
        procs = []
        try:
            # 'none yet' at the start, then one per identification.
            procs.append(netutil.start(echo + ['monitor/identified', '--count', '3'], env))
            argv = netutil.launch_argv(name, steps, record, dom, seed=7, timeout=RUN_TIMEOUT,
                                       extra=['--identify-every', str(every),
                                              '--Q-structure', 'scaled'])
            procs.append(netutil.start(argv, env))
            rc, out, err = netutil.finish(procs[1], RUN_TIMEOUT + 30)
            assert rc == 0, f'cmdf-launch failed ({rc}):\n{out}\n{err}'
            erc, eout, eerr = netutil.finish(procs[0], 30)
        finally:
            for p in procs:
                netutil.stop(p)
    assert erc == 0, f'cmdf-echo failed ({erc}): {eerr}'
    msgs = netutil.yaml_docs(eout)
    assert [m['layout'] for m in msgs] == ['identified'] * 3
    assert [m['available'] for m in msgs] == [0, 1, 1]
    assert [m['step'] for m in msgs[1:]] == [600, 1200]
    rows = {r['k']: r for r in netutil.read_record(record)}
    assert len(rows) == steps
    for m in msgs[1:]:
        got = rows[m['step']]['identified']
        assert got['steps_used'] == m['steps_used']
        netutil.assert_close(np.array(m['Q'])[0], got['Q'], 'Q-hat message vs record')
        netutil.assert_close(np.array(m['R3'])[0], got['R']['3'], 'R-hat_3')
        netutil.assert_close(m['sigma_t'], [got['sigma_t'][str(i)] for i in range(1, 7)],
                             'identified Sigma^t')
    last = msgs[-1]
    assert last['steps_used'] >= steps - 100
    assert rel(np.array(last['Q'])[0], s.Q) <= 0.2
    for i, sen in enumerate(s.sensors, start=1):
        assert rel(np.array(last[f'R{i}'])[0], sen.R) <= 0.2, i
    truth = np.trace(steady_state(s).sigma_t, axis1=1, axis2=2)
    got = np.trace(np.array(last['sigma_t']), axis1=1, axis2=2)
    assert np.all(np.abs(got - truth) <= 0.08 * truth), (got, truth)
    # The 95% intervals are intervals, around the estimate.
    lo, hi = np.array(last['trace_sigma_t'])[:, 1], np.array(last['trace_sigma_t'])[:, 2]
    assert np.all(lo <= got) and np.all(got <= hi)
    # Truth-free consistency ran alongside: one verdict per sensor per window.
    windows = [r for r in rows.values() if 'consistency' in r]
    assert len(windows) >= (steps - 100) // 20
    assert all(sorted(r['consistency']) == [str(i) for i in range(1, 7)] for r in windows)
