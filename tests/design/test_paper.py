"""The paper reproduced: eq. (14), (15) and the +-10 % box (Section 4)."""

import dataclasses

import control
import numpy as np
import pytest

from design import DesignConfig, synthesize
from tests.design.test_verify import (
    PAPER_DEN,
    PAPER_NUM,
    independent_stable,
    independent_ws_norm,
)

F = np.geomspace(0.1, 2e5, 60001)


@pytest.fixture(scope="module")
def cfg():
    return DesignConfig.default()


@pytest.fixture(scope="module")
def paper_mode(cfg):
    """The paper's problem exactly as posed: W S only, no implementability channel."""
    opts = dataclasses.replace(cfg.synthesis, implementable=False)
    return synthesize(cfg.plant, cfg.weight_tf(), opts)


def test_papers_problem_has_a_controller_below_one_on_the_box(cfg, paper_mode):
    tf = control.ss2tf(paper_mode.controller)
    num, den = np.squeeze(tf.num[0][0]), np.squeeze(tf.den[0][0])
    for act in cfg.plant.vertices() + cfg.plant.samples(30, seed=5):
        assert independent_stable(num, den, act, cfg.plant.kv)
        assert independent_ws_norm(num, den, *cfg.weight, act, cfg.plant.kv, F) < 1.0
    assert paper_mode.gamma < 1.0
    assert paper_mode.order <= 8


def test_papers_problem_is_solved_at_its_floor(cfg, paper_mode):
    """P(0) = 0 forces S(0) = 1, so no controller beats |W(0)| = 0.39925 on any plant; the
    design must be verified within 0.5 % of it on the whole box and guaranteed within 6 %."""
    floor = 1.07e7 / 2.68e7
    tf = control.ss2tf(paper_mode.controller)
    num, den = np.squeeze(tf.num[0][0]), np.squeeze(tf.den[0][0])
    f = np.concatenate([[0.0], F])
    worst = max(independent_ws_norm(num, den, *cfg.weight, a, cfg.plant.kv, f)
                for a in cfg.plant.vertices() + cfg.plant.samples(200, seed=7))
    assert floor * (1 - 1e-6) <= worst <= 1.005 * floor
    assert floor <= paper_mode.gamma <= 1.06 * floor
    assert paper_mode.robust_gamma_worst <= 1.005 * floor


def test_papers_controller_16_on_the_box(cfg):
    worst = max(independent_ws_norm(PAPER_NUM, PAPER_DEN, *cfg.weight, a, cfg.plant.kv, F)
                for a in cfg.plant.vertices())
    assert all(independent_stable(PAPER_NUM, PAPER_DEN, a, cfg.plant.kv)
               for a in cfg.plant.vertices())
    # eq. (16) meets (12) on the +-10 % box, with 7 % to spare at its worst corner
    assert worst == pytest.approx(0.9296, abs=5e-4)


def test_papers_5_percent_box_is_easier(cfg):
    """The paper's printed m_k, m_alpha, m_beta are 5 %: the same controller does better."""
    from design import Bounds, Plant

    half = Plant(cfg.plant.nominal, Bounds.relative(cfg.plant.nominal, 0.05), cfg.plant.kv)
    w5 = max(independent_ws_norm(PAPER_NUM, PAPER_DEN, *cfg.weight, a, half.kv, F)
             for a in half.vertices())
    w10 = max(independent_ws_norm(PAPER_NUM, PAPER_DEN, *cfg.weight, a, half.kv, F)
              for a in cfg.plant.vertices())
    assert w5 < w10
