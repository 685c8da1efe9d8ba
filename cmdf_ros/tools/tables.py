"""
Plain-text tables and number formatting for cmdf-analyze.

Only the standard library: the CLI imports this before it knows whether it will need numpy
output at all, and the text it produces is meant to be read in a terminal or pasted into an
issue, so it uses spaces (no box-drawing characters) and right-aligns numbers.
"""

import math

SIGNIFICANT = 5
"""Significant digits of table numbers (the paper prints four decimals of values near 0.1)."""


def fmt(value, digits=SIGNIFICANT):
    """
    Format one table cell.

    Floats get `digits` significant digits ('g' style, so 0.14062 and 1.2346e+05), integers and
    strings are shown as they are, booleans as yes/no and None as '-'.
    """
    if value is None:
        return '-'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return 'nan'
        if math.isinf(value):
            return 'inf' if value > 0 else '-inf'
        text = f'{value:.{digits}g}'
        # '-0' reads as a sign error to a human; it is just a rounded tiny negative.
        return '0' if text in ('-0', '0') else text
    if hasattr(value, 'item'):
        # numpy scalars, without importing numpy here
        return fmt(value.item(), digits)
    return str(value)


def _is_numeric_text(text):
    try:
        float(text)
    except ValueError:
        return text in ('-', 'nan', 'inf', '-inf')
    return True


def table(headers, rows, digits=SIGNIFICANT, indent=''):
    """
    Return rows as an aligned text table with a header line and a dashed rule.

    Columns whose cells are all numeric are right-aligned, the others left-aligned. The last
    column is not padded, so long relation texts do not leave trailing blanks.
    """
    cells = [[fmt(v, digits) for v in row] for row in rows]
    heads = [str(h) for h in headers]
    ncol = len(heads)
    widths = [len(h) for h in heads]
    for row in cells:
        if len(row) != ncol:
            raise ValueError(f'row has {len(row)} cells, expected {ncol}')
        for c, text in enumerate(row):
            widths[c] = max(widths[c], len(text))
    numeric = [bool(cells) and all(_is_numeric_text(row[c]) for row in cells)
               for c in range(ncol)]

    def line(texts):
        parts = []
        for c, text in enumerate(texts):
            last = c == ncol - 1
            if numeric[c]:
                parts.append(text.rjust(widths[c]))
            else:
                parts.append(text if last else text.ljust(widths[c]))
        return (indent + '  '.join(parts)).rstrip()

    out = [line(heads), indent + '  '.join('-' * w for w in widths)]
    out.extend(line(row) for row in cells)
    return '\n'.join(out)


def matrix(rows, digits=SIGNIFICANT, indent='  '):
    """Return the rows of a matrix as right-aligned text, one matrix row a line."""
    cells = [[fmt(float(v), digits) for v in row] for row in rows]
    if not cells:
        return indent + '[]'
    width = max(len(text) for row in cells for text in row)
    return '\n'.join(indent + '  '.join(text.rjust(width) for text in row) for row in cells)


def key_values(pairs, indent=''):
    """Return (key, value) pairs as 'key  value' lines with the keys padded to one width."""
    pairs = [(str(k), fmt(v)) for k, v in pairs]
    width = max((len(k) for k, _ in pairs), default=0)
    return '\n'.join(f'{indent}{k.ljust(width)}  {v}'.rstrip() for k, v in pairs)


def p_value(p):
    """Format a p-value the way a verdict quotes it: 'p=0.43', 'p=3.1e-05' or 'p<1e-12'."""
    if p < 1e-12:
        return 'p<1e-12'
    if p >= 0.01:
        return f'p={p:.2f}'
    return f'p={p:.2g}'
