"""The checksums of XCP's BUILD_CHECKSUM, defined once: the master verifies with them, the
emulated board's slave builds them.

ASAM XCP Part 2 (BUILD_CHECKSUM) names nine types and one left to the vendor:

============================  ==========================================================
type                          value
============================  ==========================================================
``XCP_ADD_11``                sum of the bytes, modulo 2**8
``XCP_ADD_12``                sum of the bytes, modulo 2**16
``XCP_ADD_14``                sum of the bytes, modulo 2**32
``XCP_ADD_22``                sum of the 16-bit words, modulo 2**16 (block: whole words)
``XCP_ADD_24``                sum of the 16-bit words, modulo 2**32 (block: whole words)
``XCP_ADD_44``                sum of the 32-bit words, modulo 2**32 (block: whole words)
``XCP_CRC_16``                CRC-16 (poly 0x8005, init 0, reflected, CRC-16/ARC)
``XCP_CRC_16_CITT``           CRC-16-CCITT (poly 0x1021, init 0xFFFF, not reflected,
                              CRC-16/CCITT-FALSE; the standard spells it CITT)
``XCP_CRC_32``                CRC-32 (poly 0x04C11DB7, reflected, zlib's)
``XCP_USER_DEFINED``          the vendor's own function: not computable here
============================  ==========================================================

Words are read in the slave's byte order (Intel for every board fineseek speaks to, so
little endian by default). A block of a word-sum type must hold whole words; the slave
refuses any other size.

Examples
--------
>>> from protocol.constants import ChecksumType
>>> hex(compute(ChecksumType.XCP_CRC_16_CITT, b"123456789"))
'0x29b1'
>>> element_size(ChecksumType.XCP_ADD_44)
4
"""

from __future__ import annotations

import zlib

from protocol.constants import ChecksumType
from protocol.errors import XcpArgumentError

__all__ = ["NAMES", "compute", "element_size", "result_bits", "parse_type", "checksum_name",
           "TYPES"]

#: every computable type (all but XCP_USER_DEFINED)
TYPES: tuple[ChecksumType, ...] = tuple(t for t in ChecksumType
                                        if t != ChecksumType.XCP_USER_DEFINED)

#: the standard's names (as the A2L's CHECKSUM block writes them), by type
NAMES: dict[ChecksumType, str] = {t: t.name for t in ChecksumType}

# (element bytes, result bits) of the additive types
_ADD = {
    ChecksumType.XCP_ADD_11: (1, 8), ChecksumType.XCP_ADD_12: (1, 16),
    ChecksumType.XCP_ADD_14: (1, 32), ChecksumType.XCP_ADD_22: (2, 16),
    ChecksumType.XCP_ADD_24: (2, 32), ChecksumType.XCP_ADD_44: (4, 32),
}


def _crc16_table(poly: int, reflected: bool) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        if reflected:
            rpoly = int(f"{poly:016b}"[::-1], 2)
            crc = byte
            for _ in range(8):
                crc = (crc >> 1) ^ rpoly if crc & 1 else crc >> 1
        else:
            crc = byte << 8
            for _ in range(8):
                crc = ((crc << 1) ^ poly) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC16_ARC = _crc16_table(0x8005, reflected=True)
_CRC16_CCITT = _crc16_table(0x1021, reflected=False)


def _crc16_arc(data: bytes) -> int:
    crc = 0x0000
    table = _CRC16_ARC
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


def _crc16_ccitt(data: bytes) -> int:
    crc = 0xFFFF
    table = _CRC16_CCITT
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


def checksum_name(kind: int) -> str:
    """The standard's name of checksum type ``kind`` (``0x..`` for an unknown number)."""
    try:
        return ChecksumType(kind).name
    except ValueError:
        return f"0x{int(kind):02X}"


def parse_type(value: int | str | ChecksumType) -> ChecksumType:
    """A checksum type from its number or its standard name (``"XCP_CRC_16_CITT"``).

    Raises
    ------
    XcpArgumentError
        An unknown type, or ``XCP_USER_DEFINED`` (a vendor function fineseek cannot compute).
    """
    try:
        kind = ChecksumType[value.strip().upper()] if isinstance(value, str) \
            else ChecksumType(int(value))
    except (KeyError, ValueError):
        raise XcpArgumentError(
            f"checksum type {value!r} is not one of XCP's: "
            + ", ".join(t.name for t in TYPES)) from None
    if kind == ChecksumType.XCP_USER_DEFINED:
        raise XcpArgumentError("checksum type XCP_USER_DEFINED (a vendor's own function) "
                               "cannot be computed by fineseek; the board must build one of "
                               + ", ".join(t.name for t in TYPES))
    return kind


def element_size(kind: int) -> int:
    """Bytes per summed element of ``kind``: 2 or 4 for the word sums, else 1 (any block
    size is valid)."""
    return _ADD.get(ChecksumType(kind), (1, 0))[0]


def result_bits(kind: int) -> int:
    """Bits of the value ``kind`` builds: 8, 16 or 32 (how likely two blocks share it)."""
    kind = ChecksumType(kind)
    if kind in _ADD:
        return _ADD[kind][1]
    return 32 if kind in (ChecksumType.XCP_CRC_32, ChecksumType.XCP_USER_DEFINED) else 16


def compute(kind: int, data: bytes, byteorder: str = "little") -> int:
    """The BUILD_CHECKSUM value of ``data`` for checksum type ``kind``.

    Parameters
    ----------
    kind : int or ChecksumType
        One of :data:`TYPES`.
    data : bytes
        The block; for a word sum a whole number of words.
    byteorder : {"little", "big"}
        The slave's byte order (how the word sums read their words).

    Raises
    ------
    XcpArgumentError
        ``XCP_USER_DEFINED``, an unknown type, or a block that is not a whole number of
        words for a word sum.
    """
    kind = parse_type(kind)
    data = bytes(data)
    if kind == ChecksumType.XCP_CRC_32:
        return zlib.crc32(data) & 0xFFFFFFFF
    if kind == ChecksumType.XCP_CRC_16:
        return _crc16_arc(data)
    if kind == ChecksumType.XCP_CRC_16_CITT:
        return _crc16_ccitt(data)
    size, bits = _ADD[kind]
    if len(data) % size:
        raise XcpArgumentError(f"{kind.name} sums {size}-byte words: a block of "
                               f"{len(data)} bytes is not a whole number of them")
    if size == 1:
        total = sum(data)
    else:
        total = sum(int.from_bytes(data[i:i + size], byteorder)  # type: ignore[arg-type]
                    for i in range(0, len(data), size))
    return total & ((1 << bits) - 1)
