"""Sans-IO XCP master: the session state and the packet plans of every transfer.

:class:`MasterCore` knows what the slave reported (CONNECT, GET_COMM_MODE_INFO,
PROGRAM_START) and turns a transfer into :class:`Chunk` s of :class:`Step` s: the packets to
send and how many response packets to expect. Each chunk starts by setting the MTA, so a
chunk can be repeated as a whole after a timeout (that is what makes UPLOAD and DOWNLOAD to
RAM safely repeatable). It does no I/O: :class:`protocol.master.Master` sends the steps and
feeds the responses back to :meth:`MasterCore.upload_data`.

Block sizes. UPLOAD counts elements in one byte, so a chunk moves at most 255 bytes; the
core takes the largest multiple of a packet's payload below that, so that no response
packet of a block travels half empty: 252 bytes (36 x 7) on classic CAN, 252 (4 x 63) on
64-byte CAN FD, MAX_CTO - 1 on SxI. Master blocks likewise carry multiples of MAX_CTO - 2.

Retries. :class:`RetryPolicy` decides what the master does when an exchange, an upload,
download or program block, a whole upload or download, a careful-mode block, a checksum, the
seed/key exchange or a command sequence fails: ``policy.decide(operation, error, attempt) ->
Action`` (retry, resynchronize with SYNCH then retry, wait out a busy slave, split the block,
check what a program block left in flash, switch to careful mode, shrink the checksum block,
or give up). It is a pure function of what failed and how often; the blocking
:class:`~protocol.master.Master` only carries the action out.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from protocol.constants import PID_RESPONSE, Command, ErrorCode
from protocol.errors import (
    XcpArgumentError,
    XcpError,
    XcpLinkLostError,
    XcpPacketError,
    XcpResponseError,
    XcpTimeoutError,
    XcpVerifyError,
)
from protocol.packets import (
    BUILD_CHECKSUM,
    CHECKSUM_LIMIT_ERROR,
    DOWNLOAD,
    DOWNLOAD_MAX,
    LAYOUTS,
    SET_MTA,
    SHORT_DOWNLOAD,
    SHORT_UPLOAD,
    UNLOCK,
    UPLOAD,
    CommModeInfo,
    ConnectInfo,
    PgmInfo,
    response_payload,
)

__all__ = ["Step", "Chunk", "MasterCore", "Action", "Scope", "Operation", "RetryPolicy",
           "IDEMPOTENT", "IDEMPOTENT_FROM_MTA", "exchange_operation"]


@dataclass(frozen=True)
class Step:
    """Packets sent back to back, then ``responses`` response packets expected.

    ``timeout`` names the standard timeout that applies (``"t1"`` .. ``"t7"``).
    """

    command: Command
    packets: tuple[bytes, ...]
    responses: int
    timeout: str = "t1"


@dataclass(frozen=True)
class Chunk:
    """A repeatable unit of a transfer: ``length`` bytes at ``address``; ``data`` holds the
    bytes a write chunk (DOWNLOAD or PROGRAM block) carries, so that it can be re-planned."""

    address: int
    length: int
    steps: tuple[Step, ...]
    data: bytes = b""


# -- retry policy ----------------------------------------------------------------------------
class Action(StrEnum):
    """What the master does about a failure."""

    GIVE_UP = "give up"                       # raise the error
    RESYNC_GIVE_UP = "resync, give up"        # SYNCH (the link stays usable), then raise
    RETRY = "retry"                           # repeat (stale packets flushed first)
    RESYNC_RETRY = "resync, retry"            # SYNCH, then repeat
    WAIT_RETRY = "wait, retry"                # the slave is busy: wait a little, repeat
    SPLIT = "split"                           # repeat an upload or download block as two
    #                                           halves (a program block: after CHECK said
    #                                           the range is still erased)
    CHECK = "check"                           # BUILD_CHECKSUM a failed program block's range,
    #                                           then :meth:`RetryPolicy.program_block` decides
    DONE = "done"                             # the block is in flash already (answer lost)
    CAREFUL = "careful"                       # redo an upload in small verified blocks
    SHRINK = "shrink"                         # BUILD_CHECKSUM in the slave's largest block


class Scope(StrEnum):
    """Which unit of work failed: each has its own repeats, nested from the inside out."""

    EXCHANGE = "exchange"             # the packets of one chunk or of one command
    SEQUENCE = "sequence"             # CONNECT's or GET_ID's commands, repeated as a whole
    UPLOAD_BLOCK = "upload block"     # an UPLOAD chunk whose exchange gave up
    DOWNLOAD_BLOCK = "download block"  # a DOWNLOAD chunk (RAM) whose exchange gave up
    PROGRAM_BLOCK = "program block"   # a PROGRAM chunk whose exchange failed
    UNLOCK = "unlock"                 # GET_SEED + UNLOCK, repeated as a whole (a new seed)
    VERIFY = "verify"                 # an end-to-end BUILD_CHECKSUM that disagreed
    UPLOAD = "upload"                 # a whole upload whose fast path failed
    CAREFUL_BLOCK = "careful block"   # one small verified block of a careful upload
    DOWNLOAD = "download"             # a whole download whose end-to-end check failed
    CHECKSUM = "checksum"             # a BUILD_CHECKSUM block the slave refused


@dataclass(frozen=True)
class Operation:
    """What failed, as the policy needs to know it.

    Attributes
    ----------
    command : Command
        The command whose answer failed (an exchange's last command; CONNECT or GET_ID for a
        sequence; UPLOAD, DOWNLOAD or BUILD_CHECKSUM for a transfer).
    scope : Scope
    idempotent : bool
        Whether the exchange may be repeated (its chunk sets its own MTA, or the command has
        no side effect).
    starts_with_mta : bool
        The exchange begins with its own SET_MTA.
    connected : bool
        A session is up (else no SYNCH: the slave would not answer it).
    packets : int
        Packets of an upload block's response or of a download or program block (1: nothing
        left to split).
    verified : bool
        An upload with its end-to-end check (careful mode needs it).
    length : int
        Bytes a BUILD_CHECKSUM block covers.
    """

    command: Command
    scope: Scope = Scope.EXCHANGE
    idempotent: bool = False
    starts_with_mta: bool = False
    connected: bool = True
    packets: int = 1
    verified: bool = True
    length: int = 0


#: Commands an exchange may repeat as they are: no side effect, or one a repeat redoes
#: identically (a page selection, a short download to its own address).
IDEMPOTENT = frozenset({
    Command.CONNECT, Command.GET_STATUS, Command.GET_COMM_MODE_INFO, Command.SHORT_UPLOAD,
    Command.SHORT_DOWNLOAD, Command.SET_CAL_PAGE, Command.GET_CAL_PAGE, Command.COPY_CAL_PAGE})
#: Commands an exchange may repeat when it starts with its own SET_MTA (the repeat starts at
#: the same address). PROGRAM_CLEAR too: erasing a range twice leaves it as erasing it once
#: does, and nothing is programmed between the two (the master waits for the answer). Not
#: PROGRAM: flash is programmed once per erase (a failed program block is checked instead,
#: :meth:`RetryPolicy.program_block`); not GET_ID's uploads, which follow the MTA GET_ID set
#: (its whole sequence is repeated instead).
IDEMPOTENT_FROM_MTA = frozenset({
    Command.UPLOAD, Command.DOWNLOAD, Command.DOWNLOAD_MAX, Command.BUILD_CHECKSUM,
    Command.PROGRAM_CLEAR})
#: Commands that carry their own address: a damaged (truncated, padded) one can be answered
#: ERR_OUT_OF_RANGE, and its repeat sends the address again
_OWN_ADDRESS = frozenset({Command.SHORT_UPLOAD, Command.SHORT_DOWNLOAD})


def exchange_operation(steps: tuple[Step, ...], connected: bool) -> Operation:
    """The :class:`Operation` of an exchange of ``steps``: its last command, and whether it
    may be repeated (:data:`IDEMPOTENT`, :data:`IDEMPOTENT_FROM_MTA`)."""
    last = steps[-1].command
    mta = steps[0].command == Command.SET_MTA
    repeatable = last in IDEMPOTENT or (mta and last in IDEMPOTENT_FROM_MTA)
    return Operation(last, Scope.EXCHANGE, repeatable, mta, connected)


# Refusals after which repeating an idempotent exchange can succeed: a frame of a block was
# lost or duplicated (sequence), or arrived truncated (syntax).
_LOST_FRAME = frozenset({ErrorCode.ERR_SEQUENCE, ErrorCode.ERR_CMD_SYNTAX})
_KNOWN_CODES = frozenset(int(c) for c in ErrorCode)
# Refusals no repeat can change: the request itself is refused (or the board stays busy).
_PERMANENT = frozenset({
    ErrorCode.ERR_CMD_BUSY, ErrorCode.ERR_CMD_UNKNOWN, ErrorCode.ERR_ACCESS_DENIED,
    ErrorCode.ERR_ACCESS_LOCKED, ErrorCode.ERR_WRITE_PROTECTED, ErrorCode.ERR_PAGE_NOT_VALID,
    ErrorCode.ERR_MODE_NOT_VALID, ErrorCode.ERR_SEGMENT_NOT_VALID, ErrorCode.ERR_PGM_ACTIVE})


@dataclass(frozen=True)
class RetryPolicy:
    """The master's decisions after a failure, as a pure function (no I/O, no clock).

    ======================  ====================================================  =================
    scope                   failure                                               action
    ======================  ====================================================  =================
    any                     the link is lost (XcpLinkLostError)                   give up
    exchange                ERR_CMD_BUSY, less than ``busy_limit_s`` waited       wait, retry
    exchange                a lost-frame refusal (ERR_SEQUENCE, ERR_CMD_SYNTAX,   resync, retry
                            an undefined code, a stray ERR_CMD_SYNCH,             (idempotent and
                            ERR_OUT_OF_RANGE after its own SET_MTA)               repeats left)
    exchange                timeout or malformed answer, connected                resync, retry
                                                                                  (idempotent and
                                                                                  repeats left),
                                                                                  else resync,
                                                                                  give up
    exchange                timeout or malformed answer, not connected            retry (idem-
                                                                                  potent, repeats
                                                                                  left)
    sequence                CONNECT: a malformed answer (a stale packet);         retry (repeats
                            GET_ID: a timeout or a malformed answer               left)
    upload block            timeout, malformed, a lost-frame refusal; more than   split
                            one packet; connected
    download block          the same (a RAM block at its own SET_MTA)              split
    program block           any failure but a permanent refusal; connected        check
    program block, checked  the range holds the block                             done
                            the range is still erased: more than one packet       split
                            (one packet: repeats left)                            retry
                            anything else (torn, or no repeats left)              give up
    unlock                  timeout, malformed, a lost-frame refusal; repeats     retry (a new
                            left (not a rejected key: the slave disconnected)     seed)
    verify                  a checksum mismatch, repeats left (a damaged answer)  retry
    upload                  any failure but a permanent refusal; verified;        careful
                            connected
    careful block           any failure but a permanent refusal, fewer than       retry
                            ``careful_attempts`` in a row; connected
    download                the end-to-end check, first time                      retry
    checksum                ERR_OUT_OF_RANGE naming a smaller maximum block       shrink
    anything else                                                                 give up
    ======================  ====================================================  =================

    Parameters
    ----------
    retries : int
        Repeats of an idempotent exchange, and of a sequence (the standard says 2).
    careful_attempts : int
        Failures in a row after which a careful upload gives up.
    busy_limit_s : float
        How long a command answered ERR_CMD_BUSY is repeated (the standard's t7).
    """

    retries: int = 2
    careful_attempts: int = 8
    busy_limit_s: float = 2.0

    def __post_init__(self) -> None:
        if self.retries < 0:
            raise XcpArgumentError(f"retries must be >= 0, got {self.retries}")
        if self.careful_attempts < 1:
            raise XcpArgumentError(f"careful_attempts must be >= 1, got {self.careful_attempts}")

    def decide(self, op: Operation, error: XcpError, attempt: int,
               waited_s: float = 0.0) -> Action:
        """What to do about ``error``.

        Parameters
        ----------
        op : Operation
            What failed.
        error : XcpError
            How it failed.
        attempt : int
            Repeats already made at this scope (in careful mode: failures in a row, this one
            included).
        waited_s : float
            How long the exchange has been answered ERR_CMD_BUSY so far, s.

        Returns
        -------
        Action
        """
        if isinstance(error, XcpLinkLostError):
            return Action.GIVE_UP
        return _DECIDE[op.scope](self, op, error, attempt, waited_s)

    # -- one rule per scope ----------------------------------------------------------------
    def _exchange(self, op: Operation, error: XcpError, attempt: int,
                  waited_s: float) -> Action:
        repeat = op.idempotent and attempt < self.retries
        if isinstance(error, XcpResponseError):
            if error.code == ErrorCode.ERR_CMD_BUSY:  # "not executed": any command may repeat
                return Action.WAIT_RETRY if waited_s < self.busy_limit_s else Action.GIVE_UP
            return Action.RESYNC_RETRY if repeat and self._lost_frame(op, error) else \
                Action.GIVE_UP
        if isinstance(error, XcpTimeoutError | XcpPacketError):
            if not op.connected:  # no SYNCH before CONNECT: only repeat
                return Action.RETRY if repeat else Action.GIVE_UP
            return Action.RESYNC_RETRY if repeat else Action.RESYNC_GIVE_UP
        return Action.GIVE_UP

    @staticmethod
    def _lost_frame(op: Operation, error: XcpResponseError) -> bool:
        code = error.code
        return (code in _LOST_FRAME
                # an error code the standard does not define: a damaged (padded) frame
                or code not in _KNOWN_CODES
                # the answer to an earlier SYNCH (recovery), delayed or duplicated
                or (code == ErrorCode.ERR_CMD_SYNCH and op.command != Command.SYNCH)
                # the SET_MTA this exchange starts with may have been cut short or lost,
                # leaving the slave's MTA elsewhere; the repeat sends it again
                or (code == ErrorCode.ERR_OUT_OF_RANGE
                    and (op.starts_with_mta or op.command in _OWN_ADDRESS)))

    def _sequence(self, op: Operation, error: XcpError, attempt: int,
                  waited_s: float) -> Action:
        # CONNECT's exchanges repeat their own timeouts; a stale packet of an earlier session
        # answering the wrong command is worth a new sequence. GET_ID's uploads follow the MTA
        # GET_ID set, so only the whole sequence can be repeated.
        kinds = (XcpPacketError,) if op.command == Command.CONNECT else \
            (XcpTimeoutError, XcpPacketError)
        return Action.RETRY if isinstance(error, kinds) and attempt < self.retries else \
            Action.GIVE_UP

    def _upload_block(self, op: Operation, error: XcpError, attempt: int,
                      waited_s: float) -> Action:
        # a block of n frames survives a per-frame loss p only with (1 - p)^n
        if isinstance(error, XcpResponseError) and error.code not in _LOST_FRAME:
            return Action.GIVE_UP
        if not isinstance(error, XcpTimeoutError | XcpPacketError | XcpResponseError):
            return Action.GIVE_UP
        return Action.SPLIT if op.packets > 1 and op.connected else Action.GIVE_UP

    def _download_block(self, op: Operation, error: XcpError, attempt: int,
                        waited_s: float) -> Action:
        # a RAM block written again at its own SET_MTA writes the same bytes: halves are safe
        return self._upload_block(op, error, attempt, waited_s)

    def _program_block(self, op: Operation, error: XcpError, attempt: int,
                       waited_s: float) -> Action:
        # the block may or may not be in flash (a lost answer, or a lost frame of the block):
        # only the flash itself can say, so read its checksum before anything is sent again
        if not op.connected or self._permanent(error) or not self._transient(error):
            return Action.GIVE_UP
        return Action.CHECK

    def program_block(self, op: Operation, written: int, data: int, erased: int,
                      attempt: int) -> Action:
        """What to do about a failed program block, once its range has been checksummed.

        Parameters
        ----------
        op : Operation
            The block (``packets``: how many packets it has).
        written : int
            Checksum of the block's range as it is in flash (the slave's BUILD_CHECKSUM, of
            the board's type, or the host's CRC-32 of the range read back).
        data : int
            The same checksum of the block's data.
        erased : int
            The same checksum of the range erased (all 0xFF).
        attempt : int
            Repeats of this block already made.

        Returns
        -------
        Action
            DONE (the range holds the block: only the answer was lost), SPLIT (still erased:
            send it again as two halves, each of which may fail on its own), RETRY (still
            erased, one packet, repeats left), GIVE_UP (anything else: torn, a stray write;
            only erasing again repairs it).
        """
        if written == data:
            return Action.DONE
        if written != erased:
            return Action.GIVE_UP
        if op.packets > 1:
            return Action.SPLIT
        return Action.RETRY if attempt < self.retries else Action.GIVE_UP

    def _unlock(self, op: Operation, error: XcpError, attempt: int,
                waited_s: float) -> Action:
        # GET_SEED mode 0 starts afresh (a new seed, any half-sent key forgotten); a key the
        # slave rejected (ERR_ACCESS_LOCKED) ended the session: that is not ours to repeat.
        # The failed exchange has resynchronized already.
        if attempt >= self.retries or not op.connected:
            return Action.GIVE_UP
        if isinstance(error, XcpResponseError):
            return Action.RETRY if self._lost_frame(op, error) else Action.GIVE_UP
        return Action.RETRY if isinstance(error, XcpTimeoutError | XcpPacketError) \
            else Action.GIVE_UP

    def _verify_scope(self, op: Operation, error: XcpError, attempt: int,
                      waited_s: float) -> Action:
        # a truncated, padded BUILD_CHECKSUM answer reads as a mismatch: ask again
        return Action.RETRY if isinstance(error, XcpVerifyError) and attempt < self.retries \
            else Action.GIVE_UP

    def _upload(self, op: Operation, error: XcpError, attempt: int,
                waited_s: float) -> Action:
        if not (op.verified and op.connected) or self._permanent(error):
            return Action.GIVE_UP
        return Action.CAREFUL if self._transient(error) else Action.GIVE_UP

    def _careful_block(self, op: Operation, error: XcpError, attempt: int,
                       waited_s: float) -> Action:
        if attempt >= self.careful_attempts or not op.connected or self._permanent(error):
            return Action.GIVE_UP
        return Action.RETRY if self._transient(error) else Action.GIVE_UP

    def _download(self, op: Operation, error: XcpError, attempt: int,
                  waited_s: float) -> Action:
        return Action.RETRY if isinstance(error, XcpVerifyError) and attempt == 0 else \
            Action.GIVE_UP

    def _checksum(self, op: Operation, error: XcpError, attempt: int,
                  waited_s: float) -> Action:
        limit = max_checksum_block(error)
        return Action.SHRINK if limit is not None and 0 < limit < op.length else Action.GIVE_UP

    @staticmethod
    def _transient(error: XcpError) -> bool:
        return isinstance(error, XcpVerifyError | XcpTimeoutError | XcpPacketError
                          | XcpResponseError)

    @staticmethod
    def _permanent(error: XcpError) -> bool:
        return isinstance(error, XcpResponseError) and error.code in _PERMANENT


_DECIDE = {
    Scope.EXCHANGE: RetryPolicy._exchange,
    Scope.SEQUENCE: RetryPolicy._sequence,
    Scope.UPLOAD_BLOCK: RetryPolicy._upload_block,
    Scope.DOWNLOAD_BLOCK: RetryPolicy._download_block,
    Scope.PROGRAM_BLOCK: RetryPolicy._program_block,
    Scope.UNLOCK: RetryPolicy._unlock,
    Scope.VERIFY: RetryPolicy._verify_scope,
    Scope.UPLOAD: RetryPolicy._upload,
    Scope.CAREFUL_BLOCK: RetryPolicy._careful_block,
    Scope.DOWNLOAD: RetryPolicy._download,
    Scope.CHECKSUM: RetryPolicy._checksum,
}


def max_checksum_block(error: XcpError) -> int | None:
    """The largest BUILD_CHECKSUM block an ERR_OUT_OF_RANGE refusal names, or None."""
    if not (isinstance(error, XcpResponseError) and error.code == ErrorCode.ERR_OUT_OF_RANGE
            and len(error.packet) >= CHECKSUM_LIMIT_ERROR.size):
        return None
    return int(CHECKSUM_LIMIT_ERROR.unpack(error.packet).max_block)


def _multiple_below(limit: int, unit: int) -> int:
    return max(unit, (limit // unit) * unit) if unit <= limit else limit


class MasterCore:
    """Session state and transfer planning of an XCP master."""

    def __init__(self) -> None:
        self.connect_info: ConnectInfo | None = None
        self.comm_mode: CommModeInfo | None = None
        self.pgm: PgmInfo | None = None

    # -- session ---------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Whether a CONNECT succeeded and no DISCONNECT followed."""
        return self.connect_info is not None

    def _info(self) -> ConnectInfo:
        if self.connect_info is None:
            raise XcpError("not connected: call connect() first")
        return self.connect_info

    def on_connect(self, info: ConnectInfo) -> None:
        """Record the CONNECT response (checks that we can talk to this slave)."""
        if info.address_granularity != 1:
            raise XcpPacketError(
                f"slave uses address granularity {info.address_granularity}; only BYTE is "
                "supported"
            )
        self.connect_info = info
        self.comm_mode = None
        self.pgm = None

    def on_disconnect(self) -> None:
        """Forget the session."""
        self.connect_info = None
        self.comm_mode = None
        self.pgm = None

    @property
    def max_cto(self) -> int:
        """MAX_CTO in force (MAX_CTO_PGM while programming)."""
        if self.pgm is not None and self.pgm.max_cto_pgm >= 8:
            return self.pgm.max_cto_pgm
        return self._info().max_cto

    @property
    def master_block(self) -> tuple[bool, int, int]:
        """(master block mode, MAX_BS, MIN_ST in 100 us) in force."""
        if self.pgm is not None:
            return self.pgm.master_block_mode, self.pgm.max_bs_pgm, self.pgm.min_st_pgm_100us
        if self.comm_mode is None:
            return False, 1, 0
        return self.comm_mode.master_block_mode, self.comm_mode.max_bs, self.comm_mode.min_st_100us

    # -- planning --------------------------------------------------------------------------
    @staticmethod
    def _check_range(address: int, n: int) -> None:
        if n < 0:
            raise XcpArgumentError(f"negative length {n}")
        if address < 0 or address + n > 1 << 32:
            raise XcpArgumentError(f"range 0x{address:X}+{n} leaves the 32-bit address space")

    def upload_block_size(self) -> int:
        """Bytes per UPLOAD chunk."""
        room = self.max_cto - 1
        if self._info().slave_block_mode:
            return _multiple_below(255, room)
        return min(room, 255)

    def upload_chunks(self, address: int, n: int) -> list[Chunk]:
        """Plan reading ``n`` bytes from ``address``."""
        self._check_range(address, n)
        room = self.max_cto - 1
        if n <= room:
            packet = SHORT_UPLOAD.request.pack(n=n, address=address)
            return [Chunk(address, n, (Step(Command.SHORT_UPLOAD, (packet,), 1),))] if n else []
        block = self.upload_block_size()
        return [self._upload_block(address + start, min(block, n - start))
                for start in range(0, n, block)]

    def _upload_block(self, address: int, length: int) -> Chunk:
        room = self.max_cto - 1
        steps = (
            Step(Command.SET_MTA, (SET_MTA.request.pack(address=address),), 1),
            Step(Command.UPLOAD, (UPLOAD.request.pack(n=length),), -(-length // room)),
        )
        return Chunk(address, length, steps)

    def split_upload(self, chunk: Chunk) -> list[Chunk]:
        """Split an UPLOAD block into two smaller ones (whole packets each), or return ``[]``
        when it is one packet already. Used to get through a lossy link: a block of n frames
        survives a per-frame loss p only with (1 - p)^n."""
        room = self.max_cto - 1
        if chunk.steps[-1].command != Command.UPLOAD or chunk.length <= room:
            return []
        first = (-(-chunk.length // room) // 2) * room
        return [self._upload_block(chunk.address, first),
                self._upload_block(chunk.address + first, chunk.length - first)]

    def upload_data(self, chunk: Chunk, responses: list[bytes]) -> bytes:
        """Return the chunk's bytes from the responses to its last step (padding removed)."""
        room = self.max_cto - 1
        data = bytearray()
        command = chunk.steps[-1].command
        for packet in responses:
            want = min(room, chunk.length - len(data))
            if packet and packet[0] == PID_RESPONSE and len(packet) > want:   # per packet
                data += packet[1 : want + 1]
            else:
                data += response_payload(packet, command, want)[:want]   # raises
        if len(data) != chunk.length:
            raise XcpPacketError(f"{command.name} returned {len(data)} of {chunk.length} bytes")
        return bytes(data)

    def _write_chunks(
        self, address: int, data: bytes, first: Command, nxt: Command, timeout: str
    ) -> list[Chunk]:
        self._check_range(address, len(data))
        room = self.max_cto - 2
        block_mode, max_bs, _ = self.master_block
        if block_mode:
            block = _multiple_below(min(255, max(1, max_bs) * room), room)
        else:
            block = room
        head, tail = LAYOUTS[first].request, LAYOUTS[nxt].request
        chunks = []
        for start in range(0, len(data), block):
            part = bytes(data[start : start + block])
            frames = [head.pack(n=len(part), data=part[:room])]
            for offset in range(room, len(part), room):
                frames.append(tail.pack(remaining=len(part) - offset,
                                        data=part[offset : offset + room]))
            steps = (
                Step(Command.SET_MTA, (SET_MTA.request.pack(address=address + start),), 1),
                Step(first, tuple(frames), 1, timeout),
            )
            chunks.append(Chunk(address + start, len(part), steps, part))
        return chunks

    def split_write(self, chunk: Chunk) -> list[Chunk]:
        """Split a DOWNLOAD or PROGRAM block into two smaller blocks (whole packets each), or
        return ``[]`` when it is one packet already (or not a block). A block of n frames
        survives a per-frame loss p only with (1 - p)^n."""
        room = self.max_cto - 2
        first = chunk.steps[-1].command
        pairs = {Command.DOWNLOAD: Command.DOWNLOAD_NEXT, Command.PROGRAM: Command.PROGRAM_NEXT}
        if first not in pairs or chunk.length <= room or len(chunk.data) != chunk.length:
            return []
        half = (-(-chunk.length // room) // 2) * room
        timeout = chunk.steps[-1].timeout
        return [*self._write_chunks(chunk.address, chunk.data[:half], first, pairs[first],
                                    timeout),
                *self._write_chunks(chunk.address + half, chunk.data[half:], first,
                                    pairs[first], timeout)]

    def download_chunks(self, address: int, data: bytes) -> list[Chunk]:
        """Plan writing ``data`` at ``address`` (calibration memory).

        SHORT_DOWNLOAD when it fits one packet; DOWNLOAD + DOWNLOAD_NEXT blocks when the
        slave offers master block mode; otherwise DOWNLOAD_MAX for every full packet
        (one byte more per packet than DOWNLOAD) and DOWNLOAD for the rest.
        """
        self._check_range(address, len(data))
        cto = self.max_cto
        if 0 < len(data) <= cto - 8:
            packet = SHORT_DOWNLOAD.request.pack(n=len(data), address=address, data=data)
            return [Chunk(address, len(data), (Step(Command.SHORT_DOWNLOAD, (packet,), 1),))]
        if self.master_block[0]:
            return self._write_chunks(
                address, data, Command.DOWNLOAD, Command.DOWNLOAD_NEXT, "t1"
            )
        chunks = []
        block = _multiple_below(255, cto - 1)
        for begin in range(0, len(data), block):
            steps = [Step(Command.SET_MTA, (SET_MTA.request.pack(address=address + begin),), 1)]
            end = min(begin + block, len(data))
            start = begin
            while start < end:
                if end - start >= cto - 1:
                    part = bytes(data[start : start + cto - 1])
                    packet = DOWNLOAD_MAX.request.pack(data=part)
                    steps.append(Step(Command.DOWNLOAD_MAX, (packet,), 1))
                else:
                    part = bytes(data[start : min(end, start + cto - 2)])
                    packet = DOWNLOAD.request.pack(n=len(part), data=part)
                    steps.append(Step(Command.DOWNLOAD, (packet,), 1))
                start += len(part)
            chunks.append(Chunk(address + begin, end - begin, tuple(steps)))
        return chunks

    def program_chunks(self, address: int, data: bytes) -> list[Chunk]:
        """Plan programming ``data`` at ``address`` (PROGRAM + PROGRAM_NEXT blocks, t5)."""
        if self.pgm is None:
            raise XcpError("programming not started: call program_start() first")
        return self._write_chunks(address, data, Command.PROGRAM, Command.PROGRAM_NEXT, "t5")

    def checksum_chunks(self, address: int, n: int, max_block: int) -> list[Chunk]:
        """Plan BUILD_CHECKSUM over ``n`` bytes in blocks of at most ``max_block`` bytes."""
        self._check_range(address, n)
        chunks = []
        for start in range(0, n, max_block):
            length = min(max_block, n - start)
            steps = (
                Step(Command.SET_MTA, (SET_MTA.request.pack(address=address + start),), 1),
                Step(Command.BUILD_CHECKSUM, (BUILD_CHECKSUM.request.pack(block_size=length),),
                     1, "t2"),
            )
            chunks.append(Chunk(address + start, length, steps))
        return chunks

    def unlock_packets(self, key: bytes) -> list[bytes]:
        """UNLOCK packets for ``key`` (1..255 bytes), each carrying up to MAX_CTO - 2 bytes."""
        if not 1 <= len(key) <= 255:
            raise XcpArgumentError(f"key of {len(key)} bytes; XCP keys are 1..255 bytes")
        room = self.max_cto - 2
        return [
            UNLOCK.request.pack(length=len(key) - start, data=key[start : start + room])
            for start in range(0, len(key), room)
        ]
