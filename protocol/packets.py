"""XCP packet layouts, each defined once, and the codec built on them.

Every command the master sends and the slave serves has one :class:`CommandLayout` here: the
:class:`Layout` of its command packet and of its positive response (and, for the few error
packets that carry data, their layouts). The master packs command packets and unpacks
responses with them; the slave core unpacks command packets and packs responses with the
same objects, so a field cannot be placed differently on the two sides. :data:`LAYOUTS` holds
them by command code.

On top, the decoders (:func:`decode_connect`, ...) turn a response into its fields with the
checks the master makes; a packet that is not what the command expects raises
:class:`~protocol.errors.XcpPacketError`, an error packet raises
:class:`~protocol.errors.XcpResponseError` with the standard code. Byte order is Intel
(little endian) throughout, as the slaves we talk to report in CONNECT.

Examples
--------
>>> SET_MTA.request.pack(address=0x1000)
b'\\xf6\\x00\\x00\\x00\\x00\\x10\\x00\\x00'
>>> SET_MTA.request.unpack(bytes.fromhex("f6 00 00 00 00 10 00 00"))
SET_MTA(extension=0, address=4096)
"""

from __future__ import annotations

import operator
import re
import struct
from collections import namedtuple
from dataclasses import dataclass
from typing import Any

from protocol.constants import (
    ERROR_DESCRIPTIONS,
    PID_ERROR,
    PID_EVENT,
    PID_RESPONSE,
    PID_SERVICE,
    ChecksumType,
    Command,
    CommModeBasic,
    CommModeOptional,
    ErrorCode,
    Resource,
    command_name,
    error_name,
)
from protocol.errors import XcpArgumentError, XcpPacketError, XcpResponseError

__all__ = [
    "Layout",
    "CommandLayout",
    "LAYOUTS",
    "ERROR",
    "SEQUENCE_ERROR",
    "CHECKSUM_LIMIT_ERROR",
    "SYNCH_ANSWER",
    "ConnectInfo",
    "CommModeInfo",
    "SessionState",
    "IdInfo",
    "PgmInfo",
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
]


# -- layouts -------------------------------------------------------------------------------
_RANGES = {"B": (0, 0xFF), "b": (-0x80, 0x7F), "H": (0, 0xFFFF), "h": (-0x8000, 0x7FFF),
           "I": (0, 0xFFFFFFFF), "i": (-0x80000000, 0x7FFFFFFF)}


class Layout:
    """The byte layout of one packet: its first byte (a command code or a PID), the fixed
    little-endian fields after it and, optionally, variable-length data after those.

    Parameters
    ----------
    name : str
        What the packet is, for messages (``"SET_MTA"``, ``"CONNECT response"``).
    first : int
        The packet's first byte: the command code, PID_RESPONSE or PID_ERROR.
    fmt : str
        :mod:`struct` codes of the fields after the first byte (``x`` for reserved bytes).
    fields : str
        The fields' names, space separated, one per non-pad code.
    data : bool
        Whether variable-length bytes follow the fields (``data`` in :meth:`pack` and in
        what :meth:`unpack` returns).
    defaults : dict, optional
        Values of fields :meth:`pack` may be called without (e.g. an address extension 0).
    command : int, optional
        The command the packet belongs to (default: ``first``), for the errors of a response.
    """

    __slots__ = ("name", "first", "fields", "data", "size", "command", "_struct", "_ranges",
                 "_defaults", "_tuple", "_head")

    def __init__(self, name: str, first: int, fmt: str = "", fields: str = "", *,
                 data: bool = False, defaults: dict[str, int] | None = None,
                 command: int | None = None) -> None:
        self.name = name
        self.first = int(first)
        self.fields = tuple(fields.split())
        self.data = data
        self.command = self.first if command is None else int(command)
        self._struct = struct.Struct("<B" + fmt)
        self.size = self._struct.size
        codes = re.sub(r"\d*x", "", fmt)
        if len(codes) != len(self.fields) or any(c not in _RANGES for c in codes):
            raise XcpArgumentError(f"{name}: {fmt!r} does not match the fields {fields!r}")
        self._ranges = [_RANGES[c] for c in codes]
        self._defaults = dict(defaults or {})
        self._tuple = namedtuple(name.replace(" ", "_"),  # type: ignore[misc]
                                 self.fields + (("data",) if data else ()))
        self._head = bytes([self.first])   # a layout of the first byte and data alone

    def __repr__(self) -> str:
        return f"Layout({self.name!r}, {self.size} bytes: {' '.join(self.fields) or '-'})"

    def pack(self, *, data: bytes = b"", **values: int) -> bytes:
        """The packet with these field values (and ``data`` after them).

        Raises
        ------
        XcpArgumentError
            A field is missing, unknown, not an integer or outside its width (naming it).
        """
        if not values and not self.fields and self.data:
            return self._head + bytes(data)   # PID + data (an UPLOAD response): per packet
        unknown = set(values) - set(self.fields)
        if unknown:
            raise XcpArgumentError(f"{self.name} has no field {sorted(unknown)[0]}")
        if data and not self.data:
            raise XcpArgumentError(f"{self.name} carries no data")
        out = [self.first]
        for name, (low, high) in zip(self.fields, self._ranges, strict=True):
            value = values.get(name, self._defaults.get(name))
            if value is None:
                raise XcpArgumentError(f"{self.name}: {name} missing")
            try:
                number = operator.index(value)
            except TypeError:
                raise XcpArgumentError(f"{self.name} {name} must be an integer, got "
                                       f"{value!r}") from None
            if not low <= number <= high:
                raise XcpArgumentError(f"{self.name} {name} must be {low}..{high}, got {value}")
            out.append(number)
        return self._struct.pack(*out) + bytes(data)

    def unpack(self, packet: bytes) -> Any:
        """The fields of ``packet`` (a named tuple; ``data`` last when the layout has data).
        Bytes past the fields of a layout without data are ignored (CAN pads frames).

        Raises
        ------
        XcpResponseError
            ``packet`` is an error packet where this positive response was expected.
        XcpPacketError
            ``packet`` starts with another byte, or is shorter than the fields.
        """
        if not packet or packet[0] != self.first:
            if self.first == PID_RESPONSE:
                response_payload(packet, self.command)  # raises the error packet's error
            got = f"0x{packet[0]:02X}" if packet else "nothing"
            raise XcpPacketError(f"{self.name}: starts with {got}, not 0x{self.first:02X}")
        if len(packet) < self.size:
            raise XcpPacketError(f"{self.name} needs {self.size} bytes, got {len(packet)}")
        values = self._struct.unpack_from(packet)[1:]
        if self.data:
            return self._tuple(*values, bytes(packet[self.size:]))
        return self._tuple(*values)


@dataclass(frozen=True)
class CommandLayout:
    """The command packet and the positive response of one command.

    Attributes
    ----------
    command : Command
    request : Layout
        The command packet (the master packs it, the slave unpacks it).
    response : Layout
        The positive response (the slave packs it, the master unpacks it).
    """

    command: Command
    request: Layout
    response: Layout


def _define(command: Command, request: tuple[str, str] = ("", ""),
            response: tuple[str, str] = ("", ""), *, request_data: bool = False,
            response_data: bool = False, defaults: dict[str, int] | None = None,
            response_first: int = PID_RESPONSE) -> CommandLayout:
    name = command.name
    return CommandLayout(
        command,
        Layout(name, command, *request, data=request_data, defaults=defaults),
        Layout(f"{name} response", response_first, *response, data=response_data,
               command=command))


#: every error packet: ``[FE, code]``, then data some errors carry
ERROR = Layout("error packet", PID_ERROR, "B", "code", data=True)
#: ERR_SEQUENCE of a broken master block: the number of elements the slave still expected
SEQUENCE_ERROR = Layout("ERR_SEQUENCE packet", PID_ERROR, "BB", "code remaining")
#: ERR_OUT_OF_RANGE of BUILD_CHECKSUM: the largest block the slave checks in one command
CHECKSUM_LIMIT_ERROR = Layout("BUILD_CHECKSUM ERR_OUT_OF_RANGE packet", PID_ERROR, "B2xI",
                              "code max_block")

CONNECT = _define(Command.CONNECT, ("B", "mode"),
                  ("BBBHBB", "resource comm_mode_basic max_cto max_dto protocol_layer_version "
                             "transport_layer_version"), defaults={"mode": 0})
DISCONNECT = _define(Command.DISCONNECT)
GET_STATUS = _define(Command.GET_STATUS, response=(
    "BBBH", "session_status protection state_number session_configuration_id"))
#: SYNCH is answered by the error packet ERR_CMD_SYNCH
SYNCH = _define(Command.SYNCH, response=("B", "code"), response_first=PID_ERROR)
GET_COMM_MODE_INFO = _define(Command.GET_COMM_MODE_INFO, response=(
    "xBxBBBB", "comm_mode_optional max_bs min_st_100us queue_size driver_version"))
GET_ID = _define(Command.GET_ID, ("B", "id_type"), ("B2xI", "mode length"),
                 response_data=True)
GET_SEED = _define(Command.GET_SEED, ("BB", "mode resource"), ("B", "length"),
                   response_data=True)
UNLOCK = _define(Command.UNLOCK, ("B", "length"), ("B", "protection"), request_data=True)
SET_MTA = _define(Command.SET_MTA, ("2xBI", "extension address"), defaults={"extension": 0})
UPLOAD = _define(Command.UPLOAD, ("B", "n"), response_data=True)
SHORT_UPLOAD = _define(Command.SHORT_UPLOAD, ("BxBI", "n extension address"),
                       response_data=True, defaults={"extension": 0})
BUILD_CHECKSUM = _define(Command.BUILD_CHECKSUM, ("3xI", "block_size"),
                         ("B2xI", "checksum_type checksum"))
USER_CMD = _define(Command.USER_CMD, ("B", "sub_command"), request_data=True,
                   response_data=True)
DOWNLOAD = _define(Command.DOWNLOAD, ("B", "n"), request_data=True)
DOWNLOAD_NEXT = _define(Command.DOWNLOAD_NEXT, ("B", "remaining"), request_data=True)
DOWNLOAD_MAX = _define(Command.DOWNLOAD_MAX, request_data=True)
SHORT_DOWNLOAD = _define(Command.SHORT_DOWNLOAD, ("BxBI", "n extension address"),
                         request_data=True, defaults={"extension": 0})
SET_CAL_PAGE = _define(Command.SET_CAL_PAGE, ("BBB", "mode segment page"))
GET_CAL_PAGE = _define(Command.GET_CAL_PAGE, ("BB", "mode segment"), ("2xB", "page"))
COPY_CAL_PAGE = _define(Command.COPY_CAL_PAGE, (
    "BBBB", "source_segment source_page dest_segment dest_page"))
PROGRAM_START = _define(Command.PROGRAM_START, response=(
    "xBBBBB", "comm_mode_pgm max_cto_pgm max_bs_pgm min_st_pgm_100us queue_size_pgm"))
PROGRAM_CLEAR = _define(Command.PROGRAM_CLEAR, ("B2xI", "mode length"), defaults={"mode": 0})
PROGRAM = _define(Command.PROGRAM, ("B", "n"), request_data=True)
PROGRAM_NEXT = _define(Command.PROGRAM_NEXT, ("B", "remaining"), request_data=True)
PROGRAM_RESET = _define(Command.PROGRAM_RESET)

#: every command fineseek speaks, by command code
LAYOUTS: dict[Command, CommandLayout] = {
    c.command: c for c in (
        CONNECT, DISCONNECT, GET_STATUS, SYNCH, GET_COMM_MODE_INFO, GET_ID, GET_SEED, UNLOCK,
        SET_MTA, UPLOAD, SHORT_UPLOAD, BUILD_CHECKSUM, USER_CMD, DOWNLOAD, DOWNLOAD_NEXT,
        DOWNLOAD_MAX, SHORT_DOWNLOAD, SET_CAL_PAGE, GET_CAL_PAGE, COPY_CAL_PAGE, PROGRAM_START,
        PROGRAM_CLEAR, PROGRAM, PROGRAM_NEXT, PROGRAM_RESET)
}

#: the slave's answer to SYNCH, which delimits everything older on the link
SYNCH_ANSWER: bytes = SYNCH.response.pack(code=ErrorCode.ERR_CMD_SYNCH)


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
    f = CONNECT.response.unpack(packet)
    # Reserved bits set, or a version other than 1.x: not a CONNECT response of XCP 1.x
    # (typically a stale packet of an earlier exchange).
    if f.resource & ~0x1D or f.comm_mode_basic & 0x38 or f.protocol_layer_version != 1:
        raise XcpPacketError(
            f"not an XCP 1.x CONNECT response: {bytes(packet[:8]).hex(' ')}"
        )
    info = ConnectInfo(Resource(f.resource), CommModeBasic(f.comm_mode_basic), f.max_cto,
                       f.max_dto, f.protocol_layer_version, f.transport_layer_version)
    if f.max_cto < 8:
        raise XcpPacketError(f"CONNECT reports MAX_CTO {f.max_cto} < 8")
    if info.address_granularity == 0:
        raise XcpPacketError("CONNECT reports a reserved address granularity")
    return info


def decode_comm_mode_info(packet: bytes) -> CommModeInfo:
    """Decode the GET_COMM_MODE_INFO response."""
    f = GET_COMM_MODE_INFO.response.unpack(packet)
    return CommModeInfo(CommModeOptional(f.comm_mode_optional & 0x03), f.max_bs,
                        f.min_st_100us, f.queue_size, f.driver_version)


def decode_status(packet: bytes) -> SessionState:
    """Decode the GET_STATUS response."""
    f = GET_STATUS.response.unpack(packet)
    return SessionState(f.session_status, Resource(f.protection & 0x1D), f.state_number,
                        f.session_configuration_id)


def decode_get_id(packet: bytes) -> IdInfo:
    """Decode the GET_ID response (identification in it when mode bit 0 is set)."""
    f = GET_ID.response.unpack(packet)
    data = b""
    if f.mode & 0x01:
        data = f.data[: f.length]
        if len(data) != f.length:
            raise XcpPacketError(f"GET_ID announces {f.length} bytes, carries {len(data)}")
    return IdInfo(f.mode, f.length, data)


def decode_seed(packet: bytes) -> tuple[int, bytes]:
    """Decode a GET_SEED response: (remaining seed length, the seed bytes it carries)."""
    f = GET_SEED.response.unpack(packet)
    return f.length, f.data


def decode_unlock(packet: bytes) -> Resource:
    """Decode the UNLOCK response: the resources still protected."""
    return Resource(UNLOCK.response.unpack(packet).protection & 0x1D)


def decode_checksum(packet: bytes) -> tuple[int, int]:
    """Decode the BUILD_CHECKSUM response: (checksum type, checksum value)."""
    f = BUILD_CHECKSUM.response.unpack(packet)
    if f.checksum_type not in ChecksumType.__members__.values():
        raise XcpPacketError(
            f"BUILD_CHECKSUM response with unknown checksum type 0x{f.checksum_type:02X}")
    return f.checksum_type, f.checksum


def decode_cal_page(packet: bytes) -> int:
    """Decode the GET_CAL_PAGE response: the logical page number."""
    return GET_CAL_PAGE.response.unpack(packet).page


def decode_program_start(packet: bytes) -> PgmInfo:
    """Decode the PROGRAM_START response."""
    f = PROGRAM_START.response.unpack(packet)
    return PgmInfo(CommModeOptional(f.comm_mode_pgm & 0x43), f.max_cto_pgm, f.max_bs_pgm,
                   f.min_st_pgm_100us, f.queue_size_pgm)
