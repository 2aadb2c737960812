"""Tustin by roots and the board's discrete loop, checked against scipy and python-control."""

import control
import numpy as np
import pytest
import scipy.signal as sig
from scipy.optimize import brentq

from design.discretize import tustin
from design.fixedpoint import BoardFormat, realize
from design.loop import DiscreteLoop, discrete_plant, weighted_sensitivity_peak

FMT = BoardFormat()
PAPER_C = control.tf([1.9e5, 6.7e9, 2.3e13, 1.1e16], [1, 1.5e5, 3.3e9, 1.6e13, 5.6e15])
PAPER_W = control.tf([2.7e3, 4.24e5, 1.07e7], [1, 942.5, 2.84e5, 2.68e7])
WC = 2 * np.pi * 50e3
TRUE_PLANT = control.tf([2.5 * 918.4 * WC, 0], np.polymul([1, 420, 179000], [1, WC]))


def test_tustin_matches_scipy_bilinear_on_a_well_conditioned_case():
    c = control.tf([3.0, 3000.0], [1.0, 200.0, 4e6])
    rate = 20e3
    d = tustin(c, rate)
    num, den = sig.bilinear([3.0, 3000.0], [1.0, 200.0, 4e6], fs=rate)
    f = np.array([10.0, 300.0, 2000.0])
    w = 2 * np.pi * f / rate
    _, h_ref = sig.freqz(num, den, worN=w)
    assert np.allclose(d.freqresp(f), h_ref, rtol=1e-9)


def test_prewarp_makes_discrete_and_continuous_agree_at_that_frequency():
    d = tustin(PAPER_C, 50e3, prewarp_hz=5000.0)  # low rate so that warping is visible
    f = np.array([5000.0])
    exact = PAPER_C(2j * np.pi * f)
    assert abs(d.freqresp(f)[0] / exact[0] - 1) < 1e-9
    plain = tustin(PAPER_C, 50e3)
    assert abs(plain.freqresp(f)[0] / exact[0] - 1) > 1e-3


def test_discrete_plant_is_zoh_with_the_computation_delay():
    g = discrete_plant(TRUE_PLANT, FMT)
    # Step response of the sampled plant = continuous step response at the sample instants,
    # shifted by the delay.
    n = 2000
    t = np.arange(n) / FMT.loop_rate_hz
    _, yc = control.step_response(TRUE_PLANT, t)
    _, yd = control.step_response(g, t)
    assert np.allclose(yd[1:], yc[:-1], atol=1e-6 * np.max(np.abs(yc)))
    assert yd[0] == 0.0


def test_loop_response_is_the_continuous_loop_with_one_and_a_half_ticks_of_lag():
    # Far below the sample rate, Tustin + ZOH + one tick of delay is the continuous loop
    # times exp(-j w 1.5 T) (ZOH: half a tick; computation: one tick).
    d = tustin(PAPER_C, FMT.loop_rate_hz, prewarp_hz=600.0)
    lp = DiscreteLoop(TRUE_PLANT, d, FMT)
    f = np.array([5.0, 50.0, 400.0, 3000.0])
    w = 2 * np.pi * f
    expected = PAPER_C(1j * w) * TRUE_PLANT(1j * w) * np.exp(-1j * w * 1.5 / FMT.loop_rate_hz)
    assert np.allclose(lp.loop(f), expected, rtol=2e-4)


def test_margins_match_python_control_up_to_the_sampling_lag():
    d = tustin(PAPER_C, FMT.loop_rate_hz, prewarp_hz=600.0)
    lp = DiscreteLoop(TRUE_PLANT, d, FMT)
    m = lp.margins()
    _, _, _, _, wgc, _ = control.stability_margins(TRUE_PLANT * PAPER_C)
    # |L| = 1 is crossed twice (the plant's zero at s = 0 makes L(0) = 0); python-control
    # reports the low one, where the phase is near +90 deg.
    assert m.crossover_hz[0] == pytest.approx(wgc / (2 * np.pi), rel=2e-3)
    # the upper crossover, where |L| really falls through 1: solve |L(jw)| = 1 independently
    w_up = brentq(lambda w: abs(PAPER_C(1j * w) * TRUE_PLANT(1j * w)) - 1.0, 2e3, 2e4)
    assert m.crossover_hz[-1] == pytest.approx(w_up / (2 * np.pi), rel=2e-3)
    pm_cont = 180.0 + np.degrees(np.angle(PAPER_C(1j * w_up) * TRUE_PLANT(1j * w_up)))
    lag = np.degrees(w_up * 1.5 / FMT.loop_rate_hz)
    assert m.phase_margin_deg == pytest.approx(pm_cont - lag, abs=0.05)
    assert lp.is_stable()


def test_quantized_loop_is_within_one_percent_of_the_float_design():
    d = tustin(PAPER_C, FMT.loop_rate_hz, prewarp_hz=600.0)
    q = realize(d.zeros, d.poles, d.gain, FMT).controller
    float_peak, _ = weighted_sensitivity_peak(DiscreteLoop(TRUE_PLANT, d, FMT), PAPER_W)
    loop_q = DiscreteLoop(TRUE_PLANT, q, FMT)
    q_peak, _ = weighted_sensitivity_peak(loop_q, PAPER_W)
    assert loop_q.is_stable()
    assert abs(q_peak / float_peak - 1) < 0.01


def test_unstable_loop_is_reported_unstable():
    d = tustin(PAPER_C * 400.0, FMT.loop_rate_hz)
    assert not DiscreteLoop(TRUE_PLANT, d, FMT).is_stable()
