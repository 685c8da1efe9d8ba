"""
Authenticated traffic: an HMAC-SHA256 tag on every measurement, consensus and estimate message.

The Fast DDS of the PyPI wheels has no DDS Security (no SROS2), so anyone on the domain could
publish well-formed messages on a sensor's topics and steer the estimates. With a network key
(a file of random bytes every node reads; cmdf-launch makes one per run, mode 0600), a tagged
message (`Layout.resolve(tagged=True)`: its last segment is 32 bytes) carries

    tag = HMAC-SHA256(key, run_id || 0 || topic || 0 || the serialized message up to the tag)

so the tag covers the topic (a message moved to another sensor's topic fails), the run (one
captured from an earlier run fails, even with the same key) and the header and payload (step,
round, sender, values). A replay within the run carries a valid tag and is stale or a
duplicate for the protocol, which never uses it twice. Receivers check the tag before they
decode (`Signer.verify`); what fails is counted ``forged`` and dropped.
"""

import hashlib
import hmac
import os
import secrets
import stat

from .wire import TAG_BYTES

KEY_BYTES = 32
MIN_KEY_BYTES = 16


class AuthKeyError(ValueError):
    """A key file that cannot be used (the message names the file and why)."""


class Signer:
    """Sign and verify tagged serialized messages with one network key and run id."""

    def __init__(self, key, run_id=''):
        """`key` bytes (at least MIN_KEY_BYTES), `run_id` a string every node agrees on."""
        if len(key) < MIN_KEY_BYTES:
            raise AuthKeyError(f'the key has {len(key)} bytes, at least {MIN_KEY_BYTES} needed')
        self._key = bytes(key)
        self._run = run_id.encode('utf-8') + b'\0'
        self._cache = {}

    def _context(self, topic):
        """Return an HMAC object already fed with run id and topic (copied per message)."""
        ctx = self._cache.get(topic)
        if ctx is None:
            ctx = hmac.new(self._key, self._run + topic.encode('utf-8') + b'\0', hashlib.sha256)
            self._cache[topic] = ctx
        return ctx

    def tag(self, topic, body):
        """Return the 32-byte tag of a message body (everything before the tag) on `topic`."""
        h = self._context(topic).copy()
        h.update(body)
        return h.digest()

    def sign(self, topic, raw):
        """Return tagged serialized bytes `raw` (its last 32 bytes zeros) with the tag set."""
        body = memoryview(raw)[:-TAG_BYTES]
        return bytes(body) + self.tag(topic, body)

    def verify(self, topic, raw):
        """Return whether serialized bytes carry the right tag for `topic` (False if too short)."""
        if len(raw) <= TAG_BYTES:
            return False
        view = memoryview(raw)
        return hmac.compare_digest(self.tag(topic, view[:-TAG_BYTES]), view[-TAG_BYTES:])


def load_key(path):
    """
    Return the key bytes of a key file; AuthKeyError naming the file and what is wrong.

    The file must be readable, hold at least MIN_KEY_BYTES bytes, and not be readable by
    group or others (it is a shared secret).
    """
    try:
        info = os.stat(path)
        with open(path, 'rb') as f:
            key = f.read()
    except OSError as err:
        raise AuthKeyError(f'{path}: cannot read the key file ({err.strerror or err})') from None
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise AuthKeyError(f'{path}: the key file is readable by others (mode '
                           f'{stat.S_IMODE(info.st_mode):04o}); chmod 600 it')
    if len(key) < MIN_KEY_BYTES:
        raise AuthKeyError(f'{path}: the key file has {len(key)} bytes, at least '
                           f'{MIN_KEY_BYTES} needed')
    return key


def make_key(path):
    """Write a new random key (KEY_BYTES) to `path` with mode 0600; return the bytes."""
    key = secrets.token_bytes(KEY_BYTES)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, 'wb') as f:
        f.write(key)
    return key


def new_run_id():
    """
    Return a fresh random run id: 'run-' and 16 hex digits.

    Never digits alone: `-p run_id:=2232160401918694` is read by ROS as an integer, and the
    nodes refuse it (it happened in CI, once in some thousand runs).
    """
    return 'run-' + secrets.token_hex(8)
