"""``fineseek emulate``: run the emulated board as its own process on a CAN bus or a serial
line, until SIGINT or SIGTERM.

The first line on stdout is ``endpoint: ...``: the bench arguments that reach the board
(``--can INTERFACE:CHANNEL [--fd]`` or ``--serial PATH``).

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
    add_link_arguments,
    can_ids,
    open_can_bus,
)
from bench.errors import LinkError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="run the emulated board (XCP slave) on CAN or serial",
                       description="Run the emulated board as an XCP slave. With wire time "
                                   "and physics paced to wall time unless --fast.")
    add_link_arguments(p, side="board")
    p.set_defaults(func=run)


def _start(args: argparse.Namespace, scenario):
    """Start the board; returns (board, endpoint, resources to close)."""
    from emulator.board import serve_can_board, serve_serial_board

    realtime = not args.fast
    flash_file = args.flash_file
    if args.can is not None:
        bus = open_can_bus(args.can, fd=args.fd)
        endpoint = (f"--can {args.can}" + (" --fd" if args.fd else "")
                    + (f" --can-ids {args.can_ids}" if args.can_ids else "")
                    + (" --extended-ids" if args.extended_ids else ""))
        try:
            board = serve_can_board(bus, scenario=scenario, fd=args.fd, ids=can_ids(args),
                                    realtime=realtime, bitrate=args.bitrate or EMULATED_BITRATE,
                                    data_bitrate=args.data_bitrate or EMULATED_DATA_BITRATE,
                                    endpoint=endpoint, flash_file=flash_file)
        except BaseException:
            bus.shutdown()
            raise
        return board, endpoint, [bus.shutdown]
    if args.serial == "pty":
        from emulator.board_pty import PtyPort

        port = PtyPort()
        endpoint = f"--serial {port.name}"
        try:
            board = serve_serial_board(port, scenario=scenario, baudrate=args.baud,
                                       realtime=realtime, endpoint=endpoint,
                                       flash_file=flash_file)
        except BaseException:
            port.close()
            raise
        return board, endpoint, [port.close]
    from protocol import XcpError

    try:
        board = serve_serial_board(args.serial, scenario=scenario, baudrate=args.baud,
                                   realtime=realtime, endpoint=f"--serial {args.serial}",
                                   flash_file=flash_file)
    except XcpError as exc:
        raise LinkError(str(exc)) from None
    return board, f"--serial {args.serial}", []


def run(args: argparse.Namespace) -> int:
    from bench.connection import load_scenario

    scenario = load_scenario(args.scenario)
    stop = threading.Event()

    def on_signal(signum, _frame):
        log.info("signal %d: stopping the board", signum)
        stop.set()

    from emulator.firmware_flash import FlashFileBusy

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        board, endpoint, closers = _start(args, scenario)
    except FlashFileBusy as exc:          # another board runs on that flash: exit 3
        for s, handler in previous.items():
            signal.signal(s, handler)
        raise LinkError(str(exc)) from None
    except BaseException:
        for s, handler in previous.items():
            signal.signal(s, handler)
        raise
    try:
        print(f"endpoint: {endpoint}", flush=True)
        kept = board.firmware.flash_file
        print(f"board: {board.firmware.identification(0).decode()} "
              f"({'fast' if args.fast else 'realtime'}; flash "
              f"{'in ' + kept if kept else 'in memory'}; booted "
              f"{board.firmware.boot_source.name})", file=sys.stderr, flush=True)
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
