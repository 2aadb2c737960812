"""Benchmark of the stepped-sine sweep: ``python -m tests.benchmarks.sweep [--json]``.

A default ``run_sweep`` (31 points, 20 Hz - 20 kHz at 7200 rpm) on the embedded emulated board,
once with ``--fast`` (no wire time, physics as fast as it runs) and once with realistic wire
and physics timing (the board's physics in real time, the CAN frames' wire time at the
emulated 1 Mbit/s): its board time, the bytes uploaded, the wall time of the board work
(set-up, capture, upload) and of the analysis, against the targets (at most 10 s of board
time; with ``--fast`` at most twice the board time in wall time). ``--repeats N`` then runs
the analysis of the fast sweep's captures N times with BLAS held to one thread (what the bench
does) and N times with the library's own threads, to show what the limit is worth here. The
1-minute load average is printed with the figures: other jobs on the machine slow every one.

Each sweep's identified k, alpha, beta are printed with their relative errors against the
scenario's truth and whether the 95 % interval holds it (``--scenario FILE`` for another
drive, e.g. ``examples/offbox_12x.toml``). ``--modes fast`` skips the realistic sweep (it
takes over a minute: the capture buffer crosses a 1 Mbit/s bus); ``--fd`` uses CAN FD frames.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

TARGET_BOARD_TIME_S = 10.0
TARGET_WALL_FACTOR = 2.0


def _analysis(out, cfg, fmt) -> float:
    from design.identify import identify
    from design.sweep import analyze_sweep, demodulate

    t = time.perf_counter()
    rot = out.rpm / 60.0
    ms = [demodulate(p, {c: cap.si(c) for c in cap.codes}, rot,
                     injection_amplitude_m_s=out.plan.amplitude_m_s)
          for p, cap in zip(out.plan.points, out.captures, strict=True)]
    result = analyze_sweep(ms, out.controller, fmt)
    identify(result, cfg.plant, fmt, out.controller)
    return time.perf_counter() - t


def _sweep(fast: bool, fd: bool, settings, cfg, scenario: str | None):
    """One default sweep on a fresh embedded board: (outcome, format, connect_s, sweep_wall_s)."""
    from bench.board_client import BoardClient
    from bench.connection import add_link_arguments, open_link
    from bench.sweep import run_sweep

    link_args = argparse.ArgumentParser()
    add_link_arguments(link_args)
    ns = link_args.parse_args(["--flash-file", ":memory:"]    # a factory-fresh board
                              + (["--fast"] if fast else []) + (["--fd"] if fd else [])
                              + (["--scenario", scenario] if scenario else []))
    t0 = time.perf_counter()
    with open_link(ns) as link:
        board = BoardClient(link.master)
        fmt = board.identify().format
        t1 = time.perf_counter()
        out = run_sweep(board, cfg, settings)
        t2 = time.perf_counter()
    return out, fmt, t1 - t0, t2 - t1


def _errors(out, scenario: str | None) -> dict:
    """Identified k, alpha, beta against the scenario's truth: value, relative error, 95 %
    half-width relative to the truth, and whether the interval holds the truth."""
    from bench.connection import load_scenario
    from bench.sweep import identification_section

    a = load_scenario(scenario).actuator
    ident = identification_section(out)["identified"]
    rows = {}
    for key, truth in (("k", a.k), ("alpha", a.alpha), ("beta", a.beta)):
        lo, hi = ident[f"{key}_ci"]
        rows[key] = {"truth": truth, "identified": ident[key],
                     "rel_error": ident[key] / truth - 1, "rel_half_width": (hi - lo) / 2 / truth,
                     "ci_holds_truth": bool(lo <= truth <= hi)}
    return rows


def _row(out, connect_s: float, wall_s: float, fast: bool) -> dict:
    row = {
        "points": len(out.plan.points), "board_time_s": out.board_time_s,
        "upload_mb": out.upload_bytes / 1e6, "connect_s": connect_s,
        "board_work_and_uploads_s": out.wall_s["captures"], "analysis_s": out.wall_s["analysis"],
        "sweep_wall_s": wall_s, "wall_over_board_time": wall_s / out.board_time_s,
        "board_time_ok": out.board_time_s <= TARGET_BOARD_TIME_S,
    }
    if fast:
        row["wall_target_s"] = TARGET_WALL_FACTOR * out.board_time_s
        row["wall_ok"] = wall_s <= row["wall_target_s"]
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modes", default="fast,realistic",
                        help="comma-separated: fast, realistic (default both)")
    parser.add_argument("--fd", action="store_true", help="CAN FD frames on the embedded bus")
    parser.add_argument("--upload-words", type=int, default=None,
                        help="largest capture per point (default: the bench's; 0: all)")
    parser.add_argument("--repeats", type=int, default=0,
                        help="analysis repeats with and without the BLAS limit (default 0)")
    parser.add_argument("--scenario", metavar="FILE", default=None,
                        help="the drive to emulate (default: the paper's DVD 12X drive)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or set(modes) - {"fast", "realistic"}:
        parser.error(f"--modes: fast and/or realistic, got {args.modes!r}")

    from threadpoolctl import threadpool_limits

    from bench.plan import load_config
    from bench.sweep import SweepSettings

    cfg = load_config(None)
    settings = SweepSettings() if args.upload_words is None else \
        SweepSettings(upload_words=args.upload_words or None)
    report: dict = {"link": "CAN FD" if args.fd else "classic CAN", "cores": os.cpu_count(),
                    "scenario": args.scenario or "default (DVD 12X)",
                    "target": {"board_time_s": TARGET_BOARD_TIME_S,
                               "fast_wall_over_board_time": TARGET_WALL_FACTOR}}
    fast_out = None
    for mode in modes:
        fast = mode == "fast"
        load = os.getloadavg()[0]
        out, fmt, connect_s, wall_s = _sweep(fast, args.fd, settings, cfg, args.scenario)
        report[mode] = {**_row(out, connect_s, wall_s, fast), "load_1min_before": load,
                        "identification": _errors(out, args.scenario)}
        if fast:
            fast_out = (out, fmt)
    if args.repeats > 0 and fast_out is not None:
        one, many = [], []
        for _ in range(args.repeats):
            with threadpool_limits(limits=1, user_api="blas"):
                one.append(_analysis(fast_out[0], cfg, fast_out[1]))
            many.append(_analysis(fast_out[0], cfg, fast_out[1]))
        report["analysis_one_blas_thread_s"] = {"best": min(one), "median": statistics.median(one)}
        report["analysis_blas_threads_s"] = {"best": min(many), "median": statistics.median(many)}
    report["load_1min_after"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"default sweep on the embedded board, {report['scenario']}, {report['link']}, "
          f"{report['cores']} cores")
    print(f"{'mode':10} {'points':>6} {'board s':>8} {'upload MB':>9} {'board work s':>12} "
          f"{'analysis s':>10} {'wall s':>7} {'wall/board':>10}  target")
    for mode in modes:
        r = report[mode]
        target = (f"board <= {TARGET_BOARD_TIME_S:g} s: {'ok' if r['board_time_ok'] else 'MISS'}"
                  + (f"; wall <= {r['wall_target_s']:.1f} s: {'ok' if r['wall_ok'] else 'MISS'}"
                     if mode == "fast" else ""))
        print(f"{mode:10} {r['points']:6d} {r['board_time_s']:8.2f} {r['upload_mb']:9.2f} "
              f"{r['board_work_and_uploads_s']:12.1f} {r['analysis_s']:10.1f} "
              f"{r['sweep_wall_s']:7.1f} {r['wall_over_board_time']:10.2f}  {target}"
              f"  (load {r['load_1min_before']:.1f})")
    for mode in modes:
        for key, e in report[mode]["identification"].items():
            print(f"{mode:10} {key:6} {e['identified']:12.6g} truth {e['truth']:<9g} error "
                  f"{e['rel_error']:+.2e}  95 % half-width {e['rel_half_width']:.2e}  "
                  f"interval holds the truth: {'yes' if e['ci_holds_truth'] else 'NO'}")
    if "analysis_one_blas_thread_s" in report:
        print(f"analysis of the fast captures: one BLAS thread "
              f"{report['analysis_one_blas_thread_s']['median']:.1f} s, the library's threads "
              f"{report['analysis_blas_threads_s']['median']:.1f} s (median of {args.repeats})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
