"""``fineseek emulate``: run the emulated board as its own process on a CAN bus or a serial
line, until SIGINT or SIGTERM.

The first line on stdout is ``endpoint: ...``: the bench arguments that reach the board
(``--can INTERFACE:CHANNEL [--fd]`` or ``--serial PATH``, with the ``--a2l`` and
``--key-library`` it serves); with ``--json`` it is a JSON object whose ``endpoint`` says it.

``--flash-file PATH`` keeps the board's flash banks and boot record in a file: the board boots
what it holds, every erase and program reaches it at once, and a process killed in the middle
of a flash (SIGKILL) leaves it as a power cut leaves a real board's flash.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from bench.connection import (
    EMULATED_BITRATE,
    EMULATED_DATA_BITRATE,
    LinkSettings,
    add_link_arguments,
    link_settings,
    open_can_from_args,
)
from bench.errors import LinkError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="run the emulated board (XCP slave) on CAN or serial",
                       description="Run the emulated board as an XCP slave. With wire time "
                                   "and physics paced to wall time unless --fast. With --a2l "
                                   "it serves the layout, CAN identifiers, MAX_CTO, SxI "
                                   "framing and checksum type a board's A2L file describes "
                                   "(a foreign board), with --key-library its seed/key.")
    add_link_arguments(p, side="board")
    p.set_defaults(func=run)


def _endpoint(args: argparse.Namespace, where: str) -> str:
    """The bench arguments that reach the board."""
    parts = [where]
    if args.a2l is not None:
        parts.append(f"--a2l {args.a2l}")
    if args.a2l_names is not None:
        parts.append(f"--a2l-names {args.a2l_names}")
    if args.key_library is not None:
        parts.append(f"--key-library {args.key_library}")
    if where.startswith("--can"):
        parts += ["--fd"] if args.fd else []
        parts += [f"--can-ids {args.can_ids}"] if args.can_ids else []
        parts += ["--extended-ids"] if args.extended_ids else []
    elif args.baud is not None:
        parts.append(f"--baud {args.baud}")
    return " ".join(parts)


def _start(args: argparse.Namespace, scenario, settings: LinkSettings):
    """Start the board; returns (board, endpoint, resources to close)."""
    from emulator.board import serve_can_board, serve_serial_board

    realtime = not args.fast
    common = dict(scenario=scenario, realtime=realtime, a2l=settings.a2l,
                  key_function=settings.key_function, flash_file=args.flash_file)
    if args.can is not None:
        bus = open_can_from_args(args, settings)
        endpoint = _endpoint(args, f"--can {args.can}")
        try:
            board = serve_can_board(bus, fd=settings.fd, ids=settings.ids,
                                    bitrate=settings.bitrate or EMULATED_BITRATE,
                                    data_bitrate=settings.data_bitrate or EMULATED_DATA_BITRATE,
                                    endpoint=endpoint, **common)
        except BaseException:
            bus.shutdown()
            raise
        return board, endpoint, [bus.shutdown]
    if args.serial == "pty":
        from emulator.board_pty import PtyPort

        port = PtyPort()
        endpoint = _endpoint(args, f"--serial {port.name}")
        try:
            board = serve_serial_board(port, framing=settings.framing, baudrate=settings.baud,
                                       endpoint=endpoint, **common)
        except BaseException:
            port.close()
            raise
        return board, endpoint, [port.close]
    from protocol import XcpError

    endpoint = _endpoint(args, f"--serial {args.serial}")
    port, closers = args.serial, []
    line = settings.a2l.link.serial_options if settings.a2l is not None else None
    if line is not None and line != {"parity": "N", "stopbits": 1}:
        from bench.connection import open_serial_line  # the A2L's parity, stop bits

        port = open_serial_line(args.serial, settings.baud, line)
        closers.append(port.close)
    try:
        board = serve_serial_board(port, framing=settings.framing,
                                   baudrate=settings.baud, endpoint=endpoint, **common)
    except XcpError as exc:
        for close in closers:
            close()
        raise LinkError(str(exc)) from None
    return board, endpoint, closers


def run(args: argparse.Namespace) -> int:
    from bench.connection import load_scenario

    scenario = load_scenario(args.scenario)
    settings = link_settings(args)
    stop = threading.Event()

    def on_signal(signum, _frame):
        log.info("signal %d: stopping the board", signum)
        stop.set()

    from emulator.firmware_flash import FlashFileBusy

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        board, endpoint, closers = _start(args, scenario, settings)
    except FlashFileBusy as exc:          # another board runs on that flash: exit 3
        for s, handler in previous.items():
            signal.signal(s, handler)
        raise LinkError(str(exc)) from None
    except BaseException:
        for s, handler in previous.items():
            signal.signal(s, handler)
        raise
    try:
        ident = board.firmware.identification(0).decode()
        kept = board.firmware.flash_file
        booted = board.firmware.boot_source.name
        if getattr(args, "json", False):
            import json

            print(json.dumps({"endpoint": endpoint, "board": ident, "fast": bool(args.fast),
                              "a2l": None if settings.a2l is None else str(settings.a2l.path),
                              "checksum": (settings.a2l.checksum_type.name if settings.a2l
                                           else "XCP_CRC_32"),
                              "flash_file": kept, "booted": booted}), flush=True)
        else:
            print(f"endpoint: {endpoint}", flush=True)
            print(f"board: {ident} ({'fast' if args.fast else 'realtime'}"
                  + (f"; {settings.a2l.describe()}" if settings.a2l else "")
                  + f"; flash {'in ' + kept if kept else 'in memory'}; booted {booted})",
                  file=sys.stderr, flush=True)
        while not stop.wait(0.2):
            if not board.running:
                raise LinkError(f"the board stopped serving: {board.server.error}")
    finally:
        board.stop()
        for close in closers:
            close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
