"""Seek simulation against an independent linear simulation, and the design CLI end to end."""

import argparse
import json

import control
import numpy as np
import pytest

from design.discretize import tustin
from design.fixedpoint import BoardFormat, realize
from design.seek_sim import raised_cosine_profile, simulate_seek

FMT = BoardFormat()
PAPER_C = control.tf([1.9e5, 6.7e9, 2.3e13, 1.1e16], [1, 1.5e5, 3.3e9, 1.6e13, 5.6e15])
WC = 2 * np.pi * 50e3
TRUE_PLANT = control.tf([2.5 * 918.4 * WC, 0], np.polymul([1, 420, 179000], [1, WC]))


def test_profile_moves_exactly_the_tracks():
    v = raised_cosine_profile(200, 0.74e-6, 0.06, FMT.loop_rate_hz)
    assert v.sum() / FMT.loop_rate_hz == pytest.approx(200 * 0.74e-6, rel=1e-12)
    assert v.max() == pytest.approx(0.06, rel=1e-3)


def test_seek_error_matches_the_linear_discrete_loop_within_adc_quantization():
    d = tustin(PAPER_C, FMT.loop_rate_hz, prewarp_hz=600.0)
    q = realize(d.zeros, d.poles, d.gain, FMT).controller
    prof = raised_cosine_profile(20, 0.74e-6, 0.006, FMT.loop_rate_hz)  # small: no clipping
    res = simulate_seek(TRUE_PLANT, q, prof, current_limit_a=10.0, arrival_s=2e-3)
    # independent: python-control's continuous loop with the 1.5 ticks of sampling lag (ZOH
    # and computation delay) as a first-order Pade delay, float controller, no ADC
    lag = control.tf(*control.pade(1.5 * FMT.sample_time_s, 1))
    s = control.feedback(control.tf([1.0], [1.0]), PAPER_C * TRUE_PLANT * lag)
    _, e_ref = control.forced_response(s, T=res.time_s, U=res.reference_m_s)
    # ADC quantization (0.1 mm/s LSB) enters as a bounded error through T
    assert np.max(np.abs(res.error_m_s - e_ref)) < 3 * FMT.vm_lsb_m_s
    assert res.saturated_ticks == 0


def test_current_limit_clips_the_drive():
    d = tustin(PAPER_C, FMT.loop_rate_hz, prewarp_hz=600.0)
    q = realize(d.zeros, d.poles, d.gain, FMT).controller
    prof = raised_cosine_profile(200, 0.74e-6, 0.06, FMT.loop_rate_hz)
    res = simulate_seek(TRUE_PLANT, q, prof, current_limit_a=0.05)
    assert res.peak_current_a == pytest.approx(0.05)
    assert res.saturated_ticks > 0


def test_design_cli_writes_the_documented_json(tmp_path):
    from bench.commands import design as cmd

    p = argparse.ArgumentParser()
    cmd.register(p.add_subparsers())
    out = tmp_path / "design.json"
    from design.config import DEFAULT_CONFIG_PATH

    args = p.parse_args(["design", "--config", str(DEFAULT_CONFIG_PATH), "--out", str(out)])
    assert args.func(args) == 0
    data = json.loads(out.read_text())
    c = data["controller"]
    for key in ("num", "den", "order", "gamma", "lambda", "robust_gamma_worst", "crossover_hz"):
        assert key in c
    assert c["robust_gamma_worst"] < 1.0
    qc = data["quantized_check"]
    assert qc["spectral_radius"] < 1.0
    assert abs(qc["relative_change"]) < 0.01
    # the integers reproduce the controller at its crossover, in code units
    import scipy.signal as sig

    sos = np.array(data["discrete"]["sections"], dtype=float) / 2**29
    full = np.zeros((sos.shape[0], 6))
    full[:, 0:3] = sos[:, 0:3] * 2.0 ** np.array(data["discrete"]["shifts"])[:, None]
    full[:, 3] = 1.0
    full[:, 4:6] = sos[:, 3:5]
    f = c["crossover_hz"][-1]
    _, h = sig.sosfreqz(full, worN=[2 * np.pi * f / FMT.loop_rate_hz])
    h_code = h[0] * data["discrete"]["gain"] / 2**16
    h_phys = np.polyval(c["num"], 2j * np.pi * f) / np.polyval(c["den"], 2j * np.pi * f)
    assert abs(h_code / (h_phys * FMT.code_per_phys) - 1) < 1e-3


def test_harsh_disk_designed_by_the_pipeline_seeks_within_the_tolerance():
    """12X, 10 um eccentricity (7.54 mm/s at the fundamental): the pipeline's controller, on
    the gain-adjusted plant with the sled's lens-shift compensation (what the seek test on the
    board sees), arrives within the 1.0 mm/s tolerance and follows the track within v_emx at
    every harmonic; the paper's controller (16) on the same disk does not."""
    from design.config import DesignConfig
    from design.estimation import Harmonics, fit_sinusoids
    from design.pipeline import run_design, weight_from_disturbance
    from design.seek_sim import harmonic_disturbance, seek_plant

    cfg = DesignConfig.default()
    k_c = 1.6
    amps = np.array([7.54, 0.53, 0.37, 0.28, 0.22, 0.19, 0.16, 0.14]) * 1e-3
    f = 120.0 * np.arange(1, 9)
    result = run_design(cfg, weight=weight_from_disturbance(cfg, f, amps), k_c=k_c)
    rate = FMT.loop_rate_hz
    prof = raised_cosine_profile(200, 0.74e-6, 0.015, rate)
    h = Harmonics(np.arange(1, 9), f, amps, np.random.default_rng(0).uniform(0, 6.28, 8))
    lead = 0.05
    vd = harmonic_disturbance(h, int(lead * rate) + prof.size + int(1e-3 * rate), rate)
    plant = seek_plant(cfg.plant, k_c, sled_time_constant_s=1e-3)
    paper = realize(*_paper_zpk(), FMT).controller

    def follow_error(res):
        # four whole rotations of track-following before the seek, after the loop settled
        win = res.error_m_s[int(lead * rate) - int(4 * rate / 120.0):int(lead * rate)]
        ph, _ = fit_sinusoids(win, rate, f)
        return np.abs(ph)

    ours = simulate_seek(plant, result.realization.controller, prof, vd, 0.5, 2.5,
                         arrival_s=1e-3, lead_s=lead)
    theirs = simulate_seek(plant, paper, prof, vd, 0.5, 2.5, arrival_s=1e-3, lead_s=lead)
    assert ours.residual_m_s <= 1.0e-3
    assert np.max(follow_error(ours)) <= cfg.v_emx_m_s
    assert ours.peak_current_a < 0.5
    assert follow_error(theirs)[0] > 3 * cfg.v_emx_m_s          # ~1.2 mm/s left at 120 Hz


def _paper_zpk():
    d = tustin(PAPER_C, FMT.loop_rate_hz, prewarp_hz=350.0)
    return d.zeros, d.poles, d.gain
