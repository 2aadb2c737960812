"""Verification of a given controller, checked against independent polynomial arithmetic.

The reference numbers come from numpy polynomials (characteristic polynomial roots, direct
evaluation of the transfer functions), not from the state-space code under test.
"""

import control
import numpy as np
import pytest
from scipy.optimize import brentq

from design import Actuator, DesignConfig, DesignError, verify

# the paper's controller, eq. (16)
PAPER_NUM = [1.9e5, 6.7e9, 2.3e13, 1.1e16]
PAPER_DEN = [1.0, 1.5e5, 3.3e9, 1.6e13, 5.6e15]


def loop_polys(c_num, c_den, act: Actuator, kv: float):
    """Numerator/denominator of L = C K_v P as numpy polynomials."""
    return (np.polymul(c_num, [kv * act.k, 0.0]),
            np.polymul(c_den, [1.0, act.alpha, act.beta]))


def independent_ws_norm(c_num, c_den, w_num, w_den, act, kv, f_hz):
    s = 2j * np.pi * f_hz
    ln, ld = loop_polys(c_num, c_den, act, kv)
    L = np.polyval(ln, s) / np.polyval(ld, s)
    return np.max(np.abs(np.polyval(w_num, s) / np.polyval(w_den, s) / (1 + L)))


def independent_stable(c_num, c_den, act, kv):
    ln, ld = loop_polys(c_num, c_den, act, kv)
    return bool(np.all(np.roots(np.polyadd(ld, ln)).real < 0))


@pytest.fixture(scope="module")
def cfg():
    return DesignConfig.default()


@pytest.fixture(scope="module")
def paper_check(cfg):
    return verify(control.tf(PAPER_NUM, PAPER_DEN), cfg.plant, cfg.weight_tf(), n_samples=16)


def test_paper_controller_ws_norm_matches_independent_evaluation(cfg, paper_check):
    f = np.geomspace(1.0, 1e5, 200001)
    for case in [paper_check.nominal, *paper_check.vertices]:
        ref = independent_ws_norm(PAPER_NUM, PAPER_DEN, *cfg.weight, case.actuator,
                                  cfg.plant.kv, f)
        assert case.ws_norm == pytest.approx(ref, rel=1e-4), case.name
        assert case.ws_norm_linf == pytest.approx(ref, rel=1e-4), case.name


def test_paper_controller_is_stable_on_the_box_and_below_one(cfg, paper_check):
    for case in paper_check.cases:
        assert case.stable == independent_stable(PAPER_NUM, PAPER_DEN, case.actuator,
                                                 cfg.plant.kv)
    assert paper_check.all_stable
    # the paper's claim (12): ||W S|| < 1 on the whole +-10 % box
    assert paper_check.worst_ws < 1.0
    assert paper_check.nominal.ws_norm == pytest.approx(0.855, abs=1e-3)


def test_crossovers_are_where_the_loop_gain_is_one(cfg, paper_check):
    ln, ld = loop_polys(PAPER_NUM, PAPER_DEN, cfg.plant.nominal, cfg.plant.kv)

    def g(f):
        s = 2j * np.pi * f
        return np.log(abs(np.polyval(ln, s) / np.polyval(ld, s)))

    ref = [brentq(g, 1.0, 50.0, xtol=1e-10), brentq(g, 100.0, 2000.0, xtol=1e-10)]
    np.testing.assert_allclose(paper_check.nominal.crossover_hz, ref, rtol=1e-5)
    # the loop gain rises through 1 at 10 Hz (zero of P at s = 0) and falls through 1 at 351 Hz
    assert ref[0] == pytest.approx(10.07, abs=0.01) and ref[1] == pytest.approx(351.45, abs=0.1)
    s = 2j * np.pi * ref[1]
    pm = 180 - abs(np.degrees(np.angle(np.polyval(ln, s) / np.polyval(ld, s))))
    assert paper_check.nominal.phase_margins_deg[1] == pytest.approx(pm, abs=1e-3)


def test_an_unstable_loop_is_reported(cfg):
    # a negative gain: characteristic polynomial s^2 + (alpha - 5 K_v k) s + beta is unstable
    v = verify(control.tf([-5.0], [1.0]), cfg.plant, cfg.weight_tf(), n_samples=0)
    assert not v.all_stable and v.first_unstable == "nominal"
    assert v.nominal.max_pole_real > 0


def test_gain_adjusted_plant_is_checked(cfg):
    v = verify(control.tf(PAPER_NUM, PAPER_DEN), cfg.plant, cfg.weight_tf(), k_c=1.6,
               n_samples=0)
    act = cfg.plant.nominal.scaled(1.6)
    ref = independent_ws_norm(PAPER_NUM, PAPER_DEN, *cfg.weight, act, cfg.plant.kv,
                              np.geomspace(1.0, 1e5, 200001))
    assert v.gain_adjusted.ws_norm == pytest.approx(ref, rel=1e-4)
    assert v.gain_adjusted.actuator.k == pytest.approx(574 * 1.6)


def test_delay_and_driver_cost_phase(cfg):
    K = control.tf(PAPER_NUM, PAPER_DEN)
    plain = verify(K, cfg.plant, cfg.weight_tf(), n_samples=0).nominal
    board = verify(K, cfg.plant, cfg.weight_tf(), n_samples=0, driver=True,
                   delay_s=3e-6).nominal
    fc = plain.crossover_hz[-1]
    lag = np.degrees(2 * np.pi * fc * 3e-6 + np.arctan(fc / 50e3))
    assert plain.phase_margins_deg[-1] - board.phase_margins_deg[-1] == pytest.approx(lag, rel=0.02)


def test_discrete_controller_is_refused(cfg):
    with pytest.raises(DesignError, match="continuous"):
        verify(control.tf([1.0], [1.0, -0.5], 2e-6), cfg.plant, cfg.weight_tf())
