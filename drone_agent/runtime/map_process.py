"""The map worker process: `python -m drone_agent.runtime.map_process` runs runtime/map_worker.py's loop.

It refuses OpenSSL before anything is imported. The worker hashes only with BLAKE2, which hashlib
builds in, and opens no TLS connection, yet hashlib's `_hashlib` and asyncio's `ssl` (asyncio is
imported for the agent's end of the pipe) loaded libcrypto and libssl: 5 MB of its resident memory
(37 -> 32 MB after its imports).
"""
import sys

# None in sys.modules makes an import fail: hashlib falls back to its own BLAKE2 and SHA-2, asyncio
# runs without TLS.
sys.modules.setdefault("_hashlib", None)  # type: ignore[assignment]
sys.modules.setdefault("ssl", None)  # type: ignore[assignment]

from drone_agent.runtime.map_worker import main  # noqa: E402  (after the refusals)

if __name__ == "__main__":
    main()
