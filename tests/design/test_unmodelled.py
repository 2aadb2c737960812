"""The unmodelled high-frequency dynamics and their cover W_T, checked member by member."""

import numpy as np
import pytest

from design import Actuator, ConfigError, DesignConfig
from design.unmodelled import UnmodelledDynamics


@pytest.fixture(scope="module")
def cfg():
    return DesignConfig.default()


@pytest.fixture(scope="module")
def cover(cfg):
    um = cfg.synthesis.unmodelled
    return um, um.cover(cfg.plant.nominal, cfg.implementation.loop_rate_hz)


def _deviation(f, act: Actuator, fm, q, sign, g_m, tau, fc):
    """|P_true e^{-s tau} / (1 + s/w_c) / P - 1| written out from the module's definition."""
    s = 2j * np.pi * f
    p = act.k * s / (s * s + act.alpha * s + act.beta)
    wm = 2 * np.pi * fm
    mode = sign * g_m * act.k * s / (s * s + wm / q * s + wm * wm)
    return np.abs((p + mode) / p * np.exp(-s * tau) / (1 + s / (2 * np.pi * fc)) - 1)


def test_cover_lies_above_every_member_of_the_family(cfg, cover):
    um, c = cover
    rng = np.random.default_rng(4)
    f = np.geomspace(50.0, 250e3, 3000)
    w_t = c.magnitude(f)
    for _ in range(300):
        fm = float(np.exp(rng.uniform(np.log(10e3), np.log(30e3))))
        q = float(np.exp(rng.uniform(np.log(um.q_min), np.log(um.q_max))))
        dev = _deviation(np.append(f, fm), cfg.plant.nominal, fm, q, rng.choice([-1, 1]),
                         um.mode_gain, 3e-6, 50e3)
        assert np.all(dev[:-1] <= w_t), (fm, q)
        assert dev[-1] <= c.magnitude([fm])[0]  # the peak itself, off the grid
    assert c.oversize >= 1.0 + um.cover_margin - 1e-9


def test_the_family_is_what_the_defaults_say(cfg, cover):
    um, c = cover
    assert um.band_hz == (10e3, 30e3) and um.q_max == 30.0
    # a Q = 30 mode peaks at twice the rigid body's response (+9.5 dB)
    dev = _deviation(np.array([15e3]), cfg.plant.nominal, 15e3, 30.0, 1, um.mode_gain, 0.0,
                     1e12)
    assert dev[0] == pytest.approx(2.0, rel=0.01)
    # the cover is small where the loop still has gain and large across the band
    assert c.magnitude([1000.0])[0] < 0.1
    assert c.magnitude([10e3])[0] > 2.0


def test_bad_family_is_refused_naming_the_key(cfg, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[unmodelled]\nband_low_hz = 40000.0\nband_high_hz = 30000.0\n")
    with pytest.raises(ConfigError, match="unmodelled"):
        DesignConfig.load(bad)
    with pytest.raises(ConfigError, match="cover_order"):
        UnmodelledDynamics(cover_order=5)
