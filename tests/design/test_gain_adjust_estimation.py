"""Gain adjustment and disturbance estimation on emulator captures, scored against the
scenario's truth (the true actuator gain and the disk's harmonics)."""

import control
import numpy as np
import pytest

from design.estimation import average_estimates, estimate_disturbance
from design.fixedpoint import BoardFormat, QuantizedController
from design.gain_adjust import (
    GainAdjustment,
    adjust_gain,
    choose_injection,
    measure_response,
    propose_gain,
)
from design.loop import DiscreteLoop
from emulator import Drive, Scenario, simulate

FMT = BoardFormat()
WC = 2 * np.pi * 50e3
NOMINAL = control.tf([574.0 * 2.5 * WC, 0], np.polymul([1, 420.0, 179000.0], [1, WC]))


def _adjust(scenario):
    drive = Drive(scenario)
    fc = drive.controller
    board = QuantizedController(fc.sections, fc.shifts, fc.gain, FMT)
    nominal = DiscreteLoop(NOMINAL, board, FMT)
    plan = choose_injection(nominal, scenario.rotation_hz)
    g0 = drive.gain

    def measure(k):
        drive.set_gain(round(g0 * k))
        kw = dict(mode="inject", injection_hz=plan.freq_hz, injection_m_s=plan.amplitude_m_s)
        drive.run(plan.settle_ticks, record=False, **kw)
        cap = drive.run(plan.window_ticks, **kw)
        return measure_response(cap.vm, cap.inj, cap.rate_hz, plan.freq_hz,
                                scenario.rotation_hz)

    return plan, adjust_gain(measure, GainAdjustment.from_loop(nominal, plan.freq_hz))


def test_injection_sits_between_rotation_harmonics_near_the_crossover():
    fc = Drive(Scenario.default()).controller
    nominal = DiscreteLoop(NOMINAL, QuantizedController(fc.sections, fc.shifts, fc.gain, FMT),
                           FMT)
    plan = choose_injection(nominal, 120.0)
    assert (plan.freq_hz / 120.0) % 1.0 == pytest.approx(0.5)
    assert abs(plan.freq_hz - nominal.margins().crossover_hz[-1]) <= 60.0
    # an even number of rotations: whole periods of f0 and of every harmonic
    assert plan.window_ticks / FMT.loop_rate_hz * 120.0 == pytest.approx(
        2 * round(plan.window_ticks / FMT.loop_rate_hz * 60.0), abs=1e-3)


def test_gain_adjustment_recovers_the_true_actuator_gain_ratio():
    # the default scenario's actuator is 1.6 x nominal (the paper's K_c), alpha, beta nominal
    _, result = _adjust(Scenario.default())
    assert result.converged
    assert abs(result.history[-1].phase_error_deg) <= 0.2
    assert result.k_c == pytest.approx(918.4 / 574.0, rel=0.01)


@pytest.mark.parametrize("ratio, alpha, beta", [(0.5, 1.1, 0.9), (2.0, 0.9, 1.1),
                                                (0.5, 0.9, 1.1), (2.0, 1.1, 0.9)])
def test_gain_adjustment_converges_with_alpha_and_beta_off_nominal(ratio, alpha, beta):
    sc = Scenario.default().replace(actuator={"k": 574.0 * ratio, "alpha": 420.0 * alpha,
                                              "beta": 179000.0 * beta})
    _, result = _adjust(sc)
    assert result.converged
    assert len(result.history) <= 6
    # alpha and beta change the phase too, so the gain is only approximately recovered
    assert result.k_c == pytest.approx(ratio, rel=0.1)


def test_propose_gain_is_pure_and_bisects_a_bracket_when_the_secant_leaves_it():
    adj = GainAdjustment(nominal_loop_response=complex(-0.3, -1.0), freq_hz=780.0)
    adj.record(1.0, 1.0 * np.exp(1j * np.radians(adj.nominal_phase_deg() + 5.0)))
    adj.record(2.0, 1.0 * np.exp(1j * np.radians(adj.nominal_phase_deg() - 5.0)))
    # an erratic third point (noise): same sign as the first, far off the line
    adj.record(1.9, 1.0 * np.exp(1j * np.radians(adj.nominal_phase_deg() + 4.9)))
    before = list(adj.history)
    k = propose_gain(adj)
    assert adj.history == before
    assert 1.9 < k < 2.0


@pytest.fixture(scope="module")
def regulate_capture():
    return simulate(Scenario.default(), 0.15, mode="regulate")


def test_estimated_harmonics_match_the_disk_within_3_percent(regulate_capture):
    cap = regulate_capture
    truth = cap.truth["vd_harmonics"]
    est = estimate_disturbance(cap.vm, cap.uf, cap.rate_hz, NOMINAL, 120.0, k_c=1.6,
                               loop_rate_hz=cap.rate_hz)
    rel = est.harmonics.amplitude_m_s / truth["amplitude_m_s"] - 1
    assert np.max(np.abs(rel)) < 0.03
    dphase = np.angle(np.exp(1j * (est.harmonics.phase_rad - truth["phase_rad"])))
    assert np.max(np.abs(dphase)) < 0.03
    # the DC bias of the channel is removed (scenario: 0.8 mm/s)
    assert est.bias_m_s == pytest.approx(cap.truth["bias_m_s"], abs=5e-5)
    assert abs(np.mean(est.vd_hat_m_s)) < 1e-9


def test_estimate_without_k_c_is_measurably_worse(regulate_capture):
    cap = regulate_capture
    truth = cap.truth["vd_harmonics"]["amplitude_m_s"]
    good = estimate_disturbance(cap.vm, cap.uf, cap.rate_hz, NOMINAL, 120.0, k_c=1.6)
    bad = estimate_disturbance(cap.vm, cap.uf, cap.rate_hz, NOMINAL, 120.0, k_c=1.0)
    err_good = np.max(np.abs(good.harmonics.amplitude_m_s / truth - 1))
    err_bad = np.max(np.abs(bad.harmonics.amplitude_m_s / truth - 1))
    assert err_bad > 0.1
    assert err_bad > 10 * err_good


def test_estimate_works_on_a_decimated_capture(regulate_capture):
    cap = regulate_capture
    truth = cap.truth["vd_harmonics"]["amplitude_m_s"]
    m = 5
    est = estimate_disturbance(cap.vm[::m], cap.uf[::m], cap.rate_hz / m, NOMINAL, 120.0,
                               k_c=1.6, loop_rate_hz=cap.rate_hz)
    # the largest harmonics (where L_min matters); the small ones see m-fold less averaging
    assert np.max(np.abs(est.harmonics.amplitude_m_s[:4] / truth[:4] - 1)) < 0.03


def test_average_over_disks_gives_mean_and_spread():
    sc = Scenario.default()
    ests, truths = [], []
    for disk in range(3):
        cap = simulate(sc, 0.06, mode="regulate", disk=disk)
        ests.append(estimate_disturbance(cap.vm, cap.uf, cap.rate_hz, NOMINAL, 120.0, k_c=1.6))
        truths.append(cap.truth["vd_harmonics"]["amplitude_m_s"])
    avg = average_estimates(ests)
    truths = np.array(truths)
    assert avg.count == 3
    assert np.allclose(avg.amplitude_m_s[:3], truths.mean(axis=0)[:3], rtol=0.03)
    assert np.allclose(avg.amplitude_std_m_s[:3], truths.std(axis=0, ddof=1)[:3],
                       atol=0.03 * truths.mean(axis=0)[:3])
