"""`fineseek run --identify` end to end on the embedded emulated board: it passes where
`fineseek run` passes, and on a drive outside the configuration's box, where the datasheet
design fails, it designs from the measured plant and passes."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from bench.plan import load_config
from bench.summary import read_summary
from emulator import Scenario
from emulator.disturbance import disk_harmonics

from .conftest import HARSH, OFFBOX, run_cli
from .mcap_conformance import check_mcap, check_one_time_base

TRUE_RATIO = 918.4 / 574.0


def _truth(path) -> dict:
    return tomllib.loads(path.read_text())["actuator"]


def test_identify_passes_on_the_default_drive_and_designs_from_the_fit(identify_run):
    s = read_summary(identify_run / "summary.json")
    assert s["outcome"] == "PASS" and s["seek"]["pass"] is True
    assert s["gain_adjustment"] is None           # K_c follows from the fit
    idn = s["identification"]
    assert idn["identified"]["k_c"] == pytest.approx(TRUE_RATIO, rel=1e-3)
    design = json.loads((identify_run / "design.json").read_text())
    assert design["k_c"] == pytest.approx(idn["identified"]["k_c"])
    # the design's plant is the fit, its box at least the configured +-10 %
    d = idn["design"]
    for key in ("k", "alpha", "beta"):
        assert d["nominal"][key] == pytest.approx(idn["identified"][key])
        assert d["bounds"][key] >= 0.1 * d["nominal"][key] * (1 - 1e-9)
    assert {"measured", "model", "datasheet"} <= set(idn["margins"])
    html = (identify_run / "report.html").read_text()
    assert "sweep_bode.png" in html and "identified model" in html
    assert (identify_run / "sweep.json").is_file()
    check_one_time_base(check_mcap(identify_run / "session.mcap"))


def _disturbance_error(summary: dict) -> float:
    """Largest relative error of the run's 7200 rpm harmonics against the disks' truth."""
    sc = Scenario.load(OFFBOX)
    entry = summary["disturbance"]["7200"]
    true = np.mean([disk_harmonics(sc, d, 7200.0).amplitude_m_s
                    for d in range(entry["disks"])], axis=0) * 1e3
    est = np.array([h["amplitude_mm_s"] for h in entry["harmonics"]])
    return float(np.max(np.abs(est / true[:len(est)] - 1)))


def test_off_the_box_the_identified_design_passes(tmp_path):
    """alpha 0.8x and beta 1.2x nominal, outside the configuration's +-10 % box: --identify
    measures the plant, estimates the disks' harmonics within 3 %, designs for a box that
    holds the drive, and passes. (That the datasheet design fails there is the slow test
    below: a second whole run.)"""
    truth = _truth(OFFBOX)
    plant = load_config(None).plant
    for key in ("alpha", "beta"):   # the drive is outside the box the datasheet design covers
        assert abs(truth[key] - getattr(plant.nominal, key)) > getattr(plant.bounds, key), key
    identified = tmp_path / "identified"
    assert run_cli("run", "--fast", "--identify", "--scenario", OFFBOX,
                   "--out", identified) == 0
    s = read_summary(identified / "summary.json")
    assert s["seek"]["pass"] is True and s["flash"]["verified"] is True
    ident = s["identification"]["identified"]
    for key in ("k", "alpha", "beta"):
        assert ident[key] == pytest.approx(truth[key], rel=2e-3), key
        assert abs(ident[key] - truth[key]) < 4 * ident[f"{key}_std"], key
        lo, hi = ident[f"{key}_ci"]
        assert lo <= truth[key] <= hi, key              # the 95 % interval holds the truth
        # the design's box holds the drive (the datasheet's does not)
        d = s["identification"]["design"]
        assert abs(d["nominal"][key] - truth[key]) <= d["bounds"][key], key
    assert abs(0.8 - truth["alpha"] / 420.0) < 1e-9 and abs(1.2 - truth["beta"] / 179e3) < 1e-9
    # the disturbance seen through the identified plant is the disks'
    assert _disturbance_error(s) < 0.03


@pytest.mark.slow
def test_off_the_box_the_datasheet_design_fails(tmp_path):
    """The same drive without --identify: the datasheet run estimates the disturbance through
    the wrong plant (more than 5 % off) and its RAM trial fails; nothing is flashed."""
    datasheet = tmp_path / "datasheet"
    assert run_cli("run", "--fast", "--scenario", OFFBOX, "--out", datasheet) == 1
    sd = read_summary(datasheet / "summary.json")
    assert sd["outcome"] == "FAIL" and sd["seek"] is None      # nothing was flashed
    assert _disturbance_error(sd) > 0.05


@pytest.mark.slow
def test_identify_passes_on_the_harsh_disk(tmp_path):
    out = tmp_path / "harsh"
    assert run_cli("run", "--fast", "--identify", "--scenario", HARSH, "--out", out) == 0
    s = read_summary(out / "summary.json")
    assert s["seek"]["pass"] is True
    assert s["identification"]["identified"]["k_c"] == pytest.approx(TRUE_RATIO, rel=1e-3)
