"""Wire time: how long a frame occupies the real wire, and a pacer that spends it.

:class:`WireTimeModel` is pure arithmetic. For CAN it builds the frame's bit stream
(start of frame to CRC for classic CAN, to the end of the data field for CAN FD) and counts
the stuff bits that stream really needs, then adds the fixed fields, the fixed stuff bits of
the CAN FD CRC field and the 3-bit intermission; the bits between the bit-rate-switch and
the CRC delimiter run at the data bit rate. For SxI every byte costs 10 bit times (start,
8 data, stop) at the baud rate.

:class:`WirePacer` spends that time against a monotonic deadline: a frame starts when the
wire is free (or now, if the wire has been idle), successive frames chain on the previous
deadline, and the sender sleeps only when that schedule runs ahead of the clock, so the
sleeping's own overshoot does not accumulate. Share one pacer between the master and slave
ends in one process: on CAN that is the half-duplex bus; on a serial line it serializes
command and response, which is exact for XCP's request/response traffic (no interleaved
mode).
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from protocol.errors import XcpArgumentError

__all__ = ["WireTimeModel", "WirePacer", "can_dlc_length", "CAN_FD_LENGTHS"]

#: Valid CAN FD payload lengths (DLC 0..15).
CAN_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def can_dlc_length(n: int, fd: bool) -> int:
    """Return the smallest valid CAN (FD) payload length holding ``n`` bytes."""
    if n < 0 or n > (64 if fd else 8):
        kind = "CAN FD" if fd else "classic CAN"
        raise XcpArgumentError(f"{n} bytes do not fit one {kind} frame")
    for length in CAN_FD_LENGTHS:
        if length >= n:
            return length
    raise AssertionError("unreachable")


def _bits(value: int, width: int) -> str:
    """``value`` as ``width`` bits, most significant first, as a '0'/'1' string."""
    return format(value, f"0{width}b") if width else ""


def _crc15_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = (crc << 1) ^ (0x4599 if crc & 0x4000 else 0)
        table.append(crc & 0x7FFF)
    return table


_CRC15_TABLE = _crc15_table()


def _crc15_bits(bits: str, crc: int = 0) -> int:
    """CAN CRC-15 (polynomial 0x4599, MSB first) of a bit string, continuing from ``crc``."""
    for bit in bits:
        feedback = (bit == "1") ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return crc


def _crc15_bytes(data: bytes, crc: int) -> int:
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ _CRC15_TABLE[((crc >> 7) ^ byte) & 0xFF]
    return crc


def _walk(bits: str, last: int = -1, run: int = 0) -> tuple[int, int, int]:
    """Run the CAN stuffing rule (after 5 equal bits, insert the complement, which counts
    in the next run) over ``bits`` from state (last bit, run length); return the new state
    and the number of stuff bits inserted."""
    count = 0
    for ch in bits:
        bit = 1 if ch == "1" else 0
        if bit == last:
            run += 1
        else:
            last, run = bit, 1
        if run == 5:
            count += 1
            last, run = 1 - bit, 1
    return last, run, count


def _stuff_table() -> list[list[tuple[int, int]]]:
    """For each stuffing state (index last * 5 + run, run 1..4) and byte: (next state,
    stuff bits inserted while sending the byte's 8 bits)."""
    table: list[list[tuple[int, int]]] = [[] for _ in range(10)]
    for last in (0, 1):
        for run in range(1, 5):
            for byte in range(256):
                new_last, new_run, count = _walk(format(byte, "08b"), last, run)
                table[last * 5 + run].append((new_last * 5 + new_run, count))
    return table


_STUFF_TABLE = _stuff_table()


def _stuff_bytes(data: bytes, state: int) -> tuple[int, int]:
    """Continue the stuffing rule over whole bytes from ``state``: (state, stuff bits)."""
    count = 0
    table = _STUFF_TABLE
    for byte in data:
        state, c = table[state][byte]
        count += c
    return state, count


@functools.lru_cache(maxsize=256)
def _classic_head(can_id: int, dlc: int, extended: bool) -> tuple[int, int, int, int]:
    """SOF to the end of DLC of a classic data frame: (bits, stuff bits, stuffing state,
    CRC-15 so far)."""
    if extended:
        head = "0" + _bits(can_id >> 18, 11) + "11" + _bits(can_id & 0x3FFFF, 18) + "000"
    else:
        head = "0" + _bits(can_id, 11) + "000"  # SOF, ID, RTR, IDE, r0
    head += _bits(dlc, 4)
    last, run, count = _walk(head)
    return len(head), count, last * 5 + run, _crc15_bits(head)


@functools.lru_cache(maxsize=256)
def _fd_head(can_id: int, dlc: int, extended: bool) -> tuple[int, int, int, int, int]:
    """CAN FD from SOF to the end of DLC: (arbitration-phase bits and stuff bits up to BRS,
    data-phase bits and stuff bits of ESI + DLC, stuffing state)."""
    if extended:
        arb = "0" + _bits(can_id >> 18, 11) + "11" + _bits(can_id & 0x3FFFF, 18) + "0"
    else:
        arb = "0" + _bits(can_id, 11) + "00"  # SOF, ID, RRS, IDE
    arb += "101"  # FDF, res, BRS
    last, run, arb_stuff = _walk(arb)
    esi_dlc = "0" + _bits(dlc, 4)
    last, run, dlc_stuff = _walk(esi_dlc, last, run)
    return len(arb), arb_stuff, len(esi_dlc), dlc_stuff, last * 5 + run


@dataclass(frozen=True)
class WireTimeModel:
    """Time a frame spends on the wire.

    Parameters
    ----------
    kind : {"can", "canfd", "sxi"}
        The transport.
    bitrate : float
        CAN (arbitration / nominal) bit rate, bit/s; for SxI the baud rate, bit/s.
    data_bitrate : float or None
        CAN FD data-phase bit rate, bit/s (bit rate switch); None: no switch.
    extended_id : bool
        29-bit identifiers (CAN).
    bits_per_byte : int
        SxI: bit times per byte (start + 8 data + stop = 10).
    """

    kind: str = "can"
    bitrate: float = 1_000_000.0
    data_bitrate: float | None = None
    extended_id: bool = False
    bits_per_byte: int = 10

    def __post_init__(self) -> None:
        if self.kind not in ("can", "canfd", "sxi"):
            raise XcpArgumentError(f"wire kind must be 'can', 'canfd' or 'sxi', got {self.kind!r}")
        if not self.bitrate > 0:
            raise XcpArgumentError(f"bit rate must be positive, got {self.bitrate}")
        if self.data_bitrate is not None and not self.data_bitrate > 0:
            raise XcpArgumentError(f"data bit rate must be positive, got {self.data_bitrate}")

    # -- CAN -------------------------------------------------------------------------------
    def can_frame_bits(self, can_id: int, data: bytes) -> tuple[int, int]:
        """Return (nominal-rate bits, data-rate bits) of one CAN data frame with intermission.

        ``data`` is the payload as sent (already padded to a valid DLC length).
        """
        n = len(data)
        if self.kind == "can":
            head_bits, stuff, state, crc = _classic_head(can_id, n, self.extended_id)
            state, data_stuff = _stuff_bytes(data, state)
            crc = _crc15_bytes(data, crc)
            _, _, crc_stuff = _walk(_bits(crc, 15), state // 5, state % 5)
            stuffed = head_bits + 8 * n + 15 + stuff + data_stuff + crc_stuff
            return stuffed + 1 + 2 + 7 + 3, 0  # CRC delimiter, ACK, EOF, intermission
        # CAN FD: dynamic stuffing from SOF to the end of the data field, fixed after.
        arb_bits, arb_stuff, esi_dlc_bits, dlc_stuff, state = _fd_head(
            can_id, CAN_FD_LENGTHS.index(n), self.extended_id
        )
        _, data_stuff = _stuff_bytes(data, state)
        crc_len = 17 if n <= 16 else 21
        # stuff count (4) + CRC, with a fixed stuff bit before and after every 4 bits.
        crc_field = 4 + crc_len + 1 + (4 + crc_len - 1) // 4
        n_arb = arb_bits + arb_stuff
        n_data = esi_dlc_bits + dlc_stuff + 8 * n + data_stuff + crc_field
        tail = 1 + 2 + 7 + 3  # CRC delimiter, ACK slot + delimiter, EOF, intermission
        if self.data_bitrate is None:
            return n_arb + n_data + tail, 0
        return n_arb + tail, n_data

    def can_frame_time(self, can_id: int, data: bytes) -> float:
        """Seconds one CAN frame with ``data`` occupies the bus, intermission included."""
        nominal, fast = self.can_frame_bits(can_id, data)
        seconds = nominal / self.bitrate
        if fast:
            seconds += fast / float(self.data_bitrate or self.bitrate)
        return seconds

    # -- SxI -------------------------------------------------------------------------------
    def serial_time(self, n_bytes: int) -> float:
        """Seconds ``n_bytes`` take on the serial line."""
        return n_bytes * self.bits_per_byte / self.bitrate


class WirePacer:
    """Spend wire time against a monotonic deadline (thread-safe).

    The pacer keeps the time at which the wire becomes free. A frame starts then (or now,
    if the wire has been idle) and moves that time on by its duration. The sender sleeps
    only when the wire's schedule runs more than ``max_lead_s`` ahead of the clock, so the
    sleep's own overshoot (hundreds of microseconds on a loaded host) is absorbed by the
    lead instead of accumulating: over any stretch longer than the lead, no more data pass
    than the wire could carry, and a host slower than the wire shows as idle wire.

    Parameters
    ----------
    max_lead_s : float
        How far a frame may be handed over ahead of its modelled end on the wire, s; when
        the schedule gets further ahead, the sender sleeps until it is half that.
    clock, sleep : callables
        Injected for tests (default ``time.monotonic`` and ``time.sleep``).
    """

    def __init__(
        self,
        max_lead_s: float = 0.004,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if max_lead_s < 0:
            raise XcpArgumentError(f"max_lead_s must be >= 0, got {max_lead_s}")
        self.max_lead_s = max_lead_s
        self._clock = clock
        self._sleep = sleep
        self._free_at = -float("inf")
        self._lock = threading.Lock()
        self.busy_s = 0.0  #: total wire time spent, s

    @property
    def free_at(self) -> float:
        """Monotonic time at which the wire's last frame ends."""
        return self._free_at

    def spend(self, seconds: float) -> None:
        """Occupy the wire for ``seconds``; return no earlier than ``max_lead_s`` before
        the frame has left it (sleeping when needed)."""
        with self._lock:
            now = self._clock()
            self._free_at = max(now, self._free_at) + seconds
            self.busy_s += seconds
            lead = self._free_at - now
            # Hysteresis: once the lead passes max_lead_s, sleep it down to half, so that
            # sleeps are few and long and their overshoot only eats lead, never wire time.
            wake = self._free_at - self.max_lead_s / 2 if lead > self.max_lead_s else None
        if wake is not None:
            delay = wake - self._clock()
            if delay > 0:
                self._sleep(delay)
