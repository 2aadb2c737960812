"""Robust synthesis: the controller it returns, checked independently of its own verifier."""

import dataclasses

import control
import numpy as np
import pytest

from design import DesignConfig, DesignError, riccati_cross_check, synthesize
from design.synthesis import channels_for
from tests.design.test_verify import independent_stable, independent_ws_norm

F = np.geomspace(0.1, 2e5, 60001)


@pytest.fixture(scope="module")
def cfg():
    return DesignConfig.default()


@pytest.fixture(scope="module")
def result(cfg):
    return synthesize(cfg.plant, cfg.weight_tf(), cfg.synthesis, k_c=1.6)


def _polys(result):
    tf = control.ss2tf(result.controller)
    return np.squeeze(tf.num[0][0]), np.squeeze(tf.den[0][0])


def test_controller_meets_ws_below_one_on_every_vertex_and_sample(cfg, result):
    num, den = _polys(result)
    plants = cfg.plant.vertices() + cfg.plant.samples(20, seed=11) + [cfg.plant.nominal]
    for act in plants:
        assert independent_stable(num, den, act, cfg.plant.kv), act
        assert independent_ws_norm(num, den, *cfg.weight, act, cfg.plant.kv, F) < 1.0, act
    assert result.meets_specification


def test_lmi_guarantee_holds_and_respects_the_s0_bound(cfg, result):
    # P has a zero at s = 0, so S(0) = 1 and no controller beats |W(0)| = 1.07e7/2.68e7
    w0 = 1.07e7 / 2.68e7
    assert result.gamma_w >= w0
    assert w0 <= result.robust_gamma_worst <= result.gamma < 1.0


def test_controller_is_buildable_on_the_board(cfg, result):
    C = result.controller
    assert np.allclose(C.D, 0.0)  # strictly proper: it rolls off
    assert result.order <= 8  # four second-order sections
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


def test_loop_on_the_board_with_delay_and_driver_stays_stable(cfg, result):
    from design import verify

    tau = (cfg.implementation.delay_ticks + 0.5) / cfg.implementation.loop_rate_hz
    v = verify(result.controller, cfg.plant, cfg.weight_tf(), n_samples=8, driver=True,
               delay_s=tau)
    assert v.all_stable
    assert v.worst_ws < 1.0
    assert v.nominal.phase_margin_deg > 30.0


def test_gain_adjusted_plant_is_verified(result):
    adj = result.verification.gain_adjusted
    assert adj is not None and adj.actuator.k == pytest.approx(574 * 1.6)
    assert adj.stable


def test_lambda_search_found_the_minimum_of_its_history(result):
    finite = [p for p in result.lambda_history if np.isfinite(p.gamma)]
    best = min(finite, key=lambda p: p.gamma)
    assert result.lam == best.lam
    # the guarantee is the backed-off optimum
    assert result.gamma == pytest.approx(best.gamma * 1.03, rel=1e-9)


def test_lmi_and_riccati_agree_on_the_regularized_problem(cfg, result):
    check = riccati_cross_check(cfg.plant, cfg.weight_tf(), result.lam, cfg.synthesis,
                                rho=1e-2)
    assert check.relative_difference < 0.01
    assert check.gamma_lmi == pytest.approx(check.gamma_riccati, rel=0.01)


def test_a_weight_above_the_s0_bound_cannot_be_met(cfg):
    big = control.tf([3 * 2.7e3, 3 * 4.24e5, 3 * 1.07e7], cfg.weight[1])  # |W(0)| = 1.2
    opts = dataclasses.replace(cfg.synthesis, samples=0)
    r = synthesize(cfg.plant, big, opts)
    assert r.gamma_w >= 1.19
    assert not r.meets_specification


def test_unstable_weight_is_refused(cfg):
    with pytest.raises(DesignError, match="stable"):
        synthesize(cfg.plant, control.tf([1.0], [1.0, -10.0]), cfg.synthesis)
