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
import os
from collections.abc import Callable

from protocol.constants import Resource
from protocol.errors import XcpArgumentError

__all__ = ["KeyFunction", "DEFAULT_SECRET", "hmac_key_function", "default_key_function",
           "load_key_library", "KeyLibraryError"]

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


class KeyLibraryError(XcpArgumentError):
    """A seed/key library that cannot be loaded, lacks the function, or refuses a seed."""


#: the function a vendor's seed/key library exports (the CANape convention)
KEY_LIBRARY_FUNCTION = "XCP_ComputeKeyFromSeed"
#: the key buffer handed to the library, bytes
KEY_CAPACITY = 255


def load_key_library(path: str | os.PathLike) -> KeyFunction:
    """A key function that calls a vendor's seed/key shared library (``.so``/``.dll``).

    The library exports the CANape convention's function::

        unsigned int XCP_ComputeKeyFromSeed(unsigned char privilege, unsigned char seed_len,
                                            const unsigned char *seed,
                                            unsigned char *key_len,  /* in: capacity,
                                                                        out: length */
                                            unsigned char *key);     /* 0 on success */

    ``privilege`` is the resource being unlocked (:class:`~protocol.constants.Resource`).

    Parameters
    ----------
    path : str or Path
        The library file.

    Returns
    -------
    KeyFunction
        ``(resource, seed) -> key``.

    Raises
    ------
    KeyLibraryError
        The file cannot be loaded as a shared library or does not export the function (now),
        or the function refuses a seed or returns no key (when it is called).
    """
    import ctypes

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise KeyLibraryError(f"key library {path}: no such file")
    try:
        lib = ctypes.CDLL(os.path.abspath(path))
    except OSError as exc:
        raise KeyLibraryError(f"key library {path}: cannot be loaded ({exc})") from None
    try:
        compute = getattr(lib, KEY_LIBRARY_FUNCTION)
    except AttributeError:
        raise KeyLibraryError(f"key library {path} does not export "
                              f"{KEY_LIBRARY_FUNCTION}") from None
    uchar_p = ctypes.POINTER(ctypes.c_ubyte)
    compute.argtypes = [ctypes.c_ubyte, ctypes.c_ubyte, uchar_p, uchar_p, uchar_p]
    compute.restype = ctypes.c_uint
    name = os.path.basename(path)

    def key_function(resource: Resource, seed: bytes) -> bytes:
        seed = bytes(seed)
        if not 1 <= len(seed) <= 255:
            raise KeyLibraryError(f"key library {name}: a seed of {len(seed)} bytes")
        seed_buf = (ctypes.c_ubyte * len(seed)).from_buffer_copy(seed)
        key_buf = (ctypes.c_ubyte * KEY_CAPACITY)()
        key_len = ctypes.c_ubyte(KEY_CAPACITY)
        status = compute(int(resource), len(seed), seed_buf, ctypes.byref(key_len), key_buf)
        if status != 0:
            raise KeyLibraryError(f"key library {name}: {KEY_LIBRARY_FUNCTION} refused the "
                                  f"seed for {Resource(int(resource)).name} (status {status})")
        if not 1 <= key_len.value <= KEY_CAPACITY:
            raise KeyLibraryError(f"key library {name}: {KEY_LIBRARY_FUNCTION} returned a "
                                  f"key of {key_len.value} bytes")
        return bytes(key_buf[:key_len.value])

    key_function.__name__ = f"key_library[{name}]"
    return key_function
