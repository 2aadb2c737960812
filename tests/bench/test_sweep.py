"""`fineseek sweep` on the embedded emulated board, scored against the emulated drive's truth:
the scenario's actuator, driver, delay and converters."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest

from bench.recording import LAYOUT_FILE, read_recording
from bench.summary import read_summary
from emulator import Scenario

from .conftest import run_cli
from .mcap_conformance import check_mcap, check_one_time_base


def true_plant(sc: Scenario, f_hz: np.ndarray, *, driver: bool = True,
               delay: int | None = None) -> np.ndarray:
    """The drive's plant as the controller sees it, from the scenario's numbers alone: the
    driver kv wc / (s + wc), eq. (1), the ZOH at the loop rate and the DAC's delay."""
    a, d = sc.actuator, sc.driver
    wc = 2 * np.pi * d.cutoff_hz
    p = control.tf([a.k, 0.0], [1.0, a.alpha, a.beta])
    drv = control.tf([d.kv * wc], [1.0, wc]) if driver else control.tf([d.kv], [1.0])
    dt = 1.0 / sc.dsp.loop_rate_hz
    g = control.c2d(control.ss(drv * p), dt, method="zoh")
    z = np.exp(2j * np.pi * f_hz * dt)
    n = sc.dsp.delay_ticks if delay is None else delay
    return np.array([complex(g(zi)) for zi in z]) * z ** (-n)


def test_the_json_names_the_points_the_coefficients_and_the_margins(sweep_run):
    out, data = sweep_run
    record = json.loads((out / "sweep.json").read_text())
    assert data["points"] == len(record["points"]) >= 25
    assert data["band_hz"][0] < 25 and data["band_hz"][1] > 15_000
    ident = data["identified"]
    sc = Scenario.default()
    for key, truth in (("k", sc.actuator.k), ("alpha", sc.actuator.alpha),
                       ("beta", sc.actuator.beta)):
        lo, hi = ident[f"{key}_ci"]
        assert lo < ident[key] < hi
        assert lo <= truth <= hi, key                   # the 95 % interval holds the truth
        # SI units, within 0.1 % of the drive's truth and within 4 standard uncertainties
        assert ident[key] == pytest.approx(truth, rel=1e-3), key
        assert abs(ident[key] - truth) < 4 * ident[f"{key}_std"], key
    assert ident["k_c"] == pytest.approx(sc.actuator.k / 574.0, rel=1e-3)
    measured = data["margins"]["measured"]
    assert 70 < measured["phase_margin_deg"] < 90 and measured["crossover_hz"]
    assert data["board_time_s"] <= 10.0 and data["outcome"] == "PASS"


def test_the_emulated_board_answers_with_its_true_dynamics(sweep_run):
    """The measured plant agrees with the drive's driver, actuator, ZOH and one tick of delay
    within its stated uncertainty; without the driver pole, or with another delay, it does
    not."""
    out, _ = sweep_run
    record = json.loads((out / "sweep.json").read_text())
    f = np.array([p["frequency_hz"] for p in record["points"]])
    g = np.array([complex(*p["G"]) for p in record["points"]])
    sd = np.array([p["G_std"] for p in record["points"]])
    sc = Scenario.default()
    z = np.abs(g - true_plant(sc, f)) / sd
    assert np.median(z) < 2.0 and np.max(z) < 6.0
    high = f > 5_000
    for wrong in (true_plant(sc, f, driver=False), true_plant(sc, f, delay=0),
                  true_plant(sc, f, delay=2)):
        z_wrong = np.abs(g - wrong)[high] / sd[high]
        assert np.median(z_wrong) > 10 * max(1.0, float(np.median(z[high])))
    # the captures are the 12-bit converters' codes at the scenario's LSB
    caps = read_recording(out / "session.mcap").captures
    assert len(caps) == len(record["points"])
    for cap in caps.values():
        assert cap.lsb["vm"] == pytest.approx(sc.adc.vm_full_scale_m_s / 2 ** (sc.adc.bits - 1))
        assert cap.lsb["uf"] == pytest.approx(sc.adc.uf_full_scale_v / 2 ** (sc.adc.bits - 1))
        for ch in ("vm", "uf"):
            assert np.abs(cap.codes[ch].astype(int)).max() < 2 ** (sc.adc.bits - 1), ch


def test_the_sweep_writes_its_files_and_a_summary_with_the_identification(sweep_run):
    out, data = sweep_run
    s = read_summary(out / "summary.json")
    assert s["identification"]["identified"]["k"] == data["identified"]["k"]
    assert s["gain_adjustment"] is None and s["flash"] is None
    assert (out / "figures" / "sweep_bode.png").stat().st_size > 20_000
    found = check_mcap(out / "session.mcap")
    check_one_time_base(found)
    layout = json.loads((out / LAYOUT_FILE).read_text())
    assert any("/sweep_01/plot" in p["value"] for panel in layout["configById"].values()
               for p in panel.get("paths", []))
    html = (out / "report.html").read_text()
    assert "The loop as measured (stepped sine)" in html and "sweep_bode.png" in html


@pytest.mark.parametrize("args, message", [
    (("--f-min", "100", "--f-max", "50"), "sweep band"),
    (("--amplitude-mm-s", "0"), "injection amplitude"),
    (("--upload-words", "10"), "too small"),
])
def test_bad_settings_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "sw"
    assert run_cli("sweep", "--fast", "--out", out, *args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_a_plan_over_the_budget_is_a_usage_error_with_a_complete_summary(tmp_path, capsys):
    out = tmp_path / "sw"
    assert run_cli("sweep", "--fast", "--out", out, "--budget-s", "1") == 2
    first = capsys.readouterr().out.splitlines()[0]
    assert "ERROR" in first and "budget" in first
    s = read_summary(out / "summary.json")
    assert s["outcome"] == "ERROR" and s["identification"] is None
    assert not list(out.rglob("*.part"))
