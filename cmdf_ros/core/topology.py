"""
Communication graphs and consensus weights.

Sensor ids are 1-based; an edge is an undirected pair ``(i, j)`` of ids. The weight
matrix ``W`` is indexed by ``id - 1``: ``W[i - 1, j - 1]`` is ``l_ij``, the weight
sensor i gives to what it receives from sensor j.
"""

from collections import deque

import numpy as np


def _neighbour_sets(N, edges):
    """Return the set of distinct neighbours of every sensor (index id - 1)."""
    if int(N) != N or N < 1:
        raise ValueError(f'N must be a positive integer, got {N!r}')
    neighbours = [set() for _ in range(int(N))]
    for edge in edges:
        i, j = (int(v) for v in edge)
        if not (1 <= i <= N and 1 <= j <= N):
            raise ValueError(f'edge {tuple(edge)}: sensor ids must be in 1..{N}')
        if i == j:
            raise ValueError(f'edge {tuple(edge)}: self loop')
        neighbours[i - 1].add(j - 1)
        neighbours[j - 1].add(i - 1)
    return neighbours


def metropolis_weights(N, edges):
    """
    Build the Metropolis weights of an undirected graph.

    ``l_ij = 1 / max(|N_i|, |N_j|)`` for linked i != j, where ``|N_i|`` counts sensor
    i itself (degree + 1), and ``l_ii = 1 - sum_{j != i} l_ij``. This is the rule
    with which Example 1 of the paper reproduces its printed values. Duplicate edges
    count once. The result is symmetric and doubly stochastic with a positive diagonal.
    """
    neighbours = _neighbour_sets(N, edges)
    size = [len(s) + 1 for s in neighbours]
    W = np.zeros((int(N), int(N)))
    for i, linked in enumerate(neighbours):
        for j in linked:
            W[i, j] = 1.0 / max(size[i], size[j])
        W[i, i] = 1.0 - W[i].sum()
    return W


def reachable(N, edges, start=1, directed=False):
    """
    Return the sorted ids reachable from ``start``.

    ``edges`` are undirected pairs, or arcs ``(a, b)`` from a to b when ``directed``.
    """
    if directed:
        out = [set() for _ in range(int(N))]
        for a, b in edges:
            out[int(a) - 1].add(int(b) - 1)
    else:
        out = _neighbour_sets(N, edges)
    seen = {start - 1}
    queue = deque(seen)
    while queue:
        i = queue.popleft()
        for j in out[i]:
            if j not in seen:
                seen.add(j)
                queue.append(j)
    return tuple(sorted(k + 1 for k in seen))


def is_connected(N, edges):
    """Tell whether the undirected graph on sensors 1..N is connected."""
    return len(reachable(N, edges)) == N


def weight_power(W, L):
    """Return ``W^L`` (the identity for L = 0)."""
    if isinstance(L, bool) or int(L) != L or L < 0:
        raise ValueError(f'L must be a non-negative integer, got {L!r}')
    return np.linalg.matrix_power(np.asarray(W, dtype=float), int(L))


def is_doubly_stochastic(W, tol=1e-9):
    """Tell whether W is square, non-negative and has unit row and column sums."""
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or W.shape[0] != W.shape[1]:
        return False
    return bool(np.all(W >= -tol)
                and np.all(np.abs(W.sum(axis=1) - 1.0) <= tol)
                and np.all(np.abs(W.sum(axis=0) - 1.0) <= tol))
