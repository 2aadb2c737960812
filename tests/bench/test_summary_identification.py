"""summary.json's identification section (schema 3): validated on write and read, one line
naming the key when it is wrong; files of schema 2 (no such section) are still read."""

from __future__ import annotations

import copy
import json

import pytest

from bench.summary import SummaryError, read_summary, write_summary

from .test_summary import full_summary

IDENTIFICATION = {
    "points": 31, "rpm": 7200.0, "band_hz": [20.0, 19978.0], "board_time_s": 5.89,
    "coherence_min": 0.997,
    "identified": {"k": 918.4, "alpha": 420.0, "beta": 179000.0, "k_c": 1.6,
                   "k_std": 0.09, "alpha_std": 0.1, "beta_std": 30.0,
                   "k_ci": [918.2, 918.6], "alpha_ci": [419.8, 420.2],
                   "beta_ci": [178940.0, 179060.0], "k_c_ci": [1.5997, 1.6003],
                   "confidence": 0.95},
    "margins": {"measured": {"phase_margin_deg": 79.3, "gain_margin_db": 26.9,
                             "crossover_hz": [1274.0], "stability_margin": 0.878},
                "model": {"phase_margin_deg": 79.3, "gain_margin_db": None,
                          "crossover_hz": [0.7, 1274.0], "stability_margin": 0.879},
                "datasheet": None},
    "design": None,
}


def _with(section):
    s = full_summary()
    s["identification"] = section
    return s


def test_a_complete_identification_round_trips(tmp_path):
    path = write_summary(tmp_path / "summary.json", _with(IDENTIFICATION))
    assert read_summary(path)["identification"]["identified"]["k"] == 918.4


@pytest.mark.parametrize("change, key", [
    (lambda s: s["identified"].update(k=920.0), "identification.identified.k_ci"),
    (lambda s: s["identified"].pop("beta_ci"), "identification.identified.beta_ci"),
    (lambda s: s["identified"].update(confidence=95), "identification.identified.confidence"),
    (lambda s: s["margins"].pop("measured"), "identification.margins.measured"),
    (lambda s: s["margins"]["measured"].update(crossover_hz=[1274.0, 10.0]),
     "identification.margins.measured.crossover_hz"),
    (lambda s: s.update(coherence_min=1.5), "identification.coherence_min"),
    (lambda s: s.update(points=0), "identification.points"),
])
def test_a_broken_identification_is_one_line_naming_the_key(tmp_path, change, key):
    section = copy.deepcopy(IDENTIFICATION)
    change(section)
    with pytest.raises(SummaryError, match=f"key '{key}'"):
        write_summary(tmp_path / "summary.json", _with(section))
    assert not (tmp_path / "summary.json").exists()


def test_a_schema_2_file_without_the_section_is_still_read(tmp_path):
    s = full_summary()
    s["schema_version"] = 2
    del s["identification"]
    (tmp_path / "summary.json").write_text(json.dumps(s))
    assert read_summary(tmp_path / "summary.json")["schema_version"] == 2
    s["schema_version"] = 3
    (tmp_path / "summary.json").write_text(json.dumps(s))
    with pytest.raises(SummaryError, match="key 'identification': missing"):
        read_summary(tmp_path / "summary.json")
