"""
Readers of scenario fields: each checks one value and raises ScenarioError('<path>: ...').

The building blocks of core.scenario and of its sections (core.models, core.timing,
core.interfaces): mappings with known keys (unknown keys get a did-you-mean hint), numbers,
integers, strings, vectors, matrices (lists of rows) and covariances with their short forms
(a number s meaning s * I, or ``{diag: [...]}``). Values from YAML and from programmatic
callers (numpy arrays and scalars) are accepted alike; arrays come back read-only float64.
"""

from collections.abc import Mapping
import difflib
import math

import numpy as np

from .errors import ScenarioError

SYMMETRY_RTOL = 1e-9


def frozen(value):
    """
    Return a read-only float64 array holding value (no copy if it already is one).

    A view of a read-only copy: numpy lets the owner of an array make it writable again,
    not a view of a read-only base, and the nodes of one process share a loaded scenario.
    """
    if (isinstance(value, np.ndarray) and value.dtype == np.float64
            and not value.flags.writeable):
        return value
    arr = np.array(value, dtype=np.float64)
    arr.setflags(write=False)
    view = arr.view()
    view.setflags(write=False)
    return view


def check_keys(mapping, path, required, optional=(), order=None, expected=None, hints=None):
    """
    Check that `mapping` is a mapping with the `required` keys and no others.

    `order` lists the allowed keys in the order the unknown-key message shows them (default:
    required, then optional); `expected` replaces the key list of the not-a-mapping message;
    `hints` maps a required key to text appended to its 'missing required field'.
    """
    allowed = tuple(order) if order is not None else tuple(required) + tuple(optional)
    if not isinstance(mapping, Mapping):
        keys = expected if expected is not None else ', '.join(required)
        raise ScenarioError(path, f'expected a mapping with keys {keys}, got '
                            f'{describe(mapping)}')
    for key in mapping:
        if key not in allowed:
            text = str(key)
            close = difflib.get_close_matches(text, allowed, n=1)
            hint = f' (did you mean {close[0]!r}?)' if close else ''
            raise ScenarioError(join(path, text), f'unknown key {text!r}{hint}; allowed '
                                f'keys here: {", ".join(allowed)}')
    for key in required:
        if key not in mapping:
            extra = (hints or {}).get(key)
            raise ScenarioError(join(path, key), 'missing required field'
                                + (f' ({extra})' if extra else ''))


def join(path, key):
    """Return the dotted path of `key` below `path` ('' is the top level)."""
    return f'{path}.{key}' if path else key


def describe(value):
    """Say what a bad value is, briefly, in YAML terms."""
    if value is None:
        return 'null (an empty value)'
    if isinstance(value, (bool, np.bool_)):
        return f'bool {str(bool(value)).lower()}'
    if isinstance(value, str):
        text = value if len(value) <= 40 else value[:37] + '...'
        return f'string {text!r}'
    if isinstance(value, Mapping):
        return 'a mapping'
    if isinstance(value, (list, tuple)):
        text = repr(list(value))
        text = text if len(text) <= 40 else text[:37] + '...'
        return f'list {text}'
    text = repr(value)
    text = text if len(text) <= 40 else text[:37] + '...'
    return f'{type(value).__name__} {text}'


def plain(value):
    """Turn numpy arrays from programmatic callers into lists, like YAML gives."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def is_number(value):
    """Tell whether value is an int or float (numpy included), and not a bool."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)))


def number(value, field, where=''):
    """Read a finite number as a float; `where` prefixes the problem (e.g. 'entry 2: ')."""
    if not is_number(value):
        raise ScenarioError(field, f'{where}expected a number, got {describe(value)}')
    try:
        x = float(value)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise ScenarioError(field, f'{where}must be finite, got {value}')
    return x


def positive(value, field):
    """Read a finite number > 0 as a float."""
    x = number(value, field)
    if not x > 0.0:
        raise ScenarioError(field, f'must be > 0, got {x:g}')
    return x


def string(value, field):
    """Read a string."""
    if not isinstance(value, str):
        raise ScenarioError(field, f'expected a string, got {describe(value)}')
    return value


def integer(value, field, minimum):
    """Read an integer >= minimum (an integral float such as 3.0 is accepted)."""
    if not is_number(value):
        raise ScenarioError(field, f'expected an integer >= {minimum}, got {describe(value)}')
    if isinstance(value, (float, np.floating)):
        if not float(value).is_integer():
            raise ScenarioError(field, f'expected an integer >= {minimum}, got {float(value):g}')
    value = int(value)
    if value < minimum:
        raise ScenarioError(field, f'must be >= {minimum}, got {value}')
    return value


def vector(value, field):
    """Read a non-empty list of numbers."""
    value = plain(value)
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(field, f'expected a list of numbers, got {describe(value)}')
    if not value:
        raise ScenarioError(field, 'expected a list of numbers, got an empty list')
    return frozen([number(x, field, f'entry {k}: ') for k, x in enumerate(value, start=1)])


def matrix(value, field, expected='a matrix (a list of rows)'):
    """Read a non-empty list of equally long, non-empty rows of numbers."""
    value = plain(value)
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(field, f'expected {expected}, got {describe(value)}')
    if not value:
        raise ScenarioError(field, f'expected {expected}, got an empty list')
    rows = []
    for r, row in enumerate(value, start=1):
        if not isinstance(row, (list, tuple)):
            hint = ' (write a matrix as a list of rows, e.g. [[1.0]])' if r == 1 else ''
            raise ScenarioError(field, f'row {r}: expected a list of numbers, got '
                                f'{describe(row)}{hint}')
        if not row:
            raise ScenarioError(field, f'row {r} is empty')
        if len(row) != len(value[0]):
            raise ScenarioError(field, f'ragged matrix: row 1 has {len(value[0])} entries but '
                                f'row {r} has {len(row)}')
        rows.append([number(x, field, f'row {r}, column {c}: ')
                     for c, x in enumerate(row, start=1)])
    return frozen(rows)


def covariance(value, field, size, why):
    """Read a size x size symmetric positive definite matrix, with the short forms."""
    value = plain(value)
    if isinstance(value, Mapping):
        check_keys(value, field, ('diag',))
        diag = vector(value['diag'], f'{field}.diag')
        if diag.shape != (size,):
            raise ScenarioError(f'{field}.diag', f'expected {size} entries, got '
                                f'{diag.shape[0]} {why}')
        A = frozen(np.diag(diag))
    elif is_number(value):
        A = frozen(number(value, field) * np.eye(size))
    else:
        A = matrix(value, field, 'a matrix (a list of rows), a number s meaning s * I, '
                   'or {diag: [...]}')
    if A.shape != (size, size):
        raise ScenarioError(field, f'expected shape ({size}, {size}), got {A.shape} {why}')
    scale = max(1.0, float(np.max(np.abs(A))))
    gap = np.abs(A - A.T)
    if gap.max() > SYMMETRY_RTOL * scale:
        i, j = np.unravel_index(np.argmax(gap), gap.shape)
        raise ScenarioError(field, f'not symmetric: row {i + 1}, column {j + 1} is '
                            f'{A[i, j]:.12g} but row {j + 1}, column {i + 1} is '
                            f'{A[j, i]:.12g} (tolerance {SYMMETRY_RTOL * scale:.3g})')
    try:
        np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        smallest = float(np.linalg.eigvalsh(A).min())
        raise ScenarioError(field, 'not positive definite (smallest eigenvalue '
                            f'{smallest:.6g})') from None
    return A
