"""A population of drives through the whole design and the predicted seek (slow)."""

import numpy as np
import pytest

from design import DesignConfig
from design.population import draw_drives, predict


def test_drives_are_drawn_reproducibly_over_the_ranges_asked():
    a, b = draw_drives(40, seed=3), draw_drives(40, seed=3)
    assert [d.gain for d in a] == [d.gain for d in b]
    cfg = DesignConfig.default()
    gains = np.array([d.gain for d in a])
    assert gains.min() >= 0.5 and gains.max() <= 2.0 and np.ptp(gains) > 1.0
    alphas = np.array([d.actuator.alpha for d in a])
    assert np.all(np.abs(alphas - 420.0) <= cfg.plant.bounds.alpha)
    fund = np.array([d.harmonics_m_s[0] for d in a])
    assert fund.min() >= 0.5e-3 and fund.max() <= 12e-3 and fund.max() > 6e-3
    assert {d.rpm for d in a} == {3600.0, 7200.0}
    assert all(np.all(np.diff(d.harmonics_m_s) < 0) for d in a)  # decaying harmonics


@pytest.mark.slow
def test_every_drive_of_the_population_gets_a_controller_that_passes_its_seek():
    cfg = DesignConfig.default()
    failures = []
    for d in draw_drives(50, seed=1, cfg=cfg):
        p = predict(d, cfg)
        if not p.passed:
            failures.append((d.index, p.error, p.tracking_error_m_s, p.residual_m_s))
        else:
            assert p.tracking_error_m_s <= cfg.tolerance_m_s
            assert p.residual_m_s <= cfg.tolerance_m_s
            assert np.all(p.harmonic_error_m_s <= cfg.v_emx_m_s)
            assert p.gamma >= p.floor and p.worst_ws <= p.gamma * 1.002
    assert failures == []
