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
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

from protocol import checksum
from protocol.constants import (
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
from protocol.errors import XcpArgumentError, XcpPacketError, XcpSlaveError
from protocol.packets import (
    BUILD_CHECKSUM,
    CHECKSUM_LIMIT_ERROR,
    CONNECT,
    COPY_CAL_PAGE,
    DISCONNECT,
    DOWNLOAD_MAX,
    ERROR,
    GET_CAL_PAGE,
    GET_COMM_MODE_INFO,
    GET_ID,
    GET_SEED,
    GET_STATUS,
    LAYOUTS,
    PROGRAM,
    PROGRAM_CLEAR,
    PROGRAM_RESET,
    PROGRAM_START,
    SEQUENCE_ERROR,
    SET_CAL_PAGE,
    SET_MTA,
    SHORT_DOWNLOAD,
    SHORT_UPLOAD,
    SYNCH_ANSWER,
    UNLOCK,
    UPLOAD,
    USER_CMD,
    CommandLayout,
)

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
    checksum_type : ChecksumType
        What BUILD_CHECKSUM builds (:mod:`protocol.checksum`; default XCP_CRC_32). A block of a
        word sum (XCP_ADD_22/24/44) must hold whole words, else ERR_OUT_OF_RANGE.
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
    checksum_type: ChecksumType = ChecksumType.XCP_CRC_32

    def __post_init__(self) -> None:
        if not 8 <= self.max_cto <= 255:
            raise XcpArgumentError(f"max_cto must be in 8..255 bytes, got {self.max_cto}")
        if not 8 <= self.max_dto <= 0xFFFF:
            raise XcpArgumentError(f"max_dto must be in 8..65535 bytes, got {self.max_dto}")
        if not 1 <= self.max_bs <= 255:
            raise XcpArgumentError(f"max_bs must be in 1..255 packets, got {self.max_bs}")
        object.__setattr__(self, "checksum_type", checksum.parse_type(self.checksum_type))
        if Resource(self.protected) & ~_SUPPORTED_RESOURCES:
            raise XcpArgumentError("only CAL_PAG and PGM can be protected (DAQ/STIM not supported)")

    def comm_mode(self, pgm: bool = False) -> CommModeOptional:
        """COMM_MODE_OPTIONAL of GET_COMM_MODE_INFO, or COMM_MODE_PGM of PROGRAM_START."""
        bits = CommModeOptional(0)
        if self.master_block_mode:
            bits |= CommModeOptional.MASTER_BLOCK_MODE
        if pgm and self.slave_block_mode:
            bits |= CommModeOptional.SLAVE_BLOCK_MODE
        if not pgm and self.queue_size:
            bits |= CommModeOptional.INTERLEAVED_MODE
        return bits

    @property
    def reported_max_bs(self) -> int:
        """MAX_BS as reported: 0 without master block mode."""
        return self.max_bs if self.master_block_mode else 0


class _Reply(Exception):
    """Internal: abort a command with an error packet (``ERR_*`` alone unless ``packet``
    gives one of the error layouts that carry data)."""

    def __init__(self, code: int, message: str, packet: bytes | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.packet = ERROR.pack(code=code) if packet is None else packet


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
            return [reply.packet]
        except XcpSlaveError as exc:
            code_out = exc.code if exc.code is not None else ErrorCode.ERR_GENERIC
            log.debug("%s -> %s (%s)", command_name(code), error_name(code_out), exc)
            return [ERROR.pack(code=code_out & 0xFF)]
        except Exception:  # a firmware bug must not kill the command processor
            log.exception("backend failed while handling %s", command_name(code))
            self._block = None
            return [ERROR.pack(code=ErrorCode.ERR_GENERIC)]
        return responses

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _args(layout: CommandLayout, packet: bytes) -> Any:
        """The fields of a command packet (ERR_CMD_SYNTAX when it is too short)."""
        try:
            return layout.request.unpack(packet)
        except XcpPacketError as exc:
            raise _Reply(ErrorCode.ERR_CMD_SYNTAX, str(exc)) from None

    @staticmethod
    def _need(packet: bytes, n: int) -> None:
        if len(packet) < n:
            raise _Reply(
                ErrorCode.ERR_CMD_SYNTAX,
                f"{command_name(packet[0])} needs {n} bytes, got {len(packet)}",
            )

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
                SEQUENCE_ERROR.pack(code=ErrorCode.ERR_SEQUENCE, remaining=block.remaining & 0xFF),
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
        mode = self._args(CONNECT, packet).mode
        if mode not in (0, 1):
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"CONNECT mode {mode} unknown")
        self._end_session()
        self.connected = True
        self._mta = 0
        self.backend.on_connect()
        cfg = self.config
        basic = CommModeBasic.OPTIONAL  # Intel byte order, granularity BYTE
        if cfg.slave_block_mode:
            basic |= CommModeBasic.SLAVE_BLOCK_MODE
        return [CONNECT.response.pack(
            resource=_SUPPORTED_RESOURCES, comm_mode_basic=basic, max_cto=cfg.max_cto,
            max_dto=cfg.max_dto, protocol_layer_version=PROTOCOL_LAYER_VERSION,
            transport_layer_version=TRANSPORT_LAYER_VERSION)]

    def _disconnect(self, packet: bytes) -> list[bytes]:
        self._end_session()
        return [DISCONNECT.response.pack()]

    def _get_status(self, packet: bytes) -> list[bytes]:
        return [GET_STATUS.response.pack(session_status=0, protection=self.protection,
                                         state_number=0, session_configuration_id=0)]

    def _synch(self, packet: bytes) -> list[bytes]:
        self._block = None
        return [SYNCH_ANSWER]

    def _get_comm_mode_info(self, packet: bytes) -> list[bytes]:
        cfg = self.config
        return [GET_COMM_MODE_INFO.response.pack(
            comm_mode_optional=cfg.comm_mode(), max_bs=cfg.reported_max_bs,
            min_st_100us=cfg.min_st_100us, queue_size=cfg.queue_size,
            driver_version=cfg.driver_version)]

    def _get_id(self, packet: bytes) -> list[bytes]:
        id_type = self._args(GET_ID, packet).id_type
        ident = bytes(self.backend.identification(id_type) or b"")
        if len(ident) <= self.config.max_cto - 8:
            # Mode bit 0 set: the identification follows in this response.
            return [GET_ID.response.pack(mode=1, length=len(ident), data=ident)]
        self._id_buffer = ident  # mode 0: the master UPLOADs it from the MTA
        return [GET_ID.response.pack(mode=0, length=len(ident))]

    def _get_seed(self, packet: bytes) -> list[bytes]:
        args = self._args(GET_SEED, packet)
        room = self.config.max_cto - 2
        if args.mode == 0:
            try:
                resource = Resource(args.resource)
            except ValueError:
                resource = None
            if resource is None or resource not in (Resource.CAL_PAG, Resource.PGM):
                raise _Reply(
                    ErrorCode.ERR_OUT_OF_RANGE, f"GET_SEED resource 0x{args.resource:02X}"
                )
            self._key = None
            if not self.protection & resource:
                self._seed = None
                return [GET_SEED.response.pack(length=0)]  # the resource is unprotected
            seed = bytes(self.backend.get_seed(resource))
            if not 1 <= len(seed) <= 255:
                raise _Reply(ErrorCode.ERR_GENERIC, f"seed of {len(seed)} bytes")
            self._seed_resource = resource
            self._seed = (resource, seed[room:])
            return [GET_SEED.response.pack(length=len(seed), data=seed[:room])]
        if args.mode == 1:
            if self._seed is None or not self._seed[1]:
                raise _Reply(ErrorCode.ERR_SEQUENCE, "GET_SEED mode 1 without pending seed")
            resource, rest = self._seed
            self._seed = (resource, rest[room:])
            return [GET_SEED.response.pack(length=len(rest), data=rest[:room])]
        raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"GET_SEED mode {args.mode}")

    def _unlock(self, packet: bytes) -> list[bytes]:
        args = self._args(UNLOCK, packet)
        length = args.length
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
        part = args.data[: min(length, room)]
        if len(part) < min(length, room):
            self._key = None
            raise _Reply(ErrorCode.ERR_CMD_SYNTAX, "UNLOCK packet shorter than its length")
        received += part
        if len(received) < total:
            return [UNLOCK.response.pack(protection=self.protection)]
        self._key = None
        self._seed = None
        self._seed_resource = None
        if self.backend.unlock(resource, bytes(received)):
            self.protection &= ~resource
            log.info("%s unlocked", resource.name)
            return [UNLOCK.response.pack(protection=self.protection)]
        log.warning("wrong key for %s: disconnecting", resource.name)
        self._end_session()
        return [ERROR.pack(code=ErrorCode.ERR_ACCESS_LOCKED)]

    def _set_mta(self, packet: bytes) -> list[bytes]:
        args = self._args(SET_MTA, packet)
        self._set_address(args.extension, args.address)
        return [SET_MTA.response.pack()]

    def _upload(self, packet: bytes) -> list[bytes]:
        n = self._args(UPLOAD, packet).n
        room = self.config.max_cto - 1
        if n == 0:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, "UPLOAD of 0 bytes")
        if n > room and not self.config.slave_block_mode:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"UPLOAD of {n} > {room} bytes")
        data = self._read(n)
        return [UPLOAD.response.pack(data=data[i : i + room]) for i in range(0, n, room)]

    def _short_upload(self, packet: bytes) -> list[bytes]:
        args = self._args(SHORT_UPLOAD, packet)
        if not 1 <= args.n <= self.config.max_cto - 1:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"SHORT_UPLOAD of {args.n} bytes")
        self._set_address(args.extension, args.address)
        return [SHORT_UPLOAD.response.pack(data=self._read(args.n))]

    def _build_checksum(self, packet: bytes) -> list[bytes]:
        size = self._args(BUILD_CHECKSUM, packet).block_size
        limit = self.config.max_checksum_block
        if size == 0 or size > limit:
            raise _Reply(
                ErrorCode.ERR_OUT_OF_RANGE,
                f"checksum block of {size} bytes (max {limit})",
                CHECKSUM_LIMIT_ERROR.pack(code=ErrorCode.ERR_OUT_OF_RANGE, max_block=limit),
            )
        kind = self.config.checksum_type
        if size % checksum.element_size(kind):
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE,
                         f"{kind.name} needs whole {checksum.element_size(kind)}-byte words, "
                         f"not a block of {size} bytes")
        chunk = 4096
        data = b"".join(self._read(min(chunk, size - start)) for start in range(0, size, chunk))
        return [BUILD_CHECKSUM.response.pack(checksum_type=kind,
                                             checksum=checksum.compute(kind, data))]

    def _user_cmd(self, packet: bytes) -> list[bytes]:
        args = self._args(USER_CMD, packet)
        return [USER_CMD.response.pack(
            data=bytes(self.backend.user_cmd(args.sub_command, args.data)))]

    # -- calibration -----------------------------------------------------------------------
    def _begin_block(
        self, packet: bytes, first: Command, next_command: Command, block_mode: bool
    ) -> list[bytes]:
        args = self._args(LAYOUTS[first], packet)
        n = args.n
        room = self.config.max_cto - 2
        if n <= room:
            self._need(packet, 2 + n)
            return self._finish_block(first, self._mta, args.data[:n])
        if not block_mode:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"{first.name} of {n} > {room} bytes")
        packets = 1 + -(-(n - room) // room)
        if packets > self.config.max_bs:
            raise _Reply(
                ErrorCode.ERR_OUT_OF_RANGE,
                f"{first.name} block of {packets} packets > MAX_BS {self.config.max_bs}",
            )
        self._need(packet, 2 + room)
        self._block = _BlockTransfer(next_command, self._mta, n - room,
                                     bytearray(args.data[:room]))
        return []

    def _continue_block(self, packet: bytes) -> list[bytes]:
        block = self._block
        assert block is not None  # guaranteed by _check_block_sequence
        args = self._args(LAYOUTS[block.next_command], packet)
        if args.remaining != block.remaining:
            self._block = None
            raise _Reply(
                ErrorCode.ERR_SEQUENCE,
                f"{block.next_command.name} announced {args.remaining}, expected "
                f"{block.remaining}",
                SEQUENCE_ERROR.pack(code=ErrorCode.ERR_SEQUENCE, remaining=block.remaining),
            )
        take = min(block.remaining, self.config.max_cto - 2)
        if len(args.data) < take:
            self._block = None
            raise _Reply(ErrorCode.ERR_CMD_SYNTAX, f"{block.next_command.name} too short")
        block.data += args.data[:take]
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
        return [LAYOUTS[first].response.pack()]

    def _download(self, packet: bytes) -> list[bytes]:
        return self._begin_block(
            packet, Command.DOWNLOAD, Command.DOWNLOAD_NEXT, self.config.master_block_mode
        )

    def _download_next(self, packet: bytes) -> list[bytes]:
        return self._continue_block(packet)

    def _download_max(self, packet: bytes) -> list[bytes]:
        n = self.config.max_cto - 1
        self._need(packet, 1 + n)
        data = self._args(DOWNLOAD_MAX, packet).data[:n]
        return self._finish_block(Command.DOWNLOAD_MAX, self._mta, data)

    def _short_download(self, packet: bytes) -> list[bytes]:
        args = self._args(SHORT_DOWNLOAD, packet)
        if not 1 <= args.n <= self.config.max_cto - 8:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, f"SHORT_DOWNLOAD of {args.n} bytes")
        self._need(packet, SHORT_DOWNLOAD.request.size + args.n)
        self._set_address(args.extension, args.address)
        return self._finish_block(Command.SHORT_DOWNLOAD, args.address, args.data[: args.n])

    def _set_cal_page(self, packet: bytes) -> list[bytes]:
        args = self._args(SET_CAL_PAGE, packet)
        self.backend.set_cal_page(CalPageMode(args.mode), args.segment, args.page)
        return [SET_CAL_PAGE.response.pack()]

    def _get_cal_page(self, packet: bytes) -> list[bytes]:
        args = self._args(GET_CAL_PAGE, packet)
        mode = CalPageMode(args.mode)
        if mode not in (CalPageMode.ECU, CalPageMode.XCP):
            raise _Reply(ErrorCode.ERR_MODE_NOT_VALID, f"GET_CAL_PAGE mode 0x{args.mode:02X}")
        page = self.backend.get_cal_page(mode, args.segment)
        return [GET_CAL_PAGE.response.pack(page=page & 0xFF)]

    def _copy_cal_page(self, packet: bytes) -> list[bytes]:
        args = self._args(COPY_CAL_PAGE, packet)
        self.backend.copy_cal_page(args.source_segment, args.source_page, args.dest_segment,
                                   args.dest_page)
        return [COPY_CAL_PAGE.response.pack()]

    # -- programming -----------------------------------------------------------------------
    def _program_start(self, packet: bytes) -> list[bytes]:
        self.backend.program_start()
        self.pgm_active = True
        cfg = self.config
        return [PROGRAM_START.response.pack(
            comm_mode_pgm=cfg.comm_mode(pgm=True), max_cto_pgm=cfg.max_cto,
            max_bs_pgm=cfg.reported_max_bs, min_st_pgm_100us=cfg.min_st_100us,
            queue_size_pgm=cfg.queue_size)]

    def _program_clear(self, packet: bytes) -> list[bytes]:
        args = self._args(PROGRAM_CLEAR, packet)
        if not self.pgm_active:
            raise _Reply(ErrorCode.ERR_SEQUENCE, "PROGRAM_CLEAR before PROGRAM_START")
        if args.mode != 0:
            raise _Reply(ErrorCode.ERR_OUT_OF_RANGE, "only absolute PROGRAM_CLEAR (mode 0)")
        if self._id_buffer is not None:
            raise _Reply(ErrorCode.ERR_SEQUENCE, "MTA points at the identification")
        self.backend.program_clear(self._mta, args.length)
        return [PROGRAM_CLEAR.response.pack()]

    def _program(self, packet: bytes) -> list[bytes]:
        n = self._args(PROGRAM, packet).n
        if not self.pgm_active:
            raise _Reply(ErrorCode.ERR_SEQUENCE, "PROGRAM before PROGRAM_START")
        if n == 0:
            return [PROGRAM.response.pack()]  # end of the memory segment
        return self._begin_block(
            packet, Command.PROGRAM, Command.PROGRAM_NEXT, self.config.master_block_mode
        )

    def _program_next(self, packet: bytes) -> list[bytes]:
        return self._continue_block(packet)

    def _program_reset(self, packet: bytes) -> list[bytes]:
        self.backend.program_reset()
        self._end_session()
        return [PROGRAM_RESET.response.pack()]
