"""``fineseek run``: from an unknown board to a robust controller flashed and proven.

Writes, in the run directory: ``session.mcap`` (every capture, the event log, the design and
the coefficient image as attachments, board/firmware/scenario/software metadata),
``foxglove_layout.json``, ``disturbance.json``, ``design.json``, ``design.mat``,
``coefficients.img`` (and as ``coefficients.hex``, ``coefficients.s19``), ``summary.json``,
``events.json``, ``figures/*.png`` and ``report.html``; with ``--identify`` also
``sweep.json``, with ``--mdf`` ``session.mf4``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from bench.connection import add_link_arguments
from bench.errors import UsageError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run", help="the whole job: measure, estimate, design, flash and prove the controller",
        description="Identify the board, read its controller back, adjust the loop gain, "
                    "capture and estimate the velocity disturbance on several disks at every "
                    "speed, design the robust controller, trial it on the RAM page with a seek "
                    "test, commit it to the inactive flash bank, reset, and prove it with a "
                    "final seek test. Without --can/--serial the embedded emulated board runs.")
    add_link_arguments(p)
    p.add_argument("--config", metavar="FILE", type=Path,
                   help="design configuration TOML (default: the paper's DVD 12X design)")
    add_out_arguments(p, "run")
    p.add_argument("--ram-only", action="store_true",
                   help="stop after the RAM trial: do not program flash")
    p.add_argument("--weight-from-config", action="store_true",
                   help="use the configuration's [weight] instead of fitting W to L_min")
    p.add_argument("--identify", action="store_true",
                   help="measure the loop by a stepped sine instead of the gain adjustment, "
                        "identify k, alpha, beta and design from the identified plant "
                        "(docs/sweep.md)")
    p.set_defaults(func=run)


def add_out_arguments(p: argparse.ArgumentParser, kind: str) -> None:
    """``--out DIR``, ``--force`` and ``--mdf`` of a command that writes a run directory
    (``kind``: ``run`` or ``sweep``, the default directory's prefix; see :func:`out_dir`)."""
    p.add_argument("--out", metavar="DIR", type=Path, default=None,
                   help=f"output directory (default: runs/{kind}-YYYYmmdd-HHMMSS)")
    p.add_argument("--force", action="store_true",
                   help=f"write into --out even if it holds files (a previous {kind}'s are "
                        "overwritten)")
    p.add_argument("--mdf", action="store_true",
                   help="also write every capture as MDF4 (session.mf4) for CANape or INCA")


def out_dir(args: argparse.Namespace, kind: str) -> Path:
    """The run directory of ``--out`` (default ``runs/<kind>-<time>``), checked by
    :func:`check_out`."""
    out = args.out or Path("runs") / time.strftime(f"{kind}-%Y%m%d-%H%M%S")
    check_out(out, args.force)
    return out


def _print_summary(result, out: Path) -> None:
    s = result.summary
    lines = [f"fineseek run: {result.outcome.value}" + (f" ({result.error})" if result.error
                                                         else "")]
    idn = s.get("identification")
    if idn:
        i = idn["identified"]
        m = idn["margins"]["measured"]
        pm = "—" if m["phase_margin_deg"] is None else f"{m['phase_margin_deg']:.1f} deg"
        lines.append(f"  identification   {idn['points']} points, {idn['board_time_s']:.1f} s of "
                     f"board time: k {i['k']:.5g}, alpha {i['alpha']:.5g}, beta "
                     f"{i['beta']:.6g}, K_c {i['k_c']:.4f}; measured PM {pm}")
    ga = s.get("gain_adjustment")
    if ga:
        lines.append(f"  gain adjustment  K_c = {ga['k_c']:.4f} ({ga['iterations']} captures at "
                     f"{ga['frequency_hz']:.1f} Hz)")
    for rpm, d in (s.get("disturbance") or {}).items():
        h = d["harmonics"]
        lines.append(f"  disturbance      {rpm} rpm, {d['disks']} disks: "
                     + ", ".join(f"{x['amplitude_mm_s']:.3f}" for x in h[:4]) + " mm/s (1x-4x)")
    c = s.get("controller")
    if c:
        xo = c["crossover_hz"]
        xo = (xo[-1] if xo else None) if isinstance(xo, list) else xo
        xo_text = f"crossover {xo:.0f} Hz" if xo else "no gain crossover"
        lines.append(f"  controller       order {c['order']}, gamma {c['gamma']:.3f}, worst "
                     f"||WS|| {c['robust_gamma_worst']:.3f}, {xo_text}")
    f = s.get("flash")
    if f:
        lines.append(f"  flash            bank {'AB'[f['bank'] - 1] if f['bank'] else 'RAM'}, "
                     f"CRC-32 {f['crc32']:08X}, verified {f['verified']}")
    comparison = s.get("seek_comparison") or {}
    for title, k in (("seek" if s.get("seek") else "seek (in flash)",
                      s.get("seek") or comparison.get("designed")),
                     ("paper's (16)", comparison.get("paper"))):
        if k:
            failed = [c["label"] for c in k["checks"].values() if not c["pass"]]
            lines.append(f"  {title:<16} {k['tracks']} tracks: tracking "
                         f"{k['tracking_error_mm_s']:.3f} mm/s, harmonic "
                         f"{k['max_error_mm_s']:.3f} mm/s, residual {k['residual_mm_s']:.3f} "
                         f"mm/s -> " + (f"FAIL ({', '.join(failed)})" if failed else "pass"))
    total = sum(s.get("durations_s", {}).values())
    lines.append(f"  duration         {total:.1f} s;  report: {out / 'report.html'}")
    print("\n".join(lines))


def step_printer(stream=None, clock=time.monotonic):
    """An ``on_event`` hook that writes each step's start and end as one line to ``stream``
    (default stderr) when it is a terminal, or None when it is not: a run shows what it is
    doing instead of keeping quiet for half a minute.

    Parameters
    ----------
    stream : text file, optional
        Where to write (default ``sys.stderr``).
    clock : callable
        Seconds since some start (for the elapsed time on each line).
    """
    stream = stream or sys.stderr
    if not (hasattr(stream, "isatty") and stream.isatty()):
        return None
    t0 = clock()

    def hook(kind: str, message: str, data) -> None:
        if kind == "step":
            stream.write(f"[{clock() - t0:6.1f} s] {message}\n")
            stream.flush()

    return hook


def check_out(out: Path, force: bool) -> None:
    """A run (or sweep) directory must be new or empty, unless ``--force`` (UsageError)."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UsageError(f"--out {out}: a run directory that is not empty (another run's "
                         "files would be mixed with this one's); name a new one, or --force")


def run(args: argparse.Namespace) -> int:
    from bench import progress
    from bench.plan import load_config, run_plan
    from bench.plugs import LinkPlug, RecordingPlug
    from bench.recording import software_version
    from bench.report import build_report
    from bench.run_steps import TEARDOWN, RunOptions, RunState, build_steps
    from bench.steps import Session

    as_json = getattr(args, "json", False)
    progress.set_enabled(not as_json)
    cfg = load_config(args.config)
    plan = run_plan(cfg)
    out = out_dir(args, "run")
    from bench.connection import link_settings, refuse_embedded_only

    refuse_embedded_only(args)
    args.link_settings = link_settings(args)   # bad files and options: before any output
    scenario_name = (str(args.scenario) if args.scenario else "default (DVD 12X)") \
        if not (args.can or args.serial) else "hardware"
    link = LinkPlug(args)

    def metadata() -> dict:
        records = {"run": {"argv": sys.argv[1:], "software_version": software_version(),
                           "config": str(args.config or "default"),
                           "link": link.link.description}}
        if link.link.scenario is not None:
            records["scenario"] = {"toml": link.link.scenario.to_toml()}
        return records

    recording = RecordingPlug(out / "session.mcap", metadata,
                              attachments=[out / "design.json", out / "disturbance.json",
                                           out / "sweep.json", out / "design.mat"],
                              board_time=lambda: link.board.board_time_s if link.board else None)
    session = Session(
        build_steps(plan, identify_plant=args.identify), teardown=TEARDOWN, out_dir=out,
        scenario=scenario_name, software_version=software_version(),
        plugs={"link": link, "recording": recording},
        options=RunOptions(cfg, plan, ram_only=args.ram_only,
                           weight_from_config=args.weight_from_config, identify=args.identify),
        state=RunState(), on_event=[h for h in (recording.log_event,
                                                None if as_json else step_printer()) if h])
    result = session.run()
    if args.mdf and (out / "session.mcap").is_file():
        from bench.exchange import mdf_from_recording

        mdf_from_recording(out / "session.mcap", out / "session.mf4")
    build_report(out)
    if as_json:
        print(json.dumps({"outcome": result.outcome.value, "exit_code": result.exit_code,
                          "run_dir": str(out), "error": result.error,
                          "summary": result.summary}, indent=2))
    else:
        _print_summary(result, out)
    return result.exit_code
