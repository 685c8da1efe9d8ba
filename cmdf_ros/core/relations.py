"""
The Loewner order of the indices, and by how much two indices differ when it says nothing.

`loewner(A, B)` is '=', '<=', '>=' or 'incomparable' (relative tolerance RELATION_TOL);
`relation` names the order of one sensor's three posteriors as text, and `relation_texts`
does the same for whole stacks at once (identical text, one eigen-decomposition per matrix
and per difference). "Incomparable" is never the only answer: `difference` gives the trace
of B - A and its extreme eigenvalues (how far each way it goes), and `semidefinite` whether
a symmetric matrix (e.g. Phi^ts, the hypothesis of Theorem 2) is positive semidefinite.
"""

from functools import lru_cache
from itertools import permutations

import numpy as np

from .linalg import sym

RELATION_TOL = 1e-9
"""Relative tolerance of the Loewner comparisons: A <= B when eig(B - A) >= -tol * scale."""

_WORDS = ('=', '<=', '>=', 'incomparable')
_NAMES = ('Sigma', 'Sigma^f', 'Sigma^t')
_PAIRS = ((0, 1), (0, 2), (1, 2))


def _spectral(A):
    """Return max |eig| of symmetric matrices (batched)."""
    return np.abs(np.linalg.eigvalsh(sym(np.asarray(A, dtype=float)))).max(axis=-1)


def _verdict_codes(ev, scale, tol):
    """Return 0 '=', 1 '<=', 2 '>=', 3 'incomparable' from the eigenvalues of B - A."""
    eps = tol * np.maximum(scale, np.finfo(float).tiny)
    ge = ev.min(axis=-1) >= -eps          # B - A >= 0  <=>  A <= B
    le = ev.max(axis=-1) <= eps           # B - A <= 0  <=>  A >= B
    return np.where(ge & le, 0, np.where(ge, 1, np.where(le, 2, 3)))


def loewner(A, B, tol=RELATION_TOL):
    """
    Compare symmetric A and B (batched over leading axes) in the Loewner order.

    Returns an array of strings: '=' (A - B is zero within tolerance), '<=' (B - A >= 0),
    '>=' (A - B >= 0) or 'incomparable'. The tolerance is relative to the larger of the two
    spectral norms, so the verdict does not depend on the units of the state.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    ev = np.linalg.eigvalsh(sym(B - A))
    codes = _verdict_codes(ev, np.maximum(_spectral(A), _spectral(B)), tol)
    out = np.asarray(_WORDS)[codes]
    return out if np.ndim(out) else str(out)


def difference(A, B):
    """
    Return how B differs from A (batched): {'trace', 'eig_min', 'eig_max'} of B - A.

    eig_min >= 0 means A <= B and eig_max <= 0 means A >= B (up to the tolerance of
    `loewner`); when the two signs differ the indices are incomparable and the pair says how
    far B - A goes each way, while the trace says which is larger on average.
    """
    D = sym(np.asarray(B, dtype=float) - np.asarray(A, dtype=float))
    ev = np.linalg.eigvalsh(D)
    return {'trace': np.trace(D, axis1=-2, axis2=-1), 'eig_min': ev[..., 0],
            'eig_max': ev[..., -1]}


def semidefinite(X, tol=RELATION_TOL):
    """
    Return (psd, eig_min) of symmetric X (batched): psd when eig_min >= -tol * ||X||_2.

    For Phi^ts this is the hypothesis of Theorem 2 (`theorem Sigmat-sigma`): Phi^ts >= 0
    implies Sigma^t >= Sigma.
    """
    ev = np.linalg.eigvalsh(sym(np.asarray(X, dtype=float)))
    scale = np.maximum(np.abs(ev).max(axis=-1), np.finfo(float).tiny)
    return ev[..., 0] >= -tol * scale, ev[..., 0]


def _flip(r):
    return {'<=': '>=', '>=': '<=', '=': '=', 'incomparable': 'incomparable'}[str(r)]


def _chain_op(rel, a, b):
    r = rel[(a, b)] if a < b else _flip(rel[(b, a)])
    return '=' if r == '=' else '<='


@lru_cache(maxsize=None)
def _text(verdicts, names=_NAMES):
    """Return the relation text of the pairwise verdicts ((0,1), (0,2), (1,2))."""
    rel = dict(zip(_PAIRS, verdicts))
    # a <= b for every consecutive pair of a permutation means a chain exists.
    for order in permutations(range(3)):
        ok = True
        for p in range(2):
            a, b = order[p], order[p + 1]
            r = rel[(a, b)] if a < b else _flip(rel[(b, a)])
            if r not in ('<=', '='):
                ok = False
        if ok:
            a, b, c = order
            r1 = _chain_op(rel, a, b)
            r2 = _chain_op(rel, b, c)
            return f'{names[a]} {r1} {names[b]} {r2} {names[c]}'
    return ', '.join(f'{names[a]} {r} {names[b]}' for (a, b), r in rel.items())


def relation(sigma, sigma_f, sigma_t, tol=RELATION_TOL):
    """
    Return the Loewner relation of one sensor's three posteriors as text.

    A chain such as 'Sigma <= Sigma^t <= Sigma^f' when the three are totally ordered, else the
    pairwise facts joined by ', ' with the incomparable pairs named, e.g.
    'Sigma <= Sigma^f, Sigma^t incomparable Sigma, Sigma^t incomparable Sigma^f'.
    """
    mats = (sigma, sigma_f, sigma_t)
    return _text(tuple(str(loewner(mats[a], mats[b], tol)) for a, b in _PAIRS))


def relation_texts(sigma, sigma_f, sigma_t, tol=RELATION_TOL):
    """
    Return `relation` of every member of stacks (..., n, n), and the pairwise differences.

    Returns (texts, diffs): texts a nested list of strings shaped like the leading axes (the
    very text `relation` gives for each member), diffs {(a, b): `difference`} for the pairs
    (0, 1), (0, 2), (1, 2) of (Sigma, Sigma^f, Sigma^t), i.e. Sigma^f - Sigma,
    Sigma^t - Sigma and Sigma^t - Sigma^f.
    """
    mats = [np.asarray(m, dtype=float) for m in (sigma, sigma_f, sigma_t)]
    scale = [_spectral(m) for m in mats]
    codes, diffs = [], {}
    for a, b in _PAIRS:
        D = sym(mats[b] - mats[a])
        ev = np.linalg.eigvalsh(D)
        codes.append(_verdict_codes(ev, np.maximum(scale[a], scale[b]), tol))
        diffs[(a, b)] = {'trace': np.trace(D, axis1=-2, axis2=-1), 'eig_min': ev[..., 0],
                         'eig_max': ev[..., -1]}
    words = np.asarray(_WORDS)
    for (a, b), c in zip(_PAIRS, codes):
        diffs[(a, b)]['verdict'] = words[c]
    combined = codes[0] * 16 + codes[1] * 4 + codes[2]
    table = [_text((_WORDS[c // 16], _WORDS[c // 4 % 4], _WORDS[c % 4])) for c in range(64)]
    texts = np.asarray(table, dtype=object)[combined]
    return (texts.tolist() if np.ndim(texts) else str(texts)), diffs
