"""``fineseek seek``: run and score a seek test on the controller the board runs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.connection import add_link_arguments
from bench.units import MM_PER_M


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("seek", help="run and score a seek test",
                       description="Measure the channel's DC bias and the track-following "
                                   "error in regulate mode, move the given number of tracks, "
                                   "and score three figures: the tracking error during the "
                                   "move and the residual at arrival against the tolerance, "
                                   "the track-following error at each rotation harmonic "
                                   "against v_emx (eq. 12). Exit 1 when any of them is "
                                   "outside its limit (docs/run.md).")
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

    from bench import seek_test
    from bench.board_client import BoardClient
    from bench.connection import open_link
    from bench.errors import EXIT_CHECK_FAILED
    from bench.plan import load_config
    from bench.recording import Recording

    cfg = load_config(args.config)
    plan = seek_test.plan_from_config(cfg)
    if args.tracks is not None:
        plan = dataclasses.replace(plan, tracks=args.tracks)
    with open_link(args) as link:
        board = BoardClient(link.master)
        score, cap = seek_test.run_seek(board, plan, rpm=args.rpm)
    if args.out is not None:
        with Recording(args.out) as rec:
            rec.add_capture(cap, name="seek")
    if getattr(args, "json", False):
        print(json.dumps(score.section(), indent=2))
    else:
        print(f"seek {abs(score.tracks)} tracks ({score.distance_m * 1e6:.2f} um): "
              f"{'PASS' if score.passed else 'FAIL'}")
        for c in score.checks:
            print(f"  {c.label:<45} {c.value_m_s * MM_PER_M:7.3f} mm/s  (<= {c.spec.limit} "
                  f"{c.limit_m_s * MM_PER_M:.3f} mm/s)  {'pass' if c.passed else 'FAIL'}")
    return 0 if score.passed else EXIT_CHECK_FAILED
