"""Fine seeks: the board's integer reference moves exactly N tracks, the loop follows it."""

from __future__ import annotations

import control
import numpy as np
import pytest

from emulator import Drive, EmulatorError, factory_controller_tf, reference_unit_m, seek_profile

from .helpers import true_loop


@pytest.mark.parametrize("tracks", [200, 1, 37, -200, 1000])
def test_integer_reference_integrates_to_exactly_n_tracks(scenario, tracks):
    r = seek_profile(scenario, tracks)
    assert r.dtype == np.int32
    unit = reference_unit_m(scenario)
    distance = int(r.astype(np.int64).sum()) * unit
    # exact to the reference's own resolution (half a unit, 1.5e-15 m)
    assert abs(distance - tracks * scenario.track_pitch_m) <= 0.5 * unit
    assert np.all(np.sign(r[r != 0]) == np.sign(tracks))        # one direction only
    peak = np.abs(r).max() * scenario.vm_lsb_m_s / 2**16
    assert peak <= scenario.seek.peak_velocity_mm_s * 1e-3 * (1 + 1e-9)
    assert peak > 0.95 * scenario.seek.peak_velocity_mm_s * 1e-3 or abs(tracks) < 5


def test_profile_is_a_raised_cosine_of_the_configured_peak(scenario):
    r = seek_profile(scenario, 200) * scenario.vm_lsb_m_s / 2**16
    n = r.size
    duration = n * scenario.tick_s
    # T_s = 2 N pitch / v_p rounded up to whole ticks: 4.93 ms for 200 tracks at 60 mm/s
    assert duration == pytest.approx(2 * 200 * 0.74e-6 / 0.060, abs=scenario.tick_s)
    t = (np.arange(n) + 0.5) / n
    ideal = 200 * 0.74e-6 / duration * (1 - np.cos(2 * np.pi * t))
    assert np.abs(r - ideal).max() < 1e-4 * ideal.max()


def _clean_seek(sc):
    drive = Drive(sc)
    cap = drive.run(4000, "seek", tracks=200)           # a seek spanning two calls
    rest = drive.run(2000, "seek")
    vr_codes = np.concatenate([cap.codes["vr"], rest.codes["vr"]]).astype(np.int64)
    return cap, rest, vr_codes


@pytest.mark.parametrize("sled_ms", [0.0, 5.0])
def test_closed_loop_seek_follows_the_predicted_response(scenario, sled_ms):
    """With a clean disk, v_m during a seek is T(z) v_r of the true discrete loop
    (python-control) to within the ADC's resolution, with and without the sled's lens-shift
    compensation, and the beam ends where the loop's tracking error says."""
    sc = scenario.replace(disk={"harmonics_mm_s": [], "bias_mm_s": 0.0, "noise_mm_s": 0.0},
                          adc={"uf_noise_v": 0.0}, seek={"sled_time_constant_ms": sled_ms})
    cap, rest, vr_codes = _clean_seek(sc)
    assert vr_codes.sum() * reference_unit_m(sc) == pytest.approx(200 * 0.74e-6, rel=1e-10)
    assert np.all(rest.codes["vr"][-500:] == 0)
    assert not any(cap.truth["saturation"].values())
    vm = np.concatenate([cap.vm, rest.vm])
    loop = true_loop(sc, factory_controller_tf(scenario=sc), sled=sled_ms > 0)
    t_cl = control.feedback(loop, 1)
    vr = vr_codes * cap.lsb["vr"]
    predicted = control.forced_response(t_cl, U=vr).outputs
    assert np.abs(vm - predicted).max() < 1.5 * cap.lsb["vm"]
    moved = vm.sum() / cap.rate_hz / sc.track_pitch_m
    assert moved == pytest.approx(predicted.sum() / cap.rate_hz / sc.track_pitch_m, abs=0.1)
    if sled_ms == 0:
        assert 180 < moved < 200        # no integrator: the spring pulls the lens back
    else:
        assert 195 < moved < 200.5


def test_sled_compensation_removes_the_spring_return_after_a_seek(scenario):
    """Without the sled the lens, 148 um off its rest position after 200 tracks, is pulled
    back by its spring against the velocity loop; with the sled following it, the actuator's
    (true) velocity after arrival stays an order of magnitude smaller."""
    clean = {"harmonics_mm_s": [], "bias_mm_s": 0.0, "noise_mm_s": 0.0}
    after = {}
    for sled_ms in (0.0, 5.0):
        sc = scenario.replace(disk=clean, adc={"uf_noise_v": 0.0},
                              seek={"sled_time_constant_ms": sled_ms})
        _, rest, _ = _clean_seek(sc)
        after[sled_ms] = np.abs(rest.truth["vf"][-1000:]).max()
    assert after[0.0] > 4e-4
    assert after[5.0] < 0.1 * after[0.0]


def test_zero_tracks_is_refused(scenario):
    with pytest.raises(EmulatorError, match="at least one track"):
        seek_profile(scenario, 0)
