"""
The scenario's ``topology`` section: its edges and consensus weights, read and validated.

``edges`` are undirected links [i, j] between sensor ids 1..N (the graph must be connected);
``weights`` is 'metropolis' (core.topology.metropolis_weights) or an explicit N x N matrix
with stochastic, non-negative rows, positive only on links, forming a strongly connected
network. Weights the paper's theory does not cover (not doubly stochastic, a zero diagonal)
are accepted with a warning. Errors are ScenarioError('topology.<field>: ...').
"""

import numpy as np

from .errors import ScenarioError
from .fields import check_keys, describe, matrix, plain
from .topology import metropolis_weights, reachable

STOCHASTIC_TOL = 1e-9

_THEORY_NOTE = ("the paper's theory assumes a doubly stochastic weight matrix with a "
                'positive diagonal and does not cover these weights')


def parse_topology(topology, N):
    """Return (edges, W, rule, warnings) of the topology section of an N-sensor scenario."""
    check_keys(topology, 'topology', ('edges', 'weights'))
    edges = _edges(topology['edges'], N)
    unreached = sorted(set(range(1, N + 1)) - set(reachable(N, edges)))
    if unreached:
        raise ScenarioError('topology.edges', 'graph is not connected: '
                            f'{_ids(unreached)} cannot be reached from sensor 1')
    W, rule, warnings = _weights(topology['weights'], N, edges)
    return edges, W, rule, warnings


def _edges(value, N):
    value = plain(value)
    if not isinstance(value, (list, tuple)):
        raise ScenarioError('topology.edges',
                            f'expected a list of [i, j] pairs, got {describe(value)}')
    links = set()
    for k, edge in enumerate(value, start=1):
        path = f'topology.edges[{k}]'
        if not isinstance(edge, (list, tuple)) or len(edge) != 2:
            raise ScenarioError(path, f'expected a pair [i, j] of sensor ids, got '
                                f'{describe(edge)}')
        i, j = (_sensor_id(v, path, N) for v in edge)
        if i == j:
            raise ScenarioError(path, f'self loop on sensor {i} (a sensor always uses its own '
                                'data; list only links between different sensors)')
        links.add((min(i, j), max(i, j)))
    return tuple(sorted(links))


def _sensor_id(value, path, N):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ScenarioError(path, f'expected integer sensor ids, got {describe(value)}')
    if not 1 <= value <= N:
        raise ScenarioError(path, f'unknown sensor id {int(value)} (the sensors are 1..{N})')
    return int(value)


def _weights(value, N, edges):
    """Return (W, rule, warnings) for a weights entry that passed all checks."""
    field = 'topology.weights'
    value = plain(value)
    if isinstance(value, str):
        if value == 'metropolis':
            return metropolis_weights(N, edges), 'metropolis', ()
        raise ScenarioError(field, f"unknown weight rule {value!r}; expected 'metropolis' or "
                            f'an explicit {N} x {N} matrix')
    W = matrix(value, field, f"'metropolis' or an explicit {N} x {N} matrix")
    if W.shape != (N, N):
        raise ScenarioError(field, f'expected shape ({N}, {N}), got {W.shape} '
                            f'(N = {N} sensors)')
    negative = np.argwhere(W < 0)
    if negative.size:
        i, j = negative[0]
        raise ScenarioError(field, f'negative weight {W[i, j]:g} at row {i + 1}, '
                            f'column {j + 1}')
    rows = W.sum(axis=1)
    off = np.flatnonzero(np.abs(rows - 1.0) > STOCHASTIC_TOL)
    if off.size:
        i = off[0]
        raise ScenarioError(field, f'row {i + 1} sums to {rows[i]:.12g}, expected 1 within '
                            f'{STOCHASTIC_TOL:g} (rows must be stochastic)')
    linked = set(edges) | {(j, i) for i, j in edges}
    unlinked = [(i, j) for i, j in np.argwhere(W > 0)
                if i != j and (i + 1, j + 1) not in linked]
    if unlinked:
        i, j = unlinked[0]
        raise ScenarioError(field, f'positive weight {W[i, j]:g} at row {i + 1}, column '
                            f'{j + 1} but sensors {i + 1} and {j + 1} are not linked '
                            'by an edge')
    # j sends to i when l_ij > 0; the network works only if every sensor hears every other.
    arcs = [(j + 1, i + 1) for i, j in np.argwhere(W > 0) if i != j]
    everyone = set(range(1, N + 1))
    deaf = sorted(everyone - set(reachable(N, arcs, directed=True)))
    mute = sorted(everyone - set(reachable(N, [(b, a) for a, b in arcs], directed=True)))
    if deaf:
        raise ScenarioError(field, 'the positive weights do not form a strongly connected '
                            f'network: {_ids(deaf)} never receive information from sensor 1')
    if mute:
        raise ScenarioError(field, 'the positive weights do not form a strongly connected '
                            f'network: sensor 1 never receives information from {_ids(mute)}')
    warnings = []
    columns = W.sum(axis=0)
    off = [j for j in range(N) if abs(columns[j] - 1.0) > STOCHASTIC_TOL]
    if off:
        sums = ', '.join(f'column {j + 1} sums to {columns[j]:.6g}' for j in off)
        warnings.append(f'{field}: not doubly stochastic ({sums}); {_THEORY_NOTE}')
    zeros = [i + 1 for i in range(N) if W[i, i] == 0.0]
    if zeros:
        warnings.append(f'{field}: zero diagonal weight for {_ids(zeros)}; {_THEORY_NOTE}')
    return W, 'explicit', tuple(warnings)


def _ids(ids):
    word = 'sensor' if len(ids) == 1 else 'sensors'
    return f'{word} ' + ', '.join(str(i) for i in ids)
