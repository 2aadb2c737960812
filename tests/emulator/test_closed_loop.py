"""The closed loop with the factory controller against python-control's prediction."""

from __future__ import annotations

import control
import numpy as np
import pytest

from emulator import Drive, factory_controller, factory_controller_tf

from .helpers import db, phase_deg_diff, phasor, true_loop

NOMINAL_K = 574.0


# Whole periods in 0.1 s (10 Hz multiples), away from the 120 Hz rotation harmonics.
FREQS_HZ = [30, 100, 250, 500, 850, 1300, 2000, 3000, 4000, 5000]


def test_injection_response_is_T_of_the_true_loop(scenario):
    """v_m / I = L / (1 + L) (paper eq. 5) up to 5 kHz within 0.5 dB (the issue's bound) and
    1 deg (leaving out the tick of computation delay would be 4 deg off at 5 kHz)."""
    sc = scenario
    loop = true_loop(sc, factory_controller_tf(scenario=sc))
    drive = Drive(sc)
    drive.run(100000, "regulate", record=False)      # let the loop settle from rest
    amplitude = 10e-3
    for f_hz in FREQS_HZ:
        drive.run(10000, "inject", injection_hz=f_hz, injection_m_s=amplitude, record=False)
        cap = drive.run(50000, "inject", injection_hz=f_hz, injection_m_s=amplitude)
        assert not any(cap.truth["saturation"].values())
        measured = phasor(cap.vm, f_hz, cap.rate_hz) / phasor(cap.inj, f_hz, cap.rate_hz)
        z = np.exp(2j * np.pi * f_hz * sc.tick_s)
        lz = complex(loop(z))
        predicted = lz / (1 + lz)
        assert db(measured) - db(predicted) == pytest.approx(0.0, abs=0.5), f_hz
        assert phase_deg_diff(measured, predicted) == pytest.approx(0.0, abs=1.0), f_hz


def grid():
    for gain in (0.5, 1.0, 1.6, 2.0):
        for d_alpha in (-0.1, 0.1):
            for d_beta in (-0.1, 0.1):
                yield gain, d_alpha, d_beta


def test_factory_controller_is_robustly_stable(scenario):
    """The documented claim: stable for 0.5x..2x the nominal gain with alpha, beta +-10 %,
    crossover a few hundred Hz to ~2 kHz, phase margin > 60 deg, gain margin > 15 dB."""
    c = factory_controller_tf(scenario=scenario)
    for gain, d_alpha, d_beta in grid():
        sc = scenario.replace(actuator={"k": gain * NOMINAL_K, "alpha": 420 * (1 + d_alpha),
                                        "beta": 179000 * (1 + d_beta)})
        loop = true_loop(sc, c)
        poles = control.feedback(loop, 1).poles()
        assert np.abs(poles).max() < 1.0, (gain, d_alpha, d_beta)
        w = 2 * np.pi * np.logspace(1, 5, 4000)
        resp = loop(np.exp(1j * w * sc.tick_s))
        mag = np.abs(resp)
        i_c = np.argmax(mag < 1.0)                       # first crossing from above
        pm = 180 + np.degrees(np.angle(resp[i_c]))
        assert 300 < w[i_c] / 2 / np.pi < 2000
        assert pm > 60, (gain, d_alpha, d_beta, pm)
        phase = np.unwrap(np.angle(resp))
        i_180 = np.argmax(phase < -np.pi)
        assert i_180 > 0 and -db(mag[i_180]) > 15, (gain, d_alpha, d_beta)


@pytest.mark.parametrize("gain", [0.5, 2.0])
def test_emulated_loop_stays_bounded_at_the_gain_extremes(scenario, gain):
    """On the emulator itself: 0.1 s regulation at 0.5x and 2x the nominal gain (alpha -10 %,
    beta +10 %) keeps v_m within a few mm/s of the disturbance-free level, no saturation."""
    sc = scenario.replace(actuator={"k": gain * NOMINAL_K, "alpha": 378.0, "beta": 196900.0})
    drive = Drive(sc)
    drive.run(25000, "regulate", record=False)
    cap = drive.run(50000, "regulate")
    assert not any(cap.truth["saturation"].values())
    assert np.abs(cap.vm - cap.vm.mean()).max() < 5e-3
    assert np.abs(cap.truth["current"]).max() < 0.05


def test_quantized_factory_controller_matches_its_design(scenario):
    """The integer realization runs the continuous design: within 0.05 dB / 0.5 deg of the
    Tustin map of C(s) from 10 Hz to 20 kHz (coefficient quantization only)."""
    fc = factory_controller(scenario=scenario)
    assert fc.n_sections == 1
    c_cont = factory_controller_tf(scenario=scenario, continuous=True)
    c_board = factory_controller_tf(scenario=scenario)
    f = np.logspace(1, np.log10(20000), 50)
    z = np.exp(2j * np.pi * f * scenario.tick_s)
    s_tustin = 2 * scenario.dsp.loop_rate_hz * (z - 1) / (z + 1)
    ref = c_cont(s_tustin)
    got = c_board(z)
    assert np.abs(db(got) - db(ref)).max() < 0.05
    assert np.abs(np.degrees(np.angle(got / ref))).max() < 0.5
