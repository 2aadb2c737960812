"""XCP packet codec: command packets out, response packets in.

Encoders return the bytes of one command packet. Decoders take the response packet(s) of a
command and return its fields; a packet that is not what the command expects raises
:class:`~protocol.errors.XcpPacketError`, an error packet raises
:class:`~protocol.errors.XcpResponseError` with the standard code. Byte order is Intel
(little endian) throughout, as the slaves we talk to report in CONNECT.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from protocol.constants import (
    ERROR_DESCRIPTIONS,
    PID_ERROR,
    PID_EVENT,
    PID_RESPONSE,
    PID_SERVICE,
    CalPageMode,
    ChecksumType,
    Command,
    CommModeBasic,
    CommModeOptional,
    Resource,
    command_name,
    error_name,
)
from protocol.errors import XcpArgumentError, XcpPacketError, XcpResponseError

__all__ = [
    "ConnectInfo",
    "CommModeInfo",
    "SessionState",
    "IdInfo",
    "PgmInfo",
    "encode",
    "is_async",
    "response_payload",
    "decode_connect",
    "decode_comm_mode_info",
    "decode_status",
    "decode_get_id",
    "decode_seed",
    "decode_unlock",
    "decode_checksum",
    "decode_cal_page",
    "decode_program_start",
    "encode_set_mta",
    "encode_short_upload",
    "encode_short_download",
    "encode_build_checksum",
    "encode_program_clear",
]


# -- results -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ConnectInfo:
    """The CONNECT response: what the slave is and can do."""

    resource: Resource
    comm_mode_basic: CommModeBasic
    max_cto: int
    max_dto: int
    protocol_layer_version: int
    transport_layer_version: int

    @property
    def byte_order(self) -> str:
        """``'little'`` (Intel) or ``'big'`` (Motorola)."""
        return "big" if self.comm_mode_basic & CommModeBasic.BYTE_ORDER_MOTOROLA else "little"

    @property
    def address_granularity(self) -> int:
        """Bytes per address: 1 (BYTE), 2 (WORD) or 4 (DWORD)."""
        return {0: 1, 1: 2, 2: 4}.get((int(self.comm_mode_basic) >> 1) & 0x03, 0)

    @property
    def slave_block_mode(self) -> bool:
        """Whether UPLOAD may be answered by several response packets."""
        return bool(self.comm_mode_basic & CommModeBasic.SLAVE_BLOCK_MODE)

    @property
    def optional_info(self) -> bool:
        """Whether GET_COMM_MODE_INFO gives more (master block mode, MAX_BS, MIN_ST)."""
        return bool(self.comm_mode_basic & CommModeBasic.OPTIONAL)


@dataclass(frozen=True)
class CommModeInfo:
    """The GET_COMM_MODE_INFO response."""

    comm_mode_optional: CommModeOptional
    max_bs: int
    min_st_100us: int
    queue_size: int
    driver_version: int

    @property
    def master_block_mode(self) -> bool:
        """Whether DOWNLOAD/PROGRAM blocks continued by *_NEXT are accepted."""
        return bool(self.comm_mode_optional & CommModeOptional.MASTER_BLOCK_MODE)


@dataclass(frozen=True)
class SessionState:
    """The GET_STATUS response."""

    session_status: int
    protection: Resource
    state_number: int
    session_configuration_id: int


@dataclass(frozen=True)
class IdInfo:
    """The GET_ID response: ``data`` holds the identification when ``in_response``."""

    mode: int
    length: int
    data: bytes

    @property
    def in_response(self) -> bool:
        """Whether the identification came in the response (else: UPLOAD it from the MTA)."""
        return bool(self.mode & 0x01)


@dataclass(frozen=True)
class PgmInfo:
    """The PROGRAM_START response."""

    comm_mode_pgm: CommModeOptional
    max_cto_pgm: int
    max_bs_pgm: int
    min_st_pgm_100us: int
    queue_size_pgm: int

    @property
    def master_block_mode(self) -> bool:
        """Whether PROGRAM blocks continued by PROGRAM_NEXT are accepted."""
        return bool(self.comm_mode_pgm & CommModeOptional.MASTER_BLOCK_MODE)


# -- encoders ------------------------------------------------------------------------------
def _u8(name: str, value: int) -> int:
    if not 0 <= int(value) <= 0xFF:
        raise XcpArgumentError(f"{name} must be 0..255, got {value}")
    return int(value)


def _u32(name: str, value: int) -> int:
    if not 0 <= int(value) <= 0xFFFFFFFF:
        raise XcpArgumentError(f"{name} must be a 32-bit unsigned value, got {value}")
    return int(value)


def encode(command: Command, *params: int, data: bytes = b"") -> bytes:
    """Return a command packet made of its code, byte parameters and trailing data."""
    return bytes([int(command)] + [_u8(f"{command.name} parameter", p) for p in params]) + data


def encode_set_mta(address: int, extension: int = 0) -> bytes:
    """SET_MTA: ``[F6, reserved, reserved, extension, address (4)]``."""
    return struct.pack(
        "<BHBI", Command.SET_MTA, 0, _u8("address extension", extension), _u32("address", address)
    )


def encode_short_upload(address: int, n: int, extension: int = 0) -> bytes:
    """SHORT_UPLOAD: ``[F4, n, reserved, extension, address (4)]``."""
    return struct.pack(
        "<BBBBI",
        Command.SHORT_UPLOAD,
        _u8("n", n),
        0,
        _u8("address extension", extension),
        _u32("address", address),
    )


def encode_short_download(address: int, data: bytes, extension: int = 0) -> bytes:
    """SHORT_DOWNLOAD: ``[ED, n, reserved, extension, address (4), data]``."""
    return (
        struct.pack(
            "<BBBBI",
            Command.SHORT_DOWNLOAD,
            _u8("n", len(data)),
            0,
            _u8("address extension", extension),
            _u32("address", address),
        )
        + bytes(data)
    )


def encode_build_checksum(block_size: int) -> bytes:
    """BUILD_CHECKSUM: ``[F3, reserved x3, block size (4)]`` (from the MTA)."""
    return struct.pack("<B3xI", Command.BUILD_CHECKSUM, _u32("block size", block_size))


def encode_program_clear(length: int, mode: int = 0) -> bytes:
    """PROGRAM_CLEAR: ``[D1, mode, reserved x2, clear range (4)]`` (absolute mode 0)."""
    return struct.pack("<BB2xI", Command.PROGRAM_CLEAR, _u8("mode", mode), _u32("range", length))


# -- decoders ------------------------------------------------------------------------------
def is_async(packet: bytes) -> bool:
    """Whether ``packet`` is an event (EV) or service request (SERV), not a response."""
    return bool(packet) and packet[0] in (PID_EVENT, PID_SERVICE)


def response_payload(packet: bytes, command: int, minimum: int = 0) -> bytes:
    """Return the bytes after the PID of a positive response to ``command``.

    Raises
    ------
    XcpResponseError
        The packet is an error packet (its code, the command, the bytes after the code).
    XcpPacketError
        The packet is empty, has another PID, or has fewer than ``minimum`` payload bytes.
    """
    if packet and packet[0] == PID_RESPONSE and len(packet) > minimum:
        return bytes(packet[1:])  # the common case, kept cheap: it runs for every packet
    name = command_name(command)
    if not packet:
        raise XcpPacketError(f"empty response to {name}")
    pid = packet[0]
    if pid == PID_ERROR:
        if len(packet) < 2:
            raise XcpPacketError(f"error packet without an error code in response to {name}")
        code = packet[1]
        text = ERROR_DESCRIPTIONS.get(code, "unknown error code")
        raise XcpResponseError(
            f"{name} refused: {error_name(code)} ({text})", code, command, bytes(packet[2:])
        )
    if pid != PID_RESPONSE:
        raise XcpPacketError(f"packet with PID 0x{pid:02X} in response to {name}")
    if len(packet) - 1 < minimum:
        raise XcpPacketError(
            f"response to {name} has {len(packet) - 1} bytes after the PID, needs {minimum}"
        )
    return bytes(packet[1:])


def decode_connect(packet: bytes) -> ConnectInfo:
    """Decode the CONNECT response."""
    p = response_payload(packet, Command.CONNECT, 7)
    resource, basic, max_cto, max_dto, plv, tlv = struct.unpack_from("<BBBHBB", p)
    # Reserved bits set, or a version other than 1.x: not a CONNECT response of XCP 1.x
    # (typically a stale packet of an earlier exchange).
    if resource & ~0x1D or basic & 0x38 or plv != 1:
        raise XcpPacketError(
            f"not an XCP 1.x CONNECT response: {bytes(packet[:8]).hex(' ')}"
        )
    info = ConnectInfo(Resource(resource), CommModeBasic(basic), max_cto, max_dto, plv, tlv)
    if max_cto < 8:
        raise XcpPacketError(f"CONNECT reports MAX_CTO {max_cto} < 8")
    if info.address_granularity == 0:
        raise XcpPacketError("CONNECT reports a reserved address granularity")
    return info


def decode_comm_mode_info(packet: bytes) -> CommModeInfo:
    """Decode the GET_COMM_MODE_INFO response."""
    p = response_payload(packet, Command.GET_COMM_MODE_INFO, 7)
    _, optional, _, max_bs, min_st, queue, version = struct.unpack_from("<7B", p)
    return CommModeInfo(CommModeOptional(optional & 0x03), max_bs, min_st, queue, version)


def decode_status(packet: bytes) -> SessionState:
    """Decode the GET_STATUS response."""
    p = response_payload(packet, Command.GET_STATUS, 5)
    status, protection, state, config_id = struct.unpack_from("<BBBH", p)
    return SessionState(status, Resource(protection & 0x1D), state, config_id)


def decode_get_id(packet: bytes) -> IdInfo:
    """Decode the GET_ID response (identification in it when mode bit 0 is set)."""
    p = response_payload(packet, Command.GET_ID, 7)
    mode, _, length = struct.unpack_from("<BHI", p)
    data = b""
    if mode & 0x01:
        data = p[7 : 7 + length]
        if len(data) != length:
            raise XcpPacketError(f"GET_ID announces {length} bytes, carries {len(data)}")
    return IdInfo(mode, length, data)


def decode_seed(packet: bytes) -> tuple[int, bytes]:
    """Decode a GET_SEED response: (remaining seed length, the seed bytes it carries)."""
    p = response_payload(packet, Command.GET_SEED, 1)
    return p[0], p[1:]


def decode_unlock(packet: bytes) -> Resource:
    """Decode the UNLOCK response: the resources still protected."""
    p = response_payload(packet, Command.UNLOCK, 1)
    return Resource(p[0] & 0x1D)


def decode_checksum(packet: bytes) -> tuple[int, int]:
    """Decode the BUILD_CHECKSUM response: (checksum type, checksum value)."""
    p = response_payload(packet, Command.BUILD_CHECKSUM, 7)
    kind, _, value = struct.unpack_from("<BHI", p)
    if kind not in ChecksumType.__members__.values():
        raise XcpPacketError(f"BUILD_CHECKSUM response with unknown checksum type 0x{kind:02X}")
    return kind, value


def decode_cal_page(packet: bytes) -> int:
    """Decode the GET_CAL_PAGE response: the logical page number."""
    p = response_payload(packet, Command.GET_CAL_PAGE, 3)
    return p[2]


def decode_program_start(packet: bytes) -> PgmInfo:
    """Decode the PROGRAM_START response."""
    p = response_payload(packet, Command.PROGRAM_START, 6)
    _, mode, max_cto, max_bs, min_st, queue = struct.unpack_from("<6B", p)
    return PgmInfo(CommModeOptional(mode & 0x43), max_cto, max_bs, min_st, queue)


def cal_page_mode(ecu: bool = True, xcp: bool = True, all_segments: bool = False) -> CalPageMode:
    """Build the mode byte of SET_CAL_PAGE."""
    mode = CalPageMode(0)
    if ecu:
        mode |= CalPageMode.ECU
    if xcp:
        mode |= CalPageMode.XCP
    if all_segments:
        mode |= CalPageMode.ALL
    return mode
