"""``fineseek seek``: run and score a seek test on the controller the board runs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.connection import add_link_arguments


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("seek", help="run and score a seek test",
                       description="Measure the channel's DC bias in regulate mode, move the "
                                   "given number of tracks, and score the remaining velocity "
                                   "at arrival against the tolerance and the track-following "
                                   "error after it against the design limit (docs/run.md).")
    add_link_arguments(p)
    p.add_argument("--config", metavar="FILE", type=Path,
                   help="design configuration TOML (tolerance, design fraction, [seek])")
    p.add_argument("--tracks", type=int, help="tracks to move (default: [seek] tracks)")
    p.add_argument("--rpm", type=float, help="disk speed, rev/min (default: as the board is)")
    p.add_argument("--out", metavar="FILE.mcap", type=Path,
                   help="also write the seek capture as MCAP")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from bench.board_client import BoardClient
    from bench.commands.run import load_config
    from bench.connection import open_link
    from bench.errors import EXIT_CHECK_FAILED
    from bench.plan import run_plan
    from bench.recording import Recording
    from bench.workflow import seek_test

    cfg = load_config(args.config)
    plan = run_plan(cfg, cfg.tolerance_m_s, cfg.v_emx_m_s).seek
    if args.tracks is not None:
        plan = dataclasses.replace(plan, tracks=args.tracks)
    with open_link(args) as link:
        board = BoardClient(link.master)
        score, cap = seek_test(board, plan, rpm=args.rpm)
    if args.out is not None:
        with Recording(args.out) as rec:
            rec.add_capture(cap, name="seek")
    data = score.section()
    if getattr(args, "json", False):
        print(json.dumps(data, indent=2))
    else:
        print(f"seek {data['tracks']} tracks ({data['distance_um']:.2f} um): residual "
              f"{data['residual_mm_s']:.3f} mm/s (tolerance {plan.tolerance_m_s * 1e3:.3f}), "
              f"track-following error {data['max_error_mm_s']:.3f} mm/s (limit "
              f"{plan.design_limit_m_s * 1e3:.3f}), tracking during the move "
              f"{data['tracking_error_mm_s']:.2f} mm/s -> {'pass' if data['pass'] else 'FAIL'}")
    return 0 if data["pass"] else EXIT_CHECK_FAILED
