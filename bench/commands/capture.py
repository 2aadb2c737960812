"""``fineseek capture``: one capture on the board, written losslessly as MCAP."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.board_client import CHANNELS, MODES
from bench.connection import add_link_arguments
from bench.units import M_PER_MM, MM_PER_M, MV_PER_V


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("capture", help="run one capture on the board and write it as MCAP",
                       description="Set the loop up, capture on the board (decimated there "
                                   "with its anti-alias filter), upload with an end-to-end "
                                   "CRC check and write the raw codes, their scaling and the "
                                   "board's identification to an MCAP file.")
    add_link_arguments(p)
    p.add_argument("--mode", choices=MODES, default="regulate", help="default: regulate")
    p.add_argument("--rpm", type=float, help="disk speed, rev/min (default: as the board is)")
    p.add_argument("--disk", type=int, help="disk select (default: as the board is)")
    p.add_argument("--seconds", type=float, default=0.15, help="recorded time, s (default 0.15)")
    p.add_argument("--settle", type=float, default=0.02, metavar="S",
                   help="loop time run before recording, s (default 0.02)")
    p.add_argument("--decimation", type=int, default=10, help="on-board decimation (default 10)")
    p.add_argument("--channels", default="vm,uf",
                   help=f"comma-separated, any of {','.join(CHANNELS)} (default vm,uf)")
    p.add_argument("--injection-hz", type=float, help="inject/openloop: sine frequency, Hz")
    p.add_argument("--injection-mm-s", type=float, help="inject: sine amplitude, mm/s")
    p.add_argument("--openloop-v", type=float, help="openloop: u_f sine amplitude, V")
    p.add_argument("--tracks", type=int, help="seek: tracks to move")
    p.add_argument("--out", metavar="FILE.mcap", type=Path, required=True)
    p.add_argument("--mdf", metavar="FILE.mf4", type=Path, default=None,
                   help="also write the capture as MDF4 (raw codes with their conversions "
                        "to mm/s and mV) for CANape, INCA or asammdf")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench import progress
    from bench.board_client import BoardClient
    from bench.connection import open_link
    from bench.errors import UsageError
    from bench.recording import Recording

    channels = tuple(c.strip() for c in args.channels.split(",") if c.strip())
    if args.seconds <= 0 or args.settle < 0 or args.decimation < 1:
        raise UsageError("--seconds must be > 0, --settle >= 0 and --decimation >= 1")
    progress.set_enabled(not getattr(args, "json", False))
    with open_link(args) as link:
        board = BoardClient(link.master)
        ident = board.identify()
        samples = int(round(args.seconds * ident.loop_rate_hz / args.decimation))
        with progress.bar(f"capture {args.mode}") as bar:
            cap = board.capture(
                args.mode, samples, decimation=args.decimation, channels=channels,
                delay_ticks=int(args.settle * ident.loop_rate_hz), rpm=args.rpm,
                disk=args.disk, injection_hz=args.injection_hz,
                injection_m_s=(None if args.injection_mm_s is None
                               else args.injection_mm_s * M_PER_MM),
                openloop_v=args.openloop_v, seek_tracks=args.tracks, progress=bar)
        with Recording(args.out) as rec:
            rec.add_metadata("board", {"link": link.description, **ident.to_dict()})
            if link.scenario is not None:
                rec.add_metadata("scenario", {"toml": link.scenario.to_toml()})
            rec.add_capture(cap, name="capture")
    if args.mdf is not None:
        from bench.exchange import write_mdf

        write_mdf(args.mdf, [("capture", cap)], comment=f"fineseek capture ({args.mode})")
    info = {"out": str(args.out), "mdf": None if args.mdf is None else str(args.mdf),
            "samples": cap.n_samples, "rate_hz": cap.rate_hz,
            "crc32": cap.crc32, **{f"rms_{c}": float(cap.si(c).std()) for c in cap.codes}}
    if getattr(args, "json", False):
        print(json.dumps(info, indent=2))
    else:
        rms = ", ".join(f"{c} rms {cap.si(c).std() * (MV_PER_V if c == 'uf' else MM_PER_M):.4g} "
                        f"{'mV' if c == 'uf' else 'mm/s'}"
                        for c in cap.codes)
        print(f"{cap.n_samples} samples at {cap.rate_hz:.0f} Hz ({rms}) -> {args.out}"
              + ("" if args.mdf is None else f", {args.mdf}"))
    return 0
