"""Small linear-algebra helpers shared by the core modules."""

import numpy as np


def sym(A):
    """Return the symmetric part (A + A^T) / 2 of a matrix or of a stack of matrices."""
    # Exact products of covariances are symmetric, their rounding is not: asymmetry would
    # leak into P and, step after step, into the Loewner relations.
    return 0.5 * (A + np.swapaxes(A, -1, -2))
