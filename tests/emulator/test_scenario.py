"""Scenario files: the built-in default, loading, and errors that name the offending key."""

from __future__ import annotations

import pytest

from emulator import Scenario, ScenarioError


def test_default_is_the_papers_drive(scenario):
    assert scenario.actuator.k == pytest.approx(1.6 * 574)       # K_c = 1.6 (Section 4)
    assert (scenario.actuator.alpha, scenario.actuator.beta) == (420.0, 179000.0)   # eq. (14)
    assert scenario.driver.kv == 2.5 and scenario.driver.cutoff_hz == 50e3
    assert scenario.disk.rpm == 7200 and scenario.adc.bits == 12
    assert scenario.dsp.loop_rate_hz == 500e3 and scenario.seek.tracks == 200
    assert scenario.vm_lsb_m_s == pytest.approx(0.2 / 2048)
    assert scenario.dac_lsb_v == pytest.approx(0.25 / 32768)


def test_public_keys_exist(scenario):
    data = scenario.to_dict()
    for section, keys in {
        "actuator": ["k", "alpha", "beta"],
        "driver": ["kv", "cutoff_hz", "current_limit_a"],
        "disk": ["rpm", "reference_rpm", "harmonics_mm_s", "variation", "seed", "noise_mm_s",
                 "bias_mm_s"],
        "adc": ["bits", "rate_hz", "vm_full_scale_m_s", "uf_full_scale_v"],
        "dsp": ["loop_rate_hz", "delay_ticks", "dac_bits"],
        "seek": ["track_pitch_um", "tracks", "peak_velocity_mm_s"],
    }.items():
        assert set(keys) <= set(data[section]), section


def test_partial_file_keeps_defaults_and_round_trips(tmp_path, scenario):
    path = tmp_path / "six_x.toml"
    path.write_text("[disk]\nrpm = 3600\n[actuator]\nk = 574\n")
    sc = Scenario.load(path)
    assert sc.disk.rpm == 3600.0 and sc.actuator.k == 574.0
    assert sc.driver == scenario.driver
    again = tmp_path / "again.toml"
    again.write_text(sc.to_toml())
    assert Scenario.load(again) == sc


@pytest.mark.parametrize("text, named", [
    ("[disk]\nrmp = 3600\n", "[disk] rmp"),
    ("[disks]\nrpm = 3600\n", "[disks]"),
    ("[disk]\nrpm = '3600'\n", "[disk] rpm"),
    ("[adc]\nbits = 12.5\n", "[adc] bits"),
    ("[disk]\nharmonics_mm_s = [1.0, 'x']\n", "[disk] harmonics_mm_s[1]"),
    ("[actuator]\nk = -3.0\n", "[actuator] k"),
    ("[dsp]\ndelay_ticks = true\n", "[dsp] delay_ticks"),
    ("[adc]\nrate_hz = 250000\n", "[adc] rate_hz"),
    ("[disk\nrpm = 1\n", "not valid TOML"),
])
def test_bad_file_names_the_problem(tmp_path, text, named):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        Scenario.load(path)
    assert named in str(err.value) and "bad.toml" in str(err.value)


def test_missing_file_is_a_scenario_error(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        Scenario.load(tmp_path / "nope.toml")


def test_replace_changes_one_key_and_validates(scenario):
    sc = scenario.replace(disk={"rpm": 3600})
    assert sc.disk.rpm == 3600.0 and scenario.disk.rpm == 7200.0
    assert sc.rotation_hz == 60.0
    with pytest.raises(ScenarioError, match=r"\[disk\] speed"):
        scenario.replace(disk={"speed": 3600})
