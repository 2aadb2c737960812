"""The stateful Drive API the board firmware wraps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from emulator import Drive, EmulatorError, factory_controller, simulate
from protocol.dsp_format import DspFormat, FixedPointController


def test_chunks_continue_exactly_where_the_last_call_stopped(scenario):
    """Splitting a closed-loop run into calls changes nothing, noise included."""
    whole = Drive(scenario)
    whole.run(5000, "regulate", record=False)
    ref = whole.run(9000, "inject", injection_hz=700.0, injection_m_s=2e-3)
    parts = Drive(scenario)
    parts.run(5000, "regulate", record=False)
    caps = [parts.run(n, "inject", injection_hz=700.0, injection_m_s=2e-3)
            for n in (1, 3333, 5666)]
    for key in ("vm", "uf", "inj", "dac"):
        assert np.array_equal(np.concatenate([c.codes[key] for c in caps]), ref.codes[key])
    assert parts.time_s == pytest.approx(14000 * scenario.tick_s)
    assert caps[1].start_s == pytest.approx(5001 * scenario.tick_s)


def test_gain_register_scales_the_controller_output(scenario):
    drive = Drive(scenario)
    g = drive.gain
    drive.run(20000, "regulate", record=False)
    drive.set_gain(0)
    cap = drive.run(1000, "regulate")
    assert np.all(cap.codes["dac"] == 0)
    drive.set_gain(g)
    assert drive.controller.gain == g
    with pytest.raises(EmulatorError, match="32-bit"):
        drive.set_gain(2**31)
    with pytest.raises(EmulatorError, match="integer"):
        drive.set_gain(1.5)


def test_idle_opens_the_loop_and_openloop_plays_the_dac_sine(scenario):
    drive = Drive(scenario)
    cap = drive.run(2000, "idle")
    assert np.all(cap.codes["dac"] == 0)
    assert np.abs(cap.codes["uf"]).max() <= 3                   # u_f reads its noise only
    assert np.abs(cap.truth["vf"]).max() == 0.0                  # actuator at rest
    cap = drive.run(5000, "openloop", injection_hz=1000.0, injection_v=0.1)
    amplitude_codes = np.abs(cap.codes["dac"]).max()
    assert amplitude_codes == round(0.1 / scenario.dac_lsb_v)


def test_bad_requests_are_named(scenario):
    drive = Drive(scenario)
    with pytest.raises(EmulatorError, match="unknown mode 'track'"):
        drive.run(10, "track")
    with pytest.raises(EmulatorError, match="injection_hz"):
        drive.run(10, "inject")
    with pytest.raises(EmulatorError, match="n_ticks"):
        drive.run(-1, "idle")
    with pytest.raises(EmulatorError, match="disk index"):
        drive.set_disk(-1)
    other = DspFormat(coef_frac=28)
    with pytest.raises(EmulatorError, match="format"):
        drive.set_controller(FixedPointController.identity(other))


def test_record_false_runs_without_a_capture(scenario):
    drive = Drive(scenario)
    assert drive.run(1000, "regulate", record=False) is None
    assert drive.ticks == 1000


def test_simulate_returns_si_views_and_scaling(scenario):
    cap = simulate(scenario, 0.01, mode="regulate", disk=2)
    assert len(cap) == 5000 and cap.rate_hz == 500e3
    assert cap.codes["vm"].dtype == np.int16 and cap.codes["vr"].dtype == np.int32
    assert np.allclose(cap.vm, cap.codes["vm"] * 0.2 / 2048)
    assert cap.truth["disk"] == 2 and cap.truth["rpm"] == 7200
    fc = factory_controller(scenario=scenario)
    custom = dataclasses.replace(fc, gain=fc.gain // 2)
    half = simulate(scenario, 0.01, mode="regulate", controller=custom)
    assert half.meta["gain"] == fc.gain // 2


def test_swapping_the_scenario_keeps_the_drive_running(scenario):
    """The firmware changes e.g. the seek peak on a running drive; state and disk stay."""
    drive = Drive(scenario)
    drive.set_rpm(3600)
    drive.run(1000, "regulate", record=False)
    drive.scenario = scenario.replace(seek={"peak_velocity_mm_s": 30.0})
    assert drive.rpm == 3600 and drive.ticks == 1000
    cap = drive.run(12000, "seek", tracks=200)
    peak = np.abs(cap.codes["vr"]).max() * cap.lsb["vr"]
    assert peak == pytest.approx(30e-3, rel=1e-3)
