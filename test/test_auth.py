"""
Authenticated traffic (codec.auth): what a tag binds, and the key file checks.

The tag is checked against an independent HMAC-SHA256 computed here with the standard
library from the documented input (run id, 0, topic, 0, the bytes before the tag).
"""

import hashlib
import hmac
import os
import stat

from cmdf_ros import codec
from cmdf_ros.codec import auth
import numpy as np
import pytest

KEY = bytes(range(32))
COUNTERS = dict.fromkeys(codec.COUNTER_NAMES, 0)


def _consensus(tagged=True):
    return codec.ConsensusCodec(2, 3, tagged=tagged).encode_raw(4, 1, 2, np.eye(2),
                                                                np.ones(2))


def test_tag_is_the_documented_hmac():
    """sign() writes HMAC-SHA256(key, run || 0 || topic || 0 || body) into the last 32 bytes."""
    raw = _consensus()
    signed = auth.Signer(KEY, 'run-7').sign('/s2/consensus', raw)
    body = raw[:-32]
    expected = hmac.new(KEY, b'run-7\0/s2/consensus\0' + body, hashlib.sha256).digest()
    assert signed == body + expected and len(signed) == len(raw)
    assert raw[-32:] == bytes(32)


def test_verify_binds_key_run_topic_and_payload():
    """Another key, run id or topic, a changed byte, a cut message: all rejected."""
    s = auth.Signer(KEY, 'run-7')
    signed = s.sign('/s2/consensus', _consensus())
    assert s.verify('/s2/consensus', signed)
    assert not auth.Signer(bytes(32), 'run-7').verify('/s2/consensus', signed)
    assert not auth.Signer(KEY, 'run-8').verify('/s2/consensus', signed)
    assert not s.verify('/s3/consensus', signed)
    assert not s.verify('/ns/s2/consensus', signed)
    for at in (0, 40, len(signed) - 40, len(signed) - 1):
        bad = bytearray(signed)
        bad[at] ^= 1
        assert not s.verify('/s2/consensus', bytes(bad)), at
    assert not s.verify('/s2/consensus', signed[:32])
    assert not s.verify('/s2/consensus', _consensus(tagged=False))


def test_tagged_codecs_decode_and_ignore_the_tag():
    """A tagged message decodes to the same values; its tag bytes may be any bytes (NaN)."""
    s = auth.Signer(KEY)
    enc = codec.EstimateCodec(2, 3, 1, tagged=True)
    raw = enc.encode_raw(5, 2, 1.5, np.array([1.0, 2.0]), np.eye(2), COUNTERS,
                         y=np.array([0.5]), innovation=np.array([0.1]),
                         innovation_cov=np.eye(1))
    # A tag of NaN patterns must not make the message 'not finite'.
    nan_tag = raw[:-32] + np.full(4, np.nan).tobytes()
    for msg in (s.sign('/s2/estimate', raw), nan_tag):
        est = enc.decode(msg, 2)
        assert est.step == 5 and est.x.tolist() == [1.0, 2.0] and est.y.tolist() == [0.5]
    m = codec.MeasurementCodec(2, 3, tagged=True)
    assert m.decode(s.sign('/s3/measurement', m.encode_raw(9, [1.0, 2.0]))).y.tolist() == [1, 2]
    # An untagged message is not a tagged layout (and the reverse).
    with pytest.raises(codec.CodecError):
        codec.MeasurementCodec(2, 3).decode(m.encode_raw(9, [1.0, 2.0]))
    msg = codec.ConsensusCodec(2, 3, tagged=True).encode(4, 1, 2, np.eye(2), np.ones(2))
    assert codec.identify(msg) == 'consensus'
    assert codec.describe(msg)['tag'] == '00' * 32


def test_key_files(tmp_path):
    """make_key writes 32 random bytes, mode 0600; load_key refuses what is unsafe or short."""
    path = tmp_path / 'k'
    key = auth.make_key(str(path))
    assert len(key) == auth.KEY_BYTES and path.read_bytes() == key
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert auth.load_key(str(path)) == key
    assert auth.make_key(str(tmp_path / 'k2')) != key
    with pytest.raises(FileExistsError):
        auth.make_key(str(path))
    os.chmod(path, 0o640)
    with pytest.raises(auth.AuthKeyError, match='readable by others'):
        auth.load_key(str(path))
    short = tmp_path / 's'
    short.write_bytes(b'x' * 8)
    short.chmod(0o600)
    with pytest.raises(auth.AuthKeyError, match='8 bytes, at least 16'):
        auth.load_key(str(short))
    with pytest.raises(auth.AuthKeyError, match='cannot read'):
        auth.load_key(str(tmp_path / 'missing'))
    assert auth.new_run_id() != auth.new_run_id()
    # Not a number to ROS's parameter parser: a string parameter must stay a string.
    import yaml
    assert all(isinstance(yaml.safe_load(auth.new_run_id()), str) for _ in range(200))
