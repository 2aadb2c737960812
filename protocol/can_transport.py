"""XCP on CAN: one XCP packet per CAN (FD) frame, on any python-can Bus.

The caller makes the Bus (``can.Bus(interface=..., channel=..., fd=...)``, a config file or
the environment) and owns it; the transport adds a receive filter for its identifier to the
bus's own filters (a bus without filters gets XCP's alone) and never shuts the bus down.
Classic frames are padded to 8 bytes, CAN FD frames to the next valid DLC length, with
``pad_byte`` (default 0x55: 0x00 maximizes stuff bits).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import can

from protocol.errors import XcpArgumentError
from protocol.slave_core import XcpSlave
from protocol.transport import serve
from protocol.wire_time import WirePacer, WireTimeModel, can_dlc_length

__all__ = ["CanIds", "CanTransport", "serve_can"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CanIds:
    """The two identifiers of an XCP on CAN link.

    Parameters
    ----------
    master_to_slave : int
        CAN identifier of command packets (default 0x7F0).
    slave_to_master : int
        CAN identifier of response packets (default 0x7F1).
    extended : bool
        29-bit identifiers instead of 11-bit.
    """

    master_to_slave: int = 0x7F0
    slave_to_master: int = 0x7F1
    extended: bool = False

    def __post_init__(self) -> None:
        limit = 0x1FFFFFFF if self.extended else 0x7FF
        for name in ("master_to_slave", "slave_to_master"):
            value = getattr(self, name)
            if not 0 <= value <= limit:
                kind = "29-bit" if self.extended else "11-bit"
                raise XcpArgumentError(f"CAN id {name}=0x{value:X} is not a valid {kind} id")
        if self.master_to_slave == self.slave_to_master:
            raise XcpArgumentError("the two XCP CAN identifiers must differ")


class CanTransport:
    """One end (master or slave) of XCP on CAN.

    Parameters
    ----------
    bus : can.BusABC
        Any python-can bus; must be FD-capable when ``fd`` is True.
    ids : CanIds
        The identifiers.
    role : {"master", "slave"}
        Which end: the master sends on ``master_to_slave`` and listens on ``slave_to_master``.
    fd : bool
        CAN FD frames (payload up to 64 bytes, DLC rounding).
    bitrate_switch : bool
        CAN FD: send with BRS (data phase at the data bit rate).
    pad_byte : int
        Fill byte for DLC padding.
    pad_to_max : bool
        Classic CAN: always send 8 bytes (most slaves expect it). CAN FD always rounds up to
        the next valid length only.
    wire : WireTimeModel or None
        Spend the wire time of every frame sent (python-can's virtual bus does not).
    pacer : WirePacer or None
        The clock of the bus; pass the same pacer to both ends in one process.
    """

    def __init__(
        self,
        bus: can.BusABC,
        ids: CanIds | None = None,
        role: str = "master",
        fd: bool = False,
        bitrate_switch: bool = True,
        pad_byte: int = 0x55,
        pad_to_max: bool = True,
        wire: WireTimeModel | None = None,
        pacer: WirePacer | None = None,
    ) -> None:
        if role not in ("master", "slave"):
            raise XcpArgumentError(f"role must be 'master' or 'slave', got {role!r}")
        if not 0 <= pad_byte <= 0xFF:
            raise XcpArgumentError(f"pad byte must be 0..255, got {pad_byte}")
        self.bus = bus
        self.ids = ids or CanIds()
        self.role = role
        self.fd = fd
        self.bitrate_switch = bitrate_switch
        self.pad_byte = pad_byte
        self.pad_to_max = pad_to_max
        self.wire = wire
        self.pacer = pacer or (WirePacer() if wire is not None else None)
        self.max_packet = 64 if fd else 8
        if role == "master":
            self.tx_id, self.rx_id = self.ids.master_to_slave, self.ids.slave_to_master
        else:
            self.tx_id, self.rx_id = self.ids.slave_to_master, self.ids.master_to_slave
        mask = 0x1FFFFFFF if self.ids.extended else 0x7FF
        ours = {"can_id": self.rx_id, "can_mask": mask, "extended": self.ids.extended}
        theirs = list(getattr(bus, "filters", None) or [])   # the caller's, kept
        bus.set_filters(theirs + [ours] if ours not in theirs else theirs)
        self.frames_sent = 0
        self.frames_received = 0
        # the padding after a packet of each length (the frame's data length minus the packet)
        pad = bytes([pad_byte])
        self._padding = [b""] + [
            pad * ((8 if (not fd and pad_to_max) else can_dlc_length(n, fd)) - n)
            for n in range(1, self.max_packet + 1)]

    def _frame_payload(self, packet: bytes) -> bytes:
        if not packet or len(packet) > self.max_packet:
            raise XcpArgumentError(
                f"XCP packet of {len(packet)} bytes does not fit one "
                f"{'CAN FD' if self.fd else 'classic CAN'} frame (1..{self.max_packet})"
            )
        return bytes(packet) + self._padding[len(packet)]

    def send(self, packet: bytes) -> None:
        """Send one XCP packet as one frame (after its wire time, when modelled)."""
        data = self._frame_payload(packet)
        if self.wire is not None and self.pacer is not None:
            self.pacer.spend(self.wire.can_frame_time(self.tx_id, data))
        message = can.Message(
            arbitration_id=self.tx_id,
            is_extended_id=self.ids.extended,
            data=data,
            is_fd=self.fd,
            bitrate_switch=self.fd and self.bitrate_switch,
        )
        self.bus.send(message)
        self.frames_sent += 1

    def _accept(self, message: can.Message | None) -> bytes | None:
        if message is None or message.is_error_frame or message.is_remote_frame:
            return None
        if message.arbitration_id != self.rx_id or message.is_extended_id != self.ids.extended:
            return None
        if not message.dlc and not message.data:
            return None
        self.frames_received += 1
        return bytes(message.data)

    def receive(self, timeout: float) -> bytes | None:
        """Return the next XCP packet (padding included) or None after ``timeout`` s."""
        deadline = time.monotonic() + max(0.0, timeout)
        packet = self._accept(self.bus.recv(timeout=max(0.0, timeout)))
        if packet is not None:     # the common case: the first frame is ours
            return packet
        while True:
            remaining = deadline - time.monotonic()
            packet = self._accept(self.bus.recv(timeout=max(0.0, remaining)))
            if packet is not None:
                return packet
            if remaining <= 0:
                return None

    def flush(self) -> int:
        """Discard the frames already received; return how many."""
        count = 0
        while True:
            message = self.bus.recv(timeout=0.0)
            if message is None:
                return count
            if self._accept(message) is not None:
                count += 1

    def close(self) -> None:
        """Nothing to release: the caller owns the bus."""


def serve_can(
    bus: can.BusABC,
    slave: XcpSlave,
    ids: CanIds | None = None,
    fd: bool = False,
    stop_event: threading.Event | None = None,
    wire: WireTimeModel | None = None,
    pacer: WirePacer | None = None,
    pad_byte: int = 0x55,
) -> None:
    """Serve ``slave`` on ``bus`` until ``stop_event`` is set (run it in a thread).

    ``slave.config.max_cto`` must fit the frame: 8 for classic CAN, up to 64 for CAN FD.
    """
    limit = 64 if fd else 8
    if slave.config.max_cto > limit:
        raise XcpArgumentError(f"MAX_CTO {slave.config.max_cto} does not fit a {limit}-byte frame")
    transport = CanTransport(
        bus, ids, role="slave", fd=fd, pad_byte=pad_byte, wire=wire, pacer=pacer
    )
    serve(transport, slave, stop_event or threading.Event())
