"""The integer realization runs what the float design asks, within the quantization bound,
and never overflows for the inputs it was sized for."""

import control
import numpy as np
import pytest
import scipy.signal as sig

from design.discretize import tustin
from design.fixedpoint import (
    BoardFormat,
    FixedPointError,
    QuantizedController,
    error_input,
    realize,
    run_cascade,
)

FMT = BoardFormat()
# The paper's controller, eq. (16), V per m/s.
PAPER_C = control.tf([1.9e5, 6.7e9, 2.3e13, 1.1e16], [1, 1.5e5, 3.3e9, 1.6e13, 5.6e15])


@pytest.fixture(scope="module")
def paper_realization():
    d = tustin(PAPER_C, FMT.loop_rate_hz, prewarp_hz=600.0)
    return d, realize(d.zeros, d.poles, d.gain, FMT)


def test_code_scaling_matches_the_format_document():
    # docs/dsp_format.md: one V/(m/s) of C_phys is 12.8 DAC LSB per v_m-ADC LSB
    assert FMT.code_per_phys == pytest.approx((0.2 / 2048) / (0.25 / 32768))
    assert FMT.code_per_phys == pytest.approx(12.8)


def test_quantized_response_follows_the_float_design(paper_realization):
    d, r = paper_realization
    f = np.geomspace(1.0, 200e3, 400)
    zs = np.exp(2j * np.pi * f / FMT.loop_rate_hz)
    _, h_float = sig.freqz_zpk(d.zeros, d.poles, d.gain, worN=2 * np.pi * f / FMT.loop_rate_hz)
    _, h_q = sig.sosfreqz(r.controller.sos_phys(), worN=2 * np.pi * f / FMT.loop_rate_hz)
    assert zs.shape == h_q.shape
    # Rounding a1, a2 by 2^-30 moves A(1) = (1 - p1)(1 - p2) ~ 1e-5 by a few 1e-5 relative:
    # the low-frequency gain may move by that, nothing more.
    assert np.max(np.abs(h_q / h_float - 1.0)) < 1e-3
    assert r.controller.n_sections == 2


def test_a_zero_outside_the_unit_circle_keeps_the_gain_register_positive():
    # the paper's controller times (1 - s / w0) / (1 + s / w0), w0 = 2 pi 37 kHz: a zero in
    # the right half plane far above the crossover makes the zpk gain of its section negative
    w0 = 2 * np.pi * 37e3
    c = PAPER_C * control.tf([-1 / w0, 1], [1 / w0, 1])
    d = tustin(c, FMT.loop_rate_hz, prewarp_hz=600.0)
    assert d.gain < 0 and np.any(np.abs(d.zeros) > 1)
    q = realize(d.zeros, d.poles, d.gain, FMT).controller
    assert q.gain > 0
    w = 2 * np.pi * np.geomspace(1.0, 200e3, 400) / FMT.loop_rate_hz
    _, h_float = sig.freqz_zpk(d.zeros, d.poles, d.gain, worN=w)
    _, h_q = sig.sosfreqz(q.sos_phys(), worN=w)
    assert np.max(np.abs(h_q / h_float - 1.0)) < 1e-3   # the sign went into a numerator


def _rounding_bound(q: QuantizedController) -> float:
    """Independent bound on |integer - exact| at the DAC, in DAC LSB: 1/2 LSB at the output
    plus each section's output rounding (<= 2^-17 LSB, plus 2^-45 for a negative shift's
    floor), which a DF1 section feeds back through its own 1/A_i(z), carried to the output by
    the l1 norm of that recursion, the remaining sections and the gain."""
    sos = q.sos_code()
    g = q.gain / 2.0**16
    sos[0, 0:3] /= g
    imp = np.zeros(40000)
    imp[0] = 1.0
    bound = 0.5
    for i in range(q.n_sections):
        recursion = np.array([[1.0, 0.0, 0.0, 1.0, sos[i, 4], sos[i, 5]]])
        h = sig.sosfilt(np.vstack([recursion, sos[i + 1:]]), imp)
        bound += (2.0**-17 + 2.0**-45) * np.sum(np.abs(h)) * abs(g)
    return bound


def test_integer_cascade_agrees_with_sosfilt_within_the_rounding_bound(paper_realization):
    _, r = paper_realization
    q = r.controller
    rng = np.random.default_rng(3)
    n = 12000
    t = np.arange(n) / FMT.loop_rate_hz
    vm = np.round(300 * np.sin(2 * np.pi * 700 * t) + rng.normal(0, 40, n)).astype(np.int64)
    e = error_input(vm, fmt=FMT)
    dac, state = run_cascade(q, e)
    exact = sig.sosfilt(q.sos_code(), e / 2.0**16)
    err = np.max(np.abs(dac - exact))
    assert state.saturations == 0
    assert err <= _rounding_bound(q)
    assert err >= 0.3  # the output rounding is really there (the check can fail)


def test_worst_case_input_reaches_the_l1_bound_without_overflow(paper_realization):
    _, r = paper_realization
    q = r.controller
    # The input that maximizes the last section's output: sign of its time-reversed impulse
    # response at the sized amplitude.
    sos = q.sos_code()
    sos[0, 0:3] /= q.gain / 2.0**16
    imp = np.zeros(30000)
    imp[0] = 1.0
    h = sig.sosfilt(sos, imp)
    x = np.sign(h[::-1]) * r.input_peak_lsb
    e = np.round(x * 2**16).astype(np.int64)
    _, state = run_cascade(q, e)
    peak_lsb = state.peak[-1] / 2.0**16
    assert peak_lsb == pytest.approx(r.input_peak_lsb * np.sum(np.abs(h)), rel=1e-3)
    assert state.saturations == 0
    assert r.signal_margin_bits == pytest.approx(
        np.log2(2.0**15 / (r.input_peak_lsb * r.section_l1_gain.max())))
    assert r.signal_margin_bits > 1.0


def test_saturation_is_counted_when_the_input_exceeds_the_words(paper_realization):
    _, r = paper_realization
    q = r.controller
    sos = q.sos_code()
    sos[0, 0:3] /= q.gain / 2.0**16
    imp = np.zeros(20000)
    imp[0] = 1.0
    h = sig.sosfilt(sos, imp)
    # full-scale int32 with the worst-case sign pattern: the l1 gain above 1 must saturate
    big = (np.sign(h[::-1]) * ((1 << 31) - 1)).astype(np.int64)
    dac, state = run_cascade(q, big)
    assert state.saturations > 0
    assert dac.max() == 2**15 - 1


def test_small_controller_keeps_gain_precision():
    # A plain low-gain first-order lag: 0.01 V/(m/s) DC, pole at 100 Hz.
    c = control.tf([0.01 * 628.3], [1, 628.3])
    d = tustin(c, FMT.loop_rate_hz)
    r = realize(d.zeros, d.poles, d.gain, FMT)
    dc = np.sum(r.controller.sos_phys()[:, 0:3], axis=1).prod() / np.sum(
        r.controller.sos_phys()[:, 3:6], axis=1).prod()
    assert dc == pytest.approx(0.01, rel=1e-6)


@pytest.mark.parametrize("poles, message", [
    ([1.0001], "unit circle"),
    ([0.5] * 9, "order"),
])
def test_bad_controllers_are_refused(poles, message):
    with pytest.raises(FixedPointError, match=message):
        realize([], poles, 1.0, FMT)


def test_unknown_identification_key_is_named():
    with pytest.raises(FixedPointError, match="coeff_frac"):
        BoardFormat.from_dict({"coeff_frac": 29})


def test_separated_pairing_keeps_near_one_real_roots_apart_and_their_rounding_small():
    # two real poles within 4e-4 of z = 1 (tens of Hz at 500 kHz) and real zeros beside them:
    # nearest pairing puts them in one section, whose A(1) = 1.3e-7 is 70 coefficient LSBs
    from design.fixedpoint import separated_sos

    p = np.array([0.99967, 0.99961, 0.95, 0.90, 0.60, 0.85])
    z = np.array([0.99985, 0.99975, 0.97, 0.93, -0.99, 0.80])
    sep = separated_sos(z, p)
    for row in sep:
        near = np.abs(1 - np.roots(row[3:])) < 5e-4   # below ~40 Hz
        assert near.sum() <= 1, row
    w = 2 * np.pi * np.geomspace(0.1, 200e3, 500) / FMT.loop_rate_hz
    _, h = sig.freqz_zpk(z, p, 1.0, worN=w)
    _, h_sep = sig.sosfreqz(sep, worN=w)
    assert np.max(np.abs(h_sep / h - 1)) < 1e-9                # the same controller

    def rounded_dc_error(sos):
        q = sos.copy()
        q[:, 4:6] = np.round(q[:, 4:6] * FMT.one) / FMT.one     # the denominators' rounding
        return abs(np.prod(np.sum(sos[:, 3:], axis=1)) / np.prod(np.sum(q[:, 3:], axis=1)) - 1)

    nearest = sig.zpk2sos(z, p, 1.0, pairing="nearest")
    assert rounded_dc_error(sep) < 1e-4 < 1e-3 < rounded_dc_error(nearest)
