"""The coefficient image: a controller in the board's fixed-point format (a
:class:`~protocol.dsp_format.FixedPointController`) as the board stores it on its calibration
RAM page and in its flash banks.

Layout (little endian, version 1; offsets in bytes, ``S = fmt.max_sections``)::

    0    magic            4 s   b"FSCI"
    4    version          u2    IMAGE_VERSION
    6    header_size      u2    HEADER_SIZE (64)
    8    format_name      16 s  ASCII, NUL padded (e.g. b"FSQ29-DF1")
    24   coef_bits        u1    the integer format's numbers (boardspec.BoardFormat)
    25   coef_frac        u1
    26   shift_min        i1
    27   shift_max        i1
    28   max_sections     u1    S: number of section slots that follow
    29   gain_frac        u1
    30   signal_frac      u1
    31   acc_bits         u1
    32   dac_bits         u1
    33   (reserved)       3     zero
    36   loop_rate_hz     u4    the rate the coefficients were discretized at, Hz
    40   section_count    u1    sections in use, 1..S
    41   (reserved)       3     zero
    44   gain             i4    gain register, gain_frac fractional bits
    48   (reserved)       16    zero
    64   coefficients     i4[S][5]   b0 b1 b2 a1 a2 per slot, coef_frac fractional bits
    64+20S shifts         i1[S]      numerator shift per slot
    ...  (padding)        to a multiple of 4, zero
    N-4  crc32            u4    zlib.crc32 of bytes [0, N-4)

The image size ``N`` depends only on ``max_sections`` (152 bytes for the default 4), so the
calibration page and the flash banks hold it at fixed addresses. Slots past
``section_count`` must hold the identity section (``b = (2**coef_frac, 0, 0)``, ``a = 0``,
shift 0): an image never carries coefficients the board does not run.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from boardspec import DEFAULT_BOARD, BoardFormat
from protocol.dsp_format import FixedPointController, FormatError
from protocol.errors import DataError

MAGIC = b"FSCI"
IMAGE_VERSION = 1
HEADER_SIZE = 64
FORMAT_NAME_SIZE = 16

# struct layout of the fixed 64-byte header
_HEADER = struct.Struct("<4sHH16sBBbbBBBBB3xIB3xi16x")
assert _HEADER.size == HEADER_SIZE

#: byte offsets of the header fields (the memory map and the A2L export place items by them)
OFFSETS = {
    "magic": 0, "version": 4, "header_size": 6, "format_name": 8,
    "coef_bits": 24, "coef_frac": 25, "shift_min": 26, "shift_max": 27, "max_sections": 28,
    "gain_frac": 29, "signal_frac": 30, "acc_bits": 31, "dac_bits": 32,
    "loop_rate_hz": 36, "section_count": 40, "gain": 44, "coefficients": HEADER_SIZE,
}


class ImageError(DataError):
    """A coefficient image is malformed, corrupt or for another board (the message says which)."""


def coefficients_offset() -> int:
    """Byte offset of the coefficient table."""
    return HEADER_SIZE


def shifts_offset(max_sections: int) -> int:
    """Byte offset of the shift table for ``max_sections`` slots."""
    return HEADER_SIZE + 20 * max_sections


def crc_offset(max_sections: int) -> int:
    """Byte offset of the CRC-32 word for ``max_sections`` slots."""
    end = shifts_offset(max_sections) + max_sections
    return (end + 3) & ~3


def image_size(fmt: BoardFormat = DEFAULT_BOARD) -> int:
    """Size in bytes of an image for ``fmt`` (152 for the default format)."""
    return crc_offset(fmt.max_sections) + 4


@dataclass(frozen=True)
class CoefficientImage:
    """A decoded, validated image.

    Attributes
    ----------
    controller : FixedPointController
        The sections in use, their shifts and the gain register, in ``controller.fmt``.
    loop_rate_hz : int
        The loop rate the coefficients were discretized at, Hz.
    version : int
        Image format version.
    crc32 : int
        The image's CRC-32 (zlib) word.
    """

    controller: FixedPointController
    loop_rate_hz: int
    version: int
    crc32: int


def pack(controller: Any, loop_rate_hz: float) -> bytes:
    """Pack ``controller`` into an image for a board running at ``loop_rate_hz``.

    Parameters
    ----------
    controller : FixedPointController or any controller in the board's format
        ``sections``, ``shifts``, ``gain`` and ``fmt`` (a :class:`boardspec.BoardFormat`), e.g.
        design's ``QuantizedController``; its ``fmt`` fixes the header's format numbers and the
        slot count.
    loop_rate_hz : float
        Loop rate in Hz; must be a positive integer number of hertz below 2**32.

    Returns
    -------
    bytes
        ``image_size(controller.fmt)`` bytes ending with the CRC-32.

    Raises
    ------
    ImageError
        If the format name does not fit, or the loop rate is not a positive whole number of Hz.
    FormatError
        If the controller does not fit its format.
    """
    if isinstance(controller, FixedPointController):
        controller.validate()
    else:  # built (and validated) from the same integers
        controller = FixedPointController(controller.sections, controller.shifts,
                                          controller.gain, controller.fmt)
    fmt = controller.fmt
    name = fmt.name.encode("ascii", errors="strict")
    if not 0 < len(name) <= FORMAT_NAME_SIZE:
        raise ImageError(f"format name {fmt.name!r} must be 1..{FORMAT_NAME_SIZE} ASCII bytes")
    rate = float(loop_rate_hz)
    if not (rate > 0 and rate == int(rate) and rate < 2**32):
        raise ImageError(f"loop rate {loop_rate_hz!r} Hz is not a positive whole number of Hz")
    n, slots = controller.n_sections, fmt.max_sections
    coefs = np.zeros((slots, 5), dtype="<i4")
    coefs[:, 0] = fmt.one
    coefs[:n] = controller.sections
    shifts = np.zeros(slots, dtype="<i1")
    shifts[:n] = controller.shifts
    header = _HEADER.pack(
        MAGIC, IMAGE_VERSION, HEADER_SIZE, name,
        fmt.coef_bits, fmt.coef_frac, fmt.shift_min, fmt.shift_max, fmt.max_sections,
        fmt.gain_frac, fmt.signal_frac, fmt.acc_bits, fmt.dac_bits,
        int(rate), n, controller.gain,
    )
    body = bytearray(header + coefs.tobytes() + shifts.tobytes())
    body.extend(b"\x00" * (crc_offset(slots) - len(body)))
    return bytes(body) + struct.pack("<I", zlib.crc32(body))


def read_format(data: bytes) -> BoardFormat:
    """Decode the integer format an image's header declares (magic, version and sizes
    checked); the fields a header does not carry (converters, timing) are the defaults.

    Raises
    ------
    ImageError
        On a short buffer, a wrong magic, an unsupported version or a wrong header size.
    """
    data = bytes(data)
    if len(data) < HEADER_SIZE:
        raise ImageError(f"image is {len(data)} bytes, shorter than its {HEADER_SIZE}-byte header")
    (magic, version, header_size, name, coef_bits, coef_frac, shift_min, shift_max, max_sections,
     gain_frac, signal_frac, acc_bits, dac_bits, _rate, _n, _gain) = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ImageError(f"bad magic {magic!r}: not a coefficient image (expected {MAGIC!r})")
    if version != IMAGE_VERSION:
        raise ImageError(f"image format version {version} is not supported "
                         f"(this software reads version {IMAGE_VERSION})")
    if header_size != HEADER_SIZE:
        raise ImageError(f"header size {header_size} bytes, expected {HEADER_SIZE}")
    if max_sections < 1:
        raise ImageError("header declares 0 section slots")
    try:
        text = name.rstrip(b"\x00").decode("ascii")
    except UnicodeDecodeError:
        raise ImageError("format name is not ASCII") from None
    if not text or b"\x00" in name.rstrip(b"\x00"):
        raise ImageError("format name is empty or has embedded NUL bytes")
    return BoardFormat(name=text, coef_bits=coef_bits, coef_frac=coef_frac, shift_min=shift_min,
                     shift_max=shift_max, max_sections=max_sections, gain_frac=gain_frac,
                     signal_frac=signal_frac, acc_bits=acc_bits, dac_bits=dac_bits)


def unpack(data: bytes, expected_format: BoardFormat | None = None,
           expected_loop_rate_hz: float | None = None) -> CoefficientImage:
    """Decode and validate an image.

    Parameters
    ----------
    data : bytes
        The image; trailing bytes past its size are ignored (a page or a flash bank is larger
        than the image it holds).
    expected_format : boardspec.BoardFormat, optional
        The board's format; the header must declare exactly its integer format, and the
        decoded controller is in it (converters and timing included).
    expected_loop_rate_hz : float, optional
        The board's loop rate, Hz; the header must declare it.

    Returns
    -------
    CoefficientImage

    Raises
    ------
    ImageError
        Naming the first problem found: size, magic, version, format numbers, loop rate,
        CRC, section count, reserved bytes, unused slots, coefficient or shift ranges.
    """
    data = bytes(data)
    fmt = read_format(data)
    size = image_size(fmt)
    if len(data) < size:
        raise ImageError(f"image is {len(data)} bytes; its header implies {size}")
    data = data[:size]
    if expected_format is not None:
        diff = fmt.integer_differences(expected_format)
        if diff:
            raise ImageError("image is for another DSP format: " + ", ".join(diff))
        fmt = expected_format
    crc_stored = struct.unpack_from("<I", data, size - 4)[0]
    crc = zlib.crc32(data[:size - 4])
    if crc != crc_stored:
        raise ImageError(f"CRC-32 mismatch: stored 0x{crc_stored:08X}, computed 0x{crc:08X}")
    fields = _HEADER.unpack_from(data)
    rate, n, gain = fields[13], fields[14], fields[15]
    if rate == 0:
        raise ImageError("loop rate is 0 Hz")
    if expected_loop_rate_hz is not None and rate != expected_loop_rate_hz:
        raise ImageError(f"image was discretized at {rate} Hz; the board runs at "
                         f"{expected_loop_rate_hz:g} Hz")
    slots = fmt.max_sections
    if not 1 <= n <= slots:
        raise ImageError(f"section count {n} outside 1..{slots}")
    if any(data[33:36]) or any(data[41:44]) or any(data[48:HEADER_SIZE]):
        raise ImageError("reserved header bytes are not zero")
    s_off = shifts_offset(slots)
    if any(data[s_off + slots:size - 4]):
        raise ImageError("padding after the shift table is not zero")
    coefs = np.frombuffer(data, dtype="<i4", count=5 * slots, offset=HEADER_SIZE)
    coefs = coefs.reshape(slots, 5).astype(np.int64)
    shifts = np.frombuffer(data, dtype="<i1", count=slots, offset=s_off).astype(np.int64)
    identity = np.array([fmt.one, 0, 0, 0, 0])
    for i in range(n, slots):
        if not (np.array_equal(coefs[i], identity) and shifts[i] == 0):
            raise ImageError(f"unused section slot {i} is not the identity section")
    try:
        controller = FixedPointController(coefs[:n], shifts[:n], gain, fmt)
    except FormatError as exc:
        raise ImageError(f"image does not fit its format: {exc}") from None
    return CoefficientImage(controller=controller, loop_rate_hz=int(rate),
                            version=IMAGE_VERSION, crc32=crc)


def validate(data: bytes, expected_format: BoardFormat | None = None,
             expected_loop_rate_hz: float | None = None) -> str | None:
    """``None`` if ``data`` is a valid image (see :func:`unpack`), else the reason, one line."""
    try:
        unpack(data, expected_format, expected_loop_rate_hz)
    except ImageError as exc:
        return str(exc)
    return None
