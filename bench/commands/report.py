"""``fineseek report RUN_DIR [-o FILE]``: rebuild the self-contained HTML report of a run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report", help="rebuild report.html from a run directory",
        description="Rebuild the self-contained HTML report (figures embedded, no external "
                    "resources) from a run directory: RUN_DIR/summary.json, the PNGs in "
                    "RUN_DIR/figures/ and the event log RUN_DIR/events.json. The previous "
                    "report is replaced only when the new one is complete.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="the run directory")
    p.add_argument("--out", "-o", "--output", dest="output", metavar="FILE", type=Path,
                   help="where to write the report (default: RUN_DIR/report.html)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench.report import build_report

    path = build_report(args.run_dir, args.output)
    if getattr(args, "json", False):
        print(json.dumps({"report": str(path)}))
    else:
        print(path)
    return 0
