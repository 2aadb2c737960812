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
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.constants import Command
from protocol.errors import XcpArgumentError, XcpError, XcpPacketError
from protocol.packets import (
    BUILD_CHECKSUM,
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

__all__ = ["Step", "Chunk", "MasterCore"]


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
    """A repeatable unit of a transfer: ``length`` bytes at ``address``."""

    address: int
    length: int
    steps: tuple[Step, ...]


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
            payload = response_payload(packet, command, want)
            data += payload[:want]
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
            chunks.append(Chunk(address + start, len(part), steps))
        return chunks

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
