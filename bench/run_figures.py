"""The figures of a run, drawn from what the steps left in ``ctx.state`` (a
:class:`bench.run_steps.RunState`; bench.plots does the drawing). A figure whose data a step
did not produce (the run stopped early) is skipped."""

from __future__ import annotations

import logging

import numpy as np

from bench import plots

log = logging.getLogger(__name__)


def _disturbance(ctx, out) -> None:
    est = ctx.state.estimates
    if not est:
        return
    spectra = {rpm: (e.average.freq_hz, e.average.spectrum_m_s) for rpm, e in est.items()}
    harmonics = {rpm: (e.average.frequency_hz, e.average.amplitude_m_s) for rpm, e in est.items()}
    plots.plot_disturbance_spectra(out / "disturbance_spectra.png", spectra, harmonics,
                                   disks={rpm: e.average.count for rpm, e in est.items()})


def _reference(ctx, out) -> None:
    ref = ctx.state.reference
    if ref is None:
        return
    plots.plot_reference_profile(out / "reference_profile.png", ref.time_s, ref.vr_m_s,
                                 tracks=abs(ctx.options.plan.seek.tracks),
                                 track_pitch_m=ctx.state.identity.track_pitch_m)


def _loop_plants(ctx):
    cfg = ctx.options.config
    plant = cfg.plant.scaled(ctx.state.k_c)
    members = [plant.nominal, *plant.vertices(), *plant.samples(16, seed=1)]
    return [plant.tf(actuator=a, driver=True) for a in members]


def _design(ctx, out) -> None:
    result = ctx.state.design
    if result is None:
        return
    from design.lmin import minimum_loop_gain

    est = ctx.state.estimates[ctx.options.plan.estimate.target_rpm]
    cfg = ctx.options.config
    req = minimum_loop_gain(est.average.frequency_hz, est.average.amplitude_max_m_s,
                            cfg.v_emx_m_s, ctx.state.reference.amplitude_m_s)
    f = np.logspace(0, np.log10(2e4), 600)
    w = result.weight(2j * np.pi * f)
    controller = result.synthesis.controller
    loops = plots.loop_responses(controller, _loop_plants(ctx), f)
    rot = sorted(rpm / 60.0 for rpm in ctx.state.estimates)
    plots.plot_lmin_weight(out / "lmin_weight.png", req.freq_hz, req.l_min,
                           result.weight(2j * np.pi * req.freq_hz), rotation_hz=rot)
    plots.plot_loop_bode(out / "loop_bode.png", f, loops, weight=w)


def _adjust(ctx, out) -> None:
    adj = ctx.state.adjust
    if adj is None:
        return
    h = adj.result.history
    plots.plot_gain_adjustment(out / "gain_adjustment.png", [s.phase_error_deg for s in h],
                               [s.gain for s in h], tolerance_deg=ctx.options.plan.adjust
                               .tolerance_deg, frequency_hz=adj.result.freq_hz)


def _seek(ctx, out) -> None:
    from bench.run_steps import designed_seek

    source, score = designed_seek(ctx)
    if score is not None:
        title = "Final seek test" if source == "final_seek" else \
            "Seek test of the flash procedure"
        plots.plot_seek(out / "seek.png", score, title=title)
    paper = ctx.state.paper_seek
    if paper is not None:
        scores = {} if score is None else {"designed controller": score}
        scores["paper's controller (16)"] = paper
        plots.plot_seek_comparison(out / "seek_comparison.png", scores)


FIGURES = (_adjust, _disturbance, _reference, _design, _seek)


def draw_all(ctx) -> None:
    """Draw every figure the run has data for into ``ctx.figures_dir``."""
    out = ctx.figures_dir
    for draw in FIGURES:
        try:
            draw(ctx, out)
        except plots.PlotError as exc:
            ctx.event("warning", f"figure {draw.__name__.strip('_')} not drawn: {exc}")
