"""
A fingerprint of the numbers every node of one network must share, part by part.

Each node of a network reads its own copy of the scenario file, on its own host. If two
copies differ (another R_nominal for one sensor, another graph, another L), every node still
runs, and the estimates are silently wrong. The ready flags carry `fingerprint(scenario)`:
one 48-bit hash per part (exact in a float64), so a receiver can name the part that
differs, not only that something does:

    model (F, Q_nominal), initial (x0, P0), topology (the weights W), consensus_rounds (L),
    timing (period, epoch, or none), sensors[i] (H_i, R_nominal_i) for i = 1..N.

The actual covariances, seed and steps are not in it: only the plant knows Q and R_i, and
the number of steps is a per-node choice.
"""

import hashlib
import struct

import numpy as np

FIXED_PARTS = ('model', 'initial', 'topology', 'consensus_rounds', 'timing')


def part_names(N):
    """Return the names of the parts of a fingerprint for N sensors, in order."""
    return FIXED_PARTS + tuple(f'sensors[{i}]' for i in range(1, N + 1))


def _hash(*values):
    h = hashlib.sha256()
    for v in values:
        if v is None:
            h.update(b'none')
            continue
        a = np.ascontiguousarray(np.asarray(v, dtype=np.float64))
        h.update(struct.pack('<I', a.ndim) + struct.pack(f'<{a.ndim}I', *a.shape))
        h.update(a.tobytes())
    # 48 bits: an integer a float64 holds exactly.
    return float(int.from_bytes(h.digest()[:6], 'little'))


def fingerprint(scenario, runs_L=True):
    """
    Return the fingerprint of a scenario (with the L the node runs) as a tuple of floats.

    A node that runs no consensus (the plant: `runs_L` False) leaves consensus_rounds 0,
    unknown, which compares equal to any.
    """
    s = scenario
    timing = None if s.timing is None else (s.timing.period, s.timing.epoch)
    parts = [_hash(s.F, s.Q_nominal), _hash(s.x0, s.P0), _hash(s.W),
             _hash(s.L) if runs_L else 0.0, _hash(timing)]
    parts += [_hash(sen.H, sen.R_nominal) for sen in s.sensors]
    return tuple(parts)


def differences(ours, theirs):
    """
    Return the names of the parts in which two fingerprints differ ([] when equal).

    A fingerprint of another length is another number of sensors: ['the number of sensors'].
    A fingerprint of zeros is unknown (a tool that does not check): []; so is a part of 0.
    """
    theirs = tuple(float(v) for v in theirs)
    if not any(theirs):
        return []
    if len(theirs) != len(ours):
        return ['the number of sensors']
    names = part_names(len(ours) - len(FIXED_PARTS))
    return [name for name, a, b in zip(names, ours, theirs) if a and b and a != b]
