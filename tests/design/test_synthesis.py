"""Robust synthesis: the controller it returns, checked independently of its own verifier.

Reference numbers here come from numpy polynomial arithmetic (loop polynomials, characteristic
roots, responses on dense grids), never from the state-space code under test.
"""

import dataclasses
import itertools
import math

import control
import numpy as np
import pytest

from design import (
    DesignConfig,
    DesignError,
    InfeasibleError,
    VerificationError,
    riccati_cross_check,
    synthesize,
)
from design.synthesis import _Search, channels_for, diagnose, weight_floor
from tests.design.test_verify import independent_stable, independent_ws_norm

F = np.geomspace(0.01, 2e5, 60001)
FLOOR = 1.07e7 / 2.68e7  # |W(0)| of eq. (15): P(0) = 0 forces S(0) = 1


@pytest.fixture(scope="module")
def cfg():
    return DesignConfig.default()


@pytest.fixture(scope="module")
def result(cfg):
    """The implementable default (the board's channels and the unmodelled dynamics)."""
    return synthesize(cfg.plant, cfg.weight_tf(), cfg.synthesis)


def _polys(result):
    tf = control.ss2tf(result.controller)
    return np.squeeze(tf.num[0][0]), np.squeeze(tf.den[0][0])


def _worst_ws(result, cfg, plants):
    num, den = _polys(result)
    return max(independent_ws_norm(num, den, *cfg.weight, a, cfg.plant.kv, F) for a in plants)


def test_controller_meets_ws_below_one_on_every_vertex_and_sample(cfg, result):
    num, den = _polys(result)
    plants = cfg.plant.vertices() + cfg.plant.samples(20, seed=11) + [cfg.plant.nominal]
    for act in plants:
        assert independent_stable(num, den, act, cfg.plant.kv), act
        assert independent_ws_norm(num, den, *cfg.weight, act, cfg.plant.kv, F) < 1.0, act
    assert result.meets_specification


def test_implementable_design_reaches_the_floor_on_the_box(cfg, result):
    worst = _worst_ws(result, cfg, cfg.plant.vertices() + cfg.plant.samples(40, seed=3))
    assert FLOOR * (1 - 1e-4) <= worst <= 1.03 * FLOOR
    # the certificate covers what was verified, and nothing is below the proven floor
    assert result.floor == pytest.approx(FLOOR, rel=1e-12)
    assert worst <= result.gamma * (1 + 2e-3)
    assert result.gamma >= FLOOR


def test_the_multipliers_refine_the_scalar_point(result):
    first = result.scale_history[0]
    assert np.all(first.scales == first.scales[0])  # the alternation starts at the scalar
    assert result.gamma <= first.gamma_certified
    assert np.ptp(np.log10(result.scales)) > 0.5  # the channels ended up weighted apart


def test_lambda_search_spans_eight_decades_around_the_problem_scale(result):
    lams = np.array([p.lam for p in result.lambda_history])
    assert np.log10(lams.max() / lams.min()) >= 8.0 - 1e-9
    best = min(result.lambda_history, key=lambda p: p.gamma)
    assert result.lam == best.lam


def _mode_loop_ok(num, den, act, kv, fm, q, sign, tau, fc):
    """Stability and the smallest phase margin of C K_v (P + mode) D e^{-s tau}, all from
    polynomials: the delay by a Pade(3) for the roots, exactly on the grid for the margins."""
    wm = 2 * np.pi * fm
    gm = sign * act.k / 15.0
    # P + mode = k s / (s^2 + a s + b) + gm s / (s^2 + wm/q s + wm^2)
    d1, d2 = [1.0, act.alpha, act.beta], [1.0, wm / q, wm * wm]
    pn = np.polyadd(np.polymul([act.k, 0.0], d2), np.polymul([gm, 0.0], d1))
    pd = np.polymul(d1, d2)
    wc = 2 * np.pi * fc
    pn, pd = np.polymul(pn, [kv * wc]), np.polymul(pd, [1.0, wc])
    dn, dd = control.pade(tau, 3)
    ln = np.polymul(np.polymul(num, pn), dn)
    ld = np.polymul(np.polymul(den, pd), dd)
    stable = bool(np.all(np.roots(np.polyadd(ld, ln)).real < 0))
    f = np.unique(np.concatenate([np.geomspace(10, 2.5e5, 20000),
                                  fm * (1 + np.linspace(-6, 6, 241) / q)]))
    s = 2j * np.pi * f
    L = (np.polyval(num, s) / np.polyval(den, s) * np.polyval(pn, s) / np.polyval(pd, s)
         * np.exp(-s * tau))
    lm = np.log(np.abs(L) + 1e-300)
    idx = np.nonzero(np.signbit(lm[:-1]) != np.signbit(lm[1:]))[0]
    pm = min((180 - abs(np.degrees(np.angle(L[i]))) for i in idx), default=math.inf)
    return stable, pm


def test_stable_with_30_degrees_for_a_mode_anywhere_in_10_to_30_khz(cfg, result):
    num, den = _polys(result)
    tau = 2e-6 + 1e-6  # one tick of computation delay and half a tick of ZOH
    for act in [cfg.plant.nominal] + cfg.plant.vertices()[::3]:
        for fm, q, sign in itertools.product((10e3, 14e3, 20e3, 30e3), (30.0, 3.0), (1, -1)):
            stable, pm = _mode_loop_ok(num, den, act, cfg.plant.kv, fm, q, sign, tau, 50e3)
            assert stable, (act, fm, q, sign)
            assert pm >= 30.0, (act, fm, q, sign, pm)
    assert result.modes is not None and result.modes.passed
    assert result.modes.cases >= 9 * 25 * 3 * 2


def test_controller_is_buildable_on_the_board(cfg, result):
    C = result.controller
    assert np.allclose(C.D, 0.0)  # strictly proper: it rolls off
    assert result.order <= 2 * cfg.implementation.max_sections
    assert np.all(np.linalg.eigvals(C.A).real < 0)
    # the K S weight: |K S| <= K_max gamma, checked from polynomials
    k_max = channels_for(cfg.plant, cfg.synthesis).k_max_v_per_m_s
    num, den = _polys(result)
    s = 2j * np.pi * F
    ln = np.polymul(num, [cfg.plant.kv * 574.0, 0.0])
    ld = np.polymul(den, [1.0, 420.0, 179000.0])
    L = np.polyval(ln, s) / np.polyval(ld, s)
    ks = np.abs(np.polyval(num, s) / np.polyval(den, s) / (1 + L))
    assert ks.max() <= k_max * result.gamma
    # every pole well below the 250 kHz Nyquist frequency of the 500 kHz loop
    assert np.max(np.abs(np.linalg.eigvals(C.A))) < 2 * np.pi * 250e3 / 2


def test_gain_adjusted_plant_is_verified(cfg):
    r = synthesize(cfg.plant, cfg.weight_tf(), dataclasses.replace(cfg.synthesis, samples=0),
                   k_c=1.05)
    adj = r.verification.gain_adjusted
    assert adj is not None and adj.actuator.k == pytest.approx(574 * 1.05)
    assert adj.stable


def test_lmi_and_riccati_agree_on_the_regularized_problem(cfg, result):
    check = riccati_cross_check(cfg.plant, cfg.weight_tf(), result.lam, cfg.synthesis,
                                rho=1e-2)
    assert check.relative_difference < 0.01


def test_a_weight_above_one_at_dc_is_refused_with_what_to_relax(cfg):
    big = control.tf([3 * 2.7e3, 3 * 4.24e5, 3 * 1.07e7], cfg.weight[1])  # |W(0)| = 1.2
    with pytest.raises(InfeasibleError, match=r"\|W\(0\)\| = 1.2 >= 1.*factor of at least 1.2"):
        synthesize(cfg.plant, big, cfg.synthesis)


def test_a_gamma_below_the_proven_floor_is_refused(cfg, monkeypatch):
    # a solver that "certifies" 10 % below |W(0)| is wrong, whatever it says
    monkeypatch.setattr(_Search, "certify", lambda self, loop, g, m: 0.9 * FLOOR)
    opts = dataclasses.replace(cfg.synthesis, implementable=False, samples=0)
    with pytest.raises(VerificationError, match="below the proven floor"):
        synthesize(cfg.plant, cfg.weight_tf(), opts)


def test_an_infeasible_request_names_what_binds(cfg):
    opts = dataclasses.replace(cfg.synthesis, implementable=False)
    at_dc = control.tf([2.0], [1.0 / 200.0, 1.0])  # |W(0)| = 2
    msg = diagnose(cfg.plant, at_dc, opts)
    assert "|W(0)| = 2" in msg and "factor of at least 2" in msg
    # a 300x demand at the resonance: no controller reaches it even on the nominal plant
    steep = control.tf([300.0 * 2 * np.pi * 67, 0.0], [1.0, 2 * np.pi * 67])
    steep = steep * control.tf([1.0], [1.0 / (2 * np.pi * 2000), 1.0])
    msg = diagnose(cfg.plant, steep, opts)
    assert "nominal plant binds" in msg
    factor = float(msg.split("factor of about ")[1].split()[0])
    # and the factor it names is right: shrunk by it the nominal plant no longer binds, shrunk
    # by half of it, it still does
    assert "nominal plant binds" not in diagnose(cfg.plant, steep * (1.0 / factor), opts)
    assert "nominal plant binds" in diagnose(cfg.plant, steep * (2.0 / factor), opts)


def test_weight_floor_is_w_at_dc(cfg):
    assert weight_floor(cfg.weight_tf()) == pytest.approx(FLOOR, rel=1e-12)


def test_unstable_weight_is_refused(cfg):
    with pytest.raises(DesignError, match="stable"):
        synthesize(cfg.plant, control.tf([1.0], [1.0, -10.0]), cfg.synthesis)


def test_near_real_pairs_become_critically_damped_with_the_dc_gain_kept():
    import importlib

    synthesis = importlib.import_module("design.synthesis")
    z = np.array([-75 + 30j, -75 - 30j, -1000.0])                # zeta 0.93
    p = np.array([-200 + 50j, -200 - 50j, -5.0, -3000.0, -2e5])  # zeta 0.97
    c = control.ss(control.zpk(z, p, 1e8))
    r = synthesis.realify_pairs(c)
    assert np.allclose(np.sort(np.linalg.eigvals(r.A).real),
                       np.sort([-2e5, -3000, -abs(p[0]), -abs(p[0]), -5.0]), rtol=1e-6)
    assert np.max(np.abs(np.imag(np.linalg.eigvals(r.A)))) < 1e-6
    w = np.geomspace(1e-2, 1e6, 300)
    ratio = np.abs(r(1j * w) / c(1j * w))
    assert abs(ratio[0] - 1) < 1e-7
    zeta = 75 / abs(z[0])
    assert np.max(np.abs(ratio - 1)) < (1 - zeta) / zeta
    # a controller without such pairs is returned as it is
    plain = control.ss(control.zpk([-1000.0], [-200 + 300j, -200 - 300j, -5.0], 1e6))
    assert synthesis.realify_pairs(plain) is plain
