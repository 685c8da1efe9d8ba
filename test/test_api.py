"""
docs/API.md: its worked example runs as written and prints what the document says.

The example's own asserts check a DARE residual, the scale invariance of Sigma^t and the
Loewner condition at the inflation factor; here its printed Tr P_c and inflation factor are
also recomputed independently (scipy's DARE on the stacked model, generalised eigenvalues of
steady states solved here from the paper's stacked forms).
"""

import contextlib
import io
import pathlib
import re

from cmdf_ros.core.scenario import parse_scenario
import numpy as np
import randsys as rs
from scipy import linalg

DOC = pathlib.Path(__file__).resolve().parents[1] / 'docs' / 'API.md'


def _blocks():
    """Return (code, expected output) of the worked example in docs/API.md."""
    text = DOC.read_text(encoding='utf-8')
    section = text[text.index('## Worked example'):]
    code = re.search(r'```python\n(.*?)```', section, re.S).group(1)
    printed = re.search(r'It prints.*?```\n(.*?)```', section, re.S).group(1)
    return code, printed.strip().splitlines()


def _run():
    """Execute the example; return (stdout lines, its namespace)."""
    code, _ = _blocks()
    namespace = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(DOC), 'exec'), namespace)  # noqa: S102 - our own document
    return out.getvalue().strip().splitlines(), namespace


def _steady_stacked(sc, i, L):
    """Return (Sigma^f, Sigma^t) posteriors of sensor i from the stacked DARE and DLE."""
    st = rs.stacked(sc, i, L)
    H, F = st['H'], np.array(sc.F)
    sfp = linalg.solve_discrete_are(F.T, H.T, sc.Q_nominal, st['R_u'])
    K, sf = rs.gain_update(sfp, H, st['R_u'])
    G = np.eye(sc.n) - K @ H
    stp = linalg.solve_discrete_lyapunov(F @ G, F @ K @ st['R_bar'] @ K.T @ F.T + sc.Q)
    return sf, rs.joseph(stp, K, H, st['R_bar'])


def test_worked_example_prints_what_the_document_says():
    """Every printed line but the seed-dependent p-values is as documented."""
    lines, namespace = _run()
    _, expected = _blocks()
    assert len(lines) == len(expected)
    assert lines[:-1] == expected[:-1]
    prefix = 'p-values against Sigma^t at k = 40: ['
    assert lines[-1].startswith(prefix) and expected[-1].startswith(prefix)
    p = [float(v) for v in lines[-1][len(prefix):-1].split()]
    assert len(p) == 3 and min(p) > 0.01


def test_worked_example_numbers_independently():
    """Tr P_c and the joint inflation factor the example prints, computed another way."""
    lines, namespace = _run()
    sc = parse_scenario(namespace['scenario'].to_dict())
    H = np.vstack([s.H for s in sc.sensors])
    R = linalg.block_diag(*[s.R for s in sc.sensors])
    prior = linalg.solve_discrete_are(np.array(sc.F).T, H.T, sc.Q, R)
    _, post = rs.gain_update(prior, H, R)
    assert f'Tr P_c = {np.trace(post):.4f}' in lines
    joint = max(linalg.eigh(st, sf, eigvals_only=True).max()
                for sf, st in (_steady_stacked(sc, i, sc.L) for i in range(sc.N)))
    assert abs(namespace['c'] - joint) <= 1e-8 * joint
    assert f'joint inflation c = {joint:.4f}' in lines
