"""The board link every bench command shares: CAN (python-can, any interface), SxI (pyserial,
any URL) or, when neither is named, the embedded emulated board on a private virtual bus.

The three paths end in the same object, a connected :class:`protocol.Master` on the board's
memory map; nothing after :func:`open_link` knows which one it is. The embedded board is
started here and only here (the one place bench/ touches emulator/).

Examples
--------
>>> parser = argparse.ArgumentParser()
>>> add_link_arguments(parser)
>>> args = parser.parse_args(["--fast"])
>>> with open_link(args) as link:            # doctest: +SKIP
...     print(link.description, link.master.read("id_board"))
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import uuid
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.errors import LinkError, UsageError

log = logging.getLogger(__name__)

DEFAULT_CAN_IDS = (0x7F0, 0x7F1)


#: Who the link options are for: ``bench`` (the commands that talk to a board: a CAN adapter,
#: a serial line, or the embedded emulated board), ``board`` (``fineseek emulate``: where the
#: emulated board serves) and ``describe`` (``fineseek a2l``: the link an A2L file announces).
SIDES = ("bench", "board", "describe")

#: bit rates of an emulated board (and of an A2L file) when none is given, bit/s
EMULATED_BITRATE = 1_000_000
EMULATED_DATA_BITRATE = 5_000_000
DEFAULT_BAUD = 921_600


def add_link_arguments(parser: argparse.ArgumentParser, *, side: str = "bench") -> None:
    """Add the link options, the one definition every command uses, to ``parser``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The command's parser.
    side : {"bench", "board", "describe"}
        Which of them the command takes (:data:`SIDES`): every side has the CAN bit rates,
        FD, identifiers and the SxI baud rate; ``bench`` and ``board`` name the CAN adapter
        or serial line (``board`` needs one of them) and take ``--scenario``/``--fast``;
        ``bench`` alone has the seed/key function, the memory map and the timeout.
    """
    if side not in SIDES:
        raise ValueError(f"side {side!r}: one of {', '.join(SIDES)}")
    if side == "bench":
        g = parser.add_argument_group(
            "board link", "Name a CAN adapter or a serial line; with neither, the embedded "
            "emulated board is used (over a private virtual CAN bus).")
    elif side == "board":
        g = parser.add_argument_group("board link", "Where the emulated board serves XCP.")
    else:
        g = parser.add_argument_group("link", "The XCP link the A2L file describes.")
    if side != "describe":
        one = g.add_mutually_exclusive_group(required=side == "board")
        one.add_argument("--can", metavar="INTERFACE:CHANNEL",
                         help="python-can interface and channel, e.g. socketcan:can0, "
                              "pcan:PCAN_USBBUS1, kvaser:0; 'config' takes both from "
                              "python-can's configuration file or environment")
        one.add_argument("--serial", metavar="pty|URL" if side == "board" else "URL",
                         help="XCP on SxI: a device (/dev/ttyUSB0), a pty path, or any "
                              "pyserial URL (socket://host:port, rfc2217://...)"
                              + ("; 'pty' opens a new pseudo-terminal" if side == "board"
                                 else ""))
    g.add_argument("--bitrate", type=int, default=None,
                   help="CAN (arbitration) bit rate, bit/s (default: the adapter's "
                        f"configuration; {EMULATED_BITRATE} for an emulated board"
                        + (" and in the A2L file)" if side == "describe" else ")"))
    g.add_argument("--fd", action="store_true", help="CAN FD frames (up to 64 bytes)")
    g.add_argument("--data-bitrate", type=int, default=None,
                   help="CAN FD data-phase bit rate, bit/s (default: the adapter's "
                        f"configuration; {EMULATED_DATA_BITRATE} for an emulated board)")
    g.add_argument("--can-ids", metavar="TX,RX", default=None,
                   help="XCP identifiers master->slave,slave->master (default "
                        f"0x{DEFAULT_CAN_IDS[0]:X},0x{DEFAULT_CAN_IDS[1]:X})")
    g.add_argument("--extended-ids", action="store_true", help="29-bit CAN identifiers")
    g.add_argument("--baud", "--baudrate", dest="baud", type=int, default=DEFAULT_BAUD,
                   help=f"SxI baud rate, bit/s (default {DEFAULT_BAUD}; --baudrate is an "
                        "older name)")
    if side == "bench":
        g.add_argument("--key-function", metavar="MODULE:NAME", default=None,
                       help="seed/key function (resource, seed) -> key for a real board "
                            "(default: the emulated board's)")
        g.add_argument("--memory-map", metavar="MODULE:NAME", default=None,
                       help="a protocol.memory_map.MemoryMap describing a real board whose "
                            "layout differs from the emulated board's")
        g.add_argument("--timeout", type=float, default=None, metavar="S",
                       help="XCP t1 response timeout, s (default 1.0)")
    if side != "describe":
        g.add_argument("--scenario", metavar="FILE", default=None,
                       help=("embedded board only: " if side == "bench" else "")
                       + "the drive to emulate (TOML; default: the paper's DVD 12X drive)")
        g.add_argument("--fast", action="store_true",
                       help=("embedded board only: " if side == "bench" else "")
                       + "no wire time and physics as fast as it runs (default: realistic "
                         "wire and physics timing)")
    if side == "bench":
        g.add_argument("--flash-file", metavar="PATH", default=None,
                       help="embedded board only: the file that keeps its flash banks and "
                            "boot record between commands (default: $FINESEEK_FLASH_FILE, "
                            "else embedded-board.flash in the user's state directory, "
                            "~/.local/state/fineseek on Linux)")
        g.add_argument("--reset-flash", action="store_true",
                       help="embedded board only: erase its flash file first (a "
                            "factory-fresh board)")
    elif side == "board":
        g.add_argument("--flash-file", metavar="PATH", default=None,
                       help="keep the flash banks and the boot record in this file (created "
                            "erased if missing) so that they outlive the process; default: "
                            "flash in memory, erased at every start")


#: the environment variable that names the embedded board's flash file
FLASH_FILE_ENV = "FINESEEK_FLASH_FILE"


def embedded_flash_file(path: str | None = None) -> Path:
    """Where the embedded board keeps its flash: ``path``, else ``$FINESEEK_FLASH_FILE``, else
    ``embedded-board.flash`` in the user's state directory (platformdirs: on Linux
    ``$XDG_STATE_HOME/fineseek``, by default ``~/.local/state/fineseek``).

    Parameters
    ----------
    path : str, optional
        ``--flash-file``.

    Returns
    -------
    Path
    """
    chosen = path or os.environ.get(FLASH_FILE_ENV)
    if chosen:
        return Path(chosen).expanduser()
    import platformdirs

    return Path(platformdirs.user_state_dir("fineseek")) / "embedded-board.flash"


@dataclass
class Link:
    """A connected board.

    Attributes
    ----------
    master : protocol.Master
        Connected XCP master on the board's memory map.
    kind : str
        ``"can"``, ``"canfd"``, ``"sxi"`` or ``"embedded"``.
    description : str
        Where the board is, for logs and the report.
    scenario : object or None
        The embedded board's scenario (``emulator.Scenario``); None for real hardware.
    board : object or None
        The embedded board handle (``emulator.board.Board``); None for real hardware.
    """

    master: Any
    kind: str
    description: str
    scenario: Any = None
    board: Any = None
    _reconnect: Callable[[], None] | None = field(default=None, repr=False)

    def reconnect(self) -> None:
        """Connect again after the board rebooted (PROGRAM_RESET ends the XCP session)."""
        from protocol import XcpError

        try:
            self.master.connect()
        except XcpError as exc:
            raise LinkError(f"board did not come back after reset: {exc}") from None


def _load_object(spec: str, what: str) -> Any:
    module, sep, name = spec.partition(":")
    if not sep or not module or not name:
        raise UsageError(f"--{what} {spec!r}: expected MODULE:NAME")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise UsageError(f"--{what} {spec!r}: {exc}") from None


def can_ids(args: argparse.Namespace):
    from protocol.can_transport import CanIds
    from protocol.errors import XcpArgumentError

    """The ``--can-ids``/``--extended-ids`` identifiers (UsageError naming a bad value)."""
    tx, rx = DEFAULT_CAN_IDS
    if args.can_ids:
        try:
            tx, rx = (int(v, 0) for v in args.can_ids.split(","))
        except ValueError:
            raise UsageError(f"--can-ids {args.can_ids!r}: expected two integers, e.g. "
                             "0x7F0,0x7F1") from None
    try:
        return CanIds(tx, rx, extended=args.extended_ids)
    except XcpArgumentError as exc:
        raise UsageError(f"--can-ids: {exc}") from None


def open_can_bus(spec: str, *, fd: bool = False, bitrate: int | None = None,
                 data_bitrate: int | None = None) -> Any:
    """Open the python-can bus ``--can`` names.

    Parameters
    ----------
    spec : str
        ``INTERFACE:CHANNEL`` (e.g. ``socketcan:can0``), or ``config`` for python-can's
        configuration file or environment.
    fd : bool
        CAN FD frames.
    bitrate, data_bitrate : int, optional
        Arbitration and data-phase bit rates, bit/s (default: the adapter's configuration).

    Returns
    -------
    can.BusABC

    Raises
    ------
    UsageError
        A malformed ``spec`` (exit 2).
    LinkError
        The adapter cannot be opened (exit 3).
    """
    import can

    config: dict[str, Any] = {}
    if spec != "config":
        interface, sep, channel = spec.partition(":")
        if not sep or not interface or not channel:
            raise UsageError(f"--can {spec!r}: expected INTERFACE:CHANNEL, e.g. "
                             "socketcan:can0 (or 'config')")
        config.update(interface=interface, channel=channel)
    if fd:
        config["fd"] = True
    if bitrate:
        config["bitrate"] = bitrate
    if data_bitrate:
        config["data_bitrate"] = data_bitrate
    try:
        return can.Bus(**config)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise LinkError(f"cannot open CAN {spec}: {exc}") from None


def load_scenario(path: str | None):
    """The embedded board's scenario: ``path`` or the built-in default (UsageError if bad)."""
    from emulator.errors import ScenarioError
    from emulator.scenario import Scenario

    if path is None:
        return Scenario.default()
    try:
        return Scenario.load(path)
    except (ScenarioError, OSError) as exc:
        raise UsageError(f"scenario {path}: {exc}") from None


@contextmanager
def open_link(args: argparse.Namespace) -> Iterator[Link]:
    """Open the link the arguments name, connect, and close everything on exit.

    Raises
    ------
    UsageError
        Bad options (exit 2).
    LinkError
        The adapter cannot be opened or the board does not answer CONNECT (exit 3).
    """
    import can

    from protocol import Master, Timeouts, XcpError
    from protocol.can_transport import CanTransport
    from protocol.memory_map import BOARD_MAP
    from protocol.sxi import SerialTransport
    from protocol.wire_time import WireTimeModel

    memory_map = _load_object(args.memory_map, "memory-map") if args.memory_map else BOARD_MAP
    key_function = _load_object(args.key_function, "key-function") if args.key_function else None
    timeouts = Timeouts(t1=args.timeout) if args.timeout else Timeouts()
    fd = bool(args.fd)
    with ExitStack() as stack:
        scenario = board = None
        if args.serial is not None:
            kind, description = "sxi", f"XCP on SxI {args.serial} at {args.baud} baud"
            try:
                transport = SerialTransport(args.serial, baudrate=args.baud)
            except XcpError as exc:
                raise LinkError(str(exc)) from None
            stack.callback(transport.close)
        elif args.can is not None:
            kind = "canfd" if fd else "can"
            bus = open_can_bus(args.can, fd=fd, bitrate=args.bitrate,
                               data_bitrate=args.data_bitrate)
            stack.callback(bus.shutdown)
            description = f"XCP on CAN{' FD' if fd else ''} {bus.channel_info}"
            transport = CanTransport(bus, can_ids(args), fd=fd)
        else:
            from emulator.board import serve_can_board
            from emulator.firmware_flash import FlashFile, FlashFileBusy, FlashFileError

            scenario = load_scenario(getattr(args, "scenario", None))
            flash_file = embedded_flash_file(getattr(args, "flash_file", None))
            kind = "embedded"
            bitrate = args.bitrate or EMULATED_BITRATE
            data_bitrate = (args.data_bitrate or EMULATED_DATA_BITRATE) if fd else None
            realtime = not args.fast
            channel = f"fineseek-{uuid.uuid4().hex[:12]}"
            board_bus = can.Bus(interface="virtual", channel=channel)
            stack.callback(board_bus.shutdown)
            master_bus = can.Bus(interface="virtual", channel=channel)
            stack.callback(master_bus.shutdown)
            ids = can_ids(args)
            try:
                if getattr(args, "reset_flash", False) and FlashFile.remove(flash_file):
                    log.warning("embedded board: flash file %s erased (factory-fresh board)",
                                flash_file)
                board = serve_can_board(board_bus, scenario=scenario, fd=fd, ids=ids,
                                        realtime=realtime, bitrate=bitrate,
                                        data_bitrate=data_bitrate,
                                        endpoint=f"virtual:{channel}", flash_file=flash_file)
            except FlashFileBusy as exc:
                raise LinkError(f"embedded board: {exc}") from None
            except FlashFileError as exc:
                raise UsageError(f"embedded board: {exc} (--flash-file, --reset-flash)") \
                    from None
            stack.callback(board.stop)
            wire = (WireTimeModel(kind="canfd" if fd else "can", bitrate=bitrate,
                                  data_bitrate=data_bitrate, extended_id=ids.extended)
                    if realtime else None)
            transport = CanTransport(master_bus, ids, fd=fd, wire=wire)
            description = (f"embedded emulated board on a virtual CAN{' FD' if fd else ''} bus "
                           f"({'fast' if args.fast else 'realistic wire and physics timing'}; "
                           f"flash in {flash_file})")
        master = Master(transport, memory_map=memory_map, key_function=key_function,
                        timeouts=timeouts)
        try:
            master.connect()
        except XcpError as exc:
            raise LinkError(f"board does not answer CONNECT on {description}: {exc}") from None
        log.info("connected: %s", description)

        def disconnect() -> None:
            try:
                master.disconnect()
            except XcpError as exc:  # the board may be gone; closing must go on
                log.warning("disconnect failed: %s", exc)

        stack.callback(disconnect)
        yield Link(master, kind, description, scenario, board)
