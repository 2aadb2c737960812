"""The controller a campaign releases: read from a design.json, or designed for the default drive
as ``fineseek run`` designs it, checked once against the emulated board, and scaled per drive.

One controller serves the whole model line; what differs from drive to drive is the gain
adjustment's K_c. The design was synthesized for the nominal plant scaled by the design's own
K_c (``k_c`` in design.json), so a drive whose adjustment finds ``K_c`` runs the design's
sections with the gain ``gain x k_c(design) / K_c``: its loop is then the designed one as far
as the gain adjustment can tell. The gain goes into the image's gain word, as every image the
bench loads carries it: the board loads the gain register from the image when the loop starts
on a new image (docs/board.md), so a register written before that would be overwritten.

The interlocks (:mod:`bench.interlocks`) judge a controller against the designer's plant scaled
by the drive's K_c; with the gain scaled by ``k_c / K_c`` that loop is the same for every drive
(up to the gain word's rounding), so :func:`check_on_board` runs all of them once, on the
design's own image, and each drive's image gets the image check alone (its scaled gain must
still fit the gain word).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.errors import CheckFailed, UsageError

__all__ = ["CampaignController", "check_on_board", "design_default", "embedded_args",
           "load_design"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CampaignController:
    """The design's controller in the board's integers, and what the campaign reports of it.

    Attributes
    ----------
    sections : tuple of tuple of int
        ``b0 b1 b2 a1 a2`` per second-order section.
    shifts : tuple of int
        Numerator shift per section.
    gain : int
        The design's gain word.
    format : dict
        The board format the integers are in (``boardspec.BoardFormat.to_dict``).
    k_c : float
        The K_c the design's plant was scaled by.
    source : str
        Where the design came from.
    sha256 : str
        Of the design.json text.
    summary : dict
        Order, gamma, worst ||W S||, crossover, for the report.
    """

    sections: tuple[tuple[int, ...], ...]
    shifts: tuple[int, ...]
    gain: int
    format: dict[str, Any]
    k_c: float
    source: str
    sha256: str
    summary: dict[str, Any]

    def board_format(self) -> Any:
        """The format as a :class:`boardspec.BoardFormat`."""
        from boardspec import BoardFormat

        return BoardFormat.from_dict(dict(self.format))

    def scaled_gain(self, scale: float) -> int:
        """The gain word ``round(gain x scale)``."""
        return int(round(self.gain * scale))

    def image(self, scale: float = 1.0) -> bytes:
        """The coefficient image with the gain scaled by ``scale``.

        Raises
        ------
        bench.errors.CheckFailed
            The scaled gain does not fit the board's gain word.
        """
        from protocol import image
        from protocol.dsp_format import FixedPointController, FormatError

        fmt = self.board_format()
        try:
            controller = FixedPointController(list(self.sections), list(self.shifts),
                                              self.scaled_gain(scale), fmt)
            return image.pack(controller, fmt.loop_rate_hz)
        except FormatError as exc:
            raise CheckFailed(f"the gain scaled by {scale:.4g} does not fit the board: "
                              f"{exc}") from None


def load_design(path: str | Path) -> CampaignController:
    """Read the controller of a design.json (``fineseek design`` or a run's).

    Raises
    ------
    bench.errors.UsageError
        The file is missing, not JSON, lacks a key, or its controller does not fit its own
        format: one line naming the file (exit 2).
    """
    from boardspec import BoardFormat
    from protocol.errors import DataError

    path = Path(path)
    try:
        raw = path.read_bytes()
        data = json.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise UsageError(f"design {path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"design {path}: cannot read: {exc}") from None
    try:
        disc = data["discrete"]
        k_c = data["k_c"]
        sections, shifts, gain, fmt = disc["sections"], disc["shifts"], disc["gain"], \
            disc["format"]
    except (KeyError, TypeError) as exc:
        raise UsageError(f"design {path}: not a design.json (no {exc})") from None
    if isinstance(k_c, bool) or not isinstance(k_c, int | float) or not (
            math.isfinite(k_c) and k_c > 0):
        raise UsageError(f"design {path}: k_c must be a positive number, got {k_c!r}")
    try:
        board_format = BoardFormat.from_dict(fmt)
        controller = CampaignController(
            tuple(tuple(int(c) for c in s) for s in sections), tuple(int(s) for s in shifts),
            int(gain), board_format.to_dict(), float(k_c), str(path),
            hashlib.sha256(raw).hexdigest(), _summary(data))
        controller.image()
    except (DataError, CheckFailed, TypeError, ValueError) as exc:
        raise UsageError(f"design {path}: its controller does not fit its format: "
                         f"{exc}") from None
    return controller


def _summary(data: dict[str, Any]) -> dict[str, Any]:
    c = data.get("controller") or {}
    xo = c.get("crossover_hz") or []
    return {"order": c.get("order"), "gamma": c.get("gamma"),
            "robust_gamma_worst": c.get("robust_gamma_worst"),
            "crossover_hz": xo[-1] if isinstance(xo, list) and xo else None,
            "k_c": data.get("k_c"), "sections": len(data["discrete"]["sections"])}


#: XCP t1 of a campaign's embedded boards, s. The board answers in milliseconds; a repeat after
#: a timeout on a loaded machine is not harmless (a repeated write of the capture trigger can
#: run a capture twice, and the drive's figures then differ from a rerun's), so the campaign
#: waits long rather than repeat (docs/campaign.md, "Determinism").
CAMPAIGN_T1_S = 30.0


def embedded_args(scenario: str | Path | None = None) -> argparse.Namespace:
    """The link options of the embedded emulated board with ``--fast`` timing, the scenario
    file ``scenario`` (None: the built-in drive), the campaign's t1 and a flash in memory
    (each drive a factory-fresh board of its own: the user's flash file is one board's, and
    the workers would contend for it)."""
    from bench.connection import IN_MEMORY, add_link_arguments

    parser = argparse.ArgumentParser(add_help=False)
    add_link_arguments(parser)
    argv = ["--fast", "--timeout", str(CAMPAIGN_T1_S), "--flash-file", IN_MEMORY]
    argv += [] if scenario is None else ["--scenario", str(scenario)]
    return parser.parse_args(argv)


class _NoRecording:
    """The design run's stand-in for the session recording: the captures are not kept."""

    recording = None


def design_default(out_dir: Path, cfg: Any, plan: Any) -> Path:
    """Design the default drive as ``fineseek run`` does, on the embedded board with
    ``--fast`` timing: its steps from ``identify`` to ``design`` (gain adjustment, disturbance
    captures and estimate, the reference, L_min, the weight fit, synthesis, fixed point).

    Parameters
    ----------
    out_dir : pathlib.Path
        Becomes a run directory (summary.json, events.json, disturbance.json, design.json).
    cfg : design.config.DesignConfig
    plan : bench.plan.RunPlan

    Returns
    -------
    pathlib.Path
        The design.json.

    Raises
    ------
    bench.errors.CheckFailed
        The design run did not pass (exit 1), with its one-line reason.
    """
    from bench import run_steps as rs
    from bench.plugs import LinkPlug
    from bench.recording import software_version
    from bench.steps import Session

    steps = (rs.identify, rs.read_controller, rs.gain_adjustment, rs.disturbance_captures,
             rs.estimate, rs.reference, rs.design)
    session = Session(steps, teardown=(rs.safe_mode,), out_dir=out_dir,
                      scenario="default (DVD 12X)", software_version=software_version(),
                      plugs={"link": LinkPlug(embedded_args()), "recording": _NoRecording()},
                      options=rs.RunOptions(cfg, plan), state=rs.RunState())
    result = session.run()
    if result.outcome.value != "PASS":
        if result.exception is not None and result.outcome.value != "FAIL":
            raise result.exception
        raise CheckFailed(f"design of the default drive: {result.error}")
    return out_dir / "design.json"


def check_on_board(controller: CampaignController, cfg: Any, plan: Any) -> dict[str, Any]:
    """Check the controller once against an emulated board before any drive runs: the board's
    format must be the design's, and every interlock must pass on the design's image with the
    plant scaled by the design's K_c (module docstring).

    Returns
    -------
    dict
        The interlocks' figures (peak currents, spectral radii), for campaign.json.

    Raises
    ------
    bench.errors.UsageError
        The design is for another board format (exit 2).
    bench.interlocks.InterlockError
        An interlock refuses the controller (exit 1).
    """
    from bench import seek_test
    from bench.board_client import BoardClient
    from bench.connection import open_link
    from bench.interlocks import run_interlocks

    with open_link(embedded_args()) as link:
        ident = BoardClient(link.master).identify()
        spec = seek_test.interlock_spec(plan.seek, link.master,
                                        cfg.implementation.current_limit_a)
    fmt = ident.format
    if fmt != controller.board_format():
        raise UsageError(f"design {controller.source}: it is for the board format "
                         f"{controller.format.get('name')} at "
                         f"{controller.format.get('loop_rate_hz'):g} Hz; the emulated board "
                         f"runs {fmt.name} at {fmt.loop_rate_hz:g} Hz")
    _, report = run_interlocks(controller.image(), fmt, cfg.plant.scaled(controller.k_c),
                               seek=spec)
    return report.as_dict()
