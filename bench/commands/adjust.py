"""``fineseek adjust``: loop gain adjustment by sinusoidal injection (paper eq. 5) -> K_c."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.connection import add_link_arguments


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("adjust", help="loop gain adjustment: measure K_c on the board",
                       description="Inject a sine into the velocity error near the loop "
                                   "bandwidth, demodulate v_m, and iterate the controller gain "
                                   "until the phase matches the nominal loop with the board's "
                                   "own controller; K_c = 1/K_delta. The gain register is "
                                   "restored afterwards.")
    add_link_arguments(p)
    p.add_argument("--config", metavar="FILE", type=Path, help="design configuration TOML")
    p.add_argument("--rpm", type=float, help="disk speed during the adjustment (rev/min)")
    p.add_argument("--out", metavar="FILE", type=Path, default=Path("adjust.json"),
                   help="result JSON (default adjust.json)")
    p.set_defaults(func=run)


def result_dict(out) -> dict:
    r = out.result
    return {"k_c": r.k_c, "k_delta": r.k_delta, "iterations": len(r.history),
            "frequency_hz": r.freq_hz, "converged": r.converged,
            "nominal_phase_deg": r.nominal_phase_deg, "gain_register": out.gain_register,
            "history": [{"gain": s.gain, "phase_error_deg": s.phase_error_deg,
                         "magnitude": abs(s.response)} for s in r.history]}


def run(args: argparse.Namespace) -> int:
    from bench.board_client import BoardClient
    from bench.connection import open_link
    from bench.errors import EXIT_CHECK_FAILED
    from bench.files import write_output
    from bench.plan import load_config, run_plan
    from bench.workflow import run_gain_adjustment

    cfg = load_config(args.config)
    plan = run_plan(cfg)
    with open_link(args) as link:
        out = run_gain_adjustment(BoardClient(link.master), cfg, plan.adjust, rpm=args.rpm)
    data = result_dict(out)
    write_output(args.out, json.dumps(data, indent=2) + "\n")
    if getattr(args, "json", False):
        print(json.dumps(data, indent=2))
    else:
        for i, s in enumerate(data["history"], 1):
            print(f"  {i}: K = {s['gain']:.5f}  phase error {s['phase_error_deg']:+.3f} deg")
        verdict = "converged" if data["converged"] else "NOT converged"
        print(f"K_c = {data['k_c']:.4f} (K_delta {data['k_delta']:.4f}) at "
              f"{data['frequency_hz']:.1f} Hz, {verdict} -> {args.out}")
    return 0 if data["converged"] else EXIT_CHECK_FAILED
