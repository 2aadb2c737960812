"""Sans-IO XCP slave: the command processor of a board, fed with packets.

:class:`XcpSlave` owns the session state of the standard (connected, resource protection,
MTA, master block transfers in progress, PGM active) and turns each command packet into the
response packets the standard prescribes. It holds no thread, socket or clock: a transport
feeds it packets and sends what it returns (see :mod:`protocol.can_transport` and
:mod:`protocol.sxi`). What the memory *is* belongs to a :class:`SlaveBackend`, which the
board firmware implements.

Conventions, as in the standard: Intel byte order, address granularity BYTE, one address
extension (0). DAQ and STIM are not supported. A slave that is not connected ignores every
command except CONNECT (it does not answer). Empty packets are dropped.

Seed and key: the core asks the backend for a seed (``get_seed``) and hands it the complete
key (``unlock``). A wrong key is answered with ERR_ACCESS_LOCKED and the slave disconnects,
as the standard requires; rate limiting of wrong keys (e.g. refusing seeds for a while with
ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE) is the backend's business.
"""

from __future__ import annotations

import logging
import struct
import zlib
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from protocol.constants import (
    PID_ERROR,
    PID_RESPONSE,
    PROTOCOL_LAYER_VERSION,
    TRANSPORT_LAYER_VERSION,
    CalPageMode,
    ChecksumType,
    Command,
    CommModeBasic,
    CommModeOptional,
    ErrorCode,
    Resource,
    command_name,
    error_name,
)
from protocol.errors import XcpArgumentError, XcpSlaveError

__all__ = ["SlaveBackend", "SlaveConfig", "XcpSlave"]

log = logging.getLogger(__name__)

_SUPPORTED_RESOURCES = Resource.CAL_PAG | Resource.PGM


class SlaveBackend(ABC):
    """What a board implements behind :class:`XcpSlave`.

    Every method may raise :class:`~protocol.errors.XcpSlaveError` with the standard code that
    describes the refusal (``ERR_OUT_OF_RANGE`` for an address outside every segment,
    ``ERR_ACCESS_DENIED`` for memory that cannot be read, ``ERR_WRITE_PROTECTED`` for
    read-only memory, ``ERR_PAGE_NOT_VALID`` / ``ERR_SEGMENT_NOT_VALID`` / ``ERR_MODE_NOT_VALID``
    for calibration pages, ``ERR_GENERIC`` / ``ERR_VERIFY`` for programming). Any other
    exception is a firmware bug: the core logs it and answers ``ERR_GENERIC``.

    Addresses are byte addresses (address granularity BYTE, address extension 0).
    """

    # -- memory ----------------------------------------------------------------------------
    @abstractmethod
    def read(self, address: int, n: int) -> bytes:
        """Return ``n`` bytes starting at ``address`` (UPLOAD, SHORT_UPLOAD, BUILD_CHECKSUM)."""

    @abstractmethod
    def write(self, address: int, data: bytes) -> None:
        """Write ``data`` at ``address`` (DOWNLOAD family; the whole block at once)."""

    # -- seed and key ----------------------------------------------------------------------
    def get_seed(self, resource: Resource) -> bytes:
        """Return a fresh seed for unlocking ``resource`` (one of CAL_PAG, PGM)."""
        raise XcpSlaveError("this board has no seed/key", ErrorCode.ERR_OUT_OF_RANGE)

    def unlock(self, resource: Resource, key: bytes) -> bool:
        """Return whether ``key`` unlocks ``resource`` for the seed last returned."""
        return False

    # -- calibration pages -----------------------------------------------------------------
    def set_cal_page(self, mode: CalPageMode, segment: int, page: int) -> None:
        """Select ``page`` of ``segment`` for the ECU and/or XCP access given by ``mode``."""
        raise XcpSlaveError("this board has no calibration pages", ErrorCode.ERR_CMD_UNKNOWN)

    def get_cal_page(self, mode: CalPageMode, segment: int) -> int:
        """Return the page of ``segment`` active for ``mode`` (ECU or XCP access)."""
        raise XcpSlaveError("this board has no calibration pages", ErrorCode.ERR_CMD_UNKNOWN)

    def copy_cal_page(
        self, source_segment: int, source_page: int, dest_segment: int, dest_page: int
    ) -> None:
        """Copy a calibration page onto another one."""
        raise XcpSlaveError("this board has no calibration pages", ErrorCode.ERR_CMD_UNKNOWN)

    # -- programming -----------------------------------------------------------------------
    def program_start(self) -> None:
        """Enter the programming state (PROGRAM_START); may refuse with ERR_GENERIC."""
        raise XcpSlaveError("this board cannot be programmed", ErrorCode.ERR_CMD_UNKNOWN)

    def program_clear(self, address: int, length: int) -> None:
        """Erase ``length`` bytes of non-volatile memory from ``address`` (absolute mode)."""
        raise XcpSlaveError("this board cannot be programmed", ErrorCode.ERR_CMD_UNKNOWN)

    def program(self, address: int, data: bytes) -> None:
        """Program ``data`` at ``address`` (the whole PROGRAM block at once)."""
        raise XcpSlaveError("this board cannot be programmed", ErrorCode.ERR_CMD_UNKNOWN)

    def program_reset(self) -> None:
        """Leave programming and reboot (PROGRAM_RESET); the session ends afterwards."""
        raise XcpSlaveError("this board cannot be programmed", ErrorCode.ERR_CMD_UNKNOWN)

    # -- status, identification, user command ----------------------------------------------
    def busy(self, command: Command) -> bool:
        """Return True to answer ``command`` with ERR_CMD_BUSY.

        Not asked for CONNECT, DISCONNECT, GET_STATUS, SYNCH and GET_COMM_MODE_INFO.
        """
        return False

    def identification(self, id_type: int) -> bytes | None:
        """Return the identification of GET_ID ``id_type`` (see :class:`IdType`), or None."""
        return None

    def user_cmd(self, sub_command: int, payload: bytes) -> bytes:
        """Execute USER_CMD ``sub_command``; return the bytes after the positive PID."""
        raise XcpSlaveError("no user commands", ErrorCode.ERR_CMD_UNKNOWN)

    def on_connect(self) -> None:  # noqa: B027 - optional hook, empty by design
        """Called after every successful CONNECT."""

    def on_disconnect(self) -> None:  # noqa: B027 - optional hook, empty by design
        """Called when the session ends (DISCONNECT, wrong key, PROGRAM_RESET)."""


@dataclass(frozen=True)
class SlaveConfig:
    """Communication properties of a slave, as reported in CONNECT and GET_COMM_MODE_INFO.

    Parameters
    ----------
    max_cto : int
        Largest command/response packet, bytes (8 on classic CAN, up to 64 on CAN FD,
        up to 255 on SxI).
    max_dto : int
        Largest data transfer packet, bytes (reported only: DAQ is not supported).
    slave_block_mode : bool
        Whether UPLOAD may ask for more than ``max_cto - 1`` bytes, answered by several
        response packets.
    master_block_mode : bool
        Whether DOWNLOAD and PROGRAM accept a block continued by DOWNLOAD_NEXT/PROGRAM_NEXT.
    max_bs : int
        Largest master block, in command packets (1..255).
    min_st_100us : int
        Separation time the master must leave between block packets, in units of 100 us.
    queue_size : int
        Interleaved-mode queue size (0: interleaved mode not supported).
    protected : Resource
        Resources locked at CONNECT until unlocked by seed and key (subset of CAL_PAG | PGM).
    max_checksum_block : int
        Largest BUILD_CHECKSUM block, bytes.
    driver_version : int
        XCP driver version number reported by GET_COMM_MODE_INFO.
    """

    max_cto: int = 8
    max_dto: int = 8
    slave_block_mode: bool = True
    master_block_mode: bool = True
    max_bs: int = 255
    min_st_100us: int = 0
    queue_size: int = 0
    protected: Resource = Resource.PGM
    max_checksum_block: int = 1 << 24
    driver_version: int = 0x10

    def __post_init__(self) -> None:
        if not 8 <= self.max_cto <= 255:
            raise XcpArgumentError(f"max_cto must be in 8..255 bytes, got {self.max_cto}")
        if not 8 <= self.max_dto <= 0xFFFF:
            raise XcpArgumentError(f"max_dto must be in 8..65535 bytes, got {self.max_dto}")
        if not 1 <= self.max_bs <= 255:
            raise XcpArgumentError(f"max_bs must be in 1..255 packets, got {self.max_bs}")
        if Resource(self.protected) & ~_SUPPORTED_RESOURCES:
            raise XcpArgumentError("only CAL_PAG and PGM can be protected (DAQ/STIM not supported)")


class _Reply(Exception):
    """Internal: abort a command with an error packet."""

    def __init__(self, code: int, message: str, payload: bytes = b"") -> None:
        super().__init__(message)
        self.code = code
        self.payload = payload


@dataclass
class _BlockTransfer:
    """A master block (DOWNLOAD + DOWNLOAD_NEXT or PROGRAM + PROGRAM_NEXT) in progress."""

    next_command: Command
    address: int
    remaining: int
    data: bytearray = field(default_factory=bytearray)


# Commands that need an unlocked resource, and the resource.
_NEEDS = {
    Command.DOWNLOAD: Resource.CAL_PAG,
    Command.DOWNLOAD_NEXT: Resource.CAL_PAG,
    Command.DOWNLOAD_MAX: Resource.CAL_PAG,
    Command.SHORT_DOWNLOAD: Resource.CAL_PAG,
    Command.SET_CAL_PAGE: Resource.CAL_PAG,
    Command.GET_CAL_PAGE: Resource.CAL_PAG,
    Command.COPY_CAL_PAGE: Resource.CAL_PAG,
    Command.PROGRAM_START: Resource.PGM,
    Command.PROGRAM_CLEAR: Resource.PGM,
    Command.PROGRAM: Resource.PGM,
    Command.PROGRAM_NEXT: Resource.PGM,
    Command.PROGRAM_RESET: Resource.PGM,
}
# Commands that are refused (ERR_PGM_ACTIVE) while programming is active.
_NOT_DURING_PGM = {
    Command.DOWNLOAD,
    Command.DOWNLOAD_NEXT,
    Command.DOWNLOAD_MAX,
    Command.SHORT_DOWNLOAD,
    Command.SET_CAL_PAGE,
    Command.COPY_CAL_PAGE,
}
_NEVER_BUSY = {
    Command.CONNECT,
    Command.DISCONNECT,
    Command.GET_STATUS,
    Command.SYNCH,
    Command.GET_COMM_MODE_INFO,
}


class XcpSlave:
    """The XCP command processor of a board.

    Parameters
    ----------
    backend : SlaveBackend
        The board's memory, pages, seed/key and programming.
    config : SlaveConfig, optional
        Communication properties (defaults: classic CAN, MAX_CTO = MAX_DTO = 8, both block
        modes, PGM protected).

    Examples
    --------
    >>> slave = XcpSlave(backend, SlaveConfig(max_cto=64))          # doctest: +SKIP
    >>> slave.handle(bytes([0xFF, 0x00]))                            # doctest: +SKIP
    [b'\\xff\\x11\\xc0@@\\x00\\x01\\x01']
    """

    byte_order = "little"
    address_granularity = 1

    def __init__(self, backend: SlaveBackend, config: SlaveConfig | None = None) -> None:
        self.backend = backend
        self.config = config or SlaveConfig()
        self.connected = False
        self.protection = Resource(0)
        self.pgm_active = False
        self._mta = 0
        self._id_buffer: bytes | None = None  # GET_ID mode 0: UPLOAD reads this
        self._block: _BlockTransfer | None = None
        self._seed: tuple[Resource, bytes] | None = None  # resource, remaining seed bytes
        self._seed_resource: Resource | None = None
        self._key: tuple[Resource, int, bytearray] | None = None  # resource, total, received
        self._handlers = {
            Command.CONNECT: self._connect,
            Command.DISCONNECT: self._disconnect,
            Command.GET_STATUS: self._get_status,
            Command.SYNCH: self._synch,
            Command.GET_COMM_MODE_INFO: self._get_comm_mode_info,
            Command.GET_ID: self._get_id,
            Command.GET_SEED: self._get_seed,
            Command.UNLOCK: self._unlock,
            Command.SET_MTA: self._set_mta,
            Command.UPLOAD: self._upload,
            Command.SHORT_UPLOAD: self._short_upload,
            Command.BUILD_CHECKSUM: self._build_checksum,
            Command.USER_CMD: self._user_cmd,
            Command.DOWNLOAD: self._download,
            Command.DOWNLOAD_NEXT: self._download_next,
            Command.DOWNLOAD_MAX: self._download_max,
            Command.SHORT_DOWNLOAD: self._short_download,
            Command.SET_CAL_PAGE: self._set_cal_page,
            Command.GET_CAL_PAGE: self._get_cal_page,
            Command.COPY_CAL_PAGE: self._copy_cal_page,
            Command.PROGRAM_START: self._program_start,
            Command.PROGRAM_CLEAR: self._program_clear,
            Command.PROGRAM: self._program,
            Command.PROGRAM_NEXT: self._program_next,
            Command.PROGRAM_RESET: self._program_reset,
        }

    # -- properties ------------------------------------------------------------------------
    @property
    def MAX_CTO(self) -> int:  # noqa: N802 - the standard's name
        """Largest command/response packet, bytes."""
        return self.config.max_cto

    @property
    def MAX_DTO(self) -> int:  # noqa: N802 - the standard's name
        """Largest data transfer packet, bytes."""
        return self.config.max_dto

    @property
    def mta(self) -> int:
        """The memory transfer address (next byte UPLOAD/DOWNLOAD/PROGRAM touch)."""
        return self._mta

    # -- entry point -----------------------------------------------------------------------
    def handle(self, packet: bytes) -> list[bytes]:
        """Process one command packet and return the response packets (possibly none).

        Trailing bytes beyond a command's length are ignored (CAN pads frames); a packet
        shorter than its command requires is answered with ERR_CMD_SYNTAX.
        """
        packet = bytes(packet)
        if not packet:
            return []
        code = packet[0]
        if not self.connected and code != Command.CONNECT:
            log.debug("ignoring %s while disconnected", command_name(code))
            return []
        try:
            command = Command(code)
        except ValueError:
            command = None
        handler = self._handlers.get(command) if command is not None else None
        try:
            if handler is None:
                raise _Reply(ErrorCode.ERR_CMD_UNKNOWN, f"unsupported command 0x{code:02X}")
            self._check_block_sequence(command)
            if command not in _NEVER_BUSY and self.backend.busy(command):
                raise _Reply(ErrorCode.ERR_CMD_BUSY, "board busy")
            needed = _NEEDS.get(command)
            if needed is not None and self.protection & needed:
                raise _Reply(ErrorCode.ERR_ACCESS_LOCKED, f"{needed.name} is locked")
            if self.pgm_active and command in _NOT_DURING_PGM:
                raise _Reply(ErrorCode.ERR_PGM_ACTIVE, "programming is active")
            responses = handler(packet)
        except _Reply as reply:
            log.debug("%s -> %s (%s)", command_name(code), error_name(reply.code), reply)
            return [bytes([PID_ERROR, reply.code]) + reply.payload]
        except XcpSlaveError as exc:
            code_out = exc.code if exc.code is not None else ErrorCode.ERR_GENERIC
            log.debug("%s -> %s (%s)", command_name(code), error_name(code_out), exc)
            return [bytes([PID_ERROR, code_out & 0xFF])]
        except Exception:  # a firmware bug must not kill the command processor
            log.exception("backend failed while handling %s", command_name(code))
            self._block = None
            return [bytes([PID_ERROR, ErrorCode.ERR_GENERIC])]
        return responses

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _need(packet: bytes, n: int) -> None:
        if len(packet) < n:
            raise _Reply(
                ErrorCode.ERR_CMD_SYNTAX,
                f"{command_name(packet[0])} needs {n} bytes, got {len(packet)}",
            )

    @staticmethod
    def _ok(payload: bytes = b"") -> list[bytes]:
        return [bytes([PID_RESPONSE]) + payload]

    def _check_block_sequence(self, command: Command) -> None:
        block = self._block
        if block is None:
            if command in (Command.DOWNLOAD_NEXT, Command.PROGRAM_NEXT):
                raise _Reply(ErrorCode.ERR_SEQUENCE, f"{command.name} without a block")
            return
        if command == block.next_command or command == Command.SYNCH:
            return
        # Any other command aborts the block; nothing of it was written.
        self._block = None
        if command not in (Command.CONNECT, Command.DISCONNECT):
            raise _Reply(
                ErrorCode.ERR_SEQUENCE,
                f"{command.name} while a {block.next_command.name} block was open",
                bytes([block.remaining & 0xFF]),
            )

    def _lock_all(self) -> None:
        self.protection = Resource(self.config.protected)

    def _end_session(self) -> None:
        was = self.connected
        self.connected = False
        self.pgm_active = False
        self._block = None
        self._seed = None
        self._key = None
        self._id_buffer = None
        self._lock_all()
        if was:
            self.backend.on_disconnect()

    def _read(self, n: int) -> bytes:
        if self._id_buffer is not None:
            data, self._id_buffer = self._id_buffer[:n], self._id_buffer[n:]
            if len(data) < n:
                self._id_buffer = None
                raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, "upload beyond the identification")
            return data
        data = bytes(self.backend.read(self._mta, n))
        if len(data) != n:
            raise _Reply(ErrorCode.ERR_GENERIC, f"backend returned {len(data)} of {n} bytes")
        self._mta = (self._mta + n) & 0xFFFFFFFF
        return data

    def _set_address(self, extension: int, address: int) -> None:
        if extension != 0:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"address extension {extension} not 0")
        self._mta = address
        self._id_buffer = None

    # -- standard commands -----------------------------------------------------------------
    def _connect(self, packet: bytes) -> list[bytes]:
        self._need(packet, 2)
        if packet[1] not in (0, 1):
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"CONNECT mode {packet[1]} unknown")
        self._end_session()
        self.connected = True
        self._mta = 0
        self.backend.on_connect()
        cfg = self.config
        basic = CommModeBasic.OPTIONAL  # Intel byte order, granularity BYTE
        if cfg.slave_block_mode:
            basic |= CommModeBasic.SLAVE_BLOCK_MODE
        payload = struct.pack(
            "<BBBHBB",
            int(_SUPPORTED_RESOURCES),
            int(basic),
            cfg.max_cto,
            cfg.max_dto,
            PROTOCOL_LAYER_VERSION,
            TRANSPORT_LAYER_VERSION,
        )
        return self._ok(payload)

    def _disconnect(self, packet: bytes) -> list[bytes]:
        self._end_session()
        return self._ok()

    def _get_status(self, packet: bytes) -> list[bytes]:
        return self._ok(struct.pack("<BBBH", 0, int(self.protection), 0, 0))

    def _synch(self, packet: bytes) -> list[bytes]:
        self._block = None
        return [bytes([PID_ERROR, ErrorCode.ERR_CMD_SYNCH])]

    def _get_comm_mode_info(self, packet: bytes) -> list[bytes]:
        cfg = self.config
        optional = CommModeOptional(0)
        if cfg.master_block_mode:
            optional |= CommModeOptional.MASTER_BLOCK_MODE
        if cfg.queue_size:
            optional |= CommModeOptional.INTERLEAVED_MODE
        payload = struct.pack(
            "<BBBBBBB",
            0,
            int(optional),
            0,
            cfg.max_bs if cfg.master_block_mode else 0,
            cfg.min_st_100us,
            cfg.queue_size,
            cfg.driver_version,
        )
        return self._ok(payload)

    def _get_id(self, packet: bytes) -> list[bytes]:
        self._need(packet, 2)
        ident = self.backend.identification(packet[1]) or b""
        if len(ident) <= self.config.max_cto - 8:
            # Mode bit 0 set: the identification follows in this response.
            return self._ok(struct.pack("<BHI", 1, 0, len(ident)) + ident)
        self._id_buffer = bytes(ident)  # mode 0: the master UPLOADs it from the MTA
        return self._ok(struct.pack("<BHI", 0, 0, len(ident)))

    def _get_seed(self, packet: bytes) -> list[bytes]:
        self._need(packet, 3)
        mode, resource_bits = packet[1], packet[2]
        room = self.config.max_cto - 2
        if mode == 0:
            try:
                resource = Resource(resource_bits)
            except ValueError:
                resource = None
            if resource is None or resource not in (Resource.CAL_PAG, Resource.PGM):
                raise _Reply(
                    ErrorCode.ERR_OUT_OF_RANGE, f"GET_SEED resource 0x{resource_bits:02X}"
                )
            self._key = None
            if not self.protection & resource:
                self._seed = None
                return self._ok(bytes([0]))  # length 0: the resource is unprotected
            seed = bytes(self.backend.get_seed(resource))
            if not 1 <= len(seed) <= 255:
                raise _Reply(ErrorCode.ERR_GENERIC, f"seed of {len(seed)} bytes")
            self._seed_resource = resource
            self._seed = (resource, seed[room:])
            return self._ok(bytes([len(seed)]) + seed[:room])
        if mode == 1:
            if self._seed is None or not self._seed[1]:
                raise _Reply(ErrorCode.ERR_SEQUENCE, "GET_SEED mode 1 without pending seed")
            resource, rest = self._seed
            self._seed = (resource, rest[room:])
            return self._ok(bytes([len(rest)]) + rest[:room])
        raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"GET_SEED mode {mode}")

    def _unlock(self, packet: bytes) -> list[bytes]:
        self._need(packet, 2)
        length = packet[1]
        room = self.config.max_cto - 2
        if self._key is None:
            if self._seed_resource is None or length == 0:
                raise _Reply(ErrorCode.ERR_SEQUENCE, "UNLOCK without GET_SEED")
            self._key = (self._seed_resource, length, bytearray())
        resource, total, received = self._key
        if length != total - len(received):
            self._key = None
            self._seed_resource = None
            raise _Reply(ErrorCode.ERR_SEQUENCE, "UNLOCK remaining length out of sequence")
        part = packet[2 : 2 + min(length, room)]
        if len(part) < min(length, room):
            self._key = None
            raise _Reply(ErrorCode.ERR_CMD_SYNTAX, "UNLOCK packet shorter than its length")
        received += part
        if len(received) < total:
            return self._ok(bytes([int(self.protection)]))
        self._key = None
        self._seed = None
        self._seed_resource = None
        if self.backend.unlock(resource, bytes(received)):
            self.protection &= ~resource
            log.info("%s unlocked", resource.name)
            return self._ok(bytes([int(self.protection)]))
        log.warning("wrong key for %s: disconnecting", resource.name)
        self._end_session()
        return [bytes([PID_ERROR, ErrorCode.ERR_ACCESS_LOCKED])]

    def _set_mta(self, packet: bytes) -> list[bytes]:
        self._need(packet, 8)
        _, _, extension, address = struct.unpack_from("<BHBI", packet)
        self._set_address(extension, address)
        return self._ok()

    def _upload(self, packet: bytes) -> list[bytes]:
        self._need(packet, 2)
        n = packet[1]
        room = self.config.max_cto - 1
        if n == 0:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, "UPLOAD of 0 bytes")
        if n > room and not self.config.slave_block_mode:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"UPLOAD of {n} > {room} bytes")
        data = self._read(n)
        return [bytes([PID_RESPONSE]) + data[i : i + room] for i in range(0, n, room)]

    def _short_upload(self, packet: bytes) -> list[bytes]:
        self._need(packet, 8)
        n, _, extension, address = struct.unpack_from("<BBBI", packet, 1)
        if not 1 <= n <= self.config.max_cto - 1:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"SHORT_UPLOAD of {n} bytes")
        self._set_address(extension, address)
        return self._ok(self._read(n))

    def _build_checksum(self, packet: bytes) -> list[bytes]:
        self._need(packet, 8)
        (size,) = struct.unpack_from("<I", packet, 4)
        limit = self.config.max_checksum_block
        if size == 0 or size > limit:
            raise _Reply(
                ErrorCode.ERR_OUT_OF_RANGE,
                f"checksum block of {size} bytes (max {limit})",
                struct.pack("<BBI", 0, 0, limit),
            )
        crc = 0
        chunk = 4096
        for start in range(0, size, chunk):
            crc = zlib.crc32(self._read(min(chunk, size - start)), crc)
        return self._ok(struct.pack("<BHI", ChecksumType.XCP_CRC_32, 0, crc))

    def _user_cmd(self, packet: bytes) -> list[bytes]:
        self._need(packet, 2)
        return self._ok(bytes(self.backend.user_cmd(packet[1], packet[2:])))

    # -- calibration -----------------------------------------------------------------------
    def _begin_block(
        self, packet: bytes, first: Command, next_command: Command, block_mode: bool
    ) -> list[bytes]:
        self._need(packet, 2)
        n = packet[1]
        room = self.config.max_cto - 2
        if n <= room:
            self._need(packet, 2 + n)
            return self._finish_block(first, self._mta, bytes(packet[2 : 2 + n]))
        if not block_mode:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"{first.name} of {n} > {room} bytes")
        packets = 1 + -(-(n - room) // room)
        if packets > self.config.max_bs:
            raise _Reply(
                ErrorCode.ERR_OUT_OF_RANGE,
                f"{first.name} block of {packets} packets > MAX_BS {self.config.max_bs}",
            )
        self._need(packet, 2 + room)
        self._block = _BlockTransfer(next_command, self._mta, n - room, bytearray(packet[2:]))
        del self._block.data[room:]
        return []

    def _continue_block(self, packet: bytes) -> list[bytes]:
        block = self._block
        assert block is not None  # guaranteed by _check_block_sequence
        self._need(packet, 2)
        if packet[1] != block.remaining:
            self._block = None
            raise _Reply(
                ErrorCode.ERR_SEQUENCE,
                f"{block.next_command.name} announced {packet[1]}, expected {block.remaining}",
                bytes([block.remaining]),
            )
        take = min(block.remaining, self.config.max_cto - 2)
        if len(packet) < 2 + take:
            self._block = None
            raise _Reply(ErrorCode.ERR_CMD_SYNTAX, f"{block.next_command.name} too short")
        block.data += packet[2 : 2 + take]
        block.remaining -= take
        if block.remaining:
            return []
        self._block = None
        first = Command.DOWNLOAD if block.next_command == Command.DOWNLOAD_NEXT else Command.PROGRAM
        return self._finish_block(first, block.address, bytes(block.data))

    def _finish_block(self, first: Command, address: int, data: bytes) -> list[bytes]:
        if self._id_buffer is not None:
            raise _Reply(ErrorCode.ERR_SEQUENCE, "MTA points at the identification")
        if first == Command.PROGRAM:
            if not self.pgm_active:
                raise _Reply(ErrorCode.ERR_SEQUENCE, "PROGRAM before PROGRAM_START")
            self.backend.program(address, data)
        else:
            self.backend.write(address, data)
        self._mta = (address + len(data)) & 0xFFFFFFFF
        return self._ok()

    def _download(self, packet: bytes) -> list[bytes]:
        return self._begin_block(
            packet, Command.DOWNLOAD, Command.DOWNLOAD_NEXT, self.config.master_block_mode
        )

    def _download_next(self, packet: bytes) -> list[bytes]:
        return self._continue_block(packet)

    def _download_max(self, packet: bytes) -> list[bytes]:
        n = self.config.max_cto - 1
        self._need(packet, 1 + n)
        return self._finish_block(Command.DOWNLOAD, self._mta, bytes(packet[1 : 1 + n]))

    def _short_download(self, packet: bytes) -> list[bytes]:
        self._need(packet, 8)
        n, _, extension, address = struct.unpack_from("<BBBI", packet, 1)
        if not 1 <= n <= self.config.max_cto - 8:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"SHORT_DOWNLOAD of {n} bytes")
        self._need(packet, 8 + n)
        self._set_address(extension, address)
        return self._finish_block(Command.DOWNLOAD, address, bytes(packet[8 : 8 + n]))

    def _set_cal_page(self, packet: bytes) -> list[bytes]:
        self._need(packet, 4)
        self.backend.set_cal_page(CalPageMode(packet[1]), packet[2], packet[3])
        return self._ok()

    def _get_cal_page(self, packet: bytes) -> list[bytes]:
        self._need(packet, 3)
        mode = CalPageMode(packet[1])
        if mode not in (CalPageMode.ECU, CalPageMode.XCP):
            raise _Reply(ErrorCode.ERR_MODE_NOT_VALID, f"GET_CAL_PAGE mode 0x{packet[1]:02X}")
        page = self.backend.get_cal_page(mode, packet[2])
        return self._ok(bytes([0, 0, page & 0xFF]))

    def _copy_cal_page(self, packet: bytes) -> list[bytes]:
        self._need(packet, 5)
        self.backend.copy_cal_page(packet[1], packet[2], packet[3], packet[4])
        return self._ok()

    # -- programming -----------------------------------------------------------------------
    def _program_start(self, packet: bytes) -> list[bytes]:
        self.backend.program_start()
        self.pgm_active = True
        cfg = self.config
        mode = CommModeOptional(0)
        if cfg.master_block_mode:
            mode |= CommModeOptional.MASTER_BLOCK_MODE
        if cfg.slave_block_mode:
            mode |= CommModeOptional.SLAVE_BLOCK_MODE
        payload = struct.pack(
            "<BBBBBB",
            0,
            int(mode),
            cfg.max_cto,
            cfg.max_bs if cfg.master_block_mode else 0,
            cfg.min_st_100us,
            cfg.queue_size,
        )
        return self._ok(payload)

    def _program_clear(self, packet: bytes) -> list[bytes]:
        self._need(packet, 8)
        mode = packet[1]
        (length,) = struct.unpack_from("<I", packet, 4)
        if not self.pgm_active:
            raise _Reply(ErrorCode.ERR_SEQUENCE, "PROGRAM_CLEAR before PROGRAM_START")
        if mode != 0:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, "only absolute PROGRAM_CLEAR (mode 0)")
        if self._id_buffer is not None:
            raise _Reply(ErrorCode.ERR_SEQUENCE, "MTA points at the identification")
        self.backend.program_clear(self._mta, length)
        return self._ok()

    def _program(self, packet: bytes) -> list[bytes]:
        self._need(packet, 2)
        if not self.pgm_active:
            raise _Reply(ErrorCode.ERR_SEQUENCE, "PROGRAM before PROGRAM_START")
        if packet[1] == 0:
            return self._ok()  # end of the memory segment
        return self._begin_block(
            packet, Command.PROGRAM, Command.PROGRAM_NEXT, self.config.master_block_mode
        )

    def _program_next(self, packet: bytes) -> list[bytes]:
        return self._continue_block(packet)

    def _program_reset(self, packet: bytes) -> list[bytes]:
        self.backend.program_reset()
        self._end_session()
        return self._ok()
