"""``fineseek a2l``: write the board's A2L description (for CANape, INCA, pyxcp ...)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("a2l", help="write the emulated board's A2L (ASAM MCD-2 MC) file",
                       description="Write an A2L description of the board's memory map with "
                                   "IF_DATA for XCP on CAN and on SxI.")
    p.add_argument("-o", "--output", type=Path, help="output file (default: stdout)")
    p.add_argument("--can-fd", metavar="DATA_BITRATE", type=int,
                   help="describe CAN FD with this data-phase bit rate, bit/s (MAX_CTO 64)")
    p.add_argument("--can-bitrate", type=int, default=1_000_000, help="CAN bit rate, bit/s")
    p.add_argument("--can-ids", default="0x7F0,0x7F1",
                   help="master->slave,slave->master identifiers (default 0x7F0,0x7F1)")
    p.add_argument("--baudrate", type=int, default=921_600, help="SxI baud rate, bit/s")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from protocol.a2l import LinkDescription, write_a2l

    try:
        master, slave = (int(x, 0) for x in args.can_ids.split(","))
    except ValueError:
        raise UsageError(
            f"--can-ids {args.can_ids!r}: expected two integers like 0x7F0,0x7F1") from None
    fd = args.can_fd is not None
    link = LinkDescription(can_id_master=master, can_id_slave=slave,
                           can_bitrate=args.can_bitrate,
                           can_fd_data_bitrate=args.can_fd, can_max_dlc=64 if fd else 8,
                           max_cto_can=64 if fd else 8, sxi_baudrate=args.baudrate)
    text = write_a2l(link=link)
    if args.output is None:
        sys.stdout.write(text)
        return 0
    tmp = args.output.with_name(args.output.name + ".tmp")
    try:
        tmp.write_text(text)
        tmp.replace(args.output)
    except OSError as exc:
        raise UsageError(f"cannot write {args.output}: {exc}") from None
    print(f"wrote {args.output} ({len(text)} bytes)")
    return 0
