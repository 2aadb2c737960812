"""``fineseek estimate``: MCAP captures -> disturbance JSON (paper eq. 4), averaged over disks.

Every regulate-mode capture in the given files (v_m and u_f) is estimated with the compensated
gain K_c and grouped by disk speed; the result is the file ``fineseek design --disturbance``
reads (the same as a run's ``disturbance.json``).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from bench.units import MM_PER_M

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimate", help="estimate the velocity disturbance from MCAP captures",
                       description="Estimate v_d = v_m - K_c K_v P_fn u_f (DC removed) from "
                                   "regulate-mode captures, pick the rotation harmonics and "
                                   "average them over the disks at each speed.")
    p.add_argument("captures", nargs="+", type=Path, metavar="CAPTURE.mcap")
    k = p.add_mutually_exclusive_group()
    k.add_argument("--k-c", type=float, help="compensated gain K_c from the gain adjustment")
    k.add_argument("--adjust", type=Path, metavar="adjust.json",
                   help="take K_c from `fineseek adjust`'s result (default: adjust.json if "
                        "it is here, else K_c = 1, the nominal plant, as `fineseek run` "
                        "without a gain adjustment)")
    p.add_argument("--config", metavar="FILE", type=Path, help="design configuration TOML")
    p.add_argument("--design-rpm", type=float,
                   help="the speed the design is for (default: the fastest captured)")
    p.add_argument("--out", metavar="FILE", type=Path, default=Path("disturbance.json"))
    p.set_defaults(func=run)


class _Recorded:
    """A capture read back from MCAP, with the attributes the estimation uses."""

    def __init__(self, rec) -> None:
        self.codes, self.lsb, self.rate_hz = rec.codes, rec.lsb, rec.rate_hz

    def si(self, channel: str):
        return self.codes[channel].astype(float) * self.lsb[channel]


def _k_c(args: argparse.Namespace) -> float:
    from bench.errors import UsageError

    if args.k_c is not None:
        if not args.k_c > 0:
            raise UsageError(f"--k-c must be > 0, got {args.k_c}")
        return float(args.k_c)
    if args.adjust is None:
        default = Path("adjust.json")
        if not default.is_file():
            log.warning("no --k-c, no --adjust and no adjust.json here: K_c = 1 (the nominal "
                        "plant)")
            return 1.0
        args.adjust = default
    try:
        value = json.loads(args.adjust.read_text())["k_c"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"{args.adjust}: no K_c in it ({exc})") from None
    if not isinstance(value, int | float) or not value > 0:
        raise UsageError(f"{args.adjust}: k_c = {value!r} is not a positive number")
    return float(value)


def run(args: argparse.Namespace) -> int:
    from bench.errors import UsageError
    from bench.files import write_output
    from bench.plan import load_config, run_plan
    from bench.recording import read_recording
    from bench.run_steps import disturbance_json
    from bench.workflow import estimate_speeds

    cfg = load_config(args.config)
    plan = run_plan(cfg).estimate
    k_c = _k_c(args)
    groups: dict[float, list] = {}
    loop_rate = None
    for path in args.captures:
        contents = read_recording(path)
        board = contents.metadata.get("board", {})
        for name, rec in contents.captures.items():
            run_meta = rec.meta.get("run") or {}
            if rec.meta.get("mode") != "regulate" or not {"vm", "uf"} <= set(rec.codes):
                continue
            if "rpm" not in run_meta:
                raise UsageError(f"{path}: capture {name!r} does not record its rpm")
            groups.setdefault(float(run_meta["rpm"]), []).append(_Recorded(rec))
            if "loop_rate_hz" in board:
                loop_rate = float(board["loop_rate_hz"])
    if not groups:
        raise UsageError("no regulate-mode capture with v_m and u_f in the given files")
    design_rpm = args.design_rpm or max(groups)
    if design_rpm not in groups:
        raise UsageError(f"--design-rpm {design_rpm:g}: no capture at that speed "
                         f"(captured: {', '.join(f'{r:g}' for r in sorted(groups))})")
    speeds = estimate_speeds(groups, cfg, k_c, plan, loop_rate or max(
        c.rate_hz for caps in groups.values() for c in caps))
    data = disturbance_json(speeds, design_rpm, k_c)
    write_output(args.out, json.dumps(data, indent=2) + "\n")
    if getattr(args, "json", False):
        print(json.dumps(data, indent=2))
        return 0
    for rpm, e in sorted(speeds.items()):
        a = e.average
        print(f"{rpm:g} rpm, {a.count} capture(s): " + ", ".join(
            f"{f:.0f} Hz {v * MM_PER_M:.3f}"
            for f, v in zip(a.frequency_hz[:4], a.amplitude_m_s[:4], strict=True)) + " mm/s")
    print(f"K_c {k_c:.4f}; design speed {design_rpm:g} rpm -> {args.out}")
    return 0
