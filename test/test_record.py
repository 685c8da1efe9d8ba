"""The record's writer (orjson) against its reader (Python's json): the same data, bit for bit."""

import math

from cmdf_ros.protocol.record import read_record
from cmdf_ros.protocol.record import RecordWriter
import numpy as np
import pytest


def test_the_record_written_with_orjson_reads_back_with_json_bit_for_bit(tmp_path):
    """Python's json reads the writer's lines: the same doubles; NaN and infinities null."""
    rng = np.random.default_rng(3)
    values = list(rng.standard_normal(50) * 10.0 ** rng.integers(-300, 300, 50))
    values += [5e-324, 1e-5, 0.1, 1 / 3, 2.0 ** 60, -0.0, 1e22, 123456789.0]
    rows = [{'k': 1, 'v': values, 'm': np.float64(0.25), 'n': {'1': [[1.5]]}, 's': 'Σ <= Σ^f'},
            {'k': 2, 'bad': [math.nan, math.inf, -math.inf]}]
    path = tmp_path / 'r.jsonl'
    w = RecordWriter(str(path))
    for row in rows:
        w.write(row)
    w.close()
    back = read_record(str(path))
    assert [float(v).hex() for v in back[0]['v']] == [float(v).hex() for v in values]
    assert back[0]['m'] == 0.25 and back[0]['n'] == {'1': [[1.5]]} and back[0]['s'] == 'Σ <= Σ^f'
    assert back[1] == {'k': 2, 'bad': [None, None, None]}
    assert path.read_bytes().count(b'\n') == 2


def test_numpy_arrays_in_a_row_are_written_as_their_lists(tmp_path):
    """Arrays (contiguous or not, any shape) read back as tolist() gives; NaN as null."""
    rng = np.random.default_rng(4)
    A = rng.standard_normal((3, 4, 4))
    row = {'a': A[1], 'view': A[1].T, 'column': A[:, 0, 2], 'int': np.arange(3),
           'nan': np.array([1.0, np.nan]), 'none': None}
    assert not row['view'].flags.c_contiguous
    path = tmp_path / 'r.jsonl'
    w = RecordWriter(str(path))
    w.write(row)
    w.close()
    back = read_record(str(path))[0]
    for key in ('a', 'view', 'column', 'int'):
        assert back[key] == row[key].tolist(), key
    assert back['nan'] == [1.0, None] and back['none'] is None
    w = RecordWriter(str(tmp_path / 's.jsonl'))
    try:
        with pytest.raises(TypeError, match='not JSON serializable'):
            w.write({'x': object()})
    finally:
        w.close()
