"""Tests for cmdf_ros.core.topology: Metropolis weights, connectivity, powers."""

from cmdf_ros.core.topology import (is_connected, is_doubly_stochastic, metropolis_weights,
                                    reachable, weight_power)
import numpy as np
import pytest


def _random_connected_graph(rng, N):
    """Return a random spanning tree on 1..N plus a few random extra edges."""
    order = rng.permutation(N) + 1
    edges = [(int(order[k]), int(order[rng.integers(k)])) for k in range(1, N)]
    for _ in range(int(rng.integers(0, N + 1))):
        i, j = rng.choice(N, size=2, replace=False) + 1
        edges.append((int(i), int(j)))
    return edges


def test_metropolis_path_1_2_3_by_hand():
    # Path 1-2-3: |N_1| = 2 (sensor 1 and 2), |N_2| = 3 (1, 2, 3), |N_3| = 2 (2 and 3).
    # l_12 = l_21 = 1 / max(2, 3) = 1/3 and l_23 = l_32 = 1 / max(3, 2) = 1/3;
    # l_13 = l_31 = 0 (no link). Diagonals: l_11 = 1 - 1/3 = 2/3,
    # l_22 = 1 - 1/3 - 1/3 = 1/3, l_33 = 1 - 1/3 = 2/3.
    expected = np.array([[2 / 3, 1 / 3, 0.0],
                         [1 / 3, 1 / 3, 1 / 3],
                         [0.0, 1 / 3, 2 / 3]])
    np.testing.assert_allclose(metropolis_weights(3, [(1, 2), (2, 3)]), expected, atol=1e-15)


def test_metropolis_path_reproduces_example_1_of_the_paper():
    # Example 1: every prior is F * 4 * F + Q = 5 and H_i = 1, so the standard index after
    # L = 2 rounds is Sigma_i = (1/5 + N * sum_j (W^2)_ij / R_j)^-1 with R = (1, 1, 0.1).
    W2 = weight_power(metropolis_weights(3, [(1, 2), (2, 3)]), 2)
    sigma = 1.0 / (1 / 5 + 3 * W2 @ np.array([1.0, 1.0, 10.0]))
    np.testing.assert_allclose(sigma, [0.1613, 0.0820, 0.0549], atol=5e-5)


def test_metropolis_counts_duplicate_edges_once():
    once = metropolis_weights(3, [(1, 2), (2, 3)])
    twice = metropolis_weights(3, [(2, 1), (1, 2), (2, 3), (3, 2)])
    np.testing.assert_array_equal(once, twice)


def test_metropolis_single_sensor_is_identity():
    np.testing.assert_array_equal(metropolis_weights(1, []), [[1.0]])


@pytest.mark.parametrize('edges', [[(1, 1)], [(0, 1)], [(1, 4)]])
def test_metropolis_rejects_bad_edges(edges):
    with pytest.raises(ValueError):
        metropolis_weights(3, edges)


@pytest.mark.parametrize('seed', range(20))
def test_metropolis_on_random_connected_graphs(seed):
    rng = np.random.default_rng(seed)
    N = int(rng.integers(2, 13))
    edges = _random_connected_graph(rng, N)
    assert is_connected(N, edges)
    W = metropolis_weights(N, edges)
    np.testing.assert_array_equal(W, W.T)
    assert is_doubly_stochastic(W)
    assert np.all(W >= 0) and np.all(np.diag(W) > 0)
    linked = {(i - 1, j - 1) for i, j in edges} | {(j - 1, i - 1) for i, j in edges}
    off_diagonal = {(i, j) for i, j in np.argwhere(W > 0) if i != j}
    assert off_diagonal == linked
    # W is symmetric, so ||W^L - 11^T/N||_2 is exactly the second largest |eigenvalue|^L.
    eig = np.sort(np.abs(np.linalg.eigvalsh(W)))
    assert eig[-1] == pytest.approx(1.0) and eig[-2] < 1.0
    J = np.full((N, N), 1.0 / N)
    for L in (1, 10, 100):
        gap = np.linalg.norm(weight_power(W, L) - J, 2)
        assert gap == pytest.approx(eig[-2] ** L, abs=1e-12)
    np.testing.assert_allclose(weight_power(W, 5000), J, atol=1e-10)


def test_is_connected():
    assert is_connected(1, [])
    assert is_connected(3, [(1, 2), (3, 2)])
    assert not is_connected(3, [(1, 2)])
    assert not is_connected(4, [(1, 2), (3, 4)])
    assert reachable(4, [(1, 2), (3, 4)]) == (1, 2)
    assert reachable(4, [(1, 2), (3, 4)], start=4) == (3, 4)


def test_weight_power():
    W = metropolis_weights(3, [(1, 2), (2, 3)])
    np.testing.assert_array_equal(weight_power(W, 0), np.eye(3))
    np.testing.assert_array_equal(weight_power(W, 1), W)
    np.testing.assert_allclose(weight_power(W, 3), W @ W @ W)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError):
            weight_power(W, bad)


def test_is_doubly_stochastic():
    assert is_doubly_stochastic(np.eye(2))
    assert is_doubly_stochastic([[0.5, 0.5], [0.5, 0.5]])
    # Row-stochastic only: columns sum to 0.8 and 1.2.
    assert not is_doubly_stochastic([[0.5, 0.5], [0.3, 0.7]])
    assert not is_doubly_stochastic([[1.5, -0.5], [-0.5, 1.5]])
    assert not is_doubly_stochastic([[1.0, 0.0, 0.0]])
