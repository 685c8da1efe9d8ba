"""Covariance health checks: each kind of damage is named."""

import numpy as np

from cmdf_ros.core.health import check_covariance
from cmdf_ros.core.health import CODES
from cmdf_ros.core.health import healthy


def test_healthy_covariance_is_ok():
    """A random SPD matrix passes."""
    rng = np.random.default_rng(3)
    A = rng.standard_normal((4, 4))
    h = check_covariance(A @ A.T + np.eye(4), reference_trace=4.0)
    assert h.ok and str(h) == 'ok'


def test_each_problem_is_reported():
    """NaN, asymmetry, indefiniteness and unbounded growth each give their own message."""
    assert 'NaN' in str(check_covariance([[1.0, np.nan], [np.nan, 1.0]]))
    assert 'symmetry' in str(check_covariance([[1.0, 0.5], [0.0, 1.0]]))
    assert 'positive definite' in str(check_covariance([[1.0, 2.0], [2.0, 1.0]]))
    grown = check_covariance(np.eye(2) * 1e12, reference_trace=2.0, name='Sigma^f')
    assert not grown.ok and 'without bound' in str(grown) and str(grown).startswith('Sigma^f')
    assert 'square' in str(check_covariance(np.ones((2, 3))))


def test_growth_is_detected_on_an_undetectable_nominal_model():
    """The nominal index of a filter that cannot see an unstable mode grows without bound."""
    F = np.diag([1.5, 0.5])
    H = np.array([[0.0, 1.0]])
    P = np.eye(2)
    for _ in range(60):
        P = F @ P @ F.T + 0.1 * np.eye(2)
        S = H @ P @ H.T + 1.0
        P = P - P @ H.T @ np.linalg.solve(S, H @ P)
    assert not check_covariance(P, reference_trace=2.0).ok


def test_each_problem_has_its_code():
    """Every problem comes with a stable code, one per message, in the same order."""
    cases = [
        (np.ones((2, 3)), None, ('not_square',)),
        ([[1.0, np.nan], [np.nan, 1.0]], None, ('not_finite',)),
        ([[1.0, 0.5], [0.0, 1.0]], None, ('asymmetric',)),
        ([[1.0, 2.0], [2.0, 1.0]], None, ('not_positive_definite',)),
        ([[1.0, 2.0], [0.0, -1.0]], None, ('asymmetric', 'not_positive_definite')),
        (np.eye(2) * 1e12, 2.0, ('unbounded',)),
        (np.eye(2), 2.0, ()),
    ]
    for P, ref, codes in cases:
        h = check_covariance(P, reference_trace=ref)
        assert h.codes == codes and len(h.problems) == len(codes) and h.ok == (not codes)
        assert set(h.codes) <= set(CODES)


def test_the_stacked_check_agrees_with_the_one_by_one_check():
    """healthy(stack) is check_covariance(P).ok for every P: each problem, mixed, and none."""
    rng = np.random.default_rng(7)
    mats = []
    for n in (1, 2, 4):
        for _ in range(40):
            A = rng.normal(size=(n, n))
            P = A @ A.T + 1e-3 * np.eye(n)
            kind = rng.integers(6)
            if kind == 1:
                P[0, -1] = np.nan if rng.random() < 0.5 else np.inf
            elif kind == 2 and n > 1:
                P[0, 1] += 1e-6 * np.abs(P).max()           # asymmetric
            elif kind == 3:
                P = P - (np.linalg.eigvalsh(P).max() + 1.0) * np.eye(n)   # negative definite
            elif kind == 4:
                P = P * 1e12                                # beyond GROWTH_LIMIT x Tr(P0)
            mats.append(P)
        stack = np.stack([m for m in mats if m.shape == (n, n)])
        for ref in (None, float(n), np.full(len(stack), float(n)), 0.0):
            expect = [check_covariance(P, reference_trace=None if ref is None else
                                       float(np.broadcast_to(ref, len(stack))[0])).ok
                      for P in stack]
            got = healthy(stack, ref)
            assert got.tolist() == expect
            assert 0 < sum(expect) < len(expect)    # both kinds in the stack


def test_check_all_is_each_watch_checking_its_own():
    """protocol.health.check_all gives what every watch's own check gives, growth included."""
    from cmdf_ros.protocol.health import check_all
    from cmdf_ros.protocol.health import CovarianceWatch

    def watches():
        return [CovarianceWatch(2.0), CovarianceWatch(2.0, unseen=(1.5,)), CovarianceWatch(2.0)]

    rng = np.random.default_rng(3)
    together, alone = watches(), watches()
    for k in range(30):
        A = rng.normal(size=(3, 2, 2))
        stack = A @ np.swapaxes(A, 1, 2) + np.eye(2) * (1 + k)     # the trace grows
        if k % 7 == 3:
            stack[2, 0, 0] = np.nan
        assert check_all(together, stack) == [w.check(P) for w, P in zip(alone, stack)]
    assert [w.min_trace for w in together] == [w.min_trace for w in alone]
    assert check_all(together, stack)[1][0] & 8            # the growth the unseen mode gives
    # A sensor that did not report (its P carried over) is not checked: its watch is untouched.
    before = [w.min_trace for w in together]
    small = stack * 0.01            # a smaller trace: a checked watch lowers its minimum
    got = check_all(together, small, skip=[1])
    assert got[1] == (0, '') and together[1].min_trace == before[1]
    assert together[0].min_trace == float(np.trace(small[0])) < before[0]
