"""The DSP loop as the board computes it: bit-exact integer arithmetic, quantization, and
the documented saturation of the DSP, the DAC, the driver and the ADCs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import signal

from emulator import Drive, factory_controller
from protocol.dsp_format import DEFAULT_FORMAT, FixedPointController

from .df1_reference import board_error, run_board_controller


def quiet(sc):
    return sc.replace(disk={"noise_mm_s": 0.0}, adc={"uf_noise_v": 0.0})


def test_factory_loop_is_bit_exact_with_the_format_document(scenario):
    drive = Drive(scenario)
    drive.run(20000, "regulate", record=False)
    drive.set_controller(drive.controller)           # clean histories for the reference
    cap = drive.run(4000, "inject", injection_hz=1300.0, injection_m_s=5e-3)
    c = drive.controller
    ref = run_board_controller(board_error(cap), c.sections, c.shifts, c.gain)
    assert np.array_equal(cap.codes["dac"], ref)
    # and the DAC code reaches u_f delay_ticks later, through the u_f ADC (4 DAC LSB / code)
    d = scenario.dsp.delay_ticks
    volts = cap.codes["dac"][:-d] * cap.lsb["dac"]
    assert np.abs(cap.uf[d:] - volts).max() <= 0.5 * cap.lsb["uf"] + 4 * scenario.adc.uf_noise_v


coef = st.integers(-(2**31), 2**31 - 1)
small_coef = st.integers(-(2**29), 2**29)


@st.composite
def controllers(draw):
    n = draw(st.integers(1, DEFAULT_FORMAT.max_sections))
    rows = [[draw(coef), draw(small_coef), draw(coef), draw(coef), draw(coef)] for _ in range(n)]
    shifts = [draw(st.integers(DEFAULT_FORMAT.shift_min, DEFAULT_FORMAT.shift_max))
              for _ in range(n)]
    gain = draw(st.integers(-(2**31), 2**31 - 1))
    return FixedPointController(np.array(rows), np.array(shifts), gain)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(controller=controllers())
def test_any_controller_in_the_format_runs_bit_exactly(scenario, controller):
    """Arbitrary (mostly unstable, overflowing) controllers: wrap-around of the int64
    accumulator, int32 saturation, shifts both ways and the DAC clip all as documented."""
    drive = Drive(scenario)
    drive.set_controller(controller)
    cap = drive.run(300, "inject", injection_hz=5000.0, injection_m_s=20e-3)
    ref = run_board_controller(board_error(cap), controller.sections, controller.shifts,
                               controller.gain)
    assert np.array_equal(cap.codes["dac"], ref)


def test_fixed_point_agrees_with_float_within_the_quantization_bound(scenario):
    """Against scipy's float cascade of the same (quantized) coefficients, the board's codes
    differ by the final rounding (<= 0.5 LSB) plus the sections' output rounding, which is
    bounded by 0.5 * 2^-16 LSB times the l1 norm of the path from each rounding point to the
    DAC; its rms matches the uniform-rounding prediction."""
    drive = Drive(scenario)
    cap = drive.run(100000, "inject", injection_hz=700.0, injection_m_s=5e-3)
    c = drive.controller
    e_lsb = board_error(cap) / 2.0**16
    exact = signal.sosfilt(c.sos_code(), e_lsb)
    diff = cap.codes["dac"] - exact
    # noise from each section's output rounding to the DAC: that section's poles, the
    # following sections and the gain register
    sos = c.sos_code()
    impulse = np.zeros(200000)
    impulse[0] = 1.0
    l1, l2sq = 0.0, 0.0
    for i in range(c.n_sections):
        path = np.vstack([[[1, 0, 0] + list(sos[i, 3:])], sos[i + 1:]])
        h = signal.sosfilt(path, impulse) * c.gain / 2**16
        l1 += np.abs(h).sum() * 0.5 * 2**-16
        l2sq += (h**2).sum() * 2**-32 / 12
    bound = 0.5 + l1
    assert np.abs(diff).max() <= bound
    predicted_rms = np.sqrt(1 / 12 + l2sq)
    assert diff.std() == pytest.approx(predicted_rms, rel=0.15)


def test_dac_saturates_at_its_code_range(scenario):
    drive = Drive(quiet(scenario))
    fc = factory_controller(scenario=scenario)
    drive.set_controller(FixedPointController(fc.sections, fc.shifts, fc.gain * 200))
    cap = drive.run(2000, "inject", injection_hz=2000.0, injection_m_s=20e-3)
    assert cap.codes["dac"].max() == 32767 and cap.codes["dac"].min() == -32768
    assert cap.truth["saturation"]["dac_saturation"] > 0


def test_adc_clips_and_driver_limits_current(scenario):
    """A 0.25 V sine at 20 Hz asks for 0.62 A and drives v_m past the ADC's 0.2 m/s."""
    sc = quiet(scenario)
    drive = Drive(sc)
    cap = drive.run(50000, "openloop", injection_hz=20.0, injection_v=0.25)
    limit = sc.driver.current_limit_a
    assert np.abs(cap.truth["current"]).max() == pytest.approx(limit)
    assert cap.truth["saturation"]["current_clip"] > 0
    analog = cap.truth["vf"] + cap.truth["vd"] + sc.disk.bias_mm_s * 1e-3
    assert np.abs(analog).max() > sc.adc.vm_full_scale_m_s          # really over range
    expected = np.clip(np.floor(analog / cap.lsb["vm"] + 0.5), -2048, 2047)
    assert np.array_equal(cap.codes["vm"], expected)
    assert cap.codes["vm"].max() == 2047 and cap.codes["vm"].min() == -2048
    raw = np.floor(analog / cap.lsb["vm"] + 0.5)
    assert cap.truth["saturation"]["vm_clip"] == np.sum((raw > 2047) | (raw < -2048))
