"""XCP on SxI: framing of XCP packets on a serial line, and the serial transport.

Frame layout (all multi-byte fields little endian)::

    [SYNC] HEADER PACKET [FILL] [CHECKSUM]

HEADER is one of ``len_byte``, ``len_ctr_byte``, ``len_fill_byte``, ``len_word``,
``len_ctr_word`` (default), ``len_fill_word``: LEN is the packet length in bytes, CTR a
per-direction frame counter (the receiver drops a repeated CTR as a duplicate and logs a
jump as lost frames), FILL a zero byte/word. CHECKSUM is ``none``, ``byte`` (sum of header
and packet bytes mod 2^8) or ``word`` (default; a zero FILL byte first makes header + packet
an even length, then the sum of its little-endian 16-bit words mod 2^16). With ``sync_esc``
each frame starts with SYNC and every SYNC or ESC byte inside it is sent as ESC followed by
``esc_sync`` or ``esc_esc``.

:class:`SxiDeframer` is sans-IO: it is fed bytes with the time they arrived and returns the
packets it completed. It resynchronizes by itself: a frame with an impossible length or a
wrong checksum costs one byte of search; a frame whose bytes stop arriving for longer than
the inter-byte timeout is dropped.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

from protocol.errors import XcpArgumentError, XcpFramingError, XcpTransportError
from protocol.slave_core import XcpSlave
from protocol.transport import serve
from protocol.wire_time import WirePacer, WireTimeModel

__all__ = ["SxiFraming", "SxiFramer", "SxiDeframer", "SerialTransport", "serve_serial"]

log = logging.getLogger(__name__)

_HEADERS = {
    # name: (header bytes, has ctr, field width)
    "len_byte": (1, False, 1),
    "len_ctr_byte": (2, True, 1),
    "len_fill_byte": (2, False, 1),
    "len_word": (2, False, 2),
    "len_ctr_word": (4, True, 2),
    "len_fill_word": (4, False, 2),
}
_CHECKSUMS = {"none": 0, "byte": 1, "word": 2}


@dataclass(frozen=True)
class SxiFraming:
    """Framing variant of XCP on SxI (both ends must agree).

    Parameters
    ----------
    header : str
        One of ``len_byte``, ``len_ctr_byte``, ``len_fill_byte``, ``len_word``,
        ``len_ctr_word``, ``len_fill_word``.
    checksum : str
        ``none``, ``byte`` or ``word``.
    sync_esc : bool
        Start frames with SYNC and escape SYNC/ESC bytes.
    sync, esc, esc_sync, esc_esc : int
        The SYNC byte, the ESC byte, and the bytes following ESC for an escaped SYNC / ESC.
    """

    header: str = "len_ctr_word"
    checksum: str = "word"
    sync_esc: bool = False
    sync: int = 0x01
    esc: int = 0x00
    esc_sync: int = 0x01
    esc_esc: int = 0x00

    def __post_init__(self) -> None:
        if self.header not in _HEADERS:
            raise XcpArgumentError(
                f"SxI header {self.header!r} unknown; use one of {', '.join(_HEADERS)}"
            )
        if self.checksum not in _CHECKSUMS:
            raise XcpArgumentError(
                f"SxI checksum {self.checksum!r} unknown; use one of {', '.join(_CHECKSUMS)}"
            )
        if self.sync_esc and (self.sync == self.esc or self.esc_sync == self.esc_esc):
            raise XcpArgumentError("SYNC and ESC (and their escape codes) must differ")

    @property
    def header_size(self) -> int:
        """Header bytes."""
        return _HEADERS[self.header][0]

    @property
    def has_ctr(self) -> bool:
        """Whether the header carries a frame counter."""
        return _HEADERS[self.header][1]

    @property
    def max_packet(self) -> int:
        """Largest packet the LEN field can express (XCP limits CTOs to 255 anyway)."""
        return 255

    def overhead(self, packet_length: int) -> int:
        """Bytes a frame adds to a packet of ``packet_length`` (before SYNC/ESC escaping)."""
        size = self.header_size + packet_length
        if self.checksum == "word" and size % 2:
            size += 1
        return size - packet_length + _CHECKSUMS[self.checksum] + (1 if self.sync_esc else 0)


def _checksum(framing: SxiFraming, body: bytes) -> bytes:
    if framing.checksum == "byte":
        return bytes([sum(body) & 0xFF])
    if framing.checksum == "word":
        words = struct.unpack(f"<{len(body) // 2}H", body)
        return struct.pack("<H", sum(words) & 0xFFFF)
    return b""


def _pad(framing: SxiFraming, body: bytes) -> bytes:
    if framing.checksum == "word" and len(body) % 2:
        return body + b"\x00"
    return body


class SxiFramer:
    """Turn packets into frames, counting CTR for this direction."""

    def __init__(self, framing: SxiFraming | None = None) -> None:
        self.framing = framing or SxiFraming()
        self.ctr = 0

    def encode(self, packet: bytes) -> bytes:
        """Return the frame carrying ``packet`` (1..255 bytes)."""
        f = self.framing
        if not 1 <= len(packet) <= f.max_packet:
            raise XcpArgumentError(f"XCP packet of {len(packet)} bytes; SxI carries 1..255")
        size, has_ctr, width = _HEADERS[f.header]
        second = self.ctr if has_ctr else 0
        fmt = "<BB" if width == 1 else "<HH"
        header = struct.pack(fmt, len(packet), second & (0xFF if width == 1 else 0xFFFF))
        header = header[:size]
        self.ctr = (self.ctr + 1) & (0xFF if width == 1 else 0xFFFF)
        body = _pad(f, header + bytes(packet))
        frame = body + _checksum(f, body)
        if not f.sync_esc:
            return frame
        out = bytearray([f.sync])
        for byte in frame:
            if byte == f.sync:
                out += bytes([f.esc, f.esc_sync])
            elif byte == f.esc:
                out += bytes([f.esc, f.esc_esc])
            else:
                out.append(byte)
        return bytes(out)


class SxiDeframer:
    """Sans-IO receiver of SxI frames.

    Parameters
    ----------
    framing : SxiFraming
        The variant to expect.
    inter_byte_timeout_s : float
        A partial frame whose next byte takes longer than this is dropped, s.

    Attributes
    ----------
    errors : collections.Counter
        Framing problems seen, by kind (``length``, ``checksum``, ``timeout``, ``escape``,
        ``duplicate``, ``lost``).
    """

    def __init__(
        self, framing: SxiFraming | None = None, inter_byte_timeout_s: float = 0.02
    ) -> None:
        self.framing = framing or SxiFraming()
        self.inter_byte_timeout_s = inter_byte_timeout_s
        self.errors: Counter[str] = Counter()
        self._buffer = bytearray()
        self._last_byte_at: float | None = None
        self._last_ctr: int | None = None
        self._escaping = False
        self._in_frame = False  # sync_esc: a SYNC has been seen

    def reset(self) -> None:
        """Forget any partial frame (the CTR history is kept)."""
        self._buffer.clear()
        self._escaping = False
        self._in_frame = False

    def _error(self, kind: str, detail: str) -> None:
        self.errors[kind] += 1
        log.debug("SxI %s error: %s", kind, detail)

    def feed(self, data: bytes, now: float, queued: bool = False) -> list[bytes]:
        """Consume received bytes (arrived at monotonic time ``now``); return whole packets.

        ``queued``: the bytes had been waiting to be read (the reader was away: on a loaded
        host it can be descheduled for longer than the inter-byte timeout), so when they
        arrived is unknown and they do not time the partial frame out; the next read that
        finds the line idle for longer than the timeout does."""
        if (
            self._buffer
            and self._last_byte_at is not None
            and not (data and queued)
            and now - self._last_byte_at > self.inter_byte_timeout_s
        ):
            self._error("timeout", f"partial frame of {len(self._buffer)} bytes timed out")
            if self.framing.sync_esc:
                self.reset()
                stale: list[bytes] = []
            else:
                # Every byte held is stale: a frame still waiting for bytes is dead, but a
                # whole frame may sit behind its remains; search them before going on.
                stale = self._parse_stream(final=True)
        else:
            stale = []
        if data:
            self._last_byte_at = now
        if self.framing.sync_esc:
            return stale + self._feed_sync(bytes(data))
        self._buffer += data
        return stale + self._parse_stream()

    # -- without SYNC/ESC: length + checksum search ----------------------------------------
    def _parse_stream(self, final: bool = False) -> list[bytes]:
        packets: list[bytes] = []
        while self._buffer:
            result = self._try_frame(self._buffer)
            if result is None:
                if not final:
                    return packets
                result = (1, None)
            consumed, packet = result
            del self._buffer[:consumed]
            if packet is not None:
                packets.append(packet)
        return packets

    def _try_frame(self, buf: bytearray) -> tuple[int, bytes | None] | None:
        """Return (bytes consumed, packet or None) or None when more bytes are needed."""
        f = self.framing
        size, has_ctr, width = _HEADERS[f.header]
        if len(buf) < size:
            return None
        length = buf[0] if width == 1 else buf[0] | buf[1] << 8
        if not 1 <= length <= f.max_packet:
            self._error("length", f"LEN {length}")
            return 1, None
        body_len = size + length
        if f.checksum == "word" and body_len % 2:
            body_len += 1
        total = body_len + _CHECKSUMS[f.checksum]
        if len(buf) < total:
            return None
        body = bytes(buf[:body_len])
        if _checksum(f, body) != bytes(buf[body_len:total]):
            self._error("checksum", f"frame of LEN {length}")
            return 1, None
        if f.checksum == "word" and (size + length) % 2 and body[-1] != 0:
            self._error("checksum", "non-zero FILL byte")
            return 1, None
        ctr = None
        if has_ctr:
            ctr = buf[1] if width == 1 else buf[2] | buf[3] << 8
        packet = body[size : size + length]
        return total, (packet if self._check_ctr(ctr, width) else None)

    def _check_ctr(self, ctr: int | None, width: int) -> bool:
        if ctr is None:
            return True
        last, self._last_ctr = self._last_ctr, ctr
        if last is None:
            return True
        modulus = 0x100 if width == 1 else 0x10000
        step = (ctr - last) % modulus
        if step == 0:
            self._error("duplicate", f"CTR {ctr} repeated")
            return False
        if step != 1:
            self._error("lost", f"CTR jumped from {last} to {ctr}")
        return True

    # -- with SYNC/ESC ---------------------------------------------------------------------
    def _feed_sync(self, data: bytes) -> list[bytes]:
        f = self.framing
        packets: list[bytes] = []
        for byte in data:
            if byte == f.sync and not self._escaping:
                if self._buffer:
                    self._error("length", f"SYNC inside a frame, dropped {len(self._buffer)} B")
                self.reset()
                self._in_frame = True
                continue
            if not self._in_frame:
                continue  # garbage between frames
            if self._escaping:
                self._escaping = False
                if byte == f.esc_sync:
                    byte = f.sync
                elif byte == f.esc_esc:
                    byte = f.esc
                else:
                    self._error("escape", f"ESC followed by 0x{byte:02X}")
                    self.reset()
                    continue
            elif byte == f.esc:
                self._escaping = True
                continue
            self._buffer.append(byte)
            result = self._try_frame(self._buffer)
            if result is None:
                continue
            consumed, packet = result
            # A frame starts at its SYNC: whatever the outcome, wait for the next SYNC.
            if packet is not None and consumed == len(self._buffer):
                packets.append(packet)
            self.reset()
        return packets


class SerialTransport:
    """One end of XCP on SxI over a pyserial port.

    Parameters
    ----------
    port : serial.SerialBase or str
        An open port (anything with ``read``, ``write``, ``timeout``, ``in_waiting``) or a
        pyserial URL/device (``/dev/ttyUSB0``, a pty path, ``socket://host:port``,
        ``loop://``), opened with ``serial.serial_for_url``. An open port's ``timeout`` is
        set to ``poll_s``.
    framing : SxiFraming
        The framing variant.
    baudrate : int
        Baud rate used when opening a URL (and by the wire time model by default).
    wire : WireTimeModel or None
        Spend 10 bit times per byte sent at the baud rate.
    pacer : WirePacer or None
        The line's wire clock; in one process, share it with the other end (XCP is
        request/response, so command and response never overlap).
    inter_byte_timeout_s : float
        Receiver resynchronization timeout, s.
    poll_s : float
        Read timeout of the port, s (bounds the latency of ``receive`` timeouts).
    """

    def __init__(
        self,
        port: Any,
        framing: SxiFraming | None = None,
        baudrate: int = 921600,
        wire: WireTimeModel | None = None,
        pacer: WirePacer | None = None,
        inter_byte_timeout_s: float = 0.02,
        poll_s: float = 0.002,
    ) -> None:
        self._owns_port = isinstance(port, str)
        if self._owns_port:
            import serial

            try:
                port = serial.serial_for_url(port, baudrate=baudrate, timeout=poll_s)
            except ValueError as exc:  # not a URL pyserial knows, or a bad setting
                raise XcpArgumentError(f"serial port {port!r}: {exc}") from exc
            except serial.SerialException as exc:  # no such device, busy, refused
                raise XcpTransportError(f"cannot open serial port {port!r}: {exc}") from exc
        else:
            port.timeout = poll_s
        self.port = port
        self.framing = framing or SxiFraming()
        self.framer = SxiFramer(self.framing)
        self.deframer = SxiDeframer(self.framing, inter_byte_timeout_s)
        self.wire = wire
        self.pacer = pacer or (WirePacer() if wire is not None else None)
        self.max_packet = self.framing.max_packet
        self._packets: deque[bytes] = deque()

    def send(self, packet: bytes) -> None:
        """Frame ``packet`` and write it (after its wire time, when modelled)."""
        frame = self.framer.encode(packet)
        if self.wire is not None and self.pacer is not None:
            self.pacer.spend(self.wire.serial_time(len(frame)))
        try:
            self.port.write(frame)
        except OSError as exc:   # pyserial's SerialException too: the line went away
            raise XcpTransportError(f"serial port {self._name()}: {exc}") from exc

    def _name(self) -> str:
        return str(getattr(self.port, "name", None) or getattr(self.port, "port", "?"))

    def _read_some(self) -> None:
        try:
            waiting = getattr(self.port, "in_waiting", 0)
            data = self.port.read(waiting or 1)
        except OSError as exc:   # a device unplugged, a pty whose board process died
            raise XcpTransportError(f"serial port {self._name()}: {exc}") from exc
        # bytes already waiting came while this reader was away, not necessarily late
        self._packets.extend(self.deframer.feed(data, time.monotonic(), queued=bool(waiting)))

    def receive(self, timeout: float) -> bytes | None:
        """Return the next packet or None after ``timeout`` seconds."""
        deadline = time.monotonic() + max(0.0, timeout)
        while not self._packets:
            self._read_some()
            if not self._packets and time.monotonic() >= deadline:
                return None
        return self._packets.popleft()

    def flush(self) -> int:
        """Discard received packets and bytes; return how many packets were dropped."""
        count = len(self._packets)
        self._packets.clear()
        try:
            while getattr(self.port, "in_waiting", 0):
                self._packets.extend(self.deframer.feed(self.port.read(self.port.in_waiting),
                                                        time.monotonic(), queued=True))
                count += len(self._packets)
                self._packets.clear()
        except OSError as exc:
            raise XcpTransportError(f"serial port {self._name()}: {exc}") from exc
        return count

    def close(self) -> None:
        """Close the port if this transport opened it."""
        if self._owns_port:
            self.port.close()


def serve_serial(
    port: Any,
    slave: XcpSlave,
    framing: SxiFraming | None = None,
    stop_event: threading.Event | None = None,
    wire: WireTimeModel | None = None,
    pacer: WirePacer | None = None,
    baudrate: int = 921600,
) -> None:
    """Serve ``slave`` on a serial port (object or URL) until ``stop_event`` is set."""
    transport = SerialTransport(port, framing, baudrate=baudrate, wire=wire, pacer=pacer)
    try:
        serve(transport, slave, stop_event or threading.Event())
    finally:
        transport.close()


def decode_frame(frame: bytes, framing: SxiFraming | None = None) -> bytes:
    """Decode exactly one complete frame; raise :class:`XcpFramingError` naming the fault."""
    deframer = SxiDeframer(framing)
    packets = deframer.feed(frame, 0.0)
    if len(packets) != 1 or deframer._buffer:
        kinds = ", ".join(sorted(deframer.errors)) or "incomplete frame"
        raise XcpFramingError(f"not one valid SxI frame ({kinds})")
    return packets[0]
