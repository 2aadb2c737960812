"""``fineseek sweep``: the stepped-sine measurement of the closed loop on the board, T, S, L and
the plant with the controller read back, and the actuator's k, alpha, beta (docs/sweep.md).

Writes, in its directory: ``sweep.json``, ``figures/sweep_bode.png``, ``session.mcap`` (every
point's capture), ``foxglove_layout.json``, ``summary.json`` (its ``identification``
section), ``events.json``, ``report.html``; ``session.mf4`` with ``--mdf``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from bench.commands.run import add_out_arguments
from bench.connection import add_link_arguments


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    """The sweep's settings (``fineseek sweep``)."""
    from bench.sweep import DEFAULT_UPLOAD_WORDS

    g = p.add_argument_group("sweep", "The stepped sine (defaults: the design module's plan).")
    g.add_argument("--rpm", type=float, help="disk speed, rev/min (default: as the board is)")
    g.add_argument("--f-min", type=float, default=20.0, metavar="HZ",
                   help="lowest target frequency, Hz (default 20)")
    g.add_argument("--f-max", type=float, default=20_000.0, metavar="HZ",
                   help="highest target frequency, Hz (default 20000)")
    g.add_argument("--points-per-decade", type=float, default=10.0, metavar="N",
                   help="log-spaced targets per decade (default 10)")
    g.add_argument("--amplitude-mm-s", type=float, default=4.0, metavar="MM_S",
                   help="injection amplitude, mm/s (default 4)")
    g.add_argument("--budget-s", type=float, default=10.0, metavar="S",
                   help="board time the sweep may take, s (default 10)")
    g.add_argument("--upload-words", type=int, default=DEFAULT_UPLOAD_WORDS, metavar="N",
                   help="largest capture per point, int16 words: the board decimates more "
                        f"to fit (default {DEFAULT_UPLOAD_WORDS}; 0: the whole buffer)")
    g.add_argument("--secondary-mode", choices=("auto", "yes", "no"), default="auto",
                   help="fit a secondary mode: auto (kept if its test says so), always, never")


def settings_from_args(args: argparse.Namespace):
    """:class:`bench.sweep.SweepSettings` from the options (UsageError if one is bad)."""
    from bench.sweep import SweepSettings

    s = SweepSettings(f_min_hz=args.f_min, f_max_hz=args.f_max,
                      points_per_decade=args.points_per_decade,
                      amplitude_mm_s=args.amplitude_mm_s, rpm=args.rpm, budget_s=args.budget_s,
                      upload_words=args.upload_words or None,
                      secondary_mode={"auto": "auto", "yes": True, "no": False}[
                          args.secondary_mode])
    s.check()
    return s


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep", help="stepped-sine measurement of the closed loop; identify k, alpha, beta",
        description="Inject a sine into the velocity error at frequencies log-spaced from 20 Hz "
                    "to 20 kHz off the rotation harmonics, capture v_m, u_f and the injection "
                    "at each, and compute T, S, L and the plant with the controller read back "
                    "from the board; fit eq. (1) (and a secondary mode if the data ask for "
                    "one) with confidence intervals, and the margins of the measured loop. "
                    "Without --can/--serial the embedded emulated board runs.")
    add_link_arguments(p)
    p.add_argument("--config", metavar="FILE", type=Path,
                   help="design configuration TOML: its nominal plant (default: the paper's)")
    add_sweep_arguments(p)
    add_out_arguments(p, "sweep")
    p.set_defaults(func=run)


def _margins_line(m: dict | None) -> str:
    if not m:
        return "—"
    xo = [x for x in m["crossover_hz"] if x > 10.0] or m["crossover_hz"]
    pm = "PM —" if m["phase_margin_deg"] is None else f"PM {m['phase_margin_deg']:.1f} deg"
    gm = "GM none" if m["gain_margin_db"] is None else f"GM {m['gain_margin_db']:.1f} dB"
    return f"{pm} at {xo[-1]:.0f} Hz, {gm}" if xo else f"{pm}, {gm}"


def _print(result, out: Path, wall_s: float) -> None:
    s = result.summary
    lines = [f"fineseek sweep: {result.outcome.value}"
             + (f" ({result.error})" if result.error else "")]
    idn = s.get("identification")
    if idn:
        i = idn["identified"]
        lines.append(f"  sweep            {idn['points']} points {idn['band_hz'][0]:.0f}-"
                     f"{idn['band_hz'][1]:.0f} Hz at {idn['rpm']:g} rpm, "
                     f"{idn['board_time_s']:.2f} s of board time, lowest coherence "
                     f"{idn['coherence_min']:.4f}")
        conf = f"{i['confidence']:.0%}"
        for key, unit in (("k", "m/(s^2 A)"), ("alpha", "1/s"), ("beta", "1/s^2"),
                          ("k_c", "")):
            lo, hi = i[f"{key}_ci"]
            lines.append(f"  {key:<16} {i[key]:.6g} {unit}  ({conf}: {lo:.6g} .. {hi:.6g})")
        lines.append(f"  secondary mode   {i['secondary_mode']['reason']}")
        for name, label in (("measured", "measured"), ("model", "identified model"),
                            ("datasheet", "datasheet model")):
            lines.append(f"  {label:<16} {_margins_line(idn['margins'].get(name))}")
    sweep = _sweep_timing(out)
    if sweep is not None:
        lines.append(f"  time             wall {wall_s:.1f} s: board work and uploads "
                     f"{sweep['captures']:.1f} s ({sweep['upload_mb']:.1f} MB), analysis "
                     f"{sweep['analysis']:.1f} s; board time {sweep['board_time_s']:.2f} s")
    files = [str(out / f) for f in ("sweep.json", "session.mf4", "report.html")
             if (out / f).is_file()]
    lines.append(f"  files            {', '.join(files) or '—'}")
    print("\n".join(lines))


def _sweep_timing(out: Path) -> dict | None:
    try:
        data = json.loads((out / "sweep.json").read_text())
    except (OSError, ValueError):
        return None
    return {**data["wall_s"], "upload_mb": data["upload_bytes"] / 1e6,
            "board_time_s": data["board_time_s"]}


def run(args: argparse.Namespace) -> int:
    from bench import progress
    from bench.commands.run import out_dir
    from bench.plan import load_config, run_plan
    from bench.plugs import LinkPlug, RecordingPlug
    from bench.recording import software_version
    from bench.report import build_report
    from bench.run_steps import TEARDOWN_SWEEP, RunOptions, RunState, sweep_steps
    from bench.steps import Session

    t0 = time.perf_counter()
    as_json = getattr(args, "json", False)
    progress.set_enabled(not as_json)
    settings = settings_from_args(args)
    cfg = load_config(args.config)
    plan = run_plan(cfg)
    out = out_dir(args, "sweep")
    from bench.connection import link_settings, refuse_embedded_only

    refuse_embedded_only(args)
    args.link_settings = link_settings(args)   # bad files and options: before any output
    link = LinkPlug(args)

    def metadata() -> dict:
        records = {"run": {"argv": sys.argv[1:], "software_version": software_version(),
                           "config": str(args.config or "default"),
                           "link": link.link.description}}
        if link.link.scenario is not None:
            records["scenario"] = {"toml": link.link.scenario.to_toml()}
        return records

    recording = RecordingPlug(out / "session.mcap", metadata, attachments=[out / "sweep.json"],
                              board_time=lambda: link.board.board_time_s if link.board else None)
    scenario = (str(args.scenario) if args.scenario else "default (DVD 12X)") \
        if not (args.can or args.serial) else "hardware"
    session = Session(sweep_steps(settings), teardown=TEARDOWN_SWEEP, out_dir=out,
                      scenario=scenario, software_version=software_version(),
                      plugs={"link": link, "recording": recording},
                      options=RunOptions(cfg, plan, sweep=settings), state=RunState(),
                      on_event=recording.log_event)
    result = session.run()
    if args.mdf and (out / "session.mcap").is_file():
        from bench.exchange import mdf_from_recording

        mdf_from_recording(out / "session.mcap", out / "session.mf4")
    build_report(out)
    wall = time.perf_counter() - t0
    if as_json:
        s = result.summary.get("identification") or {}
        print(json.dumps({**s, "outcome": result.outcome.value, "exit_code": result.exit_code,
                          "error": result.error, "run_dir": str(out),
                          "timing": {**(_sweep_timing(out) or {}), "wall_s": wall}}, indent=2))
    else:
        _print(result, out, wall)
    return result.exit_code
