"""The emulated board as a running device: firmware + XCP slave core + a transport, served in a
background thread. This is what ``fineseek emulate`` runs in its own process, what the tests
run in-process on python-can's virtual bus, and what the bench starts as its embedded board.

>>> import can
>>> from emulator.board import serve_can_board
>>> bus = can.Bus(interface="virtual", channel="demo", receive_own_messages=False)
>>> with serve_can_board(bus) as board:   # doctest: +SKIP
...     ...                                # a Master on another virtual Bus talks to it
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from emulator.firmware import Firmware
from emulator.scenario import Scenario
from protocol.a2l import LinkDescription, write_a2l
from protocol.can_transport import CanIds, CanTransport
from protocol.constants import Command
from protocol.memory_map import BOARD_MAP
from protocol.slave_core import SlaveConfig, XcpSlave
from protocol.sxi import SerialTransport, SxiFraming
from protocol.transport import SlaveServer
from protocol.wire_time import WireTimeModel

if TYPE_CHECKING:
    from protocol.a2l_import import BoardA2l

log = logging.getLogger(__name__)

#: MAX_CTO = MAX_DTO per transport: one classic CAN frame, one CAN FD frame, an SxI packet
MAX_CTO = {"can": 8, "canfd": 64, "sxi": 255}


@dataclass(frozen=True)
class BoardLink:
    """How the board is reached, for ``endpoint:`` lines and the A2L's IF_DATA."""

    kind: str            # "can", "canfd" or "sxi"
    endpoint: str        # what to pass to the bench
    bitrate: float       # CAN arbitration bit rate or SxI baud rate, bit/s
    data_bitrate: float | None = None


class Board:
    """A running emulated board; stop it with :meth:`stop` (or use it as a context manager).

    Parameters
    ----------
    firmware : Firmware
        The board model.
    server : SlaveServer
        The thread serving the XCP slave on its transport.
    link : BoardLink
        What the board is reachable on.
    """

    def __init__(self, firmware: Firmware, server: SlaveServer, link: BoardLink) -> None:
        self.firmware = firmware
        self.server = server
        self.link = link

    @property
    def slave(self) -> XcpSlave:
        """The XCP slave core (its session state, for tests)."""
        return self.server.slave

    @property
    def running(self) -> bool:
        """Whether the serving thread is alive."""
        return self.server.running

    def stop(self, timeout: float = 2.0) -> None:
        """Stop serving, abort a running capture, release the transport."""
        self.server.stop(timeout)
        self.firmware.close()
        try:
            self.server.transport.close()
        except Exception:  # a transport that is already gone is fine here
            log.debug("transport close failed", exc_info=True)
        log.info("board stopped (%s)", self.link.endpoint)

    def __enter__(self) -> Board:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class StreamingSlave(XcpSlave):
    """The board's XCP slave: the bytes of a PROGRAM block are programmed as its packets
    arrive (:meth:`emulator.firmware.Firmware.stream_program`), not only when the block is
    complete, as a flash driver programs what it has received. A cut in the middle of a block
    (the power, or SIGKILL of ``fineseek emulate --flash-file``) leaves those bytes written:
    the block is torn, as the power-cut model of tests/reliability keeps it."""

    def __init__(self, firmware: Firmware, config: SlaveConfig) -> None:
        super().__init__(firmware, config)
        self.firmware = firmware

    def handle(self, packet: bytes) -> list[bytes]:
        responses = super().handle(packet)
        block = self._block  # the core's open master block (written to us only when done)
        if block is not None and block.next_command == Command.PROGRAM_NEXT and block.data:
            try:
                self.firmware.stream_program(block.address, bytes(block.data))
            except Exception as exc:  # noqa: BLE001 - refused now, refused again at the end
                log.debug("streaming the PROGRAM block failed: %s", exc)
        else:
            self.firmware.end_stream()
        return responses


def slave_config(kind: str, a2l: BoardA2l | None = None) -> SlaveConfig:
    """The board's XCP communication properties on transport ``kind``: the defaults, or what
    the A2L file ``a2l`` describes (MAX_CTO, MAX_DTO, MAX_BS, MIN_ST, the checksum type)."""
    if a2l is None:
        cto = MAX_CTO[kind]
        return SlaveConfig(max_cto=cto, max_dto=cto, slave_block_mode=True,
                           master_block_mode=True, max_bs=255, min_st_100us=0)
    ln = a2l.link
    cto = ln.max_cto_sxi if kind == "sxi" else ln.max_cto_can
    dto = (ln.max_dto_sxi if kind == "sxi" else ln.max_dto_can) or cto
    return SlaveConfig(max_cto=cto, max_dto=dto, slave_block_mode=True, master_block_mode=True,
                       max_bs=ln.max_bs, min_st_100us=ln.min_st_100us,
                       checksum_type=a2l.checksum_type)


def link_description(link: BoardLink, ids: CanIds | None = None) -> LinkDescription:
    """The A2L IF_DATA parameters for ``link``."""
    ids = ids or CanIds()
    extended = 0x8000_0000 if ids.extended else 0
    fd = link.kind == "canfd"
    kw = dict(can_id_master=ids.master_to_slave | extended,
              can_id_slave=ids.slave_to_master | extended,
              max_cto_can=MAX_CTO["canfd" if fd else "can"], max_cto_sxi=MAX_CTO["sxi"])
    if link.kind in ("can", "canfd"):
        kw.update(can_bitrate=int(link.bitrate))
        if fd:
            kw.update(can_fd_data_bitrate=int(link.data_bitrate or link.bitrate), can_max_dlc=64)
    else:
        kw.update(sxi_baudrate=int(link.bitrate))
    return LinkDescription(**kw)


def _firmware(scenario: Scenario | None, realtime: bool, link: BoardLink,
              ids: CanIds | None = None, a2l: BoardA2l | None = None,
              key_function: Callable[[int, bytes], bytes] | None = None,
              flash_file: str | os.PathLike | None = None) -> Firmware:
    if a2l is None:
        mmap, text = BOARD_MAP, write_a2l(BOARD_MAP, link_description(link, ids))
    else:   # what GET_ID type 4 uploads: the layout and link the board was given
        mmap, text = a2l.memory_map, write_a2l(a2l.memory_map, a2l.link)
    kw = {"key_function": key_function} if key_function is not None else {}
    return Firmware(scenario, realtime=realtime, a2l_text=text, memory_map=mmap,
                    flash_file=flash_file, **kw)


def serve_can_board(bus, *, scenario: Scenario | None = None, fd: bool = False,
                    ids: CanIds | None = None, realtime: bool = False,
                    bitrate: float = 1_000_000.0, data_bitrate: float | None = None,
                    pad_byte: int = 0x55, endpoint: str | None = None,
                    a2l: BoardA2l | None = None,
                    key_function: Callable[[int, bytes], bytes] | None = None,
                    flash_file: str | os.PathLike | None = None) -> Board:
    """Serve a new emulated board on a python-can ``bus`` (any interface) in a thread.

    Parameters
    ----------
    bus : can.BusABC
        The bus; the caller owns it (the board does not shut it down).
    scenario : Scenario, optional
        The drive (default: built-in).
    fd : bool
        CAN FD frames (MAX_CTO 64) instead of classic CAN (MAX_CTO 8).
    ids : CanIds, optional
        Identifiers (default 0x7F0 master->slave, 0x7F1 slave->master, 11-bit).
    realtime : bool
        Spend wire time (at ``bitrate`` / ``data_bitrate``) and pace physics to wall time.
    bitrate, data_bitrate : float
        Arbitration and CAN FD data-phase bit rates, bit/s (wire time and the A2L).
    pad_byte : int
        Pad byte of classic CAN frames.
    endpoint : str, optional
        Description of where the board is, for logs and ``fineseek emulate``.
    a2l : protocol.a2l_import.BoardA2l, optional
        Serve the layout, identifiers (when ``ids`` is None), MAX_CTO and checksum type an
        A2L file describes (a foreign board).
    key_function : callable, optional
        ``(resource, seed) -> key`` the board checks keys with (default: the lab's).
    flash_file : str or Path, optional
        Keep the flash banks and boot record in this file (``Firmware(flash_file=...)``).

    Returns
    -------
    Board
        Already serving.

    Raises
    ------
    EmulatorError
        The flash file cannot be used (another board holds it, another memory map made it).
    """
    kind = "canfd" if fd else "can"
    if a2l is not None and ids is None:
        ids = a2l.link.can_ids()
    link = BoardLink(kind, endpoint or f"can:{getattr(bus, 'channel_info', bus)}", bitrate,
                     data_bitrate if fd else None)
    firmware = _firmware(scenario, realtime, link, ids, a2l, key_function, flash_file)
    slave = StreamingSlave(firmware, slave_config(kind, a2l))
    wire = (WireTimeModel(kind=kind, bitrate=bitrate, data_bitrate=data_bitrate if fd else None,
                          extended_id=bool(ids and ids.extended)) if realtime else None)
    transport = CanTransport(bus, ids, role="slave", fd=fd, pad_byte=pad_byte, wire=wire)
    server = SlaveServer(transport, slave, name="board-can").start()
    log.info("emulated board serving XCP on CAN%s (%s)", " FD" if fd else "", link.endpoint)
    return Board(firmware, server, link)


def serve_serial_board(port, *, scenario: Scenario | None = None,
                       framing: SxiFraming | None = None, baudrate: int = 921_600,
                       realtime: bool = False, endpoint: str | None = None,
                       a2l: BoardA2l | None = None,
                       key_function: Callable[[int, bytes], bytes] | None = None,
                       flash_file: str | os.PathLike | None = None) -> Board:
    """Serve a new emulated board on a serial port (pyserial object or URL) in a thread.

    Parameters
    ----------
    port : serial.SerialBase or str
        An open port or a pyserial URL/device (a pty path, ``socket://``, ``loop://``).
    scenario : Scenario, optional
        The drive (default: built-in).
    framing : SxiFraming, optional
        SxI framing (default: 16-bit LEN + 16-bit CTR header, 16-bit checksum).
    baudrate : int
        Baud rate, bit/s (opening a URL, wire time and the A2L).
    realtime : bool
        Spend wire time and pace physics to wall time.
    endpoint : str, optional
        Description of where the board is.
    a2l : protocol.a2l_import.BoardA2l, optional
        Serve the layout, framing (when ``framing`` is None), MAX_CTO and checksum type an
        A2L file describes (a foreign board).
    key_function : callable, optional
        ``(resource, seed) -> key`` the board checks keys with (default: the lab's).
    flash_file : str or Path, optional
        Keep the flash banks and boot record in this file (``Firmware(flash_file=...)``).

    Returns
    -------
    Board
        Already serving.
    """
    if a2l is not None and framing is None:
        framing = a2l.link.framing()
    link = BoardLink("sxi", endpoint or f"serial:{port if isinstance(port, str) else port.name}",
                     baudrate)
    firmware = _firmware(scenario, realtime, link, a2l=a2l, key_function=key_function,
                         flash_file=flash_file)
    slave = StreamingSlave(firmware, slave_config("sxi", a2l))
    wire = WireTimeModel(kind="sxi", bitrate=baudrate) if realtime else None
    try:
        transport = SerialTransport(port, framing, baudrate=baudrate, wire=wire)
    except BaseException:
        firmware.close()                     # the flash file is free for the next board
        raise
    server = SlaveServer(transport, slave, name="board-sxi").start()
    log.info("emulated board serving XCP on SxI (%s)", link.endpoint)
    return Board(firmware, server, link)
