"""The board's memory map, defined once: every segment and every item the XCP master can address.

The emulated board serves exactly this map, the master reads and writes by the names below,
and :mod:`protocol.a2l` exports it as an A2L file for other XCP tools. A real board that runs
its own XCP slave is driven by describing its map the same way (see docs/board.md).

Addresses are XCP addresses (address extension 0, byte granularity, Intel byte order).
Every item is a numpy dtype (little endian) times a count, with its unit (SI), its limits,
its access (``'R'`` or ``'RW'``) and the segment ("page") it lives in.
"""

from __future__ import annotations

import enum
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from boardspec import DEFAULT_BOARD
from protocol import image
from protocol.errors import DataError


class MemoryMapError(DataError):
    """An unknown item or segment name, or an address no item covers."""


# ----------------------------------------------------------------------------------------------
# Enumerations the registers take (their integer values are part of the board's interface)


class Mode(enum.IntEnum):
    """``mode`` register: what the loop does during the next capture."""

    IDLE = 0        # loop open, u_f = 0
    REGULATE = 1    # loop closed, v_r = 0
    SEEK = 2        # loop closed, v_r follows the seek profile over seek_tracks tracks
    INJECT = 3      # loop closed, v_r = 0, sine added to the velocity error (paper Fig. 6)
    OPENLOOP = 4    # loop open, u_f driven by a sine (injection frequency, amplitude in volts)


class Channel(enum.IntFlag):
    """``capture_channels`` bits; the capture buffer holds enabled channels in this order."""

    VM = 1      # v_m ADC code
    UF = 2      # u_f ADC code
    VR = 4      # reference velocity, in v_m ADC LSB
    INJ = 8     # injection, in v_m ADC LSB


class Status(enum.IntFlag):
    """``capture_status`` bits."""

    BUSY = 1    # a capture is running; setup registers and the capture buffer are locked
    DONE = 2    # the capture buffer holds a complete capture
    ERROR = 4   # the last capture failed; capture_error says why


class CaptureError(enum.IntEnum):
    """``capture_error`` register: why the last capture failed."""

    NONE = 0
    IMAGE_INVALID = 1    # the calibration page the loop runs from does not hold a valid image
    SETUP = 2            # channels x samples exceed the buffer, or another setup conflict
    INTERNAL = 3         # the physics model raised (see the board's log)


class Control(enum.IntEnum):
    """``capture_control`` register: write START to run a capture."""

    NONE = 0
    START = 1


class ControllerSource(enum.IntEnum):
    """``controller_source`` / ``boot_source``: where the running controller came from."""

    RAM = 0       # the working image on the calibration RAM page
    BANK_A = 1    # flash bank A
    BANK_B = 2    # flash bank B
    FACTORY = 3   # the factory controller in ROM (no valid flash bank)


CHANNEL_ORDER = (Channel.VM, Channel.UF, Channel.VR, Channel.INJ)
CHANNEL_NAMES = {Channel.VM: "vm", Channel.UF: "uf", Channel.VR: "vr", Channel.INJ: "inj"}


# ----------------------------------------------------------------------------------------------
# Data model


@dataclass(frozen=True)
class Segment:
    """A contiguous memory region.

    Attributes
    ----------
    name : str
        Identifier (also the A2L MEMORY_SEGMENT name).
    address, size : int
        XCP address of the first byte, and the size in bytes.
    kind : str
        ``'ROM'`` (identification, read only), ``'RAM'`` (registers, the working calibration
        page, the capture buffer) or ``'FLASH'`` (written only through the PGM commands).
    access : str
        ``'R'`` or ``'RW'`` for XCP UPLOAD/DOWNLOAD access.
    description : str
        One line.
    cal_segment : int or None
        The XCP calibration segment number when this region is a calibration page
        (SET_CAL_PAGE/GET_CAL_PAGE/COPY_CAL_PAGE), else None.
    sector_size : int
        Erase granularity for flash (bytes), 0 otherwise.
    """

    name: str
    address: int
    size: int
    kind: str
    access: str
    description: str
    cal_segment: int | None = None
    sector_size: int = 0

    @property
    def end(self) -> int:
        """One past the last address."""
        return self.address + self.size

    def contains(self, address: int, length: int = 1) -> bool:
        """Whether ``[address, address + length)`` lies inside the segment."""
        return self.address <= address and address + length <= self.end


@dataclass(frozen=True)
class Conversion:
    """A linear or rational conversion between the raw number an item holds (``i``) and its
    physical value (``p``): ``i = (num[0] p + num[1]) / (den[0] p + den[1])``, the A2L's
    RAT_FUNC without the squared terms (``a = d = 0``); LINEAR ``p = a i + b`` is
    ``num = (1, -b)``, ``den = (0, a)``.

    Attributes
    ----------
    num, den : tuple of 2 float
        The coefficients (A2L RAT_FUNC b, c and e, f).
    name : str
        Where it came from (the A2L COMPU_METHOD), for messages.
    """

    num: tuple[float, float]
    den: tuple[float, float]
    name: str = ""

    @classmethod
    def linear(cls, a: float, b: float, name: str = "") -> Conversion:
        """``p = a i + b`` (A2L LINEAR, COEFFS_LINEAR a b)."""
        if a == 0:
            raise MemoryMapError(f"conversion {name}: LINEAR with a = 0 cannot be inverted")
        return cls((1.0, -float(b)), (0.0, float(a)), name)

    @property
    def identity(self) -> bool:
        return self.num == (1.0, 0.0) and self.den == (0.0, 1.0)

    def to_physical(self, raw: np.ndarray) -> np.ndarray:
        """Physical values of raw numbers ``raw``."""
        (b, c), (e, f) = self.num, self.den
        i = np.asarray(raw, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return (c - f * i) / (e * i - b)

    def to_raw(self, physical: np.ndarray) -> np.ndarray:
        """Raw numbers (not rounded) of physical values."""
        (b, c), (e, f) = self.num, self.den
        p = np.asarray(physical, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return (b * p + c) / (e * p + f)


@dataclass(frozen=True)
class Item:
    """One named value (or array) in the map.

    Attributes
    ----------
    name : str
        Identifier used by the master's ``read``/``write`` and in the A2L file.
    address : int
        XCP address of the first byte.
    dtype : str
        numpy dtype string, little endian (``'<u4'``, ``'<i4'``, ``'<f4'``, ``'|S16'`` ...).
    count : int
        Number of elements (1 for a scalar).
    unit : str
        SI unit of the physical value (``''`` for dimensionless or raw codes).
    minimum, maximum : float
        Limits of the physical value (for strings: 0, 0).
    access : str
        ``'R'`` or ``'RW'``.
    page : str
        Name of the segment the item lives in.
    description : str
        One line, saying what the value means and its scaling.
    values : dict[int, str]
        Named values of an enumeration register, or of the bits of a bit-field register
        (empty otherwise).
    bitfield : bool
        True when ``values`` names bits (any combination is valid) rather than values.
    conversion : Conversion or None
        How the raw number becomes the physical value (None: they are the same). With one,
        a value written is rounded to the nearest raw integer of an integer dtype. The
        dtype may be big endian (``'>u2'``) for a board that keeps an item in Motorola
        byte order.
    """

    name: str
    address: int
    dtype: str
    count: int
    unit: str
    minimum: float
    maximum: float
    access: str
    page: str
    description: str
    values: dict[int, str] = field(default_factory=dict)
    bitfield: bool = False
    conversion: Conversion | None = None

    @property
    def size(self) -> int:
        """Size in bytes."""
        return np.dtype(self.dtype).itemsize * self.count

    @property
    def end(self) -> int:
        """One past the last address."""
        return self.address + self.size

    @property
    def is_string(self) -> bool:
        return np.dtype(self.dtype).kind == "S"

    @property
    def writable(self) -> bool:
        return self.access == "RW"

    def encode(self, value: object) -> bytes:
        """The item's bytes for ``value``: the one value encoder of fineseek (the master
        writes with it, the board firmware keeps its registers with it).

        Parameters
        ----------
        value : scalar, sequence of ``count`` values, or str/bytes for a string item
            In the item's unit.

        Raises
        ------
        MemoryMapError
            Naming the item: a string that does not fit, a value that is not a number, the
            wrong number of values, a non-finite value, a non-integer for an integer item, a
            value outside the limits or the dtype, or not one of an enumeration's values.
        """
        if self.is_string:
            try:
                raw = value.encode("ascii") if isinstance(value, str) else bytes(value)  # type: ignore[arg-type]
            except (UnicodeEncodeError, TypeError) as exc:
                raise MemoryMapError(f"{self.name}: {value!r} is not ASCII text ({exc})") from None
            if len(raw) > self.size:
                raise MemoryMapError(f"{self.name}: {len(raw)} bytes do not fit in {self.size}")
            return raw.ljust(self.size, b"\x00")
        try:
            values = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise MemoryMapError(f"{self.name}: {value!r} is not a number") from None
        if values.size != self.count:
            raise MemoryMapError(f"{self.name}: expected {self.count} value(s), got {values.size}")
        self.check(value)
        if self.conversion is not None:
            raw = self.conversion.to_raw(values)
            if np.dtype(self.dtype).kind in "iu":
                raw = np.round(raw)
                info = np.iinfo(np.dtype(self.dtype))
                if not np.all(np.isfinite(raw)) or np.any(raw < info.min) or \
                        np.any(raw > info.max):
                    raise MemoryMapError(f"{self.name}: {value!r} does not fit {self.dtype} "
                                         f"through {self.conversion.name or 'its conversion'}")
                return raw.astype(np.int64).astype(self.dtype).tobytes()
            return raw.astype(self.dtype).tobytes()
        if np.dtype(self.dtype).kind in "iu":
            exact = np.asarray(value).reshape(-1)
            if exact.dtype.kind not in "iub":  # integral floats: 7200.0 is 7200
                exact = np.round(values).astype(np.int64)
            return exact.astype(self.dtype).tobytes()
        return values.astype(self.dtype).tobytes()

    def decode(self, data: bytes) -> object:
        """The value held in ``data`` (``size`` bytes): a Python scalar for count 1, an ndarray
        otherwise, ``str`` for a string item."""
        if len(data) != self.size:
            raise MemoryMapError(f"{self.name}: {len(data)} bytes, expected {self.size}")
        if self.is_string:
            return bytes(data).rstrip(b"\x00").decode("ascii", errors="replace")
        arr = np.frombuffer(bytes(data), dtype=self.dtype)
        if self.conversion is not None:
            arr = self.conversion.to_physical(arr)
        elif arr.dtype.byteorder == ">":
            arr = arr.astype(arr.dtype.newbyteorder("="))
        return arr[0].item() if self.count == 1 else arr.copy()

    def check(self, values: object) -> None:
        """Raise :class:`MemoryMapError` naming the item if ``values`` break its rules: not
        finite, not an integer for an integer item, outside the limits or the dtype's range,
        not one of an enumeration's values. :meth:`encode` applies it to what it encodes;
        the board applies it to what a write puts in a register."""
        if self.is_string:
            return
        v = np.asarray(values, dtype=float).reshape(-1)
        if not np.all(np.isfinite(v)):
            raise MemoryMapError(f"{self.name}: value is not finite")
        kind = np.dtype(self.dtype).kind
        if self.conversion is not None:
            kind = "f"          # physical values: the raw integer is rounded
        if kind in "iu" and np.any(v != np.round(v)):
            bad = v[v != np.round(v)][0]
            raise MemoryMapError(f"{self.name}: {bad:g} is not an integer ({self.dtype} holds "
                                 "integers only)")
        if np.any(v < self.minimum) or np.any(v > self.maximum):
            bad = v[(v < self.minimum) | (v > self.maximum)][0]
            unit = f" {self.unit}" if self.unit else ""
            raise MemoryMapError(f"{self.name}: {bad:g}{unit} is outside "
                                 f"[{self.minimum:g}, {self.maximum:g}]")
        if kind in "iu":
            info = np.iinfo(np.dtype(self.dtype))
            if np.any(v < info.min) or np.any(v > info.max):
                raise MemoryMapError(f"{self.name}: value outside the range of {self.dtype}")
        if self.values and kind in "ui" and not self.bitfield:
            unknown = [int(x) for x in v if int(x) not in self.values]
            if unknown:
                raise MemoryMapError(f"{self.name}: {unknown[0]} is not one of "
                                     + ", ".join(f"{k}={n}" for k, n in self.values.items()))


class MemoryMap:
    """Segments and items, looked up by name or address.

    Parameters
    ----------
    segments : list of Segment
    items : list of Item
        Must lie inside their page, not overlap each other, and have unique names.
    version : int
        Layout version, reported in the identification block.

    Raises
    ------
    MemoryMapError
        If the definition is inconsistent (the message names the item).
    """

    def __init__(self, segments: list[Segment], items: list[Item], version: int) -> None:
        self.version = version
        self._segments = {s.name: s for s in segments}
        self._items = {i.name: i for i in items}
        if len(self._segments) != len(segments) or len(self._items) != len(items):
            raise MemoryMapError("duplicate segment or item name")
        ordered = sorted(segments, key=lambda s: s.address)
        for a, b in zip(ordered, ordered[1:], strict=False):
            if a.end > b.address:
                raise MemoryMapError(f"segments {a.name} and {b.name} overlap")
        for it in items:
            seg = self._segments.get(it.page)
            if seg is None or not seg.contains(it.address, it.size):
                raise MemoryMapError(f"item {it.name} is not inside its page {it.page}")
            if it.access not in ("R", "RW") or (it.writable and seg.access != "RW"):
                raise MemoryMapError(f"item {it.name}: access {it.access!r} not allowed in "
                                     f"{seg.name}")
            if it.address % np.dtype(it.dtype).alignment:
                raise MemoryMapError(f"item {it.name} is misaligned")
        by_addr = sorted(items, key=lambda i: i.address)
        for a, b in zip(by_addr, by_addr[1:], strict=False):
            if a.end > b.address:
                raise MemoryMapError(f"items {a.name} and {b.name} overlap")
        self._by_address = by_addr

    def item(self, name: str) -> Item:
        """The item called ``name``; raises :class:`MemoryMapError` naming it if unknown."""
        try:
            return self._items[name]
        except KeyError:
            raise MemoryMapError(f"no item {name!r} in the memory map") from None

    def segment(self, name: str) -> Segment:
        """The segment called ``name``; raises :class:`MemoryMapError` if unknown."""
        try:
            return self._segments[name]
        except KeyError:
            raise MemoryMapError(f"no segment {name!r} in the memory map") from None

    def __iter__(self) -> Iterator[Item]:
        """Items in address order."""
        return iter(self._by_address)

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, name: object) -> bool:
        return name in self._items

    @property
    def items(self) -> list[Item]:
        """Items in address order."""
        return list(self._by_address)

    @property
    def segments(self) -> list[Segment]:
        """Segments in address order."""
        return sorted(self._segments.values(), key=lambda s: s.address)

    def segment_at(self, address: int, length: int = 1) -> Segment | None:
        """The segment that holds ``[address, address + length)`` entirely, or None."""
        for seg in self._segments.values():
            if seg.contains(address, length):
                return seg
        return None

    def items_in(self, address: int, length: int) -> list[Item]:
        """Items that overlap ``[address, address + length)``, in address order."""
        end = address + length
        return [it for it in self._by_address if it.address < end and address < it.end]

    def items_of(self, page: str) -> list[Item]:
        """Items of one segment, in address order."""
        return [it for it in self._by_address if it.page == page]


# ----------------------------------------------------------------------------------------------
# The emulated board's map (layout version 1)

LAYOUT_VERSION = 1

ID_BASE = 0x0000_1000
PARAM_BASE = 0x0000_2000
STATUS_BASE = 0x0000_2100
CAL_BASE = 0x0001_0000
FLASH_A_BASE = 0x0008_0000
FLASH_B_BASE = 0x0008_1000
BOOT_BASE = 0x0008_2000
CAPTURE_BASE = 0x0010_0000

SECTOR_SIZE = 0x1000            # flash erase sector, bytes
CAPTURE_WORDS = 262_144         # int16 words in the capture buffer (512 KiB)
IMAGE_SIZE = image.image_size(DEFAULT_BOARD)
BOOT_MAGIC = b"FSBR"
BOOT_RECORD_SIZE = 16

MAX_RPM = 12_000
MAX_DECIMATION = 1024


class _Layout:
    """Places items one after another with natural alignment (keeps the table readable)."""

    def __init__(self, page: str, base: int, access: str) -> None:
        self.page, self.cursor, self.access, self.items = page, base, access, []

    def add(self, name: str, dtype: str, unit: str, lo: float, hi: float, description: str,
            count: int = 1, values: dict[int, str] | None = None, at: int | None = None,
            access: str | None = None, bitfield: bool = False) -> None:
        align = np.dtype(dtype).alignment
        address = self.cursor if at is None else at
        address = (address + align - 1) // align * align
        it = Item(name, address, dtype, count, unit, lo, hi, access or self.access, self.page,
                  description, dict(values or {}), bitfield)
        self.items.append(it)
        self.cursor = it.end


def _named(e: type[enum.Enum]) -> dict[int, str]:
    return {int(m.value): m.name for m in e}


def _build() -> MemoryMap:
    fmt = DEFAULT_BOARD
    i32 = (-(2.0**31), 2.0**31 - 1)
    segments = [
        Segment("ID", ID_BASE, 0x100, "ROM", "R", "identification block"),
        Segment("PARAM", PARAM_BASE, 0x100, "RAM", "RW", "control parameters and capture set-up"),
        Segment("STATUS", STATUS_BASE, 0x100, "RAM", "R", "status and measurements"),
        Segment("CAL", CAL_BASE, 0x200, "RAM", "RW",
                "calibration page: the working coefficient image (page 0 RAM, page 1 the "
                "reference image of the booted flash bank, read only)", cal_segment=0),
        Segment("FLASH_A", FLASH_A_BASE, SECTOR_SIZE, "FLASH", "R",
                "flash bank A: a reference coefficient image", sector_size=SECTOR_SIZE),
        Segment("FLASH_B", FLASH_B_BASE, SECTOR_SIZE, "FLASH", "R",
                "flash bank B: a reference coefficient image", sector_size=SECTOR_SIZE),
        Segment("BOOT", BOOT_BASE, SECTOR_SIZE, "FLASH", "R",
                "boot record: the active-bank selector (the commit marker)",
                sector_size=SECTOR_SIZE),
        Segment("CAPTURE", CAPTURE_BASE, 2 * CAPTURE_WORDS, "RAM", "R",
                "capture buffer: int16 codes, enabled channels one after another"),
    ]

    ident = _Layout("ID", ID_BASE, "R")
    ident.add("id_board", "|S16", "", 0, 0, "board name")
    ident.add("id_firmware", "|S16", "", 0, 0, "firmware version")
    ident.add("id_layout_version", "<u2", "", 0, 65535, "memory map layout version")
    ident.add("id_image_version", "<u2", "", 0, 65535, "coefficient image format version")
    ident.add("id_adc_bits", "<u1", "", 1, 32, "v_m and u_f ADC resolution, bits")
    ident.add("id_dac_bits", "<u1", "", 1, 32, "controller output DAC resolution, bits")
    ident.add("id_delay_ticks", "<u1", "", 0, 255, "computation delay, loop ticks")
    ident.add("id_vm_full_scale", "<f4", "m/s", 0, 10, "v_m ADC full scale (+-)")
    ident.add("id_uf_full_scale", "<f4", "V", 0, 100, "u_f ADC and DAC full scale (+-)")
    ident.add("id_loop_rate", "<u4", "Hz", 1, 2**32 - 1, "controller loop rate = ADC rate")
    ident.add("id_track_pitch", "<f4", "m", 0, 1e-3, "track pitch of the disks")
    ident.add("id_capture_words", "<u4", "", 0, 2**32 - 1,
              "capture buffer size, int16 words (channels x samples <= this)")
    ident.add("id_format_name", "|S16", "", 0, 0, "DSP fixed-point format identifier")
    for name, lo, hi, what in [
        ("coef_bits", 1, 64, "coefficient word length"),
        ("coef_frac", 0, 63, "coefficient fractional bits"),
        ("shift_min", -128, 127, "minimum numerator shift"),
        ("shift_max", -128, 127, "maximum numerator shift"),
        ("max_sections", 1, 255, "second-order sections the board runs"),
        ("gain_frac", 0, 63, "gain register fractional bits"),
        ("signal_frac", 0, 63, "signal fractional bits, in converter LSB"),
        ("acc_bits", 1, 255, "accumulator width"),
    ]:
        dtype = "<i1" if name.startswith("shift") else "<u1"
        ident.add(f"id_{name}", dtype, "", lo, hi, f"DSP format: {what}")

    par = _Layout("PARAM", PARAM_BASE, "RW")
    par.add("mode", "<u1", "", 0, max(Mode), "loop mode for the next capture", values=_named(Mode))
    par.add("disk", "<u1", "", 0, 255, "disk select: another seeded disk of the same kind")
    par.add("rpm", "<u2", "rev/min", 600, MAX_RPM, "spindle speed")
    par.add("gain", "<i4", "", 0, i32[1],
            f"controller gain register, Q{31 - fmt.gain_frac}.{fmt.gain_frac} "
            f"({fmt.gain_one} = 1.0); loading an image sets it to the image's gain")
    par.add("injection_frequency", "<f4", "Hz", 0, 250_000,
            "injection sine frequency (inject and openloop modes)")
    par.add("injection_amplitude", "<f4", "m/s", 0, 0.2,
            "injection amplitude, inject mode (added to the velocity error)")
    par.add("openloop_amplitude", "<f4", "V", 0, 0.25,
            "u_f sine amplitude, openloop mode")
    par.add("seek_tracks", "<i4", "", -1_000_000, 1_000_000,
            "tracks to move in seek mode (sign: direction)")
    par.add("seek_peak_velocity", "<f4", "m/s", 0, 0.19,
            "peak velocity of the seek reference profile; 0 = the scenario's")
    par.add("capture_channels", "<u1", "", 1, 15, "channels to record (bits: vm 1, uf 2, vr 4, "
            "inj 8)", values={int(c): CHANNEL_NAMES[c] for c in CHANNEL_ORDER}, bitfield=True)
    par.add("capture_decimation", "<u2", "", 1, MAX_DECIMATION,
            "record every D-th sample after the on-board anti-alias filter (D=1: raw)")
    par.add("capture_samples", "<u4", "", 1, CAPTURE_WORDS, "samples per channel to record")
    par.add("capture_delay", "<u4", "", 0, 50_000_000,
            "trigger delay: loop ticks run before the first recorded sample")
    par.add("capture_control", "<u1", "", 0, max(Control),
            "write START (1) to run a capture (every write of START starts one); reads "
            "back the last command written", values=_named(Control))

    st = _Layout("STATUS", STATUS_BASE, "R")
    st.add("capture_status", "<u1", "", 0, 7, "capture status bits", values=_named(Status),
           bitfield=True)
    st.add("capture_error", "<u1", "", 0, max(CaptureError), "why the last capture failed",
           values=_named(CaptureError))
    st.add("controller_source", "<u1", "", 0, max(ControllerSource),
           "where the running controller came from", values=_named(ControllerSource))
    st.add("boot_source", "<u1", "", 0, max(ControllerSource),
           "which image the last boot loaded", values=_named(ControllerSource))
    st.add("capture_count", "<u4", "", 0, 2**32 - 1, "captures completed since boot")
    st.add("capture_valid", "<u4", "", 0, CAPTURE_WORDS, "samples per channel in the buffer")
    st.add("capture_rate", "<f4", "Hz", 0, 1e9, "sample rate of the buffered capture")
    st.add("controller_crc", "<u4", "", 0, 2**32 - 1, "CRC-32 of the running controller's image")
    st.add("boot_count", "<u4", "", 0, 2**32 - 1, "boots since power-up (PROGRAM_RESET counts)")
    st.add("capture_time", "<f8", "s", 0, 1e12, "board time of the first buffered sample")
    st.add("board_time", "<f8", "s", 0, 1e12, "board (virtual) time now")

    cal = _Layout("CAL", CAL_BASE, "RW")
    off = image.OFFSETS
    s = fmt.max_sections
    cal.add("cal_magic", "|S4", "", 0, 0, "image magic FSCI", at=CAL_BASE + off["magic"])
    cal.add("cal_version", "<u2", "", 0, 65535, "image format version",
            at=CAL_BASE + off["version"])
    cal.add("cal_format_name", "|S16", "", 0, 0, "image's DSP format",
            at=CAL_BASE + off["format_name"])
    cal.add("cal_loop_rate", "<u4", "Hz", 0, 2**32 - 1, "rate the image was discretized at",
            at=CAL_BASE + off["loop_rate_hz"])
    cal.add("cal_section_count", "<u1", "", 1, s, "sections in use",
            at=CAL_BASE + off["section_count"])
    cal.add("cal_gain", "<i4", "", *i32, "image gain register", at=CAL_BASE + off["gain"])
    cal.add("cal_coefficients", "<i4", "", *i32,
            f"b0 b1 b2 a1 a2 per section, Q{fmt.coef_bits - fmt.coef_frac - 1}."
            f"{fmt.coef_frac}", count=5 * s, at=CAL_BASE + image.coefficients_offset())
    cal.add("cal_shifts", "<i1", "", fmt.shift_min, fmt.shift_max,
            "numerator shift per section", count=s, at=CAL_BASE + image.shifts_offset(s))
    cal.add("cal_crc", "<u4", "", 0, 2**32 - 1, "CRC-32 of the image bytes before it",
            at=CAL_BASE + image.crc_offset(s))

    boot = _Layout("BOOT", BOOT_BASE, "R")
    boot.add("boot_magic", "|S4", "", 0, 0, "boot record magic FSBR")
    boot.add("boot_active_bank", "<u1", "", 0, 255, "bank to boot: 1 = A, 2 = B",
             values={1: "BANK_A", 2: "BANK_B"})
    boot.add("boot_sequence", "<u4", "", 0, 2**32 - 1, "incremented at every bank switch",
             at=BOOT_BASE + 8)
    boot.add("boot_crc", "<u4", "", 0, 2**32 - 1, "CRC-32 of the 12 bytes before it")

    capture = _Layout("CAPTURE", CAPTURE_BASE, "R")
    capture.add("capture_buffer", "<i2", "", -32768, 32767,
                "codes: enabled channels one after another, capture_valid samples each "
                "(vm, vr, inj in v_m ADC LSB; uf in u_f ADC LSB)", count=CAPTURE_WORDS)

    items = ident.items + par.items + st.items + cal.items + boot.items + capture.items
    return MemoryMap(segments, items, LAYOUT_VERSION)


#: the emulated board's memory map
BOARD_MAP: MemoryMap = _build()


def boot_record(bank: int, sequence: int) -> bytes:
    """The 16-byte boot record that selects ``bank`` (1 = A, 2 = B): magic, bank, sequence,
    CRC-32. Programmed into the BOOT segment as the last step of a bank switch."""
    if bank not in (ControllerSource.BANK_A, ControllerSource.BANK_B):
        raise MemoryMapError(f"bank {bank} is neither 1 (A) nor 2 (B)")
    body = struct.pack("<4sB3xI", BOOT_MAGIC, bank, sequence & 0xFFFFFFFF)
    return body + struct.pack("<I", zlib.crc32(body))


def parse_boot_record(data: bytes) -> tuple[int, int] | None:
    """``(bank, sequence)`` from a boot record, or None if it is erased or corrupt."""
    if len(data) < BOOT_RECORD_SIZE:
        return None
    magic, bank, seq, crc = struct.unpack_from("<4sB3xII", data)
    if magic != BOOT_MAGIC or crc != zlib.crc32(bytes(data[:12])) or bank not in (1, 2):
        return None
    return bank, seq

