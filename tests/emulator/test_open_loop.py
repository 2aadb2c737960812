"""Open-loop sine response of driver + actuator through the converters against eq. (1)."""

from __future__ import annotations

import numpy as np
import pytest

from emulator import Drive

from .helpers import db, phase_deg_diff, phasor

# Multiples of 10 Hz: a 0.1 s window holds whole periods of the test sine and of the
# rotation (12 turns at 7200 rpm), so the disk's harmonics do not leak into the estimate.
FREQS_HZ = [10, 30, 70, 150, 330, 700, 1500, 3300, 7000, 13000, 20000]
WINDOW_S = 0.1
SETTLE_S = 0.04      # open-loop actuator decays with alpha / 2 = 210 1/s


def expected_response(sc, f_hz: float) -> complex:
    """K_v V_f(jw) P_f(jw) times the DAC's zero-order hold (1 - e^{-jwT}) / (jwT): the
    staircase the DAC holds over each tick, against the sample at the tick's start."""
    w = 2 * np.pi * f_hz
    s = 1j * w
    a = sc.actuator
    wc = 2 * np.pi * sc.driver.cutoff_hz
    plant = a.k * s / (s * s + a.alpha * s + a.beta)
    driver = sc.driver.kv * wc / (s + wc)
    t = sc.tick_s
    hold = (1 - np.exp(-s * t)) / (s * t)
    return complex(plant * driver * hold)


@pytest.mark.parametrize("f_hz", FREQS_HZ)
def test_open_loop_response_matches_eq1(scenario, f_hz):
    sc = scenario
    g = expected_response(sc, f_hz)
    # drive for ~100 mm/s at v_m (half the ADC range), at most 0.15 V at the DAC
    amplitude_v = min(0.15, 0.1 / abs(g))
    drive = Drive(sc)
    n_settle = round(SETTLE_S * sc.dsp.loop_rate_hz)
    drive.run(n_settle, "openloop", injection_hz=f_hz, injection_v=amplitude_v, record=False)
    cap = drive.run(round(WINDOW_S * sc.dsp.loop_rate_hz), "openloop", injection_hz=f_hz,
                    injection_v=amplitude_v)
    assert not any(cap.truth["saturation"].values())
    measured = phasor(cap.vm, f_hz, cap.rate_hz) / phasor(cap.uf, f_hz, cap.rate_hz)
    assert db(measured) - db(g) == pytest.approx(0.0, abs=0.1)
    assert phase_deg_diff(measured, g) == pytest.approx(0.0, abs=1.0)


def test_the_response_reflects_the_true_gain_not_the_nominal(scenario):
    """A 1.6x actuator reads 4.1 dB above the nominal 574 (m/s)/A one (paper: K_c = 1.6)."""
    f_hz = 700
    caps = {}
    for k in (574.0, 918.4):
        sc = scenario.replace(actuator={"k": k})
        drive = Drive(sc)
        drive.run(20000, "openloop", injection_hz=f_hz, injection_v=0.1, record=False)
        cap = drive.run(50000, "openloop", injection_hz=f_hz, injection_v=0.1)
        caps[k] = phasor(cap.vm, f_hz, cap.rate_hz) / phasor(cap.uf, f_hz, cap.rate_hz)
    assert db(caps[918.4]) - db(caps[574.0]) == pytest.approx(db(1.6), abs=0.05)
