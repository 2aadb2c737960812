"""The board link every bench command shares: CAN (python-can, any interface), SxI (pyserial,
any URL) or, when neither is named, the embedded emulated board on a private in-process bus
(:func:`protocol.can_pair.can_bus_pair`).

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
import contextlib
import hashlib
import importlib
import io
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


def positive_int(text: str) -> int:
    """argparse type: an integer > 0 (bit rates, baud rates)."""
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text} is not positive")
    return value


def positive_float(text: str) -> float:
    """argparse type: a number > 0 (timeouts)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text} is not positive")
    return value


class _PythonCanAction(argparse.Action):
    """One of python-can's own CLI parsers (``can.cli``: ``_BitTimingAction``,
    ``_CanFilterAction``, ``_BusKwargsAction``), imported when the option is used (so that
    ``fineseek --help`` does not load python-can) and without what it prints on stdout (stdout
    is the command's, e.g. ``--json``)."""

    wraps = ""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        from can import cli

        inner = getattr(cli, self.wraps)(option_strings=self.option_strings, dest=self.dest,
                                         nargs=self.nargs)
        with contextlib.redirect_stdout(io.StringIO()):
            inner(parser, namespace, values, option_string)


class _TimingAction(_PythonCanAction):
    wraps = "_BitTimingAction"


class _FilterAction(_PythonCanAction):
    wraps = "_CanFilterAction"


class _BusKwargsAction(_PythonCanAction):
    wraps = "_BusKwargsAction"


def add_link_arguments(parser: argparse.ArgumentParser, *, side: str = "bench") -> None:
    """Add the link options, the one definition every command uses, to ``parser``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The command's parser.
    side : {"bench", "board", "describe"}
        Which of them the command takes (:data:`SIDES`): every side has the CAN bit rates,
        FD, identifiers and the SxI baud rate; ``bench`` and ``board`` name the CAN adapter
        (with python-can's ``--timing``, ``--filter``, ``--bus-kwargs``) or serial line
        (``board`` needs one of them), the board's A2L file, its names table and seed/key
        library, and take ``--scenario``/``--fast``; ``bench`` alone has the seed/key
        function, the memory map and the timeout.
    """
    if side not in SIDES:
        raise ValueError(f"side {side!r}: one of {', '.join(SIDES)}")
    if side == "bench":
        g = parser.add_argument_group(
            "board link", "Name a CAN adapter or a serial line; with neither, the embedded "
            "emulated board is used (over a private in-process CAN bus). An A2L file (--a2l) "
            "sets the board's layout and link; options given here override it.")
    elif side == "board":
        g = parser.add_argument_group(
            "board link", "Where the emulated board serves XCP; --a2l serves the layout, "
            "identifiers, framing and checksum a board's A2L file describes.")
    else:
        g = parser.add_argument_group("link", "The XCP link the A2L file describes.")
    if side != "describe":
        one = g.add_mutually_exclusive_group(required=side == "board")
        one.add_argument("--can", metavar="INTERFACE:CHANNEL",
                         help="python-can interface and channel, e.g. socketcan:can0, "
                              "pcan:PCAN_USBBUS1, kvaser:0; 'config' or 'config:CONTEXT' "
                              "takes them from python-can's configuration file (a section "
                              "of it) or environment")
        one.add_argument("--serial", metavar="pty|URL" if side == "board" else "URL",
                         help="XCP on SxI: a device (/dev/ttyUSB0), a pty path, or any "
                              "pyserial URL (socket://host:port, rfc2217://...)"
                              + ("; 'pty' opens a new pseudo-terminal" if side == "board"
                                 else ""))
    g.add_argument("--bitrate", type=positive_int, default=None,
                   help="CAN (arbitration) bit rate, bit/s (default: the A2L's, else the "
                        f"adapter's configuration; {EMULATED_BITRATE} for an emulated board"
                        + (" and in the A2L file)" if side == "describe" else ")"))
    g.add_argument("--fd", action="store_const", const=True, default=None,
                   help="CAN FD frames (up to 64 bytes; default: as the A2L says)")
    g.add_argument("--data-bitrate", type=positive_int, default=None,
                   help="CAN FD data-phase bit rate, bit/s (default: the A2L's, else the "
                        f"adapter's configuration; {EMULATED_DATA_BITRATE} for an emulated "
                        "board)")
    g.add_argument("--can-ids", metavar="TX,RX", default=None,
                   help="XCP identifiers master->slave,slave->master (default: the A2L's, "
                        f"else 0x{DEFAULT_CAN_IDS[0]:X},0x{DEFAULT_CAN_IDS[1]:X})")
    g.add_argument("--extended-ids", action="store_const", const=True, default=None,
                   help="29-bit CAN identifiers (default: as the A2L says)")
    g.add_argument("--baud", "--baudrate", dest="baud", type=positive_int, default=None,
                   help=f"SxI baud rate, bit/s (default: the A2L's, else {DEFAULT_BAUD}; "
                        "--baudrate is an older name)")
    if side != "describe":
        g.add_argument("--timing", dest="can_timing", action=_TimingAction, nargs="+",
                       default=None, metavar="TIMING_ARG",
                       help="python-can bit timing, e.g. 'f_clock=8000000 tseg1=5 tseg2=2 "
                            "sjw=2 brp=2' or, for CAN FD, 'f_clock=80000000 nom_tseg1=119 "
                            "nom_tseg2=40 nom_sjw=40 nom_brp=1 data_tseg1=29 data_tseg2=10 "
                            "data_sjw=10 data_brp=1' (the sample points are in it)")
        g.add_argument("--filter", dest="can_filters", action=_FilterAction, nargs="+",
                       default=None, metavar="ID:MASK",
                       help="python-can receive filters (hex ID:MASK or ID~MASK); XCP's own "
                            "is added to them")
        g.add_argument("--bus-kwargs", dest="bus_kwargs", action=_BusKwargsAction, nargs="+",
                       default=None, metavar="NAME=VALUE",
                       help="keyword arguments for the python-can bus, e.g. PCAN FD's "
                            "'f_clock_mhz=80 nom_brp=1 nom_tseg1=129 ...'")
        g.add_argument("--a2l", metavar="FILE", type=Path, default=None,
                       help="the board's A2L file: memory map (addresses, types, byte order, "
                            "limits, conversions), CAN identifiers, MAX_CTO, baud rates, SxI "
                            "framing, checksum type (options given here override it)")
        g.add_argument("--a2l-names", metavar="FILE", type=Path, default=None,
                       help='TOML table fineseek_name = "A2L_SYMBOL" for a file whose names '
                            "differ from fineseek's")
        g.add_argument("--key-library", metavar="PATH", type=Path, default=None,
                       help="a seed/key shared library exporting XCP_ComputeKeyFromSeed "
                            "(the CANape convention)"
                            + ("; the emulated board checks keys with it" if side == "board"
                               else ""))
    if side == "bench":
        g.add_argument("--key-function", metavar="MODULE:NAME", default=None,
                       help="seed/key function (resource, seed) -> key for a real board "
                            "(default: the emulated board's)")
        g.add_argument("--memory-map", metavar="MODULE:NAME", default=None,
                       help="a protocol.memory_map.MemoryMap describing a real board whose "
                            "layout differs from the emulated board's (or --a2l)")
        g.add_argument("--timeout", type=positive_float, default=None, metavar="S",
                       help="XCP t1 response timeout, s (default: the A2L's T1, else 1.0)")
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
                            "~/.local/state/fineseek on Linux; :memory: for a flash erased "
                            "at every start)")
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

#: ``--flash-file`` (or ``$FINESEEK_FLASH_FILE``) for a flash in memory, erased at every start
#: (a factory-fresh board each time: what the campaign's drives run on)
IN_MEMORY = ":memory:"


def embedded_flash_file(path: str | None = None, memory_map: Any = None) -> Path | None:
    """Where the embedded board keeps its flash: ``path``, else ``$FINESEEK_FLASH_FILE``, else
    ``embedded-board.flash`` in the user's state directory (platformdirs: on Linux
    ``$XDG_STATE_HOME/fineseek``, by default ``~/.local/state/fineseek``); None for
    :data:`IN_MEMORY`. A board whose flash segments differ from fineseek's own (a foreign
    board's A2L) gets a default file of its own there, ``embedded-board-<8 hex>.flash``
    (a digest of its flash layout), so that emulating it does not make the own board's file
    "another memory map's".

    Parameters
    ----------
    path : str, optional
        ``--flash-file``.
    memory_map : protocol.memory_map.MemoryMap, optional
        The layout the board serves (default: fineseek's own).

    Returns
    -------
    Path or None
    """
    chosen = path or os.environ.get(FLASH_FILE_ENV)
    if chosen == IN_MEMORY:
        return None
    if chosen:
        return Path(chosen).expanduser()
    import platformdirs

    from protocol.memory_map import BOARD_MAP

    name = "embedded-board.flash"
    if memory_map is not None and _flash_layout(memory_map) != _flash_layout(BOARD_MAP):
        digest = hashlib.sha256(_flash_layout(memory_map).encode()).hexdigest()[:8]
        name = f"embedded-board-{digest}.flash"
    return Path(platformdirs.user_state_dir("fineseek")) / name


def _flash_layout(memory_map: Any) -> str:
    """What a flash file's header holds of ``memory_map``: its version and flash segments."""
    return f"{memory_map.version}:" + ";".join(
        f"{s.name}@{s.address:x}+{s.size:x}" for s in memory_map.segments if s.kind == "FLASH")


@dataclass
class LinkSettings:
    """The link options resolved: fineseek's defaults, overridden by the A2L file, overridden
    by the command line (:func:`link_settings`).

    Attributes
    ----------
    a2l : protocol.a2l_import.BoardA2l or None
    memory_map : protocol.memory_map.MemoryMap
    ids : protocol.can_transport.CanIds
    fd : bool
    bitrate, data_bitrate : int or None
        None: the adapter's own configuration.
    baud : int
    framing : protocol.sxi.SxiFraming
    timeouts : protocol.Timeouts
    key_function : callable or None
    checksum_type : protocol.constants.ChecksumType or None
    """

    a2l: Any
    memory_map: Any
    ids: Any
    fd: bool
    bitrate: int | None
    data_bitrate: int | None
    baud: int
    framing: Any
    timeouts: Any
    key_function: Callable[..., bytes] | None
    checksum_type: Any


def load_board_a2l(args: argparse.Namespace) -> Any:
    """The board's A2L file (``--a2l``, ``--a2l-names``), or None (UsageError if bad)."""
    path = getattr(args, "a2l", None)
    names_path = getattr(args, "a2l_names", None)
    if path is None:
        if names_path is not None:
            raise UsageError("--a2l-names needs --a2l")
        return None
    from protocol.a2l import A2lError
    from protocol.a2l_import import read_board_a2l, read_names

    try:
        names = read_names(names_path) if names_path is not None else None
        return read_board_a2l(path, names)
    except A2lError as exc:
        raise UsageError(f"--a2l: {exc}") from None


def load_key_library(args: argparse.Namespace) -> Callable[..., bytes] | None:
    """The ``--key-library`` key function, or None (UsageError if it cannot be loaded)."""
    path = getattr(args, "key_library", None)
    if path is None:
        return None
    from protocol.seed_key import KeyLibraryError
    from protocol.seed_key import load_key_library as load

    try:
        return load(path)
    except KeyLibraryError as exc:
        raise UsageError(f"--key-library: {exc}") from None


def link_settings(args: argparse.Namespace) -> LinkSettings:
    """Resolve the link options: defaults < the A2L file < the command line.

    Raises
    ------
    UsageError
        A bad file or option (exit 2).
    """
    from protocol import Timeouts
    from protocol.memory_map import BOARD_MAP
    from protocol.sxi import SxiFraming

    a2l = load_board_a2l(args)
    link = a2l.link if a2l is not None else None
    if getattr(args, "memory_map", None):
        memory_map = _load_object(args.memory_map, "memory-map")
    else:
        memory_map = a2l.memory_map if a2l is not None else BOARD_MAP
    ids = can_ids(args, link)
    fd = bool(args.fd) if args.fd is not None else bool(a2l is not None and a2l.fd)
    bitrate = args.bitrate or (link.can_bitrate if link is not None else None)
    data_bitrate = args.data_bitrate or (link.can_fd_data_bitrate if link is not None
                                         else None)
    baud = args.baud or (link.sxi_baudrate if link is not None else DEFAULT_BAUD)
    framing = link.framing() if link is not None else SxiFraming()
    if a2l is not None:
        t = a2l.timeouts_s
        timeouts = Timeouts(t1=t[0], t2=t[1], t3=t[2], t4=t[3], t5=t[4], t6=t[5], t7=t[6])
    else:
        timeouts = Timeouts()
    if getattr(args, "timeout", None):
        from dataclasses import replace

        timeouts = replace(timeouts, t1=args.timeout)
    key_function = load_key_library(args)
    if getattr(args, "key_function", None):
        if key_function is not None:
            raise UsageError("--key-function and --key-library: name one seed/key")
        key_function = _load_object(args.key_function, "key-function")
    return LinkSettings(a2l, memory_map, ids, fd, bitrate, data_bitrate, baud, framing,
                        timeouts, key_function, a2l.checksum_type if a2l is not None else None)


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


def can_ids(args: argparse.Namespace, link: Any = None):
    """The XCP identifiers: ``--can-ids``/``--extended-ids``, else the A2L's (``link``, a
    :class:`~protocol.a2l.LinkDescription`), else the defaults (UsageError naming a bad
    value)."""
    from protocol.can_transport import CanIds
    from protocol.errors import XcpArgumentError

    base = link.can_ids() if link is not None else CanIds(*DEFAULT_CAN_IDS)
    tx, rx = base.master_to_slave, base.slave_to_master
    if args.can_ids:
        try:
            tx, rx = (int(v, 0) for v in args.can_ids.split(","))
        except ValueError:
            raise UsageError(f"--can-ids {args.can_ids!r}: expected two integers, e.g. "
                             "0x7F0,0x7F1") from None
    extended = base.extended if args.extended_ids is None else bool(args.extended_ids)
    try:
        return CanIds(tx, rx, extended=extended)
    except XcpArgumentError as exc:
        raise UsageError(f"--can-ids: {exc}") from None


#: why python-can's virtual bus cannot carry a link between two processes
VIRTUAL_ACROSS_PROCESSES = (
    "python-can's virtual bus lives inside one process: a board served on it by another "
    "process (fineseek emulate) cannot be reached; use --serial with 'fineseek emulate "
    "--serial pty', or a SocketCAN vcan interface (socketcan:vcan0)")


def open_can_bus(spec: str, *, fd: bool = False, bitrate: int | None = None,
                 data_bitrate: int | None = None, timing: Any = None,
                 filters: list[dict] | None = None, bus_kwargs: dict[str, Any] | None = None
                 ) -> Any:
    """Open the python-can bus ``--can`` names, with python-can's own options.

    Parameters
    ----------
    spec : str
        ``INTERFACE:CHANNEL`` (e.g. ``socketcan:can0``), ``config`` for python-can's
        configuration file or environment, ``config:CONTEXT`` for one section of the file.
    fd : bool
        CAN FD frames.
    bitrate, data_bitrate : int, optional
        Arbitration and data-phase bit rates, bit/s (default: the adapter's configuration).
    timing : can.BitTiming or can.BitTimingFd, optional
        ``--timing`` (python-can's parser): bit timing with its sample points.
    filters : list of dict, optional
        ``--filter``: the caller's receive filters (XCP's transport adds its own).
    bus_kwargs : dict, optional
        ``--bus-kwargs``: anything else the interface takes.

    Returns
    -------
    can.BusABC

    Raises
    ------
    UsageError
        A malformed ``spec``, or python-can's virtual bus (exit 2).
    LinkError
        The adapter cannot be opened (exit 3).
    """
    import can

    config: dict[str, Any] = {}
    head, sep, rest = spec.partition(":")
    if head == "config":
        if sep and rest:
            config["config_context"] = rest
    else:
        if not sep or not head or not rest:
            raise UsageError(f"--can {spec!r}: expected INTERFACE:CHANNEL, e.g. "
                             "socketcan:can0 (or 'config', 'config:CONTEXT')")
        if head == "virtual":
            raise UsageError(f"--can {spec}: {VIRTUAL_ACROSS_PROCESSES}")
        config.update(interface=head, channel=rest)
    if fd:
        config["fd"] = True
    if bitrate:
        config["bitrate"] = bitrate
    if data_bitrate:
        config["data_bitrate"] = data_bitrate
    if timing is not None:
        config["timing"] = timing
    if filters:
        config["can_filters"] = filters
    config.update(bus_kwargs or {})
    try:
        bus = can.Bus(**config)
    except (can.CanError, OSError, ValueError, ImportError, TypeError, NotImplementedError
            ) as exc:
        raise LinkError(f"cannot open CAN {spec}: {exc}") from None
    if type(bus).__name__ == "VirtualBus":
        bus.shutdown()
        raise UsageError(f"--can {spec} opens python-can's virtual bus: "
                         f"{VIRTUAL_ACROSS_PROCESSES}")
    return bus


def open_can_from_args(args: argparse.Namespace, settings: LinkSettings) -> Any:
    """:func:`open_can_bus` with the command's options."""
    return open_can_bus(args.can, fd=settings.fd, bitrate=settings.bitrate,
                        data_bitrate=settings.data_bitrate if settings.fd else None,
                        timing=getattr(args, "can_timing", None),
                        filters=getattr(args, "can_filters", None),
                        bus_kwargs=getattr(args, "bus_kwargs", None))


def open_serial_line(url: str, baud: int, line: dict[str, Any], poll_s: float = 0.002) -> Any:
    """A pyserial port with the parity and stop bits ``line`` gives (``serial_options`` of
    the A2L's XCP_ON_SxI); a line that does not take them (a pty) is a LinkError (exit 3)."""
    import serial

    try:
        from termios import error as line_error
    except ImportError:          # not POSIX
        line_error = OSError
    port = None
    try:
        port = serial.serial_for_url(url, baudrate=baud, timeout=poll_s, **line)
        port.timeout = poll_s            # what the SxI transport sets: reconfigures the line
    except (ValueError, OSError, line_error, serial.SerialException) as exc:
        if port is not None:
            port.close()
        raise LinkError(f"serial port {url!r} with parity {line['parity']} and "
                        f"{line['stopbits']} stop bit(s): {exc}") from None
    return port


def refuse_embedded_only(args: argparse.Namespace) -> None:
    """``--scenario``/``--fast``/``--flash-file``/``--reset-flash`` with a hardware link:
    exit 2, one line (they would be ignored)."""
    hardware = args.can is not None or args.serial is not None
    given = [o for o, v in (("--scenario", getattr(args, "scenario", None)),
                            ("--fast", getattr(args, "fast", False)),
                            ("--flash-file", getattr(args, "flash_file", None)),
                            ("--reset-flash", getattr(args, "reset_flash", False))) if v]
    if hardware and given:
        link = "--can" if args.can is not None else "--serial"
        raise UsageError(f"{' and '.join(given)} set up the embedded emulated board; with "
                         f"{link} the board is real (or emulated elsewhere): drop "
                         f"{' and '.join(given)}")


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
    from protocol import Master, XcpError
    from protocol.can_pair import can_bus_pair
    from protocol.can_transport import CanTransport
    from protocol.sxi import SerialTransport
    from protocol.wire_time import WireTimeModel

    refuse_embedded_only(args)
    settings = getattr(args, "link_settings", None) or link_settings(args)
    memory_map, key_function, timeouts = (settings.memory_map, settings.key_function,
                                          settings.timeouts)
    fd = settings.fd
    with ExitStack() as stack:
        scenario = board = None
        if args.serial is not None:
            kind = "sxi"
            description = f"XCP on SxI {args.serial} at {settings.baud} baud"
            port: Any = args.serial
            line = settings.a2l.link.serial_options if settings.a2l is not None else None
            if line is not None and line != {"parity": "N", "stopbits": 1}:
                # the A2L's parity and stop bits (ASYNCH_FULL_DUPLEX_MODE)
                port = open_serial_line(args.serial, settings.baud, line)
                stack.callback(port.close)
                description += f", parity {line['parity']}, {line['stopbits']} stop bit(s)"
            try:
                transport = SerialTransport(port, settings.framing, baudrate=settings.baud)
            except XcpError as exc:
                raise LinkError(str(exc)) from None
            stack.callback(transport.close)
        elif args.can is not None:
            kind = "canfd" if fd else "can"
            bus = open_can_from_args(args, settings)
            stack.callback(bus.shutdown)
            description = f"XCP on CAN{' FD' if fd else ''} {bus.channel_info}"
            transport = CanTransport(bus, settings.ids, fd=fd)
        else:
            from emulator.board import serve_can_board
            from emulator.firmware_flash import FlashFile, FlashFileBusy, FlashFileError

            scenario = load_scenario(getattr(args, "scenario", None))
            flash_file = embedded_flash_file(   # the layout the board serves (its A2L's)
                getattr(args, "flash_file", None),
                settings.a2l.memory_map if settings.a2l is not None else None)
            kind = "embedded"
            bitrate = settings.bitrate or EMULATED_BITRATE
            data_bitrate = (settings.data_bitrate or EMULATED_DATA_BITRATE) if fd else None
            realtime = not args.fast
            channel = f"fineseek-{uuid.uuid4().hex[:12]}"
            board_bus, master_bus = can_bus_pair(channel, fd=fd)
            stack.callback(board_bus.shutdown)
            stack.callback(master_bus.shutdown)
            ids = settings.ids
            try:
                if (getattr(args, "reset_flash", False) and flash_file is not None
                        and FlashFile.remove(flash_file)):
                    log.warning("embedded board: flash file %s erased (factory-fresh board)",
                                flash_file)
                board = serve_can_board(board_bus, scenario=scenario, fd=fd, ids=ids,
                                        realtime=realtime, bitrate=bitrate,
                                        data_bitrate=data_bitrate,
                                        endpoint=f"embedded:{channel}", a2l=settings.a2l,
                                        key_function=key_function, flash_file=flash_file)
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
            description = (f"embedded emulated board on an in-process CAN{' FD' if fd else ''} "
                           "bus "
                           f"({'fast' if args.fast else 'realistic wire and physics timing'}; "
                           f"flash in {flash_file or 'memory'})")
        if settings.a2l is not None:
            description += f", layout from {settings.a2l.path}"
        master = Master(transport, memory_map=memory_map, key_function=key_function,
                        timeouts=timeouts)
        master.checksum_type = settings.checksum_type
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
