"""The blocking XCP master the bench uses.

:class:`Master` drives a :class:`~protocol.transport.Transport` with the plans of
:class:`~protocol.master_core.MasterCore` and applies the standard's timeouts and error
handling:

* every response is awaited for the timeout of its command (:class:`Timeouts`);
* what to do after a failure is decided by the sans-IO
  :class:`~protocol.master_core.RetryPolicy` (docs/protocol.md has its table); the Master
  carries the decision out: after a timeout it flushes stale packets and sends SYNCH, reading
  until the slave's ERR_CMD_SYNCH, which delimits everything older, then repeats the
  command (at most ``retries`` times) only when it is idempotent (the core's table);
* ERR_CMD_BUSY ("command not executed") is repeated for up to t7 for any command.

Idempotent, hence repeated: CONNECT, GET_STATUS, GET_COMM_MODE_INFO, GET_ID (with its
uploads), SHORT_UPLOAD, SHORT_DOWNLOAD, GET_CAL_PAGE, SET_CAL_PAGE, COPY_CAL_PAGE, and the
chunks of UPLOAD, DOWNLOAD and BUILD_CHECKSUM, each of which starts with its own SET_MTA.
Not repeated: GET_SEED/UNLOCK (a new seed restarts the exchange), the PGM commands
(PROGRAM_START, PROGRAM_CLEAR, PROGRAM, PROGRAM_RESET: rerun the sequence from
PROGRAM_START), USER_CMD and DISCONNECT.

Bulk transfers are verified end to end: the master builds the checksum the slave builds
(:mod:`protocol.checksum`, any of XCP's types) of what it sent or received and compares it
with the slave's BUILD_CHECKSUM; a mismatch repeats a
RAM transfer once and otherwise raises :class:`~protocol.errors.XcpVerifyError`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from protocol import checksum
from protocol.checksum import checksum_name
from protocol.constants import (
    PID_ERROR,
    PID_RESPONSE,
    CalPageMode,
    ChecksumType,
    Command,
    ErrorCode,
    IdType,
    Resource,
    command_name,
)
from protocol.errors import (
    XcpArgumentError,
    XcpError,
    XcpLinkLostError,
    XcpPacketError,
    XcpResponseError,
    XcpTimeoutError,
    XcpVerifyError,
)
from protocol.master_core import (
    Action,
    Chunk,
    MasterCore,
    Operation,
    RetryPolicy,
    Scope,
    Step,
    exchange_operation,
    max_checksum_block,
)
from protocol.memory_map import Item, MemoryMap
from protocol.packets import (
    CONNECT,
    COPY_CAL_PAGE,
    DISCONNECT,
    GET_CAL_PAGE,
    GET_COMM_MODE_INFO,
    GET_ID,
    GET_SEED,
    GET_STATUS,
    PROGRAM,
    PROGRAM_CLEAR,
    PROGRAM_RESET,
    PROGRAM_START,
    SET_CAL_PAGE,
    SET_MTA,
    SYNCH,
    SYNCH_ANSWER,
    UPLOAD,
    USER_CMD,
    CommModeInfo,
    ConnectInfo,
    PgmInfo,
    SessionState,
    decode_cal_page,
    decode_checksum,
    decode_comm_mode_info,
    decode_connect,
    decode_get_id,
    decode_program_start,
    decode_seed,
    decode_status,
    decode_unlock,
    is_async,
    response_payload,
)
from protocol.seed_key import KeyFunction, default_key_function
from protocol.transport import Transport

__all__ = ["Master", "Timeouts", "Progress"]

log = logging.getLogger(__name__)

#: ``progress(done_bytes, total_bytes)``
Progress = Callable[[int, int], None]

_CONNECT = Operation(Command.CONNECT, Scope.SEQUENCE, connected=False)
_GET_ID = Operation(Command.GET_ID, Scope.SEQUENCE)
_DOWNLOAD = Operation(Command.DOWNLOAD, Scope.DOWNLOAD)


@dataclass(frozen=True)
class Timeouts:
    """The standard's response timeouts, s.

    Parameters
    ----------
    t1 : float
        Standard commands (CONNECT, UPLOAD, DOWNLOAD, SET_MTA, ...), per response packet.
    t2 : float
        BUILD_CHECKSUM.
    t3 : float
        PROGRAM_START.
    t4 : float
        PROGRAM_CLEAR (erasing).
    t5 : float
        PROGRAM, PROGRAM_NEXT.
    t7 : float
        PROGRAM_RESET, and how long a command answered ERR_CMD_BUSY is repeated.
    """

    t1: float = 1.0
    t2: float = 2.0
    t3: float = 2.0
    t4: float = 10.0
    t5: float = 1.0
    t6: float = 1.0
    t7: float = 2.0

    def __post_init__(self) -> None:
        for name in ("t1", "t2", "t3", "t4", "t5", "t6", "t7"):
            if not getattr(self, name) > 0:
                raise XcpArgumentError(f"timeout {name} must be positive")


class Master:
    """XCP master over one transport.

    Parameters
    ----------
    transport : Transport
        The master end of a link (:class:`~protocol.can_transport.CanTransport`,
        :class:`~protocol.sxi.SerialTransport`).
    memory_map : protocol.memory_map.MemoryMap, optional
        The board's items by name; needed by :meth:`read` and :meth:`write`.
    key_function : callable, optional
        ``(resource, seed) -> key`` (default :data:`protocol.seed_key.default_key_function`).
    timeouts : Timeouts, optional
        Response timeouts.
    retries : int
        How many times an idempotent exchange is repeated after a timeout (the standard
        says 2).

    Examples
    --------
    >>> with Master(CanTransport(bus), memory_map=board_map) as m:       # doctest: +SKIP
    ...     m.write("gain", 1.25)
    ...     capture = m.upload(0x2000_0000, 8192, progress=print)
    """

    def __init__(
        self,
        transport: Transport,
        memory_map: MemoryMap | None = None,
        key_function: KeyFunction | None = None,
        timeouts: Timeouts | None = None,
        retries: int = 2,
    ) -> None:
        self.transport = transport
        self.memory_map = memory_map
        self.key_function = key_function or default_key_function
        self.policy = RetryPolicy(retries, self.CAREFUL_ATTEMPTS)
        self.timeouts = timeouts or Timeouts()
        self.core = MasterCore()
        self.protection = Resource(0)
        self.checksum_block = 1 << 24
        #: the slave's BUILD_CHECKSUM type: given (an A2L's CHECKSUM) or learned from its
        #: first answer; None until then
        self.checksum_type: ChecksumType | None = None
        self.stats = {
            "timeouts": 0, "repeats": 0, "synch": 0, "verify_failures": 0, "stray": 0
        }

    @property
    def timeouts(self) -> Timeouts:
        """The response timeouts; setting them also sets the policy's busy limit (t7)."""
        return self._timeouts

    @timeouts.setter
    def timeouts(self, value: Timeouts) -> None:
        self._timeouts = value
        self.policy = replace(self.policy, busy_limit_s=value.t7)

    @property
    def retries(self) -> int:
        """How many times an idempotent exchange (or a sequence) is repeated."""
        return self.policy.retries

    @retries.setter
    def retries(self, value: int) -> None:
        self.policy = replace(self.policy, retries=value)

    # -- low level -------------------------------------------------------------------------
    def _send_step(self, step: Step) -> list[bytes]:
        timeout = getattr(self.timeouts, step.timeout)
        _, _, min_st = self.core.master_block if self.core.connected else (False, 1, 0)
        debug = log.isEnabledFor(logging.DEBUG)
        # Whatever is already waiting answers no command of ours (a duplicated or late
        # frame): drop it, or it would be taken for the response to this one.
        stray = self.transport.flush()
        if stray:
            self.stats["stray"] += stray
            log.debug("dropped %d stray packets before %s", stray, step.command.name)
        for index, packet in enumerate(step.packets):
            if index and min_st:
                time.sleep(min_st * 1e-4)
            if debug:
                log.debug("-> %s %s", command_name(packet[0]), packet.hex(" "))
            self.transport.send(packet)
        responses: list[bytes] = []
        while len(responses) < step.responses:
            packet = self.transport.receive(timeout)
            if packet is None:
                self.stats["timeouts"] += 1
                raise XcpTimeoutError(
                    f"no response to {step.command.name} within {step.timeout} = {timeout:g} s"
                    f" ({len(responses)} of {step.responses} packets)"
                )
            if not packet:
                continue  # not an XCP packet (an empty frame)
            if packet[0] != PID_RESPONSE and is_async(packet):   # (cheap test first)
                log.info("slave event/service packet %s", packet.hex(" "))
                continue
            if debug:
                log.debug("<- %s", packet.hex(" "))
            if packet[0] == PID_ERROR:
                response_payload(packet, step.command)  # raises XcpResponseError
            responses.append(packet)
        return responses

    #: SYNCH attempts before the link counts as lost (each waits up to t1)
    SYNCH_ATTEMPTS = 4

    def _recover(self) -> None:
        """Flush stale packets and resynchronize with SYNCH (the standard's pre-action).

        Raises :class:`XcpLinkLostError` after ``SYNCH_ATTEMPTS`` unanswered SYNCHs: on a
        lossy link a SYNCH or its answer can be lost too, on a dead one waiting longer only
        delays the error."""
        self.stats["synch"] += 1
        dropped = self.transport.flush()
        for _ in range(self.SYNCH_ATTEMPTS):
            log.debug("-> SYNCH (recovery, %d stale packets dropped)", dropped)
            self.transport.send(SYNCH.request.pack())
            deadline = time.monotonic() + self.timeouts.t1
            while (remaining := deadline - time.monotonic()) > 0:
                packet = self.transport.receive(remaining)
                if packet is None:
                    break
                if packet[:2] == SYNCH_ANSWER:
                    return
                dropped += 1
        raise XcpLinkLostError("the slave does not answer SYNCH: link lost or slave disconnected")

    def _exchange(
        self,
        steps: tuple[Step, ...],
        skip_first: bool = False,
        decode: Callable[[list[bytes]], Any] | None = None,
        op: Operation | None = None,
    ) -> Any:
        """Run ``steps`` and return ``decode(responses of the last step)`` (or the responses).

        A failure (a timeout, a malformed response -- ``decode`` raising XcpPacketError: a
        stale or truncated packet --, a refusal) goes to :attr:`policy`, and the exchange is
        repeated, resynchronized or given up as it decides. ``skip_first`` leaves out the
        first step on the first attempt only (a SET_MTA to where the MTA already points).
        ``op`` overrides what the policy is told about the exchange (default: the core's
        :func:`~protocol.master_core.exchange_operation`).
        """
        attempt = 0
        busy_since: float | None = None
        op = op or exchange_operation(steps, self.core.connected)
        while True:
            try:
                responses: list[bytes] = []
                for step in steps[1:] if (skip_first and attempt == 0) else steps:
                    responses = self._send_step(step)
                return decode(responses) if decode is not None else responses
            except XcpError as exc:
                busy = isinstance(exc, XcpResponseError) and exc.code == ErrorCode.ERR_CMD_BUSY
                now = time.monotonic()
                if busy and busy_since is None:
                    busy_since = now
                waited = now - busy_since if busy and busy_since is not None else 0.0
                action = self.policy.decide(op, exc, attempt, waited)
                if action == Action.WAIT_RETRY:
                    time.sleep(min(0.01, self.policy.busy_limit_s - waited))
                    continue
                if action in (Action.RESYNC_RETRY, Action.RESYNC_GIVE_UP):
                    self._recover()
                if action not in (Action.RETRY, Action.RESYNC_RETRY):
                    raise
                attempt += 1
                self.stats["repeats"] += 1
                if action == Action.RETRY:
                    self.transport.flush()
                else:
                    log.warning("repeating %s after: %s", steps[-1].command.name, exc)

    def _command(
        self,
        packet: bytes,
        timeout: str = "t1",
        decode: Callable[[bytes], Any] | None = None,
    ) -> Any:
        """One command, one response; returns ``decode(response)`` or the response."""
        step = Step(Command(packet[0]), (packet,), 1, timeout)
        return self._exchange((step,), decode=lambda r: decode(r[0]) if decode else r[0])

    def _require_connected(self) -> None:
        if not self.core.connected:
            raise XcpError("not connected: call connect() first")

    # -- session ---------------------------------------------------------------------------
    def _drain(self, quiet_s: float = 0.005) -> int:
        """Discard stale packets until the link has been quiet for ``quiet_s``."""
        dropped = self.transport.flush()
        while self.transport.receive(quiet_s) is not None:
            dropped += 1
        return dropped

    def _decode_connect(self, packet: bytes) -> ConnectInfo:
        info = decode_connect(packet)
        limit = getattr(self.transport, "max_packet", 255)
        if info.max_cto > limit:
            raise XcpPacketError(
                f"CONNECT reports MAX_CTO {info.max_cto}, more than this transport's "
                f"{limit}-byte packets"
            )
        return info

    def connect(self, mode: int = 0) -> ConnectInfo:
        """CONNECT (mode 0 normal, 1 user defined), then GET_COMM_MODE_INFO and GET_STATUS.

        The whole sequence is repeated (up to ``retries`` times) when a response does not
        have the shape of the answer it stands for (a stale packet of an earlier session).
        """
        attempt = 0
        while True:
            self.core.on_disconnect()
            self._drain()
            try:
                info = self._command(
                    CONNECT.request.pack(mode=mode), "t1", self._decode_connect
                )
                self.core.on_connect(info)
                if info.optional_info:
                    self.core.comm_mode = self._command(
                        GET_COMM_MODE_INFO.request.pack(),
                        decode=decode_comm_mode_info,
                    )
                self.get_status()
                break
            except XcpError as exc:
                if self.policy.decide(_CONNECT, exc, attempt) != Action.RETRY:
                    self.core.on_disconnect()
                    raise
                attempt += 1
                self.stats["repeats"] += 1
                log.warning("repeating CONNECT after: %s", exc)
        log.info(
            "connected: MAX_CTO %d, MAX_DTO %d, resources %s, protected %s, %s endian",
            info.max_cto,
            info.max_dto,
            info.resource,
            self.protection,
            info.byte_order,
        )
        return info

    def disconnect(self) -> None:
        """DISCONNECT; a slave that does not answer is taken as already disconnected."""
        if not self.core.connected:
            return
        try:
            self._command(DISCONNECT.request.pack())
        except XcpTimeoutError:
            log.warning("no answer to DISCONNECT; taking the session as ended")
        finally:
            self.core.on_disconnect()

    def __enter__(self) -> Master:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.disconnect()
        except XcpError as error:
            log.warning("disconnect failed: %s", error)

    # -- properties ------------------------------------------------------------------------
    @property
    def connect_info(self) -> ConnectInfo:
        """The CONNECT response of this session."""
        self._require_connected()
        assert self.core.connect_info is not None
        return self.core.connect_info

    @property
    def comm_mode_info(self) -> CommModeInfo | None:
        """The GET_COMM_MODE_INFO response (None if the slave gives none)."""
        return self.core.comm_mode

    @property
    def max_cto(self) -> int:
        """Largest command/response packet, bytes."""
        return self.connect_info.max_cto

    @property
    def max_dto(self) -> int:
        """Largest data transfer packet, bytes."""
        return self.connect_info.max_dto

    @property
    def slave_block_mode(self) -> bool:
        """Whether UPLOAD may return several packets."""
        return self.connect_info.slave_block_mode

    @property
    def master_block_mode(self) -> bool:
        """Whether DOWNLOAD may be continued by DOWNLOAD_NEXT."""
        self._require_connected()
        return self.core.master_block[0]

    @property
    def max_bs(self) -> int:
        """Largest master block, packets."""
        self._require_connected()
        return self.core.master_block[1]

    @property
    def resources(self) -> Resource:
        """Resources the slave offers (CAL_PAG, DAQ, STIM, PGM)."""
        return self.connect_info.resource

    @property
    def byte_order(self) -> str:
        """``'little'`` (Intel) or ``'big'`` (Motorola)."""
        return self.connect_info.byte_order

    @property
    def address_granularity(self) -> int:
        """Bytes per address (always 1 here)."""
        return self.connect_info.address_granularity

    # -- standard commands -----------------------------------------------------------------
    def get_status(self) -> SessionState:
        """GET_STATUS; also refreshes :attr:`protection`."""
        self._require_connected()
        state = self._command(GET_STATUS.request.pack(), decode=decode_status)
        self.protection = state.protection
        return state

    def synch(self) -> None:
        """SYNCH: abort whatever the slave is doing and resynchronize."""
        self._require_connected()
        self._recover()

    def get_id(self, id_type: int = IdType.ASCII) -> bytes:
        """GET_ID of ``id_type`` (see :class:`~protocol.constants.IdType`); b"" if none."""
        self._require_connected()
        attempt = 0
        while True:
            try:
                info = decode_get_id(self._command(GET_ID.request.pack(id_type=id_type)))
                if info.in_response or info.length == 0:
                    return info.data
                data = bytearray()
                block = self.core.upload_block_size()
                while len(data) < info.length:
                    n = min(block, info.length - len(data))
                    chunk = Chunk(0, n, (Step(Command.UPLOAD, (UPLOAD.request.pack(n=n),),
                                              -(-n // (self.core.max_cto - 1))),))
                    data += self.core.upload_data(chunk, self._exchange(chunk.steps))
                return bytes(data)
            except XcpError as exc:
                if self.policy.decide(_GET_ID, exc, attempt) != Action.RETRY:
                    raise
                attempt += 1
                self.stats["repeats"] += 1

    def user_cmd(self, sub_command: int, payload: bytes = b"") -> bytes:
        """USER_CMD ``sub_command`` with ``payload``; returns the response after the PID."""
        self._require_connected()
        packet = USER_CMD.request.pack(sub_command=sub_command, data=payload)
        return self._command(packet, decode=lambda r: USER_CMD.response.unpack(r).data)

    # -- memory ----------------------------------------------------------------------------
    def _run_chunks(
        self,
        chunks: list[Chunk],
        progress: Progress | None,
        total: int,
        collect: bool,
    ) -> bytes:
        out = bytearray()
        done = 0
        mta: int | None = None  # where the slave's MTA points after the previous chunk
        for chunk in chunks:
            skip = chunk.steps[0].command == Command.SET_MTA and mta == chunk.address
            mta = None
            repeats = self.stats["repeats"] + self.stats["synch"]
            command = chunk.steps[-1].command
            if collect:
                result = self._upload_chunk(chunk, skip)
            elif command == Command.DOWNLOAD:
                result = self._write_chunk(chunk, skip, Scope.DOWNLOAD_BLOCK)
            elif command == Command.PROGRAM:
                result = self._write_chunk(chunk, skip, Scope.PROGRAM_BLOCK)
            else:
                result = self._exchange(chunk.steps, skip)
            # UPLOAD/DOWNLOAD/PROGRAM post-increment the MTA; after a recovery, set it again
            if (command != Command.SHORT_UPLOAD
                    and self.stats["repeats"] + self.stats["synch"] == repeats):
                mta = chunk.address + chunk.length
            if collect:
                out += result
            done += chunk.length
            if progress is not None:
                progress(done, total)
        return bytes(out)

    def _write_chunk(self, chunk: Chunk, skip: bool, scope: Scope, attempt: int = 0) -> None:
        """One DOWNLOAD or PROGRAM block, as the policy says after a failure.

        A RAM block (DOWNLOAD, at its own SET_MTA) whose repeats failed is split in halves,
        each with the full repeat budget. A program block is never sent again blindly: flash
        is programmed once per erase, and a lost answer looks like a lost block. Its range's
        BUILD_CHECKSUM decides (:meth:`~protocol.master_core.RetryPolicy.program_block`): the
        block is there (done), the range is still erased (send it again, in halves), or
        anything else (raise: only erasing again repairs it).
        """
        packets = len(chunk.steps[-1].packets)
        op = Operation(chunk.steps[-1].command, scope, connected=self.core.connected,
                       packets=packets)
        try:
            self._exchange(chunk.steps, skip)
            return
        except XcpError as exc:
            action = self.policy.decide(op, exc, attempt)
            if action == Action.CHECK:
                action = self._check_program_block(chunk, op, attempt, exc)
            if action == Action.DONE:
                return
            if action == Action.SPLIT:
                halves = self.core.split_write(chunk)
                self.stats["splits"] = self.stats.get("splits", 0) + 1
                log.warning("%s block 0x%08X+%d failed (%s); sending it again in halves",
                            op.command.name, chunk.address, chunk.length, exc)
                for half in halves:
                    self._write_chunk(half, False, scope)
                return
            if action == Action.RETRY:
                self.stats["repeats"] += 1
                self._write_chunk(chunk, False, scope, attempt + 1)
                return
            raise

    def _check_program_block(self, chunk: Chunk, op: Operation, attempt: int,
                             error: XcpError) -> Action:
        """Read back what a failed program block left in its range; the policy decides.

        The range is checked with the slave's BUILD_CHECKSUM, of the type the board declares
        (its A2L) or answers (:mod:`protocol.checksum`), against the block's data and an
        erased range computed here with the same type. Where that checksum cannot tell the
        three apart (a word sum over a block of odd size, XCP_USER_DEFINED, a value narrower
        than 32 bits that a torn block could share with the written one, data whose value
        equals the erased range's, a slave that refuses the block), the range is read back
        byte for byte instead."""
        data = bytes(chunk.data)
        blank = bytes([self.ERASED_BYTE]) * chunk.length
        kind = self.checksum_type
        judged: tuple[int, int, int] | None = None
        if kind is None or self._checksum_tells(kind, data, blank):
            (check,) = self.core.checksum_chunks(chunk.address, chunk.length, chunk.length)
            try:
                kind, written = self._exchange(check.steps,
                                               decode=lambda r: decode_checksum(r[0]))
            except XcpResponseError:
                kind = None   # the slave refuses this block size for its type: read it back
            if self.checksum_type is not None and kind != self.checksum_type:
                kind = None   # another type than the known one: a garbled answer, read back
            if kind is not None and self._checksum_tells(kind, data, blank):
                judged = (written, checksum.compute(kind, data), checksum.compute(kind, blank))
        how = checksum_name(kind) if judged is not None else "read back"
        if judged is None:
            back = self.upload(chunk.address, chunk.length, verify=False)
            crc = ChecksumType.XCP_CRC_32
            judged = tuple(checksum.compute(crc, b) for b in (back, data, blank))  # type: ignore[assignment]
        written, expected, erased = judged
        action = self.policy.program_block(op, written, expected, erased, attempt)
        log.warning("program block 0x%08X+%d failed (%s): the range reads (%s) %s -> %s",
                    chunk.address, chunk.length, error, how,
                    "written" if written == expected else
                    "erased" if written == erased else "neither erased nor written", action)
        return action

    @staticmethod
    def _checksum_tells(kind: int, data: bytes, blank: bytes) -> bool:
        """Whether BUILD_CHECKSUM of ``kind`` tells ``data`` from ``blank`` and from a torn
        mix of both well enough to decide a program block's fate."""
        return (kind != ChecksumType.XCP_USER_DEFINED
                and len(data) % checksum.element_size(kind) == 0
                and checksum.result_bits(kind) >= 32
                and checksum.compute(kind, data) != checksum.compute(kind, blank))

    #: what an erased flash byte reads (the board's convention)
    ERASED_BYTE = 0xFF

    def _upload_chunk(self, chunk: Chunk, skip: bool) -> bytes:
        """One upload block, repeated as :meth:`_exchange` does; if it still fails on a lossy
        link (timeouts, stale or truncated packets, transient errors), it is split in two and
        each half gets the full repeat budget, down to single packets. A single packet that
        fails all its repeats ends the transfer with its error, so a dead link is reported
        after at most log2(block) levels of repeats, not one per packet."""
        try:
            return self._exchange(chunk.steps, skip,
                                  lambda r: self.core.upload_data(chunk, r))
        except XcpError as exc:
            last = chunk.steps[-1]
            op = Operation(last.command, Scope.UPLOAD_BLOCK, connected=self.core.connected,
                           packets=last.responses if last.command == Command.UPLOAD else 1)
            if self.policy.decide(op, exc, 0) != Action.SPLIT:
                raise
            halves = self.core.split_upload(chunk)
            self.stats["splits"] = self.stats.get("splits", 0) + 1
            log.warning("upload block 0x%08X+%d failed (%s); retrying it in halves",
                        chunk.address, chunk.length, exc)
            return b"".join(self._upload_chunk(half, False) for half in halves)

    def upload(
        self, address: int, n: int, progress: Progress | None = None, verify: bool = True
    ) -> bytes:
        """Read ``n`` bytes from ``address``.

        SHORT_UPLOAD when it fits one packet, else SET_MTA + UPLOAD chunks in slave block
        mode. With ``verify`` (default) the bytes are checked with BUILD_CHECKSUM and the
        transfer repeated once on a mismatch: XCP on CAN has no sequence counter, so a
        duplicated or late frame can pair a response with the wrong command, and only the
        end-to-end check turns that into a repeat or a clear error instead of wrong data.
        """
        self._require_connected()
        try:
            data = self._run_chunks(self.core.upload_chunks(address, n), progress, n, True)
            if not (verify and n > 0):
                return data
            self._verify(address, data)
            return data
        except XcpError as exc:
            op = Operation(Command.UPLOAD, Scope.UPLOAD, connected=self.core.connected,
                           verified=verify and n > 0)
            if self.policy.decide(op, exc, 0) != Action.CAREFUL:
                raise
            log.warning("upload 0x%08X+%d failed (%s); repeating it block by block",
                        address, n, exc)
        data = self._careful_upload(address, n, progress)
        self._verify(address, data)
        return data

    #: careful mode: packets per verified block, and attempts per block
    CAREFUL_BLOCK_PACKETS = 4
    CAREFUL_ATTEMPTS = 8

    def _careful_upload(self, address: int, n: int, progress: Progress | None) -> bytes:
        """The repeat after a failed fast upload: small blocks, each checked with its own
        BUILD_CHECKSUM and repeated on its own, so one bad frame costs a block, not the
        transfer. Slower (three exchanges per few packets); used only when the fast path
        failed, i.e. on a link that loses, duplicates or delays frames. It gives up after
        ``CAREFUL_ATTEMPTS`` failures in a row, or at once when the link is lost."""
        room = self.max_cto - 1
        size = max(room, self.CAREFUL_BLOCK_PACKETS * room)
        out = bytearray()
        failures = 0
        start = 0
        while start < n:
            length = min(size, n - start)
            try:
                part = b"".join(
                    self._exchange(chunk.steps, False,
                                   lambda r, c=chunk: self.core.upload_data(c, r))
                    for chunk in self.core.upload_chunks(address + start, length))
                self._verify(address + start, part)
            except XcpError as exc:
                failures += 1
                op = Operation(Command.UPLOAD, Scope.CAREFUL_BLOCK, connected=self.core.connected)
                if self.policy.decide(op, exc, failures) != Action.RETRY:
                    raise
                log.debug("careful upload 0x%08X+%d: %s", address + start, length, exc)
                continue
            failures = 0
            out += part
            start += length
            if progress is not None:
                progress(len(out), n)
        return bytes(out)

    def download(
        self,
        address: int,
        data: bytes,
        progress: Progress | None = None,
        verify: bool = True,
    ) -> None:
        """Write ``data`` at ``address`` (calibration memory).

        SHORT_DOWNLOAD for one packet, DOWNLOAD + DOWNLOAD_NEXT blocks in master block
        mode, else DOWNLOAD_MAX packets. With ``verify`` (default) the target range is
        checked with BUILD_CHECKSUM and the write repeated once on a mismatch (see
        :meth:`upload`).
        """
        self._require_connected()
        data = bytes(data)
        bulk = len(data) > 0
        attempt = 0
        while True:
            chunks = self.core.download_chunks(address, data)
            self._run_chunks(chunks, progress, len(data), False)
            if not (verify and bulk):
                return
            try:
                self._verify(address, data)
                return
            except XcpError as exc:
                if self.policy.decide(_DOWNLOAD, exc, attempt) != Action.RETRY:
                    raise
                attempt += 1
                log.warning("download 0x%08X+%d failed verification; repeating", address,
                            len(data))

    def build_checksum(self, address: int, n: int) -> tuple[int, int]:
        """BUILD_CHECKSUM over ``n`` bytes from ``address``: (checksum type, value)."""
        self._require_connected()
        (chunk,) = self.core.checksum_chunks(address, n, max(n, 1))
        return self._exchange(chunk.steps, decode=lambda r: decode_checksum(r[0]))

    def _verify(self, address: int, data: bytes) -> None:
        """Check ``data`` at ``address`` against the slave's BUILD_CHECKSUM, computed here with
        the type the slave answers (:mod:`protocol.checksum`; any of XCP's but
        XCP_USER_DEFINED). A word sum checks whole words only: the bytes after the last whole
        word are read back once more and compared instead (also while the type is not known
        yet, as if it summed 4-byte words).

        A disagreement is asked again (:attr:`policy`, scope ``verify``): a truncated, padded
        answer on CAN reads as a wrong checksum or as another checksum type, and only a
        repeated one is believed. A slave that answers another type than the one declared
        (its A2L) twice in a row is believed, with a warning."""
        known = self.checksum_type
        unit = checksum.element_size(known) if known is not None else 4
        whole = len(data) - len(data) % unit
        start = 0
        mismatches = 0
        odd_kind: int | None = None
        while start < whole:
            length = min(self.checksum_block, whole - start)
            length -= length % unit
            (chunk,) = self.core.checksum_chunks(address + start, length, length)
            try:
                kind, value = self._exchange(chunk.steps, decode=lambda r: decode_checksum(r[0]))
            except XcpError as exc:
                op = Operation(Command.BUILD_CHECKSUM, Scope.CHECKSUM, length=length)
                if self.policy.decide(op, exc, 0) != Action.SHRINK:
                    raise
                self.checksum_block = max(unit, max_checksum_block(exc) or length)
                continue
            error: XcpVerifyError | None = None
            if kind == ChecksumType.XCP_USER_DEFINED:
                error = XcpVerifyError(
                    "the slave builds XCP_USER_DEFINED checksums (its vendor's own function): "
                    "fineseek cannot verify a transfer with them")
            elif kind != self.checksum_type and self.checksum_type is not None and kind != odd_kind:
                odd_kind = kind
                error = XcpVerifyError(
                    f"slave builds {checksum_name(kind)} checksums, not "
                    f"{checksum_name(self.checksum_type)}")
            else:
                if kind != self.checksum_type:
                    if self.checksum_type is not None:
                        log.warning("slave builds %s checksums, not %s", checksum_name(kind),
                                    checksum_name(self.checksum_type))
                    self.checksum_type = ChecksumType(kind)
                    if checksum.element_size(kind) > unit:
                        return self._verify(address, data)   # whole words of the real size
                odd_kind = None
                expected = checksum.compute(kind, data[start : start + length])
                if value != expected:
                    error = XcpVerifyError(
                        f"{checksum_name(kind)} of 0x{address + start:08X}+{length}: slave "
                        f"0x{value:08X}, host 0x{expected:08X}")
            if error is not None:
                op = Operation(Command.BUILD_CHECKSUM, Scope.VERIFY,
                               connected=self.core.connected)
                if self.policy.decide(op, error, mismatches) != Action.RETRY:
                    self.stats["verify_failures"] += 1
                    raise error
                mismatches += 1
                self.stats["repeats"] += 1
                log.debug("checksum disagreed (%s); asking again", error)
                continue
            mismatches = 0
            start += length
        if whole < len(data):
            tail = self.upload(address + whole, len(data) - whole, verify=False)
            if tail != data[whole:]:
                self.stats["verify_failures"] += 1
                raise XcpVerifyError(
                    f"0x{address + whole:08X}+{len(data) - whole} reads back "
                    f"{tail.hex()}, not {data[whole:].hex()}")

    def verified_upload(
        self, address: int, n: int, progress: Progress | None = None
    ) -> bytes:
        """:meth:`upload` with the BUILD_CHECKSUM check, whatever the default says."""
        return self.upload(address, n, progress, verify=True)

    def verified_download(
        self, address: int, data: bytes, progress: Progress | None = None
    ) -> None:
        """:meth:`download` with the BUILD_CHECKSUM check, whatever the default says."""
        self.download(address, data, progress, verify=True)

    # -- seed and key ----------------------------------------------------------------------
    def unlock(self, resource: Resource) -> Resource:
        """Unlock ``resource`` (CAL_PAG or PGM) by seed and key; return what stays protected.

        The whole exchange (GET_SEED, its continuations, the key in UNLOCK packets) is
        repeated from a new seed after a timeout, a malformed answer or the refusal a lost
        frame causes (:attr:`policy`, scope ``unlock``): GET_SEED mode 0 makes the slave
        forget the old seed and any half-sent key, and a key accepted whose answer was lost
        shows as an unprotected resource (seed length 0).

        Raises
        ------
        XcpResponseError
            ERR_ACCESS_LOCKED when the key is wrong (the slave then disconnects);
            ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE while the slave refuses seeds.
        """
        self._require_connected()
        resource = Resource(resource)
        attempt = 0
        while True:
            try:
                return self._unlock_once(resource)
            except XcpError as exc:
                op = Operation(Command.UNLOCK, Scope.UNLOCK, connected=self.core.connected)
                if self.policy.decide(op, exc, attempt) != Action.RETRY:
                    raise
                attempt += 1
                self.stats["repeats"] += 1
                log.warning("repeating the seed/key exchange for %s after: %s",
                            resource.name, exc)

    def _unlock_once(self, resource: Resource) -> Resource:
        remaining, seed = decode_seed(
            self._command(GET_SEED.request.pack(mode=0, resource=resource))
        )
        if remaining == 0:
            log.info("%s is not protected", resource.name)
            self.protection &= ~resource
            return self.protection
        seed_bytes = bytearray(seed[:remaining])
        while len(seed_bytes) < remaining:
            left, part = decode_seed(
                self._command(GET_SEED.request.pack(mode=1, resource=resource)))
            if left != remaining - len(seed_bytes) or not part:
                raise XcpPacketError("GET_SEED continuation out of sequence")
            seed_bytes += part[:left]
        key = bytes(self.key_function(resource, bytes(seed_bytes)))
        response = b""
        try:
            for packet in self.core.unlock_packets(key):
                response = self._command(packet)
        except XcpResponseError as exc:
            if exc.code == ErrorCode.ERR_ACCESS_LOCKED:
                self.core.on_disconnect()
                raise XcpResponseError(
                    f"the slave rejected the key for {resource.name} and disconnected",
                    exc.code,
                    Command.UNLOCK,
                ) from exc
            raise
        protection = decode_unlock(response)
        if protection & resource:
            # an answer that contradicts the accepted key (a damaged frame): ask again
            raise XcpPacketError(f"UNLOCK accepted but {resource.name} still protected")
        self.protection = protection
        log.info("%s unlocked", resource.name)
        return self.protection

    # -- calibration pages -----------------------------------------------------------------
    def set_cal_page(self, mode: int, segment: int, page: int) -> None:
        """SET_CAL_PAGE: select ``page`` of ``segment`` for ``mode`` (CalPageMode bits)."""
        self._require_connected()
        packet = SET_CAL_PAGE.request.pack(mode=mode, segment=segment, page=page)
        self._command(packet)

    def get_cal_page(self, mode: int, segment: int) -> int:
        """GET_CAL_PAGE: the page of ``segment`` active for ``mode`` (ECU or XCP)."""
        self._require_connected()
        if CalPageMode(mode) not in (CalPageMode.ECU, CalPageMode.XCP):
            raise XcpArgumentError("GET_CAL_PAGE mode must be ECU or XCP access")
        packet = GET_CAL_PAGE.request.pack(mode=mode, segment=segment)
        return self._command(packet, decode=decode_cal_page)

    def copy_cal_page(
        self, source_segment: int, source_page: int, dest_segment: int, dest_page: int
    ) -> None:
        """COPY_CAL_PAGE from (segment, page) to (segment, page)."""
        self._require_connected()
        packet = COPY_CAL_PAGE.request.pack(
            source_segment=source_segment, source_page=source_page, dest_segment=dest_segment,
            dest_page=dest_page)
        self._command(packet)

    # -- programming -----------------------------------------------------------------------
    def program_start(self) -> PgmInfo:
        """PROGRAM_START (t3); needs PGM unlocked."""
        self._require_connected()
        info = decode_program_start(self._command(PROGRAM_START.request.pack(), "t3"))
        self.core.pgm = info
        return info

    def program_clear(self, address: int, length: int) -> None:
        """Erase ``length`` bytes from ``address`` (SET_MTA + PROGRAM_CLEAR, t4)."""
        self._require_connected()
        if self.core.pgm is None:
            raise XcpError("programming not started: call program_start() first")
        steps = (
            Step(Command.SET_MTA, (SET_MTA.request.pack(address=address),), 1),
            Step(Command.PROGRAM_CLEAR, (PROGRAM_CLEAR.request.pack(length=length),), 1, "t4"),
        )
        self._exchange(steps)

    def program(
        self,
        address: int,
        data: bytes,
        progress: Progress | None = None,
        verify: bool = True,
    ) -> None:
        """Program ``data`` at ``address`` (PROGRAM blocks, t5), end the segment, verify."""
        self._require_connected()
        data = bytes(data)
        chunks = self.core.program_chunks(address, data)
        self._run_chunks(chunks, progress, len(data), False)
        # end of the memory segment: it programs nothing, so its repeat is harmless
        end = Step(Command.PROGRAM, (PROGRAM.request.pack(n=0),), 1, "t5")
        self._exchange((end,), op=Operation(Command.PROGRAM, Scope.EXCHANGE, idempotent=True,
                                            connected=self.core.connected))
        if verify:
            self._verify(address, data)

    def program_reset(self) -> None:
        """PROGRAM_RESET (t7): the slave reboots and the session ends (answer optional)."""
        self._require_connected()
        try:
            self._send_step(Step(Command.PROGRAM_RESET, (PROGRAM_RESET.request.pack(),), 1,
                                 "t7"))
        except XcpTimeoutError:
            log.info("no answer to PROGRAM_RESET (optional in the standard)")
        finally:
            self.core.on_disconnect()

    # -- by name ---------------------------------------------------------------------------
    def item(self, name: str) -> Item:
        """The memory-map item called ``name``.

        Raises
        ------
        XcpArgumentError
            This Master has no memory map.
        MemoryMapError
            The map has no such item.
        """
        if self.memory_map is None:
            raise XcpArgumentError("no memory map given to this Master: cannot address by name")
        return self.memory_map.item(name)

    def read(self, name: str) -> Any:
        """Read item ``name``: a Python scalar (count 1), a numpy array, or a str."""
        item = self.item(name)
        return item.decode(self.upload(item.address, item.size))

    def read_many(self, names: list[str], max_span: int = 4096) -> dict[str, Any]:
        """Read several items with one verified upload of the span that covers them.

        Cheaper than :meth:`read` per item when they sit close together (one SHORT_UPLOAD
        or UPLOAD chunk series and one BUILD_CHECKSUM instead of one pair per item).
        Items further apart than ``max_span`` bytes are read in separate spans.
        """
        items = sorted((self.item(name) for name in names), key=lambda i: i.address)
        values: dict[str, Any] = {}
        group: list[Item] = []

        def flush_group() -> None:
            start = group[0].address
            raw = self.upload(start, max(i.end for i in group) - start)
            for it in group:
                values[it.name] = it.decode(raw[it.address - start : it.end - start])

        for it in items:
            if group and it.end - group[0].address > max_span:
                flush_group()
                group = []
            group.append(it)
        if group:
            flush_group()
        return {name: values[name] for name in names}

    def write(self, name: str, value: Any, verify: bool = True) -> None:
        """Write ``value`` (in the item's unit) to item ``name`` after checking access,
        shape, type and limits here (:meth:`protocol.memory_map.Item.encode`), before
        anything goes on the wire.

        ``verify=False`` skips the BUILD_CHECKSUM read-back, for command registers whose
        content changes as soon as they are written.

        Raises
        ------
        XcpArgumentError
            The item is read-only.
        MemoryMapError
            The value does not fit the item (the message names it).
        """
        item = self.item(name)
        if item.access != "RW":
            raise XcpArgumentError(f"{name} is read-only (access {item.access!r})")
        self.download(item.address, item.encode(value), verify=verify)
