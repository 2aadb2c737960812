"""The design configuration file: defaults are the paper, bad files name the key."""

import pytest

from design import ConfigError, DesignConfig


def test_default_is_the_papers_drive():
    c = DesignConfig.default()
    assert (c.plant.nominal.k, c.plant.nominal.alpha, c.plant.nominal.beta) == (574, 420, 179000)
    assert c.plant.kv == 2.5 and c.plant.driver_cutoff_hz == 50e3
    # the issue's +-10 % box (the paper's printed numbers are 5 %)
    assert c.plant.bounds.k == pytest.approx(0.1 * 574)
    assert c.weight == ([2.7e3, 4.24e5, 1.07e7], [1.0, 942.5, 2.84e5, 2.68e7])
    assert c.v_emx_m_s == pytest.approx(1e-3 / 3, rel=1e-3)
    assert c.synthesis.implementable is True
    assert c.implementation.loop_rate_hz == 500e3


def test_file_overrides_defaults_key_by_key(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text("[uncertainty]\nk = 28.7\n[synthesis]\nimplementable = false\n"
                 "[seek]\ntracks = 100\n")
    c = DesignConfig.load(p)
    assert c.plant.bounds.k == 28.7 and c.plant.bounds.alpha == 42.0
    assert c.synthesis.implementable is False
    assert c.section("seek") == {"tracks": 100}
    assert c.section("estimation") == {}


def test_empty_weight_table_means_fit(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text("[weight]\n")
    assert DesignConfig.load(p).weight is None


@pytest.mark.parametrize("text, key", [
    ("[plant]\nkk = 1.0\n", "plant.kk"),
    ("[plant]\nk = 'big'\n", "plant.k"),
    ("[synthesis]\nimplementable = 1\n", "synthesis.implementable"),
    ("[implementation]\ndelay_ticks = 1.5\n", "implementation.delay_ticks"),
    ("[bogus]\nx = 1\n", "bogus"),
    ("[weight]\nnum = [1.0]\n", "den"),
    ("[weight]\nnum = [1.0, 2.0, 3.0]\nden = [1.0, 2.0]\n", "proper"),
    ("[uncertainty]\nbeta = 200000.0\n", "beta"),
    ("[synthesis]\nlambda_min = 10.0\nlambda_max = 1.0\n", "lambda_min"),
    ("[requirements]\ntolerance_mm_s = 0.0\n", "tolerance_mm_s"),
])
def test_bad_file_names_the_key(tmp_path, text, key):
    p = tmp_path / "d.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.").replace("[", r"\[")):
        DesignConfig.load(p)


def test_missing_file_and_broken_toml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        DesignConfig.load(tmp_path / "none.toml")
    p = tmp_path / "b.toml"
    p.write_text("[plant\n")
    with pytest.raises(ConfigError, match="TOML"):
        DesignConfig.load(p)
