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
    cfg = getattr(ctx.state, "design_config", None) or ctx.options.config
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


def sweep_models(out, f_hz: np.ndarray) -> dict:
    """``{label: (f_hz, G, L)}`` of the identified plant and the datasheet plant (k scaled by
    the identified K_c), each with the controller the board ran during the sweep."""
    from design.identify import plant_model_response
    from design.sweep import controller_response

    idn = out.identification
    nominal = out.nominal
    fmt = out.controller.fmt
    c = controller_response(out.controller, f_hz, fmt.loop_rate_hz)
    models = {}
    for label, actuator, mode in (
            ("identified model", idn.fit.actuator, idn.fit.mode),
            ("datasheet model (k x K_c)", nominal.nominal.scaled(idn.k_c.value), None)):
        g = plant_model_response(f_hz, actuator, nominal.kv, nominal.driver_cutoff_hz, fmt,
                                 mode)
        models[label] = (f_hz, g, c * g)
    return models


def draw_sweep(path, out, margins: dict) -> None:
    """The sweep's Bode figure (``figures/sweep_bode.png``) from a :class:`SweepOutcome`."""
    r = out.result
    f = np.geomspace(r.freq_hz[0] / 1.4, r.freq_hz[-1] * 1.2, 500)
    labels = {"measured": "measured", "model": "identified model",
              "datasheet": "datasheet model (k x K_c)"}
    at_points = sweep_models(out, r.freq_hz)
    plots.plot_sweep_bode(path, r.freq_hz, r.G, r.G_std, r.L, r.L_std,
                          models=sweep_models(out, f),
                          deviation={k: v[1] for k, v in at_points.items()},
                          margins={labels[k]: v for k, v in margins.items() if k in labels},
                          title=f"The loop as measured: {r.freq_hz.size} points at "
                                f"{out.rpm:g} rpm with the board's controller "
                                f"({out.controller_source})")


def _sweep(ctx, out) -> None:
    sweep = getattr(ctx.state, "sweep", None)
    if sweep is None:
        return
    from bench.sweep import identification_section

    draw_sweep(out / "sweep_bode.png", sweep, identification_section(sweep)["margins"])


FIGURES = (_adjust, _sweep, _disturbance, _reference, _design, _seek)


def draw_all(ctx) -> None:
    """Draw every figure the run has data for into ``ctx.figures_dir``."""
    out = ctx.figures_dir
    for draw in FIGURES:
        try:
            draw(ctx, out)
        except plots.PlotError as exc:
            ctx.event("warning", f"figure {draw.__name__.strip('_')} not drawn: {exc}")
