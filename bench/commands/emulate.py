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

from bench.errors import LinkError, UsageError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="run the emulated board (XCP slave) on CAN or serial",
                       description="Run the emulated board as an XCP slave. With wire time "
                                   "and physics paced to wall time unless --fast.")
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: built-in)")
    link = p.add_mutually_exclusive_group(required=True)
    link.add_argument("--can", metavar="INTERFACE:CHANNEL",
                      help="python-can interface and channel, e.g. socketcan:vcan0")
    link.add_argument("--serial", metavar="pty|URL",
                      help="'pty' for a new pseudo-terminal, or a pyserial URL/device")
    p.add_argument("--fast", action="store_true",
                   help="no wire time, physics as fast as it runs (default: realistic timing)")
    p.add_argument("--fd", action="store_true", help="CAN FD frames (MAX_CTO 64)")
    p.add_argument("--bitrate", type=int, default=1_000_000,
                   help="CAN (arbitration) bit rate, bit/s (default 1000000)")
    p.add_argument("--data-bitrate", type=int, default=5_000_000,
                   help="CAN FD data-phase bit rate, bit/s (default 5000000)")
    p.add_argument("--baudrate", type=int, default=921_600,
                   help="SxI baud rate, bit/s (default 921600)")
    p.add_argument("--flash-file", metavar="PATH", default=None,
                   help="keep the flash banks and the boot record in this file (created "
                        "erased if missing) so that they outlive the process; default: flash "
                        "in memory, erased at every start")
    p.set_defaults(func=run)


def _start(args: argparse.Namespace, scenario):
    """Start the board; returns (board, endpoint, resources to close)."""
    from emulator.board import serve_can_board, serve_serial_board

    realtime = not args.fast
    flash_file = args.flash_file
    if args.can is not None:
        import can

        interface, sep, channel = args.can.partition(":")
        if not sep or not interface or not channel:
            raise UsageError(
                f"--can {args.can!r}: expected INTERFACE:CHANNEL, e.g. socketcan:vcan0")
        config = {"interface": interface, "channel": channel}
        if args.fd:
            config.update(fd=True)
        try:
            bus = can.Bus(**config)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise LinkError(f"cannot open CAN {args.can}: {exc}") from None
        endpoint = f"--can {args.can}" + (" --fd" if args.fd else "")
        try:
            board = serve_can_board(bus, scenario=scenario, fd=args.fd, realtime=realtime,
                                    bitrate=args.bitrate, data_bitrate=args.data_bitrate,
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
            board = serve_serial_board(port, scenario=scenario, baudrate=args.baudrate,
                                       realtime=realtime, endpoint=endpoint,
                                       flash_file=flash_file)
        except BaseException:
            port.close()
            raise
        return board, endpoint, [port.close]
    from protocol import XcpError

    try:
        board = serve_serial_board(args.serial, scenario=scenario, baudrate=args.baudrate,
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
