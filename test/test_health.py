"""Covariance health checks: each kind of damage is named."""

import numpy as np

from cmdf_ros.core.health import check_covariance
from cmdf_ros.core.health import CODES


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
