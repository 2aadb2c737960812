"""One drive of a campaign, as the bench tests it: its own emulated board, the loop gain
adjustment, the design's controller scaled by the drive's K_c on the RAM page, and the seek
test at every speed, all through the XCP link with ``--fast`` timing (docs/campaign.md, "What
each drive goes through").

:func:`run_drive` is what a Dask worker runs (and what ``--workers 0`` runs in this process):
a pure function of the campaign's :class:`CampaignContext` and the drive's index, whose row
depends on nothing else (the drive from ``(seed, index)``, the emulated board's physics from
the scenario and the commands it is sent, not from wall time), so a campaign gives the same
table on any number of workers.

The verdicts are the bench's own: the gain adjustment's declared measurements
(:data:`bench.run_steps.gain_adjustment`), the image interlock, and the seek test's three
checks (:mod:`bench.seek_test`). A drive fails at the first stage that fails, as a bench run
stops there; a link or board error ends its row as an ``error``.
"""

from __future__ import annotations

import logging
import math
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.campaign.controller import CampaignController, embedded_args
from bench.campaign.population import DriveSpec, Population, draw_drive
from bench.errors import CheckFailed, exit_code_for
from bench.seek_test import CHECKS
from bench.units import MM_PER_M

__all__ = ["CampaignContext", "FIGURES", "STAGES", "drive_columns", "run_drive",
           "speed_suffix"]

log = logging.getLogger(__name__)

#: Where a drive can stop: ``""`` (it passed every stage), the gain adjustment's checks, the
#: scaled gain or the image interlock, the seek test, or a link or board ``error``.
STAGES = ("", "gain_adjustment", "gain", "interlock", "seek", "error")

#: The seek test's scored figures (the keys of ``bench.seek_test.CHECKS``), mm/s, and what
#: each is.
FIGURES = tuple(c.key for c in CHECKS)
_LABELS = {c.key: c.label for c in CHECKS}


#: How long the loop is parked open before each seek test, s. The seek test's tracking
#: figure starts with the seek's first sample, so it sees any slow transient of the loop: a
#: controller put on the RAM page while the loop runs (after the gain adjustment) holds the
#: lens off centre with the DC current of the channel's bias, and the first seek's lens-shift
#: compensation then pulls it back (2.6 mm/s on the default drive, against 0.6 mm/s from
#: rest). Parked, the loop starts from rest like the final seek of ``fineseek run`` after the
#: reset; the actuator's own transients are over in well under this.
PARK_S = 0.1


@dataclass(frozen=True)
class CampaignContext:
    """What every drive of a campaign shares (sent to each worker once).

    Attributes
    ----------
    population : Population
        With its speeds resolved.
    controller : CampaignController
    config : design.config.DesignConfig
        The design configuration (the gain adjustment's and the seek test's plans, limits).
    plan : bench.plan.RunPlan
    """

    population: Population
    controller: CampaignController
    config: Any
    plan: Any

    @property
    def speeds_rpm(self) -> tuple[float, ...]:
        assert self.population.speeds_rpm is not None
        return self.population.speeds_rpm


def speed_suffix(rpm: float) -> str:
    """``"_7200rpm"``: the suffix of a speed's own columns."""
    return f"_{rpm:.0f}rpm"


def drive_columns(speeds_rpm: tuple[float, ...]) -> list[tuple[str, str, str]]:
    """The table's columns, in order: ``(name, type, doc)`` with type one of ``int``,
    ``float``, ``bool``, ``str``; units in the names (docs/campaign.md)."""
    cols = [
        ("drive", "int", "index in the population (its draw depends on (seed, drive) alone)"),
        ("k", "float", "true actuator gain, (m/s)/A"),
        ("alpha", "float", "true actuator damping, 1/s"),
        ("beta", "float", "true actuator stiffness, 1/s^2"),
        ("eccentricity_um", "float", "disk eccentricity, um"),
        ("harmonic_decay", "float", "ratio of consecutive rotation harmonics"),
        ("noise_mm_s", "float", "v_m noise rms, mm/s (null: the emulated drive's default)"),
        ("bias_mm_s", "float", "v_m bias, mm/s (null: the emulated drive's default)"),
        ("disk_seed", "int", "seed of the emulated disk's phases"),
        ("k_c", "float", "K_c the gain adjustment found"),
        ("adjust_converged", "bool", "the gain adjustment's phase matched the nominal"),
        ("adjust_iterations", "int", "injection captures of the gain adjustment"),
        ("gain_scale", "float", "k_c(design) / K_c: the factor on the design's gain"),
        ("gain_word", "int", "the gain word of the drive's image"),
    ]
    for rpm in speeds_rpm:
        sfx = speed_suffix(rpm)
        cols += [(f"{f}{sfx}", "float", f"seek test at {rpm:.0f} rpm: {_LABELS[f]}, mm/s")
                 for f in FIGURES]
        cols.append((f"passed{sfx}", "bool", f"seek test at {rpm:.0f} rpm passed"))
    cols += [(f, "float", f"worst over the speeds: {_LABELS[f]}, mm/s") for f in FIGURES]
    cols += [
        ("worst_over_limit", "float", "largest figure / its limit over checks and speeds "
                                      "(above 1 fails)"),
        ("worst_rpm", "float", "speed of that figure, rev/min"),
        ("passed", "bool", "every stage and every check at every speed passed"),
        ("outcome", "str", "pass, fail or error"),
        ("stage", "str", "where the drive stopped: " + ", ".join(s for s in STAGES if s)),
        ("failed_checks", "str", "the seek checks that failed at some speed, by figure, "
                                 "comma-separated"),
        ("verdict", "str", "pass, or what failed with its figure and limit"),
        ("error", "str", "the link or board error (empty: none)"),
        ("link_repeats", "int", "XCP exchanges repeated after a timeout or a lost frame on "
                                "the drive's link (not 0: a rerun may give other figures)"),
    ]
    return cols


def _empty_row(drive: DriveSpec, speeds_rpm: tuple[float, ...]) -> dict[str, Any]:
    row: dict[str, Any] = {name: None for name, _, _ in drive_columns(speeds_rpm)}
    row.update(drive.row())
    row.update(passed=False, outcome="fail", stage="", failed_checks="", verdict="", error="",
               link_repeats=0)
    return row


def run_drive(ctx: CampaignContext, index: int) -> dict[str, Any]:
    """Test drive ``index`` of the campaign on its own emulated board.

    Parameters
    ----------
    ctx : CampaignContext
    index : int
        The drive's index in the population.

    Returns
    -------
    dict
        The drive's row (:func:`drive_columns`; None where a stage did not run).

    Raises
    ------
    Exception
        An exception the exit-code table does not know (a bug), with its traceback; every
        known error of the link, the board or the scoring ends the row as an ``error``.
    """
    from threadpoolctl import threadpool_limits

    from bench import progress

    drive = draw_drive(ctx.population, index)
    row = _empty_row(drive, ctx.speeds_rpm)
    # one BLAS thread, as in a Dask worker: the same rounding wherever the drive runs, and no
    # BLAS threads spinning against the board's on two cores (3x slower in this process)
    with progress.disabled(), threadpool_limits(limits=1), \
            tempfile.TemporaryDirectory(prefix="fineseek-drive-") as tmp:
        scenario = Path(tmp) / f"drive-{index}.toml"
        scenario.write_text(drive.scenario_toml(ctx.speeds_rpm[0]), encoding="utf-8")
        try:
            _procedure(ctx, scenario, row)
        except CheckFailed as exc:
            row.update(passed=False, outcome="fail", verdict=_one_line(exc))
        except Exception as exc:  # noqa: BLE001 - sorted by the exit-code table below
            if exit_code_for(exc) is None:
                raise
            log.warning("drive %d: %s", index, exc)
            row.update(passed=False, outcome="error", stage="error", verdict="error",
                       error=_one_line(exc))
    return row


def park(board: Any, loop_rate_hz: float, seconds: float = PARK_S) -> None:
    """Park the loop open for ``seconds`` (a one-sample ``idle`` capture after that delay), so
    that the next seek test starts the loop from rest, as after the reset that boots a flashed
    controller.

    Parameters
    ----------
    board : bench.board_client.BoardClient
    loop_rate_hz : float
        The board's loop rate, Hz.
    seconds : float
        How long the loop stays open, s.
    """
    board.capture("idle", 1, decimation=1, channels=("vm",),
                  delay_ticks=int(round(seconds * loop_rate_hz)))


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def _procedure(ctx: CampaignContext, scenario: Path, row: dict[str, Any]) -> None:
    """The bench's procedure on the drive's board; fills ``row``, raises CheckFailed (with
    ``row["stage"]`` set) where the drive fails."""
    from bench import run_steps, seek_test
    from bench import workflow as wf
    from bench.board_client import BoardClient
    from bench.connection import open_link
    from bench.interlocks import check_image

    cfg, plan, controller = ctx.config, ctx.plan, ctx.controller
    with open_link(embedded_args(scenario)) as link, _counting_repeats(link.master, row):
        board = BoardClient(link.master)
        ident = board.identify()
        row["stage"] = "gain_adjustment"
        adjust = wf.run_gain_adjustment(board, cfg, plan.adjust, rpm=plan.estimate.target_rpm)
        r = adjust.result
        row.update(k_c=float(r.k_c), adjust_converged=bool(r.converged),
                   adjust_iterations=len(r.history))
        values = {"gain_adjustment.converged": bool(r.converged),
                  "gain_adjustment.k_c": float(r.k_c)}
        for m in run_steps.gain_adjustment.measurements:
            if not m.check(values[m.name]):
                raise CheckFailed(f"{m.name} = {values[m.name]!r} outside "
                                  f"{m.limits_text()}")
        row["stage"] = "gain"
        scale = controller.k_c / float(r.k_c)
        row.update(gain_scale=scale, gain_word=controller.scaled_gain(scale))
        data = controller.image(scale)
        row["stage"] = "interlock"
        check_image(data, ident.format)
        board.load_working_image(data)
        row["stage"] = "seek"
        scores = {}
        for rpm in ctx.speeds_rpm:
            park(board, ident.loop_rate_hz)
            scores[rpm] = seek_test.run_seek(board, plan.seek, rpm=rpm)[0]
        board.set_idle()
    _score_row(row, scores)
    if not row["passed"]:
        raise CheckFailed(row["verdict"])


@contextmanager
def _counting_repeats(master: Any, row: dict[str, Any]) -> Iterator[None]:
    """Record in ``row`` how many exchanges the master repeated, however the block ends."""
    try:
        yield
    finally:
        stats = getattr(master, "stats", {})
        row["link_repeats"] = int(stats.get("repeats", 0)) + int(stats.get("synch", 0))
        if row["link_repeats"]:
            log.warning("drive %d: %d XCP exchanges repeated; its figures may differ from a "
                        "rerun's", row["drive"], row["link_repeats"])


def _score_row(row: dict[str, Any], scores: dict[float, Any]) -> None:
    """The seek tests' figures (mm/s), the worst over the speeds, and the verdict."""
    worst_ratio, worst_rpm = -math.inf, None
    failures, failed_checks = [], set()
    for rpm, score in scores.items():
        sfx = speed_suffix(rpm)
        for check in score.checks:
            row[f"{check.key}{sfx}"] = check.value_m_s * MM_PER_M
            ratio = check.value_m_s / check.limit_m_s
            if not ratio <= worst_ratio:  # NaN (an unscorable figure) is the worst
                worst_ratio, worst_rpm = ratio, rpm
            if not check.passed:
                failed_checks.add(check.key)
        row[f"passed{sfx}"] = bool(score.passed)
        if not score.passed:
            failures.append(f"{rpm:.0f} rpm: {score.failures()}")
    for f in FIGURES:
        values = [row[f"{f}{speed_suffix(rpm)}"] for rpm in scores]
        row[f] = max(values, key=lambda v: math.inf if math.isnan(v) else v)
    passed = all(s.passed for s in scores.values())
    row.update(worst_over_limit=float(worst_ratio), worst_rpm=worst_rpm, passed=passed,
               failed_checks=",".join(f for f in FIGURES if f in failed_checks),
               outcome="pass" if passed else "fail", stage="" if passed else "seek",
               verdict="pass" if passed else "; ".join(failures))
