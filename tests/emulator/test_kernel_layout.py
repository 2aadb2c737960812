"""How the kernel lays out the work must not show in the results: the blocked tick loop, the
fixed-point prediction of the v_m code and the truth computed on first read."""

from __future__ import annotations

import logging
import pickle

import numpy as np
import pytest

from emulator import Drive, factory_controller, simulate
from emulator.capture import Truth
from protocol.dsp_format import FixedPointController

from .df1_reference import board_error, run_board_controller


def quiet(sc):
    return sc.replace(disk={"noise_mm_s": 0.0}, adc={"uf_noise_v": 0.0})


def adc_of_truth(cap, sc):
    """The v_m codes the truth implies: nearest code, half up, clipped (no noise)."""
    analog = cap.truth["vf"] + cap.truth["vd"] + sc.disk.bias_mm_s * 1e-3
    return np.clip(np.floor(analog / cap.lsb["vm"] + 0.5), -2048, 2047)


def test_closed_loop_codes_follow_from_the_truth_at_every_tick(scenario):
    """Regulate and a seek (the closed loop's fast path, with and without a reference):
    each v_m code is the ADC of the replayed truth, and each DAC code the format document's
    controller of those codes."""
    sc = quiet(scenario)
    drive = Drive(sc)
    drive.run(3000, "regulate", record=False)
    for cap in (drive.run(5000, "regulate"), drive.run(6000, "seek", tracks=200)):
        assert np.array_equal(cap.codes["vm"], adc_of_truth(cap, sc))
    drive = Drive(sc)
    cap = drive.run(6000, "seek", tracks=200)
    c = drive.controller
    assert np.array_equal(cap.codes["dac"],
                          run_board_controller(board_error(cap), c.sections, c.shifts, c.gain))


def test_the_speculative_loop_holds_where_nothing_saturates(scenario):
    """Regulate and a seek without saturation run on speculation (no block checked again),
    and the codes still follow from the truth and the format document."""
    import emulator.kernel as kernel

    sc = quiet(scenario)
    drive = Drive(sc)
    caps = [drive.run(6000, "seek", tracks=200), drive.run(9000, "regulate")]
    assert drive._stats[kernel.STAT_RECHECKED] == 0
    assert not any(drive.saturation.values())
    c = drive.controller
    for cap in caps:
        assert np.array_equal(cap.codes["vm"], adc_of_truth(cap, sc))
    # the DSP history starts at zero in the first capture, as in the reference
    assert np.array_equal(caps[0].codes["dac"],
                          run_board_controller(board_error(caps[0]), c.sections, c.shifts,
                                               c.gain))


def _rechecked(drive):
    import emulator.kernel as kernel

    return int(drive._stats[kernel.STAT_RECHECKED])


def test_a_clipping_v_m_converter_sends_the_block_back_to_the_checks(scenario):
    """A v_m range below the seek's peak velocity: the converter clips, the speculative
    blocks do not hold, and the codes are the clipped ADC of the truth and the controller of
    those codes."""
    sc = quiet(scenario).replace(adc={"vm_full_scale_m_s": 0.02})
    drive = Drive(sc)
    cap = drive.run(12000, "seek", tracks=200)
    assert drive.saturation["vm_clip"] > 0 and _rechecked(drive) > 0
    assert np.array_equal(cap.codes["vm"], adc_of_truth(cap, sc))
    c = drive.controller
    dac = run_board_controller(board_error(cap), c.sections, c.shifts, c.gain)
    assert np.array_equal(cap.codes["dac"], dac)


def test_a_saturating_section_sends_the_block_back_to_the_checks(scenario):
    """A double integrator as the controller winds its section output up to the int32
    rails: the speculation does not hold there, and the DAC codes are still the format
    document's (saturation included)."""
    sc = quiet(scenario)
    one = 1 << 29
    wind_up = FixedPointController(np.array([[one, 0, 0, -2 * one, one]]), np.array([0]),
                                   1 << 20)
    drive = Drive(sc)
    drive.set_controller(wind_up)
    cap = drive.run(12000, "regulate")
    assert drive.saturation["signal_saturation"] > 0 and _rechecked(drive) > 0
    dac = run_board_controller(board_error(cap), wind_up.sections, wind_up.shifts,
                               wind_up.gain)
    assert np.array_equal(cap.codes["dac"], dac)


def test_codes_follow_from_the_truth_while_the_current_clips(scenario):
    """With the driver current clipping in the closed loop (the clipping model, not the
    linear ZOH), the v_m codes still follow from the truth and the DAC codes from the
    format document."""
    sc = quiet(scenario)
    drive = Drive(sc)
    fc = factory_controller(scenario=sc)
    drive.set_controller(FixedPointController(fc.sections, fc.shifts, fc.gain * 40))
    cap = drive.run(20000, "inject", injection_hz=300.0, injection_m_s=15e-3)
    assert cap.truth["saturation"]["current_clip"] > 1000 and _rechecked(drive) > 0
    assert np.array_equal(cap.codes["vm"], adc_of_truth(cap, sc))
    c = drive.controller
    assert np.array_equal(cap.codes["dac"],
                          run_board_controller(board_error(cap), c.sections, c.shifts, c.gain))


def test_a_wrong_prediction_never_reaches_the_codes(scenario, monkeypatch, caplog):
    """The fixed-point prediction only saves latency: compiled with 4 fractional bits instead
    of 40 (a large share of the predictions wrong), the loop corrects each one and gives the
    same codes and state."""
    import numba

    import emulator.kernel as kernel

    reference = Drive(scenario)
    reference.run(3000, "regulate", record=False)
    want = reference.run(4000, "inject", injection_hz=700.0, injection_m_s=2e-3)
    monkeypatch.setattr(kernel, "PREDICT_BITS", 4)
    # the speculative loop first (the others call it), then what calls it
    for name in ("_closed_spec", "_closed_fast", "_closed_fast_ref"):
        monkeypatch.setattr(kernel, name, numba.njit(cache=False)(getattr(kernel, name).py_func))
    monkeypatch.setattr(kernel, "run_kernel",
                        numba.njit(cache=False, error_model="numpy")(kernel.run_kernel.py_func))
    drive = Drive(scenario)
    with caplog.at_level(logging.DEBUG, logger="emulator.drive"):
        drive.run(3000, "regulate", record=False)
        got = drive.run(4000, "inject", injection_hz=700.0, injection_m_s=2e-3)
    misses = drive._stats[kernel.STAT_PREDICTION_MISS]
    assert misses > 100 and any("predictions corrected" in r.getMessage() for r in caplog.records)
    # the speculative blocks did not hold and ran again with the checks
    assert drive._stats[kernel.STAT_RECHECKED] >= 4
    assert any("run again with every check" in r.getMessage() for r in caplog.records)
    for key in ("vm", "uf", "dac"):
        assert np.array_equal(got.codes[key], want.codes[key])
    assert np.array_equal(drive._x, reference._x) and np.array_equal(drive._hist, reference._hist)


@pytest.mark.parametrize("n", [1, 1023, 1024, 1025, 2047, 2048, 2049, 4097])
def test_runs_split_anywhere_against_blocks_give_the_same_samples(scenario, n):
    """Block boundaries (2048 ticks, the disk position anchored every 1024) and call
    boundaries are invisible, noise included. (Each call re-anchors the disk position from
    the drive's angle, so v_d agrees to rounding.)"""
    whole = Drive(scenario).run(3 * 4097, "regulate")
    drive = Drive(scenario)
    parts = [drive.run(n, "regulate"), drive.run(3 * 4097 - n, "regulate")]
    for key in ("vm", "uf", "dac"):
        assert np.array_equal(np.concatenate([p.codes[key] for p in parts]), whole.codes[key])
    for key in ("vf", "current", "xf"):
        assert np.array_equal(np.concatenate([p.truth[key] for p in parts]), whole.truth[key])
    vd = np.concatenate([p.truth["vd"] for p in parts])
    assert np.allclose(vd, whole.truth["vd"], rtol=0, atol=1e-15)


def _uf_at_its_rail(scenario, scale):
    """Drives whose u_f input sits at the converter's rail for part of each run: the
    factory controller with its gain register ``scale`` times higher (the DAC saturates)."""
    fc = factory_controller(scenario=scenario)
    drive = Drive(scenario)
    drive.set_controller(FixedPointController(fc.sections, fc.shifts, fc.gain * scale))
    return drive


@pytest.mark.parametrize("uf_noise_v", [0.0, 6e-5, 2e-3])
@pytest.mark.parametrize("scale", [1, 40])
def test_a_run_without_recording_counts_as_a_recorded_one(scenario, uf_noise_v, scale):
    """Without recording the u_f pass is skipped where no code can clip, and the u_f noise is
    drawn only where one can: the counters, the state and the noise that follows are those
    of the same runs recorded (u_f clips in the open loop's sine peaks and, scaled up, in
    the closed loop)."""
    sc = scenario.replace(adc={"uf_noise_v": uf_noise_v})
    runs = [(3000, "regulate", {}), (2500, "inject", {"injection_hz": 300.0,
                                                      "injection_m_s": 15e-3}),
            (4100, "openloop", {"injection_hz": 200.0, "injection_v": 0.26}),
            (2049, "regulate", {})]
    recorded, quiet = _uf_at_its_rail(sc, scale), _uf_at_its_rail(sc, scale)
    for n, mode, kwargs in runs:
        cap = recorded.run(n, mode, record=True, **kwargs)
        assert quiet.run(n, mode, record=False, **kwargs) is None
        assert quiet.saturation == recorded.saturation
        assert np.array_equal(quiet._x, recorded._x)
        assert np.array_equal(quiet._rng_state, recorded._rng_state)
    assert recorded.saturation["uf_clip"] > 0 and cap.truth is not None
    # and what follows is the same run
    assert np.array_equal(quiet.run(1500, "regulate").codes["uf"],
                          recorded.run(1500, "regulate").codes["uf"])


def test_truth_is_a_mapping_computed_once_on_read(scenario):
    cap = simulate(scenario, 0.002, mode="regulate")
    truth = cap.truth
    assert isinstance(truth, Truth)
    assert {"vd", "vf", "current", "xf", "vd_harmonics", "saturation"} <= set(truth)
    assert "vf" in truth and "nothing" not in truth and truth.get("nothing") is None
    assert len(truth) == len(list(truth))
    first = truth["vf"]
    assert first is truth["vf"] and first.shape == (len(cap),)
    with pytest.raises(KeyError):
        truth["nothing"]
    back = pickle.loads(pickle.dumps(cap))           # a capture travels between processes
    assert np.array_equal(back.truth["xf"], truth["xf"])
