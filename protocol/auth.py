"""HMAC-SHA256 with the swarm key: signing, constant-time verification, and loading the key file safely."""
from __future__ import annotations

import functools
import hashlib
import hmac
import os
import stat
from pathlib import Path

MAC_BYTES = 32
MIN_KEY_BYTES = 32
MAX_KEY_FILE_BYTES = 4096


class SwarmKeyError(ValueError):
    """The swarm key or its file is unusable; the message says what to fix."""


def check_swarm_key(key: bytes) -> bytes:
    """Return `key` if it is long enough to sign with, else raise SwarmKeyError."""
    if not isinstance(key, bytes):
        raise TypeError(f"swarm key must be bytes, not {type(key).__name__}")
    if len(key) < MIN_KEY_BYTES:
        raise SwarmKeyError(f"swarm key is {len(key)} bytes; at least {MIN_KEY_BYTES} are required")
    return key


def sign(key: bytes, data: bytes) -> bytes:
    """The 32-byte HMAC-SHA256 of `data` under `key`.

    Not `hmac.digest`: that one-shot C path releases the GIL on every call, so while any other thread
    of the process computes (the perception thread's RDE), each message waits a whole switch interval
    (5 ms) to get the GIL back. An HMAC object keeps it for messages this small; a copy of one already
    keyed skips hashing the key's two blocks and building the object, a third of the cost.
    """
    mac = _keyed(key).copy()
    mac.update(data)
    return mac.digest()


@functools.lru_cache(maxsize=8)
def _keyed(key: bytes) -> hmac.HMAC:
    """An HMAC-SHA256 that has taken `key` and nothing else: only ever copied, never updated."""
    return hmac.new(key, digestmod=hashlib.sha256)


def verify(key: bytes, data: bytes, mac: bytes) -> bool:
    """True if `mac` is the HMAC of `data` under `key`, compared in constant time."""
    return hmac.compare_digest(sign(key, data), mac)


def load_swarm_key(path: str | os.PathLike[str]) -> bytes:
    """Read the swarm key (the file's raw bytes); refuse a file others can access or a key under 32 bytes.

    Create one with: head -c 32 /dev/urandom > swarm.key && chmod 600 swarm.key
    """
    file = Path(path)
    try:
        fd = os.open(file, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError as error:
        raise SwarmKeyError(f"cannot open swarm key file {file}: {error.strerror}") from error
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise SwarmKeyError(f"swarm key file {file} is not a regular file")
        if info.st_mode & 0o077:
            raise SwarmKeyError(
                f"swarm key file {file} has mode {stat.S_IMODE(info.st_mode):o}: group and others must "
                f"have no access (chmod 600 {file})"
            )
        if info.st_size > MAX_KEY_FILE_BYTES:
            raise SwarmKeyError(f"swarm key file {file} is {info.st_size} bytes; at most {MAX_KEY_FILE_BYTES}")
        with os.fdopen(fd, "rb", closefd=False) as handle:
            key = handle.read(MAX_KEY_FILE_BYTES + 1)
    finally:
        os.close(fd)
    try:
        return check_swarm_key(key)
    except SwarmKeyError as error:
        raise SwarmKeyError(f"swarm key file {file}: {error}") from None
