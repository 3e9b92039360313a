"""Swarm key: HMAC-SHA256 sign/verify, and a key file that others can read is refused."""
from __future__ import annotations

import hashlib
import hmac
import os
from pathlib import Path

import pytest

from protocol.auth import MIN_KEY_BYTES, SwarmKeyError, check_swarm_key, load_swarm_key, sign, verify


def _key_file(tmp_path: Path, content: bytes, mode: int = 0o600) -> Path:
    path = tmp_path / "swarm.key"
    path.write_bytes(content)
    path.chmod(mode)
    return path


def test_sign_is_hmac_sha256_and_verify_checks_it() -> None:
    key = os.urandom(32)
    assert sign(key, b"payload") == hmac.new(key, b"payload", hashlib.sha256).digest()
    assert verify(key, b"payload", sign(key, b"payload"))
    assert not verify(key, b"payload!", sign(key, b"payload"))
    assert not verify(os.urandom(32), b"payload", sign(key, b"payload"))
    assert not verify(key, b"payload", b"")


def test_the_kept_keyed_state_carries_nothing_from_one_message_or_key_to_the_next() -> None:
    keys = [os.urandom(32) for _ in range(12)]  # more keys than the cache keeps: some are keyed again
    for round_ in range(3):
        for number, key in enumerate(keys):
            data = f"message {number} of round {round_}".encode() * (round_ + 1)
            assert sign(key, data) == hmac.new(key, data, hashlib.sha256).digest()


def test_loads_a_private_key_file(tmp_path: Path) -> None:
    secret = os.urandom(48)
    assert load_swarm_key(_key_file(tmp_path, secret)) == secret


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o602, 0o666])
def test_refuses_a_key_file_others_can_access(tmp_path: Path, mode: int) -> None:
    with pytest.raises(SwarmKeyError, match="chmod 600"):
        load_swarm_key(_key_file(tmp_path, os.urandom(32), mode))


def test_refuses_a_short_key(tmp_path: Path) -> None:
    with pytest.raises(SwarmKeyError, match=f"at least {MIN_KEY_BYTES}"):
        load_swarm_key(_key_file(tmp_path, os.urandom(MIN_KEY_BYTES - 1)))
    with pytest.raises(SwarmKeyError):
        check_swarm_key(b"")


def test_refuses_missing_files_directories_and_symlinks(tmp_path: Path) -> None:
    with pytest.raises(SwarmKeyError, match="cannot open"):
        load_swarm_key(tmp_path / "absent.key")
    with pytest.raises(SwarmKeyError):
        load_swarm_key(tmp_path)
    target = _key_file(tmp_path, os.urandom(32))
    link = tmp_path / "link.key"
    link.symlink_to(target)
    with pytest.raises(SwarmKeyError):
        load_swarm_key(link)


def test_refuses_an_oversized_key_file(tmp_path: Path) -> None:
    with pytest.raises(SwarmKeyError, match="at most"):
        load_swarm_key(_key_file(tmp_path, os.urandom(5000)))
