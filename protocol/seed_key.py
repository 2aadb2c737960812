"""Seed and key: the interface of key functions, and the lab default.

A key function is any callable ``key_function(resource, seed) -> key`` taking the resource
being unlocked (:class:`~protocol.constants.Resource`, CAL_PAG or PGM) and the slave's
complete seed (bytes) and returning the key (1..255 bytes). The slave's backend holds the
matching check; a wrong key makes the slave answer ERR_ACCESS_LOCKED and disconnect.

The default, :func:`hmac_key_function`, is HMAC-SHA256 over the resource byte followed by
the seed, keyed with a secret shared by the board and the bench, truncated to 8 bytes. The
lab secret :data:`DEFAULT_SECRET` protects against accidents (flashing the wrong board from
a script), not against an attacker; a real board's vendor supplies its own function.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Callable

from protocol.constants import Resource
from protocol.errors import XcpArgumentError

__all__ = ["KeyFunction", "DEFAULT_SECRET", "hmac_key_function", "default_key_function"]

#: ``(resource, seed) -> key``
KeyFunction = Callable[[Resource, bytes], bytes]

#: The lab secret of the default key function.
DEFAULT_SECRET = b"fineseek-lab-key"


def hmac_key_function(secret: bytes = DEFAULT_SECRET, length: int = 8) -> KeyFunction:
    """Return a key function: HMAC-SHA256(secret, resource byte + seed)[:length]."""
    if not 1 <= length <= 32:
        raise XcpArgumentError(f"key length must be 1..32 bytes, got {length}")

    def key_function(resource: Resource, seed: bytes) -> bytes:
        digest = hmac.new(secret, bytes([int(resource)]) + bytes(seed), hashlib.sha256)
        return digest.digest()[:length]

    return key_function


#: The key function a :class:`~protocol.master.Master` uses unless given another.
default_key_function: KeyFunction = hmac_key_function()
