"""The board's factory ("bootstrap") controller: the paper's "low-order simple controller".

Its only job is to close the fine seek loop stably whatever the actuator really is, so that
the loop gain adjustment and the disturbance estimate can run (paper, Section 3.1). It is a
second-order lag with a roll-off, in V/(m/s):

    C(s) = kp * (s + wz) / (s + wp) * wr / (s + wr)

    kp = 3.5 V/(m/s)   crossover 800 Hz with the nominal actuator (574 (m/s)/A, kv 2.5),
                       where the actuator is an integrator k/s above its 67 Hz resonance
    fz = 100 Hz, fp = 20 Hz   lag: 5x more gain at the rotation harmonics (14 dB at DC) for
                       about 11 deg of phase at the lowest crossover
    fr = 10 kHz        roll-off of the sensor noise; costs 5-9 deg at crossover

With gains 0.5x..2x nominal and alpha, beta +-10 % the crossover moves over 0.4..1.6 kHz and
the phase margin stays above 70 deg, the gain margin above 20 dB (tests/emulator checks this
with python-control on the true discrete loop: ZOH, driver pole, computation delay).

It is discretized with the bilinear (Tustin) map at the loop rate and realized as one
direct-form-I section in the board's format: the section carries the shape with a DC gain of
``SECTION_DC_GAIN`` = 4 (its numerator shift keeps the small numerator coefficients at full
resolution) and the gain register the rest of ``kp * wz / wp``, converted to DAC LSB per
v_m-ADC LSB. The section's gain is largest at DC, so 4 leaves a factor 2 of int32 headroom
for a full-scale error (4096 LSB << 16 = 2^28) while cutting the section's output rounding
noise, which the gain register amplifies, by the same factor 4 (to 0.1 DAC LSB rms).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import signal

from emulator.scenario import Scenario
from protocol.dsp_format import DEFAULT_FORMAT, DspFormat, FixedPointController

KP_V_PER_M_S = 3.5
LAG_ZERO_HZ = 100.0
LAG_POLE_HZ = 20.0
ROLLOFF_HZ = 10000.0
SECTION_DC_GAIN = 4.0


def factory_controller_continuous() -> tuple[np.ndarray, np.ndarray]:
    """The continuous prototype ``C(s)`` in V/(m/s) as ``(num, den)`` polynomials in s."""
    wz, wp, wr = (2 * math.pi * f for f in (LAG_ZERO_HZ, LAG_POLE_HZ, ROLLOFF_HZ))
    num = KP_V_PER_M_S * wr * np.array([1.0, wz])
    den = np.polymul([1.0, wp], [1.0, wr])
    return num, den


def quantize_section(b: np.ndarray, a: np.ndarray, fmt: DspFormat) -> tuple[np.ndarray, int]:
    """One float section ``b / a`` (a[0] = 1) as integer coefficients and a numerator shift.

    The shift is the smallest that keeps every stored coefficient inside the format's range,
    so small numerators are stored at full resolution.
    """
    b = np.asarray(b, dtype=float)
    a = np.asarray(a, dtype=float)
    limit = (fmt.coef_max / fmt.one) * 0.999
    shift = math.ceil(math.log2(np.abs(b).max() / limit)) if np.abs(b).max() > 0 else 0
    shift = min(max(shift, fmt.shift_min), fmt.shift_max)
    stored = np.concatenate([b / 2.0 ** shift, a[1:3]])
    return np.round(stored * fmt.one).astype(np.int64), shift


def factory_controller(fmt: DspFormat = DEFAULT_FORMAT,
                       scenario: Scenario | None = None) -> FixedPointController:
    """The factory controller in the board's integer format.

    Parameters
    ----------
    fmt : DspFormat
        The board's format.
    scenario : Scenario, optional
        Supplies the loop rate and converter LSBs (default: the built-in scenario).
    """
    sc = scenario or Scenario.default()
    num, den = factory_controller_continuous()
    bz, az = signal.bilinear(num, den, fs=sc.dsp.loop_rate_hz)
    bz = np.concatenate([bz, np.zeros(3 - bz.size)])
    dc_gain = bz.sum() / az.sum()
    code_per_phys = sc.vm_lsb_m_s / sc.dac_lsb_v
    coefs, shift = quantize_section(bz / dc_gain * SECTION_DC_GAIN, az, fmt)
    gain = round(dc_gain / SECTION_DC_GAIN * code_per_phys * fmt.gain_one)
    return FixedPointController(coefs[None, :], np.array([shift]), gain, fmt)


def controller_tf(controller: FixedPointController, scenario: Scenario | None = None) -> Any:
    """A board controller as the discrete transfer function it runs, in V/(m/s).

    ``C_phys(z) = C_code(z) * dac_lsb / vm_lsb`` from the integer coefficients (quantization
    included), as a python-control ``TransferFunction`` with ``dt`` = the loop period.
    The computation delay (``delay_ticks``) is NOT included: it belongs to the loop.
    """
    import control

    sc = scenario or Scenario.default()
    sos = controller.sos_code()
    num, den = np.array([1.0]), np.array([1.0])
    for row in sos:
        num = np.polymul(num, row[0:3])
        den = np.polymul(den, row[3:6])
    num = num * sc.dac_lsb_v / sc.vm_lsb_m_s
    return control.tf(num, den, sc.tick_s)


def factory_controller_tf(fmt: DspFormat = DEFAULT_FORMAT, scenario: Scenario | None = None,
                          *, continuous: bool = False) -> Any:
    """The factory controller as a python-control transfer function in V/(m/s).

    Parameters
    ----------
    fmt : DspFormat
        The board's format.
    scenario : Scenario, optional
        Loop rate and converters (default: the built-in scenario).
    continuous : bool
        False (default): the discrete ``C_phys(z)`` the board runs, from its quantized
        integers, ``dt`` = the loop period. True: the continuous design prototype ``C(s)``.
    """
    import control

    if continuous:
        return control.tf(*factory_controller_continuous())
    return controller_tf(factory_controller(fmt, scenario), scenario)
