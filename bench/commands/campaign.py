"""``fineseek campaign``: the predicted yield of the controller with the loop gain adjustment over
a population of drives, each on its own emulated board, on Dask (docs/campaign.md).

Writes, in the campaign directory: ``drives.parquet`` (one row per drive), ``campaign.json``
(the yield with its confidence interval, the worst drives, the inputs), ``report.html``,
``figures/``, ``worst/*.toml`` (the worst drives as scenario files), ``population.toml`` and
``design.json`` (the inputs as used) and, without ``--design``, ``design/`` (the run that
designed the default drive).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from bench.errors import EXIT_CHECK_FAILED, UsageError

log = logging.getLogger(__name__)


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign", help="predicted yield over a population of drives, on Dask",
        description="Draw every drive of a population file, give each its own emulated board "
                    "(--fast timing), and run on it what the bench runs: the loop gain "
                    "adjustment through XCP, the design's controller with its gain scaled by "
                    "the drive's K_c on the RAM page, and the seek test at every speed, "
                    "scored by the seek test's three checks. Writes the per-drive table, the "
                    "yield with its confidence interval and report.html (docs/campaign.md).")
    p.add_argument("--population", metavar="FILE", type=Path,
                   help="population file (TOML: spreads of k, alpha, beta, the disks, speeds, "
                        "number of drives, seed; e.g. examples/population.toml); required "
                        "unless --resume")
    p.add_argument("--design", metavar="FILE", type=Path,
                   help="design.json of the controller to release (default: design the "
                        "default drive as `fineseek run` does, on the embedded board)")
    p.add_argument("--config", metavar="FILE", type=Path,
                   help="design configuration TOML: the gain adjustment, the seek test and "
                        "its limits (default: the paper's DVD 12X design)")
    p.add_argument("--out", metavar="DIR", type=Path, default=None,
                   help="campaign directory, new or empty (default: "
                        "campaigns/campaign-YYYYmmdd-HHMMSS)")
    p.add_argument("--drives", type=int, metavar="N",
                   help="test the first N drives of the population (default: its [population] "
                        "drives)")
    p.add_argument("--workers", type=int, metavar="N", default=None,
                   help="worker processes of the local Dask cluster (default: the machine's "
                        "cores); 0 runs the drives one after the other in this process")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler (tcp://HOST:PORT) whose workers have this "
                        "fineseek installed, instead of a local cluster")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="how long to wait for the scheduler and its first worker, s "
                        "(default 10)")
    p.add_argument("--checkpoint", type=float, default=10.0, metavar="S",
                   help="rewrite the table and campaign.json with the drives complete so far "
                        "every S seconds (default 10)")
    p.add_argument("--resume", metavar="DIR", type=Path,
                   help="complete an interrupted or failed campaign in DIR: its own "
                        "population, design and drives; the drives already in its table are "
                        "kept (give the same --config as before)")
    p.add_argument("--min-yield", type=_fraction, metavar="Y",
                   help="exit 1 unless the yield's lower confidence bound is at least Y")
    p.set_defaults(func=run)


def _out_dir(args: argparse.Namespace) -> Path:
    out = args.out or Path("campaigns") / time.strftime("campaign-%Y%m%d-%H%M%S")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out}: exists and is not an empty directory")
    parent = next((p for p in out.absolute().parents if p.exists()), None)
    if parent is None or not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: cannot create it under {parent}")
    return out


def _config_sha256(path: Path | None) -> str:
    """Of the configuration file's bytes ("default" for the built-in one)."""
    if path is None:
        return "default"
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise UsageError(f"configuration {path}: cannot read: {exc}") from None


def _resumable(args: argparse.Namespace) -> dict[str, Any]:
    """What the campaign in ``--resume DIR`` was (its campaign.json), checked against this
    invocation.

    Raises
    ------
    bench.errors.UsageError
        Not a campaign directory, a complete campaign, another fineseek version or
        configuration, or inputs given that the campaign fixes (exit 2).
    """
    from bench.recording import software_version

    given = [f"--{k}" for k in ("population", "design", "out", "drives")
             if getattr(args, k) is not None]
    if given:
        raise UsageError(f"--resume takes the campaign's own population, design, drives and "
                         f"directory; drop {', '.join(given)}")
    path = args.resume / "campaign.json"
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
        status, version = state["status"], state["software_version"]
        if not all(k in state for k in ("drives_requested", "speeds_rpm", "design")) or \
                "sha256" not in state["design"]:
            raise KeyError("drives_requested, speeds_rpm or design.sha256")
    except FileNotFoundError:
        raise UsageError(f"--resume {args.resume}: no campaign.json there") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise UsageError(f"--resume {args.resume}: not a campaign's campaign.json "
                         f"({exc})") from None
    if status == "complete":
        raise UsageError(f"--resume {args.resume}: the campaign is complete")
    if version != software_version():
        raise UsageError(f"--resume {args.resume}: its drives ran on fineseek {version}, this "
                         f"is {software_version()}")
    if state.get("config_sha256") != _config_sha256(args.config):
        raise UsageError(f"--resume {args.resume}: it ran with another configuration "
                         f"({state.get('config')}); give the same --config")
    return state


def _print_summary(data: dict[str, Any], out: Path) -> None:
    res = data["results"]
    lo, hi = res["yield_ci"]
    lines = [f"fineseek campaign: {res['passed']} of {res['drives']} drives passed, yield "
             f"{100 * res['yield']:.2f} % ({100 * res['ci_level']:.0f} % CI "
             f"{100 * lo:.2f}-{100 * hi:.2f} %, {res['ci_method']})"]
    if res["failed_by_stage"]:
        lines.append("  failed at        " + ", ".join(
            f"{k}: {v}" for k, v in res["failed_by_stage"].items()))
    if res["errors"]:
        lines.append(f"  errors           {res['errors']} drives hit a link or board error "
                     "(counted as not passed)")
    w = res["worst"]
    if w is not None:
        lines.append(f"  worst drive      {w['drive']}: " + (w["error"] or w["verdict"]))
    rate = data.get("throughput_drives_per_s")
    ex = data["executor"]
    lines.append(f"  duration         {data['duration_s']:.1f} s on {ex['workers']} "
                 f"worker(s)" + (f", {rate:.2f} drives/s" if rate else "")
                 + f";  report: {out / 'report.html'}")
    print("\n".join(lines))


def run(args: argparse.Namespace) -> int:
    from bench import progress
    from bench.campaign import controller as ctl
    from bench.campaign.drive import CampaignContext
    from bench.campaign.population import load_population
    from bench.campaign.report import build_campaign_report
    from bench.campaign.runner import (
        Collector,
        Executor,
        dask_client,
        run_dask,
        run_in_process,
    )
    from bench.files import atomic_write
    from bench.plan import load_config, run_plan
    from bench.recording import software_version
    from bench.units import MM_PER_M

    as_json = getattr(args, "json", False)
    progress.set_enabled(not as_json)
    # every input is checked before anything is written or started
    resumed = None if args.resume is None else _resumable(args)
    cfg = load_config(args.config)
    plan = run_plan(cfg)
    if resumed is not None:
        population = load_population(args.resume / "population.toml")
        population = dataclasses.replace(population, drives=int(resumed["drives_requested"]))
        population = population.with_speeds(tuple(resumed["speeds_rpm"]))
    elif args.population is None:
        raise UsageError("--population FILE is required (or --resume DIR)")
    else:
        population = load_population(args.population)
        if args.drives is not None:
            if not 1 <= args.drives <= population.drives:
                raise UsageError(f"--drives {args.drives}: the population has "
                                 f"{population.drives} drives")
            population = dataclasses.replace(population, drives=args.drives)
        population = population.with_speeds(population.speeds_rpm
                                             or (plan.estimate.target_rpm,))
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 0:
        raise UsageError(f"--workers {workers}: expected 0 (in this process) or more")
    if args.scheduler is not None and args.workers is not None:
        raise UsageError("--workers is for the local cluster; a --scheduler brings its own")
    if args.scheduler is not None and "://" not in args.scheduler:
        raise UsageError(f"--scheduler {args.scheduler!r}: expected PROTOCOL://HOST:PORT, "
                         "e.g. tcp://10.0.0.5:8786")
    for name in ("connect_timeout", "checkpoint"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise UsageError(f"--{name.replace('_', '-')} must be a positive number of "
                             f"seconds, got {value:g}")
    done: list[dict[str, Any]] = []
    if resumed is not None:
        out = args.resume
        controller = ctl.load_design(out / "design.json")
        if controller.sha256 != resumed["design"]["sha256"]:
            raise UsageError(f"--resume {out}: design.json is not the one its drives ran with")
        done = _done_rows(out, population)
    else:
        controller = None if args.design is None else ctl.load_design(args.design)
        out = _out_dir(args)

    in_process = args.scheduler is None and workers == 0
    if in_process:
        from contextlib import nullcontext

        executor_cm: Any = nullcontext(Executor("in-process", 1))
    else:
        executor_cm = dask_client(workers, args.scheduler, args.connect_timeout)
    with executor_cm as executor:
        if resumed is not None:
            design_meta = resumed["design"]
        else:
            default = controller is None
            if not default:  # a design for another board is refused before anything is written
                interlocks = ctl.check_on_board(controller, cfg, plan)
            out.mkdir(parents=True, exist_ok=True)
            atomic_write(out / "population.toml", population.text)
            if default:
                with progress.spinner("designing the default drive"):
                    path = ctl.design_default(out / "design", cfg, plan)
                controller = ctl.load_design(path)
                interlocks = ctl.check_on_board(controller, cfg, plan)
            atomic_write(out / "design.json", Path(controller.source).read_bytes())
            design_meta = {"source": str(controller.source), "default": default,
                           "sha256": controller.sha256, "k_c": controller.k_c,
                           "controller": controller.summary, "interlocks": interlocks}
        ctx = CampaignContext(population, controller, cfg, plan)
        meta = {
            "software_version": software_version(), "argv": sys.argv[1:],
            "population": population.to_dict(), "speeds_rpm": list(population.speeds_rpm),
            "design": design_meta,
            "config": str(args.config or "default"), "config_sha256": _config_sha256(args.config),
            "limits_mm_s": {"tolerance": plan.seek.tolerance_m_s * MM_PER_M,
                            "v_emx": plan.seek.design_limit_m_s * MM_PER_M},
            "executor": executor.as_dict(),
            "resumed": None if resumed is None else {
                "status": resumed["status"], "drives_kept": len(done),
                "updated_utc": resumed.get("updated_utc")},
        }
        kept = {int(r["drive"]) for r in done}
        indices = [i for i in range(population.drives) if i not in kept]
        with progress.bar("campaign", unit=" drives", scale=False) as bar:
            collector = Collector(out, ctx, meta, population.drives,
                                  checkpoint_s=args.checkpoint, progress=bar)
            collector.keep(done)
            try:
                if in_process:
                    run_in_process(ctx, indices, collector.add)
                else:
                    run_dask(executor, ctx, indices, collector.add)
            except KeyboardInterrupt:
                _finish(collector, "interrupted", None, population, build_campaign_report)
                raise
            except BaseException as exc:
                _finish(collector, "failed", str(exc).splitlines()[0] if str(exc) else
                        type(exc).__name__, population, build_campaign_report)
                raise
    data = _finish(collector, "complete", None, population, build_campaign_report)
    res = data["results"]
    if as_json:
        print(json.dumps({"drives": res["drives"], "passed": res["passed"],
                          "yield": res["yield"], "yield_ci": res["yield_ci"],
                          "worst": res["worst"], "errors": res["errors"],
                          "campaign_dir": str(out)}, indent=2))
    else:
        _print_summary(data, out)
    if args.min_yield is not None and res["yield_ci"][0] < args.min_yield:
        log.warning("yield lower bound %.4f is below --min-yield %.4f", res["yield_ci"][0],
                    args.min_yield)
        return EXIT_CHECK_FAILED
    return 0


def _done_rows(out: Path, population: Any) -> list[dict[str, Any]]:
    """The complete rows of the campaign in ``out`` (none if it has no table yet)."""
    from bench.campaign.drive import drive_columns
    from bench.campaign.results import read_table

    table = out / "drives.parquet"
    if not table.exists():
        return []
    rows = read_table(table)
    names = [n for n, _, _ in drive_columns(population.speeds_rpm)]
    for r in rows:
        if list(r) != names or not 0 <= int(r["drive"]) < population.drives:
            raise UsageError(f"--resume {out}: drives.parquet is not this campaign's table")
    return rows


def _finish(collector: Any, status: str, error: str | None, population: Any,
            report: Any) -> dict[str, Any]:
    """Write the table and campaign.json, then the report (a report that cannot be drawn is
    logged: the table and the summary are what must be whole)."""
    data = collector.write(status, error)
    rows = [collector.rows[i] for i in sorted(collector.rows)]
    try:
        report(collector.out_dir, data, rows, population)
    except Exception as exc:  # noqa: BLE001 - the campaign's files are already complete
        if status == "complete":
            raise
        log.warning("report.html not written: %s", exc)
    return data
