"""``fineseek a2l``: write the board's A2L description (for CANape, INCA, pyxcp ...)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench.connection import (
    DEFAULT_BAUD,
    EMULATED_BITRATE,
    EMULATED_DATA_BITRATE,
    add_link_arguments,
    can_ids,
    positive_int,
)
from bench.errors import UsageError
from bench.files import write_output


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("a2l", help="write the emulated board's A2L (ASAM MCD-2 MC) file",
                       description="Write an A2L description of the board's memory map with "
                                   "IF_DATA for XCP on CAN and on SxI.")
    p.add_argument("--out", "-o", "--output", dest="output", type=Path, metavar="FILE",
                   help="output file (default: stdout; -o and --output are older names)")
    add_link_arguments(p, side="describe")
    p.add_argument("--can-fd", metavar="DATA_BITRATE", type=positive_int, default=None,
                   help="older spelling of --fd --data-bitrate DATA_BITRATE")
    p.add_argument("--can-bitrate", dest="bitrate", type=positive_int,
                   default=argparse.SUPPRESS,
                   help="older name of --bitrate")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from protocol.a2l import LinkDescription, write_a2l
    from protocol.errors import XcpArgumentError

    ids = can_ids(args)
    data_bitrate = args.can_fd or args.data_bitrate or EMULATED_DATA_BITRATE
    fd = bool(args.fd) or args.can_fd is not None
    ext = 1 << 31 if ids.extended else 0  # the standard marks a 29-bit identifier by bit 31
    link = LinkDescription(can_id_master=ids.master_to_slave | ext,
                           can_id_slave=ids.slave_to_master | ext,
                           can_bitrate=args.bitrate or EMULATED_BITRATE,
                           can_fd_data_bitrate=data_bitrate if fd else None,
                           can_max_dlc=64 if fd else 8, max_cto_can=64 if fd else 8,
                           sxi_baudrate=args.baud or DEFAULT_BAUD)
    try:
        link.validate()
    except XcpArgumentError as exc:
        raise UsageError(f"a2l: {exc}") from None
    text = write_a2l(link=link)
    as_json = getattr(args, "json", False)
    if args.output is None:
        if as_json:
            import json

            print(json.dumps({"a2l": text}))
        else:
            sys.stdout.write(text)
        return 0
    write_output(args.output, text)
    if as_json:
        import json

        print(json.dumps({"output": str(args.output), "bytes": len(text)}))
    else:
        print(f"wrote {args.output} ({len(text)} bytes)")
    return 0
