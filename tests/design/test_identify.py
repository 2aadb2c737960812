"""Identification of k, alpha, beta (design/identify.py) from sweeps of the synthetic board of
tests/design/test_sweep.py and of the emulated drive, scored against the truth each was
generated with: 12-bit converters, 0.2 mm/s rms v_m noise, 4 mm/s injection, the factory
controller, the default 12X plan (31 points, 5.9 s of board time)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from design.fixedpoint import QuantizedController
from design.identify import (
    IdentificationError,
    SecondaryMode,
    fit_plant,
    identify,
    plant_model_response,
)
from design.loop import DiscreteLoop
from design.plant import Actuator, Bounds, Plant
from design.sweep import analyze_sweep, demodulate, plan_sweep
from tests.design.test_sweep import (
    FACTORY,
    FMT,
    FS,
    NOMINAL,
    TRUE,
    SyntheticBoard,
    measure,
    nominal_loop,
    plant_tf,
)

NOMINAL_PLANT = Plant(NOMINAL, Bounds.relative(NOMINAL, 0.1), 2.5, 50e3)
OFF_BOX = Actuator(918.4, 0.8 * 420.0, 1.2 * 179000.0)   # alpha, beta outside the +-10 % box
MODE = (0.02 * 918.4, 8000.0, 30.0)                       # g, f [Hz], Q: +60 % at its peak


def _rel(fit, truth: Actuator) -> dict[str, float]:
    return {n: fit.parameters[n].value / getattr(truth, n) - 1 for n in ("k", "alpha", "beta")}


@pytest.fixture(scope="module")
def plan():
    return plan_sweep(nominal_loop(), 120.0)


SWEEPS = [("default", 11), ("default", 12), ("off_box", 13), ("off_box", 14)]


@functools.cache
def _identified(kind: str, seed: int):
    truth = TRUE if kind == "default" else OFF_BOX
    board = SyntheticBoard(actuator=truth)
    res, _ = measure(plan_sweep(nominal_loop(), 120.0), board, seed=seed)
    return truth, board, res, identify(res, NOMINAL_PLANT, FMT, FACTORY)


@pytest.fixture(scope="module", params=SWEEPS, ids=lambda p: f"{p[0]}-seed{p[1]}")
def identified(request):
    return _identified(*request.param)


# -- the model ---------------------------------------------------------------------------------


@pytest.mark.parametrize("cutoff, mode", [(50e3, None), (None, None), (50e3, MODE)])
def test_the_model_is_the_exact_discrete_plant_of_design_loop(cutoff, mode):
    f = np.geomspace(10, 100e3, 50)
    want = DiscreteLoop(plant_tf(OFF_BOX, cutoff_hz=cutoff, mode=mode), FACTORY,
                        FMT).plant_response(f)
    md = SecondaryMode(*mode) if mode else None
    got = plant_model_response(f, OFF_BOX, 2.5, cutoff, FMT, md)
    np.testing.assert_allclose(got, want, rtol=1e-9)


def test_noise_free_data_give_the_parameters_back_from_far_off_nominal():
    f = np.geomspace(20, 20e3, 31)
    truth = Actuator(0.6 * 574, 0.6 * 420, 1.5 * 179000)
    g = plant_model_response(f, truth, 2.5, 50e3, FMT)
    fit = fit_plant(f, g, 1e-4 * np.abs(g), NOMINAL_PLANT, FMT)
    for n, e in _rel(fit, truth).items():
        assert abs(e) < 1e-7, n


# -- from sweeps -------------------------------------------------------------------------------


def test_identified_coefficients_are_within_a_percent_of_the_truth(identified):
    truth, _, _, ident = identified
    for n, e in _rel(ident.fit, truth).items():
        assert abs(e) < 0.01, (n, e)


@pytest.fixture(scope="module")
def four_sweeps():
    return [(truth, ident) for truth, _, _, ident in (_identified(*k) for k in SWEEPS)]


def _mahalanobis(fit, truth: Actuator) -> float:
    """Squared distance of the truth from the estimate in the fit's covariance (of the
    log-parameters): chi^2 with 3 degrees of freedom if the covariance is right."""
    d = np.log([fit.actuator.k / truth.k, fit.actuator.alpha / truth.alpha,
                fit.actuator.beta / truth.beta])
    return float(d @ np.linalg.solve(fit.covariance[:3, :3], d))


def test_confidence_intervals_contain_the_truth_and_are_narrow(four_sweeps):
    """95 % intervals hold the truth 95 % of the time, so on 4 sweeps x 3 coefficients a miss
    or two is expected (P(more than 3) = 0.2 %). Pinned here: at least 9 of the 12 intervals
    contain the truth, every sweep's joint 99.9 % region does (d^2 < 16.27, chi^2 with 3
    degrees of freedom) and the four together are inside their 99 % region (sum < 26.2,
    chi^2_12). Over 100 further sweeps of the default truth the 95 % intervals held k, alpha,
    beta in 98 %, 99 % and 97 % of them, all three in 94 % (docs/sweep.md)."""
    inside, d2 = 0, []
    for truth, ident in four_sweeps:
        assert ident.fit.confidence == 0.95
        for n in ("k", "alpha", "beta"):
            p = ident.fit.parameters[n]
            inside += p.contains(getattr(truth, n))
            assert (p.ci[1] - p.ci[0]) / 2 / p.value < 2.5e-3, n     # +-0.25 %: they mean it
        d2.append(_mahalanobis(ident.fit, truth))
    assert inside >= 9, inside
    assert max(d2) < 16.27, d2
    assert sum(d2) < 26.2, d2


def test_k_c_is_the_true_gain_ratio(identified):
    truth, _, _, ident = identified
    ratio = truth.k / NOMINAL.k                                 # 1.6, the paper's K_c
    assert ident.k_c.value == pytest.approx(ratio, rel=0.01)
    assert ident.k_c.ci[0] <= ratio <= ident.k_c.ci[1]


def test_no_secondary_mode_is_claimed_where_there_is_none(identified):
    _, _, _, ident = identified
    assert not ident.mode_test.accepted, ident.mode_test.reason
    assert ident.fit.mode is None and ident.with_mode is not None
    assert ident.fit.reduced_chi2 < 1.6


def test_measured_margins_are_the_true_loops(identified):
    _, board, _, ident = identified
    true = board.loop().margins()
    m = ident.margins
    assert len(m.crossover_hz) == 1                              # the upper one, in the band
    assert m.crossover_hz[0] == pytest.approx(true.crossover_hz[-1], rel=5e-3)
    assert m.phase_margin_deg == pytest.approx(true.phase_margin_deg, abs=0.5)
    assert m.gain_margin_db == pytest.approx(true.gain_margin_db, abs=0.5)
    assert m.band_hz[0] == pytest.approx(20.0, rel=0.01)
    # the identified model's loop sees the low crossover too, below the band
    mm = ident.model_margins
    assert mm.crossover_hz[0] < 20.0
    assert mm.phase_margin_deg == pytest.approx(true.phase_margin_deg, abs=0.2)


def test_a_secondary_mode_in_the_band_is_found_and_fitted(plan):
    truth = OFF_BOX
    board = SyntheticBoard(actuator=truth, mode=MODE)
    res, _ = measure(plan, board, seed=21)
    ident = identify(res, NOMINAL_PLANT, FMT, FACTORY)
    assert ident.mode_test.accepted, ident.mode_test.reason
    md = ident.fit.mode
    assert md.freq_hz == pytest.approx(MODE[1], rel=0.02)
    assert md.g == pytest.approx(MODE[0], rel=0.2)
    for n, e in _rel(ident.fit, truth).items():
        assert abs(e) < 0.01, (n, e)
    # one sweep, so the 99 % intervals (over 20 sweeps with this mode the 95 % intervals held
    # each coefficient in 95 % of them)
    ident99 = identify(res, NOMINAL_PLANT, FMT, secondary_mode=True, confidence=0.99)
    for n in ("k", "alpha", "beta"):
        assert ident99.fit.parameters[n].contains(getattr(truth, n)), n
    # without the mode the fit is visibly wrong: chi2 far above its degrees of freedom
    assert ident.base.reduced_chi2 > 10


def test_bootstrap_intervals_agree_with_the_jacobian_ones(identified):
    truth, _, res, _ = identified
    fit = fit_plant(res.freq_hz, res.G, res.G_std, NOMINAL_PLANT, FMT, bootstrap=60, seed=1)
    for n in ("k", "alpha", "beta"):
        p = fit.parameters[n]
        w_j = p.ci[1] - p.ci[0]
        w_b = p.ci_bootstrap[1] - p.ci_bootstrap[0]
        assert 0.6 < w_b / w_j < 1.4, n


def test_identify_summary_is_plain_data(identified):
    import json

    _, _, _, ident = identified
    d = json.loads(json.dumps(ident.to_dict()))
    assert set(d["parameters"]) == {"k", "alpha", "beta"}
    assert d["secondary_mode"]["accepted"] is False


@pytest.mark.parametrize("kw, match", [
    (dict(f_hz=np.array([100.0, 200.0])), "cannot determine"),
    (dict(g_std=np.zeros(31)), "uncertainties > 0"),
    (dict(g_std=np.ones(30)), "differ in shape"),
])
def test_bad_fit_input_is_an_identification_error(kw, match):
    f = np.geomspace(20, 20e3, 31)
    g = plant_model_response(f, TRUE, 2.5, 50e3, FMT)
    args = dict(f_hz=f, g=g, g_std=1e-3 * np.abs(g))
    args.update(kw)
    if args["f_hz"].size == 2:
        args["g"], args["g_std"] = g[:2], 1e-3 * np.abs(g[:2])
    with pytest.raises(IdentificationError, match=match):
        fit_plant(args["f_hz"], args["g"], args["g_std"], NOMINAL_PLANT, FMT)


# -- on the emulated drive ---------------------------------------------------------------------


def _emulated_sweep(scenario, plan):
    from emulator import Drive
    from emulator.firmware_capture import decimate

    drive = Drive(scenario)
    fc = drive.controller
    board = QuantizedController(fc.sections, fc.shifts, fc.gain, FMT)
    drive.run(int(0.3 * FS), mode="regulate", record=False)      # the loop settles
    ms = []
    for p in plan.points:
        kw = dict(mode="inject", injection_hz=p.freq_hz, injection_m_s=plan.amplitude_m_s)
        drive.run(p.settle_ticks, record=False, **kw)
        d = p.decimation
        cap = drive.run(3 * (d - 1) + (p.samples - 1) * d + 1, **kw)
        codes = {"vm": decimate(cap.codes["vm"], d, p.samples) * cap.lsb["vm"],
                 "uf": decimate(cap.codes["uf"], d, p.samples) * cap.lsb["uf"],
                 "inj": decimate(cap.codes["inj"], d, p.samples, 16) * cap.lsb["vm"]}
        ms.append(demodulate(p, codes, scenario.rotation_hz))
    return analyze_sweep(ms, board, FMT), board


@pytest.mark.parametrize("alpha_f, beta_f", [(1.0, 1.0), (0.8, 1.2)])
def test_identification_on_the_emulated_drive(alpha_f, beta_f):
    from emulator import Scenario

    sc = Scenario.default()
    sc = sc.replace(actuator={"alpha": alpha_f * sc.actuator.alpha,
                              "beta": beta_f * sc.actuator.beta})
    truth = Actuator(sc.actuator.k, sc.actuator.alpha, sc.actuator.beta)
    plan = plan_sweep(nominal_loop(), sc.rotation_hz)
    res, board = _emulated_sweep(sc, plan)
    ident = identify(res, NOMINAL_PLANT, FMT, board)
    for n, e in _rel(ident.fit, truth).items():
        assert abs(e) < 0.01, (n, e)
        assert ident.fit.parameters[n].contains(getattr(truth, n)), (n, ident.fit.parameters[n])
    assert ident.k_c.value == pytest.approx(1.6, rel=0.01)
    assert not ident.mode_test.accepted
