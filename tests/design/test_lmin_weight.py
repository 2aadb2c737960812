"""L_min (eq. 7) and the weight fit, compared with the paper's eq. (15)."""

import control
import numpy as np
import pytest

from design.errors import DesignError
from design.lmin import minimum_loop_gain, reference_amplitude
from design.weight_fit import fit_weight, objective_band, weight_objective

W15 = control.tf([2.7e3, 4.24e5, 1.07e7], [1, 942.5, 2.84e5, 2.68e7])
V_EMX = 1e-3 / 3
F_H = 120.0 * np.arange(1, 9)


def test_lmin_is_the_worst_case_over_the_relative_phase():
    vd = np.array([1e-3, 5e-4])
    vr = np.array([2e-4, 3e-4])
    req = minimum_loop_gain(F_H[:2], vd, V_EMX, vr)
    phases = np.linspace(0, 2 * np.pi, 721)
    worst = [np.max(np.abs(vr[i] * np.exp(1j * phases) - vd[i])) / V_EMX for i in range(2)]
    assert np.allclose(req.l_min, worst, rtol=1e-5)


def test_reference_amplitude_of_a_sine_burst_is_its_amplitude():
    rate = 50e3
    t = np.arange(int(0.1 * rate)) / rate
    vr = 2e-3 * np.sin(2 * np.pi * 120.0 * t)  # 12 whole periods in the 0.1 s window
    assert reference_amplitude(vr, rate, [120.0], 0.1)[0] == pytest.approx(2e-3, rel=1e-3)


def test_fit_covers_lmin_and_is_no_larger_than_the_papers_weight():
    # disk harmonics built so that W15 sits 5 % above L_min (as the emulator's default disk)
    vd = V_EMX * np.abs(W15(2j * np.pi * F_H)) / 1.05
    req = minimum_loop_gain(F_H, vd, V_EMX)
    fit = fit_weight(req, margin=0.05, max_order=4)
    pts = req.mattering(0.5)
    w = np.abs(fit.weight(2j * np.pi * pts.freq_hz))
    assert np.all(w >= 1.05 * pts.l_min * (1 - 1e-6))
    assert np.all(np.real(control.poles(fit.weight)) < 0)
    assert np.all(np.real(control.zeros(fit.weight)) < 0)
    assert abs(fit.weight(0)) <= 0.5
    # rolls off: relative degree one, below 1 a decade above the last point that matters
    assert len(fit.weight.den[0][0]) - len(fit.weight.num[0][0]) == 1
    assert abs(fit.weight(2j * np.pi * 10 * pts.freq_hz.max())) < 1.0
    # W15 is feasible for the same problem, so the optimum is at most as large
    lo, hi = objective_band(pts)
    assert fit.objective <= weight_objective(W15, lo, hi) + 1e-6


def test_a_requirement_no_low_order_weight_reaches_is_refused():
    req = minimum_loop_gain([1.0, 2.0], [1.0, 1.0], V_EMX)  # 3000 x gain at 1 Hz
    with pytest.raises(DesignError, match="no weight"):
        fit_weight(req, max_order=2)


def test_the_fit_keeps_its_roots_apart_so_the_controller_is_realizable():
    # drive 9 of the seed-1 population (3600 rpm, 6.2 mm/s at the fundamental): unconstrained,
    # the fit let three poles meet near 250 rad/s and the controller inherited a near-double
    # pole at z = 0.99957 that no order of Q2.29 sections held within 1 % of ||W S||
    from design import DesignConfig
    from design.pipeline import run_design
    from design.population import draw_drives, weight_for

    cfg = DesignConfig.default()
    drive = draw_drives(10, 1, cfg)[9]
    weight = weight_for(drive, cfg)
    # the controller carries W's poles: the fit's real ones (a harmonic peak's pair is lightly
    # damped, zeta < 0.9) stay a factor 1.5 apart
    poles = control.poles(weight)
    base = np.sort(np.abs(poles[-poles.real > 0.9 * np.abs(poles)]))
    assert base.size >= 2 and np.all(base[1:] / base[:-1] >= 1.5 * (1 - 1e-6)), base
    result = run_design(cfg, weight=weight, k_c=drive.gain)
    assert result.ws_quantized == pytest.approx(result.ws_float, rel=0.01)
