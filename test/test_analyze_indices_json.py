"""Tests for the pieces of the `indices --json` writer: deduplication, matrix text, output."""

import io
import json
import pathlib

from cmdf_ros.core.scenario import load_scenario
from cmdf_ros.tools import analyze
from cmdf_ros.tools.analyze import indices
from cmdf_ros.tools.analyze.cli import write_chunks
import numpy as np
import pytest

CV2D = str(pathlib.Path(__file__).resolve().parents[1] / 'config' / 'scenarios' / 'cv2d.yaml')
COMPACT = {'separators': (',', ':'), 'allow_nan': False}


def brute_first_rows(blocks, tag=None):
    """Return the first bit-identical member of each member, by a dictionary."""
    shape = blocks[0].shape[:-1]
    flat = [np.ascontiguousarray(B).reshape(int(np.prod(shape)), -1) for B in blocks]
    tags = [None] * len(flat[0]) if tag is None else np.ravel(tag).tolist()
    seen, out = {}, []
    for m in range(len(flat[0])):
        key = (tuple(F[m].tobytes() for F in flat), tags[m])
        out.append(seen.setdefault(key, m))
    return out


def test_first_rows_matches_brute_force():
    """Repeated members (with -0.0 and 0.0 told apart) map to their first occurrence."""
    rng = np.random.default_rng(3)
    pool = rng.standard_normal((5, 6))
    pool[1, 0], pool[2, 0] = 0.0, -0.0
    pool[2, 1:] = pool[1, 1:]
    picks = rng.integers(0, 5, (7, 4))
    base = pool[picks]                                   # (7, 4, 6)
    blocks = [base, base[..., ::-1][..., :3], np.zeros((10, 4, 2))[::-1][:7]]
    tag = np.broadcast_to(np.arange(4) % 2, (7, 4))
    for args in ((blocks,), (blocks, tag), ([base.reshape(28, 6)],)):
        assert indices._first_rows(*args).tolist() == brute_first_rows(*args)
    assert indices._first_rows([np.zeros((0, 3, 2))]).tolist() == []


def test_first_rows_survives_hash_collisions(monkeypatch):
    """With every weight 1, permuted rows collide in the hash; exact grouping takes over."""
    class Ones:
        def integers(self, low, high, size):
            return np.zeros(size, dtype=np.int64)

    monkeypatch.setattr(np.random, 'default_rng', lambda seed: Ones())
    rows = np.array([[1.0, 2.0], [2.0, 1.0], [1.0, 2.0], [2.0, 1.0], [3.0, 0.5]])
    assert indices._first_rows([rows]).tolist() == [0, 1, 0, 1, 4]
    assert indices._first_rows([rows], np.array([0, 0, 1, 0, 0])).tolist() == [0, 1, 2, 1, 4]


@pytest.mark.parametrize('n', [1, 2, 4])
def test_matrix_texts_are_json(n):
    """Each matrix's text is json.dumps of its list, symmetric or not, repeated or not."""
    rng = np.random.default_rng(n)
    X = rng.standard_normal((6, n, n)) * 10.0 ** rng.integers(-20, 20, (6, 1, 1))
    S = X + np.swapaxes(X, 1, 2)
    S[0, 0, 0] = -0.0
    S[1] = 1e16
    stack = np.concatenate([S, X, S[::-1], X[:2]])
    texts = indices._matrix_texts(stack)
    assert texts == [json.dumps(M.tolist(), **COMPACT) for M in stack]


def test_index_is_a_slice_when_it_can_be():
    """Arithmetic runs of indices select by a slice (a view), others by an array."""
    assert indices._index([0, 1, 2]) == slice(0, 3, 1)
    assert indices._index([4, 7, 10]) == slice(4, 11, 3)
    assert indices._index([5]) == slice(5, 6, 1)
    assert indices._index([]) == slice(0, 0)
    assert indices._index([1, 3, 4]).tolist() == [1, 3, 4]


@pytest.mark.parametrize('options', [
    {}, {'sensors': [1, 3, 5]}, {'sensors': [2, 4, 5], 'every': 3, 'last': 2},
    {'sensors': [6]}, {'every': 50}])
def test_json_is_the_document(options):
    """to_json is json.dumps(run_indices(...)) with compact separators, for any selection."""
    sc = load_scenario(CV2D)
    text = indices.IndicesJson(sc, 12, **options).to_json()
    assert text == json.dumps(indices.run_indices(sc, 12, **options), **COMPACT)


def test_non_finite_falls_back_to_null():
    """A number that is not finite makes the writer fall back to json.dumps(plain(...))."""
    sc = load_scenario(CV2D)
    doc = indices.IndicesJson(sc, 3)
    doc.entries.traces['sigma'][0] = float('nan')
    with pytest.raises(ValueError):
        doc._entry_texts()
    chunks = doc.json_chunks()
    assert len(chunks) == 1 and json.loads(chunks[0])['steps'][0]['k'] == 1


def test_write_chunks_as_print_would():
    """Through a binary buffer or as text, the stream gets the chunks and one newline."""
    chunks = [b'{"a":', b'[1.5,2]', b'}']
    binary = io.BytesIO()
    stream = io.TextIOWrapper(binary, encoding='utf-8')
    stream.write('before ')
    write_chunks(stream, iter(chunks))
    stream.flush()
    assert binary.getvalue() == b'before {"a":[1.5,2]}\n'
    for stream in (io.StringIO(), io.TextIOWrapper(io.BytesIO(), encoding='utf-16')):
        write_chunks(stream, iter(chunks))
        stream.flush()
        value = (stream.getvalue() if isinstance(stream, io.StringIO)
                 else stream.buffer.getvalue().decode('utf-16'))
        assert value == '{"a":[1.5,2]}\n'


def test_cli_streams_the_document(capsys):
    """The command writes the same document as to_json, then a newline."""
    assert analyze.main(['indices', CV2D, '--steps', '5', '--json']) == 0
    out = capsys.readouterr().out
    assert out == indices.IndicesJson(load_scenario(CV2D), 5).to_json() + '\n'
