"""`fineseek run`: the whole data flow of a run (docs/run.md, "The steps of a run") as bench steps.

identify -> read the board's controller -> loop gain adjustment (or, with ``--identify``, the
stepped-sine sweep and the identified plant) -> disturbance captures on
several disks at every speed -> estimation -> reference profile -> L_min, weight fit, robust
synthesis, verification, discretization and fixed point -> the paper's controller (16) on the
same disk for comparison -> interlocks, RAM trial with a seek test, inactive flash bank, CRC
verify, bank switch, reset, re-verify, health check -> final seek test; teardown: safe mode,
the seek comparison, figures, the session recording, the report.

Each step records its summary section (docs/summary.md) and declared measurements; a failed
check stops the run before anything irreversible (nothing is flashed after a failed RAM trial).

The steps see two plugs (:mod:`bench.plugs`): ``"link"`` (a :class:`~bench.plugs.LinkPlug`:
the link and its one board client) and ``"recording"`` (a :class:`~bench.plugs.RecordingPlug`);
what the run was asked to do in ``ctx.options`` (:class:`RunOptions`), and they hand results
on in ``ctx.state`` (:class:`RunState`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from bench import progress, seek_test
from bench import workflow as wf
from bench.board_client import restoring
from bench.errors import CheckFailed
from bench.files import atomic_write
from bench.plan import RunPlan
from bench.steps import Measurement, RunContext, Step, step
from bench.units import MM_PER_M

if TYPE_CHECKING:
    from bench.board_client import BoardClient
    from bench.flashing import SeekVerdict
    from bench.seek_test import SeekScore
    from bench.sweep import SweepOutcome, SweepSettings
    from boardspec import BoardIdentity
    from design.config import DesignConfig
    from design.pipeline import DesignResult

log = logging.getLogger(__name__)


#: The paper's controller, eq. (16), V per m/s (u_f = C (v_r - v_m)).
PAPER_CONTROLLER = ([1.9e5, 6.7e9, 2.3e13, 1.1e16], [1.0, 1.5e5, 3.3e9, 1.6e13, 5.6e15])


@dataclass(frozen=True)
class RunOptions:
    """What a run was asked to do.

    Attributes
    ----------
    config : design.config.DesignConfig
        The design configuration.
    plan : bench.plan.RunPlan
        What the run measures and how (from the configuration).
    ram_only : bool
        Stop after the RAM trial: do not program flash (``--ram-only``).
    weight_from_config : bool
        Use the configuration's ``[weight]`` instead of fitting W to L_min.
    identify : bool
        Measure the loop by the stepped sine instead of the gain adjustment, and design from
        the identified plant (``--identify``).
    sweep : bench.sweep.SweepSettings or None
        The sweep's settings (None: the defaults).
    """

    config: DesignConfig
    plan: RunPlan
    ram_only: bool = False
    weight_from_config: bool = False
    identify: bool = False
    sweep: SweepSettings | None = None


@dataclass(frozen=True)
class Reference:
    """The board's seek reference profile (paper Fig. 9), captured for L_min.

    Attributes
    ----------
    time_s : ndarray
        Sample times, s.
    vr_m_s : ndarray
        The reference velocity, m/s.
    amplitude_m_s : ndarray
        Its amplitude at the disturbance harmonics, m/s.
    rotation_hz : float
        Rotation frequency at the design speed, Hz.
    """

    time_s: np.ndarray
    vr_m_s: np.ndarray
    amplitude_m_s: np.ndarray
    rotation_hz: float


@dataclass
class RunState:
    """What the steps of a run hand on to each other (None: the step has not run).

    Attributes
    ----------
    identity : boardspec.BoardIdentity or None
        The board's identification (``identify``).
    adjust : bench.workflow.AdjustOutcome or None
        The loop gain adjustment (``gain_adjustment``).
    captures : dict of float to list of BoardCapture
        Disturbance captures per speed, rev/min (``disturbance_captures``).
    estimates : dict of float to SpeedEstimate
        Disturbance estimates per speed, rev/min (``estimate``).
    reference : Reference or None
        The seek reference profile (``reference``).
    design : design.pipeline.DesignResult or None
        The designed, realized and checked controller (``design``).
    paper_seek : bench.seek_test.SeekScore or None
        The paper's controller (16) on the same board (``paper_controller``).
    seek_trials : list of bench.seek_test.SeekScore
        The flash procedure's seek tests, in order (RAM trial, health check).
    final_seek : bench.seek_test.SeekScore or None
        The final seek test (``final_seek``).
    sweep : bench.sweep.SweepOutcome or None
        The stepped-sine measurement and its identification (``sweep``).
    design_config : design.config.DesignConfig or None
        The configuration with the identified plant (``--identify``): the later steps design,
        estimate and check with it instead of the datasheet's.
    identified_k_c : float or None
        K_c from the fit (``--identify``), in place of the gain adjustment's.
    """

    identity: BoardIdentity | None = None
    adjust: wf.AdjustOutcome | None = None
    captures: dict[float, list] = field(default_factory=dict)
    estimates: dict[float, wf.SpeedEstimate] = field(default_factory=dict)
    reference: Reference | None = None
    design: DesignResult | None = None
    paper_seek: SeekScore | None = None
    seek_trials: list[SeekScore] = field(default_factory=list)
    final_seek: SeekScore | None = None
    sweep: SweepOutcome | None = None
    design_config: DesignConfig | None = None
    identified_k_c: float | None = None

    @property
    def k_c(self) -> float:
        """The compensated actuator gain K_c: the identified plant's (``--identify``), else
        the gain adjustment's (1.0 before either ran)."""
        if self.identified_k_c is not None:
            return float(self.identified_k_c)
        return 1.0 if self.adjust is None else float(self.adjust.result.k_c)


def _state(ctx: RunContext) -> RunState:
    return ctx.state


def _options(ctx: RunContext) -> RunOptions:
    return ctx.options


def _board(ctx: RunContext) -> BoardClient:
    return ctx.plug("link").board


def _cfg(ctx: RunContext) -> DesignConfig:
    """The configuration the steps design and check with: the identified plant's after
    ``--identify``'s sweep, else the operator's."""
    return _state(ctx).design_config or _options(ctx).config


def _plan(ctx: RunContext) -> RunPlan:
    return _options(ctx).plan


def _rec(ctx: RunContext):
    return ctx.plug("recording").recording


# ----------------------------------------------------------------------------------------------
@step("identify")
def identify(ctx: RunContext) -> None:
    """XCP CONNECT done; read the identification block (converters, rates, DSP format)."""
    board = _board(ctx)
    ident = board.identify()
    ctx.set_board(ident.board, ident.firmware)
    _state(ctx).identity = ident
    link = ctx.plug("link").link
    ctx.event("board", f"{ident.board} firmware {ident.firmware} on {link.description}: "
              f"{ident.format.adc_bits}-bit ADCs, loop {ident.loop_rate_hz:.0f} Hz, "
              f"{ident.format.name}",
              ident.to_dict())
    rec = _rec(ctx)
    if rec is not None:
        rec.add_metadata("board", {"link": link.description, **ident.to_dict()})
        if board.board_time_s is not None:
            rec.note_board_time(board.board_time_s)


@step("read_controller")
def read_controller(ctx: RunContext) -> None:
    """Read the controller the board runs back and decode it (never assumed)."""
    board = _board(ctx)
    running = board.running_controller()
    ctx.event("calibration", f"board runs a {running.controller.n_sections}-section controller "
              f"from {running.source} (image CRC-32 {running.crc32:08X})",
              {"source": running.source, "crc32": running.crc32,
               "sections": running.controller.sections.tolist(),
               "shifts": running.controller.shifts.tolist(), "gain": running.controller.gain})


@step("gain_adjustment", measurements=[
    Measurement("gain_adjustment.converged", validator=lambda v: v is True,
                doc="phase matched the nominal loop within the tolerance"),
    Measurement("gain_adjustment.k_c", "1", low=0.25, high=4.0,
                doc="compensated actuator gain K_c = 1/K_delta (plausible range)"),
])
def gain_adjustment(ctx: RunContext) -> None:
    """Loop gain adjustment by sinusoidal injection (paper eq. 5): K_c = 1/K_delta."""
    plan = _plan(ctx)
    out = wf.run_gain_adjustment(_board(ctx), _cfg(ctx), plan.adjust,
                                 rpm=plan.estimate.target_rpm)
    r = out.result
    for i, cap in enumerate(out.captures):
        wf.record_capture(_rec(ctx), cap, f"gain_adjustment_{i + 1}")
    _state(ctx).adjust = out
    ctx.record_section("gain_adjustment", {
        "k_c": r.k_c, "k_delta": r.k_delta, "iterations": len(r.history),
        "frequency_hz": r.freq_hz, "converged": r.converged,
        "nominal_phase_deg": r.nominal_phase_deg,
        "history": [{"gain": s.gain, "phase_error_deg": s.phase_error_deg,
                     "magnitude": abs(s.response)} for s in r.history]})
    ctx.event("calibration", f"K_c = {r.k_c:.4f} after {len(r.history)} injection captures at "
              f"{r.freq_hz:.1f} Hz", {"k_c": r.k_c})
    ctx.measure("gain_adjustment.converged", bool(r.converged))
    ctx.measure("gain_adjustment.k_c", r.k_c)


def sweep_step(settings: SweepSettings | None = None, *, identify: bool = False) -> Step:
    """The ``sweep`` step: the stepped sine on the board, T, S, L and the plant with the
    controller read back, the identification; with ``identify`` the later steps design from
    the identified plant. Writes ``sweep.json``; records ``identification``."""
    from bench.sweep import SweepSettings

    settings = settings or SweepSettings()
    return Step("sweep", lambda ctx: _sweep(ctx, settings, identify), (
        Measurement("sweep.board_time_s", "s", high=settings.budget_s,
                    doc="board time of the stepped sine (settling and records) within its "
                        "budget"),
        Measurement("identification.coherence_min", "1", low=0.9,
                    doc="lowest coherence of the injection and v_m over the sweep: every "
                        "point's response is linear and well above the noise"),
        Measurement("identification.reduced_chi2", "1", high=4.0,
                    doc="chi-square per degree of freedom of the plant fit (about 1.2 when "
                        "the model fits its noise): the model describes the measurement"),
        Measurement("identification.k_c", "1", low=0.25, high=4.0,
                    doc="identified actuator gain over the nominal, K_c (plausible range)"),
    ), doc="Stepped-sine measurement of the closed loop and identification of the plant")


def _sweep(ctx: RunContext, settings: SweepSettings, identify: bool) -> None:
    from dataclasses import replace

    from bench.sweep import identification_section, identified_config, run_sweep, sweep_record

    state = _state(ctx)
    cfg = _options(ctx).config          # the datasheet's: the fit starts there
    if identify and settings.rpm is None:
        settings = replace(settings, rpm=_plan(ctx).estimate.target_rpm)
    out = run_sweep(_board(ctx), cfg, settings, rec=_rec(ctx), k_c=state.k_c)
    state.sweep = out
    section = identification_section(out)
    idn = out.identification
    if identify:
        design_cfg, k_c = identified_config(cfg, idn)
        state.design_config, state.identified_k_c = design_cfg, k_c
        nominal = design_cfg.plant.scaled(k_c)
        section["design"] = {
            "nominal": {"k": nominal.nominal.k, "alpha": nominal.nominal.alpha,
                        "beta": nominal.nominal.beta},
            "bounds": {"k": nominal.bounds.k, "alpha": nominal.bounds.alpha,
                       "beta": nominal.bounds.beta}, "k_c": k_c}
    ctx.write_json("sweep.json", {**sweep_record(out), "identification": section})
    ctx.record_section("identification", section)
    ident = section["identified"]
    ctx.event("calibration", f"sweep: {section['points']} points "
              f"{section['band_hz'][0]:.0f}-{section['band_hz'][1]:.0f} Hz at "
              f"{out.rpm:g} rpm, {out.board_time_s:.2f} s of board time, "
              f"{out.upload_bytes / 1e6:.1f} MB uploaded in {out.wall_s['captures']:.1f} s, "
              f"analysed in {out.wall_s['analysis']:.1f} s",
              {"board_time_s": out.board_time_s, "wall_s": out.wall_s,
               "upload_bytes": out.upload_bytes})
    ctx.event("calibration", f"identified k {ident['k']:.5g}, alpha {ident['alpha']:.5g}, "
              f"beta {ident['beta']:.6g} (K_c {ident['k_c']:.4f}); {idn.mode_test.reason}"
              + ("; the design uses this plant" if identify else ""), ident)
    ctx.measure("sweep.board_time_s", out.board_time_s)
    ctx.measure("identification.coherence_min", section["coherence_min"])
    ctx.measure("identification.reduced_chi2", idn.fit.reduced_chi2)
    ctx.measure("identification.k_c", ident["k_c"])


@step("disturbance_captures")
def disturbance_captures(ctx: RunContext) -> None:
    """Regulate-mode captures of v_m and u_f on several disks at every speed."""
    _state(ctx).captures = wf.disturbance_captures(_board(ctx), _plan(ctx).estimate, _rec(ctx))


@step("estimate", measurements=[
    Measurement("disturbance.fundamental_mm_s", "mm/s", low=0.0,
                doc="estimated fundamental at the design speed (disk average)"),
])
def estimate(ctx: RunContext) -> None:
    """Velocity disturbance estimate (paper eq. 4), DC bias removed, averaged over disks."""
    plan = _plan(ctx).estimate
    state = _state(ctx)
    speeds = wf.estimate_speeds(state.captures, _cfg(ctx), state.k_c, plan,
                                state.identity.loop_rate_hz)
    state.estimates = speeds
    ctx.record_section("disturbance", {f"{rpm:g}": e.section() for rpm, e in speeds.items()})
    target = speeds[plan.target_rpm] if plan.target_rpm in speeds else None
    if target is None:
        raise CheckFailed(f"[estimation] design_rpm {plan.target_rpm:g} is not among the "
                          "measured speeds")
    ctx.write_json("disturbance.json", disturbance_json(speeds, plan.target_rpm, state.k_c))
    ctx.measure("disturbance.fundamental_mm_s", float(target.average.amplitude_m_s[0] * MM_PER_M))


def disturbance_json(speeds: dict, design_rpm: float, k_c: float,
                     reference_m_s: list[float] | None = None) -> dict[str, Any]:
    """The disturbance file ``fineseek design --disturbance`` reads (docs/run.md): the
    harmonics L_min is built on (the envelope over the disks at the design speed), K_c, and
    every speed's averages."""
    d = speeds[design_rpm].average
    out = {"k_c": k_c, "design_rpm": design_rpm,
           "frequency_hz": [float(f) for f in d.frequency_hz],
           "amplitude_m_s": [float(a) for a in d.amplitude_max_m_s],
           "speeds": {f"{rpm:g}": e.section() for rpm, e in speeds.items()}}
    if reference_m_s is not None:
        out["reference_m_s"] = [float(v) for v in reference_m_s]
    return out


@step("reference")
def reference(ctx: RunContext) -> None:
    """Capture the board's seek reference profile (paper Fig. 9) for L_min."""
    from design.lmin import reference_amplitude

    board = _board(ctx)
    plan = _plan(ctx)
    state = _state(ctx)
    ident = state.identity
    rpm = plan.estimate.target_rpm
    seek = plan.seek
    rot = rpm / 60.0
    profile_s = seek_test.profile_duration_s(seek.tracks, ident.track_pitch_m,
                                             seek_test.profile_peak_m_s(seek, board.master))
    samples = int(math.ceil(profile_s * ident.loop_rate_hz)) + 8
    cap = board.capture("seek", samples, channels=("vm", "vr"), seek_tracks=seek.tracks,
                        seek_peak_m_s=seek.peak_velocity_m_s or 0.0, rpm=rpm)
    wf.record_capture(_rec(ctx), cap, "reference")
    vr = cap.si("vr")
    est = state.estimates[rpm]
    window_s = len(est.estimates[0].vd_hat_m_s) / est.estimates[0].rate_hz
    freqs = est.average.frequency_hz
    amp = reference_amplitude(vr, cap.rate_hz, freqs, max(window_s, len(vr) / cap.rate_hz))
    state.reference = Reference(np.arange(len(vr)) / cap.rate_hz, vr, amp, rot)
    ctx.event("calibration", f"reference profile: {seek.tracks} tracks, "
              f"{np.sum(vr) / cap.rate_hz * 1e6:.2f} um, peak {vr.max() * MM_PER_M:.1f} mm/s",
              {"samples": len(vr)})
    data = disturbance_json(state.estimates, rpm, state.k_c, amp.tolist())
    ctx.write_json("disturbance.json", data)


@step("design", measurements=[
    Measurement("controller.robust_gamma_worst", "1", high=1.0,
                doc="worst ||W S||inf over the vertices and samples of the uncertainty box"),
    Measurement("controller.gamma", "1", high=1.0,
                doc="certified gamma of the controller: every stacked channel below it on the "
                    "whole box (eq. 12 holds when it is below one)"),
    Measurement("controller.unmodelled_phase_margin_deg", "deg", low=30.0,
                doc="smallest phase margin with a secondary mode anywhere in the band, the "
                    "delay and the driver pole, over the box ([unmodelled])"),
    Measurement("discrete.quantized_change", "1", low=-0.01, high=0.01,
                doc="relative change of ||W S||inf from the float to the quantized controller"),
    Measurement("discrete.arithmetic_error", "1", high=0.05,
                doc="rms difference of the board's integer arithmetic from its own "
                    "coefficients on a half-LSB multi-tone error"),
])
def design(ctx: RunContext) -> None:
    """L_min (eq. 7), weight fit, robust synthesis (eq. 13), verification, fixed point."""
    from design.pipeline import run_design, weight_from_disturbance

    cfg = _cfg(ctx)
    state = _state(ctx)
    est = state.estimates[_plan(ctx).estimate.target_rpm]
    if _options(ctx).weight_from_config:
        weight = cfg.weight_tf()
        if weight is None:
            raise CheckFailed("--weight-from-config: the configuration has no [weight]")
    else:
        reference = state.reference
        rate = 1.0 / float(reference.time_s[1] - reference.time_s[0])
        weight = weight_from_disturbance(
            cfg, est.average.frequency_hz, est.average.amplitude_max_m_s,
            reference.amplitude_m_s, profile_m_s=reference.vr_m_s, rate_hz=rate,
            window_s=len(reference.vr_m_s) / rate + _plan(ctx).seek.arrival_s)
    with progress.spinner("robust synthesis"):
        result = run_design(cfg, weight=weight, k_c=state.k_c, fmt=state.identity.format)
    state.design = result
    data = result.to_dict()
    ctx.write_json("design.json", data)
    from bench.exchange import write_design_mat

    sweep = state.sweep
    write_design_mat(ctx.path("design.mat"), data,
                     identification=None if sweep is None else sweep.identification,
                     sweep=None if sweep is None else sweep.result)
    c = data["controller"]
    ctx.record_section("weight", data["weight"])
    ctx.record_section("controller", {k: c[k] for k in (
        "num", "den", "order", "gamma", "lambda", "robust_gamma_worst", "crossover_hz",
        "phase_margin_deg", "gain_margin_db", "peak_controller_gain")})
    from bench.summary import discrete_section

    q = data["discrete"]
    ctx.record_section("discrete", {**discrete_section(
        q["rate_hz"], q["format"]["name"], q["sections"], q["shifts"], q["gain"]),
        "prewarp_hz": q["prewarp_hz"], "method": q["method"],
        "margin_bits": data["quantized_check"]["margin_bits"]})
    ctx.measure("controller.robust_gamma_worst", c["robust_gamma_worst"])
    ctx.measure("controller.gamma", c["gamma"])
    um = data["unmodelled"]
    if um is not None:
        ctx.measure("controller.unmodelled_phase_margin_deg",
                    um["worst_phase_margin_deg"] if um["stable"] else -180.0)
    ctx.measure("discrete.quantized_change", data["quantized_check"]["relative_change"])
    ctx.measure("discrete.arithmetic_error", data["quantized_check"]["arithmetic_error"])


def _image_of(ctx: RunContext, quantized) -> bytes:
    from protocol import image

    return image.pack(quantized, _state(ctx).identity.loop_rate_hz)


@step("paper_controller")
def paper_controller(ctx: RunContext) -> None:
    """The paper's controller (16) on the same board and disk, for comparison (RAM only)."""
    import control

    from design.discretize import tustin
    from design.fixedpoint import realize

    state = _state(ctx)
    fmt = state.identity.format
    c16 = control.tf(*PAPER_CONTROLLER)
    d = tustin(c16, fmt.loop_rate_hz, prewarp_hz=350.0)
    real = realize(d.zeros, d.poles, d.gain, fmt)
    data = _image_of(ctx, real.controller)
    board = _board(ctx)
    plan = _plan(ctx)
    # the board gets nothing the interlocks refuse, a published controller included: (16) was
    # designed for the paper's drive, not necessarily this one
    from bench.interlocks import InterlockError, run_interlocks

    try:
        run_interlocks(data, fmt, _cfg(ctx).plant.scaled(state.k_c),
                       checks=("image", "stability"))
    except InterlockError as exc:
        ctx.event("calibration", f"paper's controller (16) not tried on this board: {exc}")
        return
    board.load_working_image(data)
    with restoring(board.restore_reference_page, "restore the reference page"):
        score, _ = seek_test.run_seek(board, plan.seek, rpm=plan.estimate.target_rpm,
                                      rec=_rec(ctx), name="seek_paper16")
    state.paper_seek = score
    # for comparison only: its verdict is reported, it does not decide the run
    ctx.event("calibration", f"paper's controller (16): {score.describe()}", score.section())


def _seek_verdict(ctx: RunContext) -> Callable[[Any], SeekVerdict]:
    """The seek test handed to the flash procedure (RAM trial and health check); each one's
    figures are the flash step's ``flash.seek.*`` measurements (the last one stays)."""

    def run(_master: Any) -> SeekVerdict:
        plan = _plan(ctx)
        trials = _state(ctx).seek_trials
        score, _ = seek_test.run_seek(_board(ctx), plan.seek, rpm=plan.estimate.target_rpm,
                                      rec=_rec(ctx), name=f"seek_trial_{len(trials) + 1}")
        trials.append(score)
        seek_test.record_measurements(ctx, score, prefix=FLASH_SEEK)
        return seek_test.flash_verdict(score)

    return run


#: Area of the measurements of the flash procedure's seek tests.
FLASH_SEEK = "flash.seek"


def flash_step(plan: RunPlan) -> Step:
    """The ``flash`` step, its seek tests declared with the plan's limits."""
    return Step("flash", _flash, (
        Measurement("flash.verified", validator=lambda v: v is True,
                    doc="board and host CRC-32 agree after the bank switch and reset"),
        *seek_test.measurements(plan.seek, prefix=FLASH_SEEK,
                                which="last seek test of the flash procedure (RAM trial, "
                                      "or the health check after the reset)")))


def _flash(ctx: RunContext) -> None:
    """Interlocks, RAM trial with a seek test, inactive bank, CRC verify, switch, reset."""
    from bench.exchange import cal_address, image_files
    from bench.flashing import flash as flash_image

    state = _state(ctx)
    data = _image_of(ctx, state.design.realization.controller)
    atomic_write(ctx.path("coefficients.img"), data)
    link = ctx.plug("link").link
    address = cal_address(link.master.memory_map)
    image_files(ctx.out_dir, data, address)       # coefficients.hex, coefficients.s19
    rec = _rec(ctx)
    if rec is not None:
        rec.add_attachment("coefficients.img", data)
        rec.add_metadata("calibration", {"address": f"0x{address:08X}",
                                         "image_bytes": str(len(data))})
    cfg = _cfg(ctx)
    plan = _plan(ctx)
    spec = seek_test.interlock_spec(plan.seek, link.master, cfg.implementation.current_limit_a)
    out = flash_image(link.master, data, _seek_verdict(ctx),
                      ram_only=_options(ctx).ram_only,
                      plant=cfg.plant.scaled(state.k_c), seek=spec,
                      on_event=lambda kind, msg, d: ctx.event(kind, msg, d),
                      reconnect=link.reconnect, ident=_board(ctx).identify())
    ctx.record_section("flash", {**out.summary(), "steps": list(out.steps),
                                 "resumed": out.resumed, "reverted": out.reverted})
    ctx.measure("flash.verified", bool(out.verified))


def final_seek_step(plan: RunPlan) -> Step:
    """The ``final_seek`` step, its figures declared with the plan's limits."""
    return Step("final_seek", _final_seek, seek_test.measurements(
        plan.seek, which="final seek test, on the controller the board runs after the flash "
                         "step (booted from flash; the RAM page with --ram-only)"))


def _final_seek(ctx: RunContext) -> None:
    """Seek test on the controller the board booted from flash (the RAM page with
    ``--ram-only``), paper Fig. 11."""
    plan = _plan(ctx)
    score, _ = seek_test.run_seek(_board(ctx), plan.seek, rpm=plan.estimate.target_rpm,
                                  rec=_rec(ctx), name="seek_final")
    _state(ctx).final_seek = score
    ctx.record_section("seek", score.section())
    seek_test.record_measurements(ctx, score)
    if not score.passed:
        raise CheckFailed(f"seek test {score.verdict()}")


# -- teardown ------------------------------------------------------------------------------------
@step("safe_mode")
def safe_mode(ctx: RunContext) -> None:
    """Leave the board parked: loop open (idle) for whatever runs next."""
    try:
        _board(ctx).set_idle()
        ctx.event("calibration", "board left in idle mode (loop open)")
    except Exception as exc:  # the link may be what failed; the other teardown steps go on
        ctx.event("warning", f"could not set the board idle: {exc}")


@step("figures")
def figures(ctx: RunContext) -> None:
    """The report's figures (paper Figs. 7-11, Bode with the uncertainty band, ...)."""
    from bench import run_figures

    run_figures.draw_all(ctx)


@step("seek_comparison")
def seek_comparison(ctx: RunContext) -> None:
    """The designed loop beside the paper's controller (16) on the same board and disk."""
    paper = _state(ctx).paper_seek
    if paper is None:
        return
    source, designed = designed_seek(ctx)
    ctx.record_section("seek_comparison", {
        "designed": None if designed is None else {**designed.section(), "source": source},
        "paper": paper.section()})


def designed_seek(ctx: RunContext) -> tuple[str | None, seek_test.SeekScore | None]:
    """``(source, score)`` of the designed controller's latest seek test: the final seek, else
    the last seek of the flash procedure (RAM trial or health check); ``(None, None)`` if
    none ran."""
    state = _state(ctx)
    if state.final_seek is not None:
        return "final_seek", state.final_seek
    trials = state.seek_trials
    if trials:
        return "flash", trials[-1]
    return None, None


def build_steps(plan: RunPlan, *, identify_plant: bool = False,
                sweep: SweepSettings | None = None) -> tuple[Step, ...]:
    """The run's steps, in order (docs/run.md), the seek tests declared with ``plan``'s
    limits; with ``identify_plant`` the stepped sine and the identified plant take the gain
    adjustment's place (``--identify``)."""
    measure = sweep_step(sweep, identify=True) if identify_plant else gain_adjustment
    return (identify, read_controller, measure, disturbance_captures, estimate,
            reference, design, paper_controller, flash_step(plan), final_seek_step(plan))


def sweep_steps(settings: SweepSettings | None = None) -> tuple[Step, ...]:
    """The steps of ``fineseek sweep``: identify, read the controller back, the sweep."""
    return (identify, read_controller, sweep_step(settings))


#: Always run, whatever happened.
TEARDOWN = (safe_mode, seek_comparison, figures)
#: ``fineseek sweep``'s: the figures (the loop is left as the sweep found it)
TEARDOWN_SWEEP = (figures,)
