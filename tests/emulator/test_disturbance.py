"""The disk's velocity disturbance as the loop measures it: harmonics, bias, noise."""

from __future__ import annotations

import numpy as np
import pytest

from emulator import Drive, disk_harmonics, simulate

from .helpers import phasor


def idle_capture(sc, seconds=0.25, disk=0):
    """A fresh drive with the loop open and the actuator at rest: v_m = v_d + bias + noise."""
    return simulate(sc, seconds, mode="idle", disk=disk)


def test_harmonics_within_one_percent_at_the_rotation_frequency(scenario):
    cap = idle_capture(scenario)               # 0.25 s = 30 whole turns at 7200 rpm
    harm = cap.truth["vd_harmonics"]
    nominal = np.array(scenario.disk.harmonics_mm_s) * 1e-3
    assert np.allclose(harm["frequency_hz"], 120.0 * np.arange(1, nominal.size + 1))
    for f, amp, phase in zip(harm["frequency_hz"], harm["amplitude_m_s"], harm["phase_rad"],
                             strict=True):
        z = phasor(cap.vm, f, cap.rate_hz)
        assert abs(z) == pytest.approx(amp, rel=0.01), f
        assert np.angle(z / np.exp(1j * phase)) == pytest.approx(0.0, abs=0.01), f
    # the disk is one of its kind: amplitudes near the scenario's, within the spread
    assert np.all(np.abs(harm["amplitude_m_s"] / nominal - 1) < 4 * scenario.disk.variation)


def test_bias_and_noise_as_configured(scenario):
    cap = idle_capture(scenario)
    residual = cap.vm - cap.truth["vd"]
    assert residual.mean() == pytest.approx(scenario.disk.bias_mm_s * 1e-3, abs=0.02e-3)
    # measurement noise plus the ADC's own quantization noise (LSB^2 / 12)
    expected_rms = np.hypot(scenario.disk.noise_mm_s * 1e-3, cap.lsb["vm"] / np.sqrt(12))
    assert residual.std() == pytest.approx(expected_rms, rel=0.03)
    # white: neighbouring samples uncorrelated
    r = residual - residual.mean()
    assert abs(np.dot(r[1:], r[:-1]) / np.dot(r, r)) < 0.02
    # and Gaussian-shaped: 4.6 % of the samples beyond 2 sigma
    beyond = np.mean(np.abs(r) > 2 * scenario.disk.noise_mm_s * 1e-3)
    assert beyond == pytest.approx(0.0455, abs=0.006)


def test_amplitudes_scale_with_speed_and_disks_differ(scenario):
    six_x = disk_harmonics(scenario, 0, rpm=3600)
    twelve_x = disk_harmonics(scenario, 0, rpm=7200)
    assert np.allclose(six_x.amplitude_m_s * 2, twelve_x.amplitude_m_s)
    assert np.allclose(six_x.frequency_hz * 2, twelve_x.frequency_hz)
    other = disk_harmonics(scenario, 1)
    assert not np.allclose(other.phase_rad, twelve_x.phase_rad)
    assert np.array_equal(disk_harmonics(scenario, 1).amplitude_m_s, other.amplitude_m_s)
    many = np.array([disk_harmonics(scenario, d).amplitude_m_s for d in range(200)])
    spread = (many / np.array(scenario.disk.harmonics_mm_s) * 1e3).std()
    assert spread == pytest.approx(scenario.disk.variation, rel=0.15)


def test_disk_keeps_turning_across_calls_and_speed_changes(scenario):
    """Two chunks give the same samples as one run; a speed change keeps the angle."""
    quiet = scenario.replace(disk={"noise_mm_s": 0.0}, adc={"uf_noise_v": 0.0})
    one = Drive(quiet).run(30000, "idle")
    drive = Drive(quiet)
    a = drive.run(12345, "idle")
    b = drive.run(30000 - 12345, "idle")
    assert np.array_equal(np.concatenate([a.codes["vm"], b.codes["vm"]]), one.codes["vm"])
    assert b.start_s == pytest.approx(12345 * quiet.tick_s)
    # half speed from here on: amplitudes halve, the fundamental moves to 60 Hz and the
    # phase reported for the new capture continues from the disk angle
    drive.set_rpm(3600)
    c = drive.run(50000, "idle")
    f0 = c.truth["vd_harmonics"]["frequency_hz"][0]
    assert f0 == 60.0
    z = phasor(c.truth["vd"], f0, c.rate_hz)
    assert abs(z) == pytest.approx(c.truth["vd_harmonics"]["amplitude_m_s"][0], rel=1e-3)
    assert np.angle(z / np.exp(1j * c.truth["vd_harmonics"]["phase_rad"][0])) == \
        pytest.approx(0.0, abs=1e-3)
    # the angle went on from where the 7200 rpm chunk left it (120 Hz for len(b) ticks)
    turned = b.truth["vd_harmonics"]["phase_rad"][0] + 2 * np.pi * 120.0 * len(b) / b.rate_hz
    assert np.angle(np.exp(1j * (c.truth["vd_harmonics"]["phase_rad"][0] - turned))) == \
        pytest.approx(0.0, abs=1e-9)


def test_rotation_phase_does_not_drift_over_long_runs(scenario):
    """After 20 s of virtual time (10 million ticks in uneven chunks) the disk is where
    2 pi f t puts it: the measured fundamental's phase matches the analytic one."""
    sc = scenario.replace(disk={"noise_mm_s": 0.0})
    drive = Drive(sc)
    for n in (3_000_001, 4_000_000, 2_999_999):
        drive.run(n, "idle", record=False)
    cap = drive.run(50000, "idle")
    f0 = 120.0
    phase0 = disk_harmonics(sc, 0).phase_rad[0]
    analytic = phase0 + 2 * np.pi * f0 * cap.start_s
    measured = np.angle(phasor(cap.vm, f0, cap.rate_hz))
    assert cap.start_s == pytest.approx(20.0)
    assert np.angle(np.exp(1j * (measured - analytic))) == pytest.approx(0.0, abs=2e-3)
