"""`fineseek run` end to end on the embedded emulated board, scored against the emulated
drive's truth (the scenario's actuator gain, the harmonics of the disks the board spun)."""

from __future__ import annotations

import json
import zlib

import numpy as np
import pytest

from bench.recording import read_recording
from bench.summary import read_summary
from emulator import Scenario
from emulator.disturbance import disk_harmonics
from protocol import image

from .conftest import HARSH, run_cli

TRUE_RATIO = 918.4 / 574.0          # the default scenario's actuator gain over the nominal


def test_run_passes_and_writes_every_file(default_run):
    s = read_summary(default_run / "summary.json")
    assert s["outcome"] == "PASS"
    for name in ("session.mcap", "design.json", "disturbance.json", "coefficients.img",
                 "events.json", "report.html"):
        assert (default_run / name).is_file(), name
    assert not list(default_run.rglob("*.part")), "a temporary file was left behind"
    for fig in ("disturbance_spectra", "reference_profile", "lmin_weight", "loop_bode",
                "gain_adjustment", "seek", "seek_comparison"):
        assert (default_run / "figures" / f"{fig}.png").stat().st_size > 10_000, fig
    assert set(s["durations_s"]) >= {"identify", "gain_adjustment", "design", "flash",
                                      "final_seek"}


def test_gain_adjustment_finds_the_true_actuator_gain(default_run):
    ga = read_summary(default_run / "summary.json")["gain_adjustment"]
    assert ga["k_c"] == pytest.approx(TRUE_RATIO, rel=0.01)
    assert ga["k_delta"] == pytest.approx(1 / ga["k_c"])


def test_disturbance_harmonics_match_the_disks_that_were_spun(default_run):
    """Per speed, the average over the disks of each harmonic amplitude agrees within 3 %
    with the average of the emulated disks' true amplitudes."""
    s = read_summary(default_run / "summary.json")
    sc = Scenario.default()
    for rpm_key, entry in s["disturbance"].items():
        rpm = float(rpm_key)
        truth = np.mean([disk_harmonics(sc, d, rpm).amplitude_m_s
                         for d in range(entry["disks"])], axis=0) * 1e3
        est = np.array([h["amplitude_mm_s"] for h in entry["harmonics"]])
        f = np.array([h["frequency_hz"] for h in entry["harmonics"]])
        assert f == pytest.approx(rpm / 60 * np.arange(1, len(f) + 1))
        assert np.max(np.abs(est / truth[:len(est)] - 1)) < 0.03, rpm_key
    assert set(s["disturbance"]) == {"3600", "7200"}


def test_seek_within_the_design_limit_and_the_tolerance(default_run):
    seek = read_summary(default_run / "summary.json")["seek"]
    assert seek["pass"] is True
    assert seek["max_error_mm_s"] <= 1 / 3
    assert seek["residual_mm_s"] <= 1.0
    assert seek["tracking_error_mm_s"] <= 1.0  # the paper's Fig. 11: within the tolerance
    assert seek["tracks"] == 200
    assert seek["distance_um"] == pytest.approx(200 * 0.74, rel=1e-3)


def test_flash_committed_the_designed_image(default_run):
    s = read_summary(default_run / "summary.json")
    data = (default_run / "coefficients.img").read_bytes()
    img = image.unpack(data)
    assert s["flash"]["verified"] is True
    assert s["flash"]["bank"] in (1, 2)
    assert s["flash"]["crc32"] == img.crc32 == zlib.crc32(data[:-4])
    design = json.loads((default_run / "design.json").read_text())
    assert img.controller.sections.tolist()[:len(design["discrete"]["sections"])] == \
        design["discrete"]["sections"]
    assert design["controller"]["robust_gamma_worst"] < 1


def test_session_recording_holds_captures_events_and_attachments(default_run):
    rec = read_recording(default_run / "session.mcap")
    names = set(rec.captures)
    assert {"gain_adjustment_1", "disturbance_7200rpm_disk0", "disturbance_3600rpm_disk2",
            "reference", "seek_final"} <= names
    cap = rec.captures["disturbance_7200rpm_disk0"]
    assert cap.codes["vm"].dtype == np.int16 and cap.lsb["vm"] == pytest.approx(0.2 / 2048)
    assert {"coefficients.img", "design.json", "disturbance.json"} <= set(rec.attachments)
    assert rec.attachments["coefficients.img"] == \
        (default_run / "coefficients.img").read_bytes()
    assert "board" in rec.metadata and "scenario" in rec.metadata
    assert any("flash" in log["message"] for log in rec.logs)


def test_report_is_self_contained(default_run):
    html = (default_run / "report.html").read_text()
    assert "data:image/png;base64," in html
    assert "http://" not in html and "https://" not in html
    assert "PASS" in html


def test_harsh_disk_passes_with_a_higher_gain_loop_where_the_paper_controller_does_not(
        tmp_path):
    """12X with 10 um eccentricity (7.5 mm/s at the fundamental): the same pipeline passes;
    the paper's controller (16) on the same disk leaves well over the design limit."""
    out = tmp_path / "harsh"
    assert run_cli("run", "--fast", "--scenario", HARSH, "--out", out) == 0
    s = read_summary(out / "summary.json")
    assert s["seek"]["max_error_mm_s"] <= 1 / 3 and s["seek"]["residual_mm_s"] <= 1.0
    assert s["seek"]["tracking_error_mm_s"] <= 1.0
    est = s["disturbance"]["7200"]["harmonics"][0]["amplitude_mm_s"]
    assert est == pytest.approx(7.54, rel=0.1)
    events = json.loads((out / "events.json").read_text())
    paper = next(e for e in events if e["message"].startswith("paper's controller (16)"))
    assert paper["data"]["max_error_mm_s"] > 3 * s["seek"]["max_error_mm_s"]
    assert paper["data"]["max_error_mm_s"] > 1 / 3
    assert (out / "figures" / "seek_comparison.png").is_file()


def test_the_same_run_against_a_board_in_its_own_process_over_a_pty(tmp_path):
    """`fineseek emulate --serial pty` as a separate process, the bench on the pty it names:
    the path a real serial board takes."""
    import signal

    from .conftest import spawn

    board = spawn("emulate", "--serial", "pty", "--fast")
    try:
        line = board.stdout.readline()
        assert line.startswith("endpoint: --serial "), board.stderr.read()
        path = line.split()[-1]
        out = tmp_path / "pty"
        assert run_cli("run", "--serial", path, "--out", out) == 0
        s = read_summary(out / "summary.json")
        assert s["gain_adjustment"]["k_c"] == pytest.approx(TRUE_RATIO, rel=0.01)
        assert s["flash"]["verified"] is True and s["seek"]["pass"] is True
        assert s["scenario"] == "hardware"
    finally:
        board.send_signal(signal.SIGTERM)
        assert board.wait(20) == 0


@pytest.mark.parametrize("gain", [0.7, 1.1, 2.0])
def test_harsh_disk_passes_at_actuator_gains_far_from_nominal(tmp_path, gain):
    """The harsh 12X disk on drives whose actuator is 0.7x, 1.1x and 2x nominal: the gain
    adjustment finds the gain, and the designed loop holds the seek as the paper's Fig. 11
    (tracking and arrival within the tolerance, every harmonic within v_emx)."""
    sc = tmp_path / f"harsh_{gain}.toml"
    sc.write_text(HARSH.read_text() + f"\n[actuator]\nk = {574.0 * gain!r}\n")
    out = tmp_path / "run"
    assert run_cli("run", "--fast", "--scenario", sc, "--out", out) == 0
    s = read_summary(out / "summary.json")
    assert s["gain_adjustment"]["k_c"] == pytest.approx(gain, rel=0.01)
    seek = s["seek"]
    assert seek["pass"] is True
    assert seek["tracking_error_mm_s"] <= 1.0
    assert seek["residual_mm_s"] <= 1.0
    assert seek["max_error_mm_s"] <= 1 / 3
    c = s["controller"]
    assert c["robust_gamma_worst"] < 1.0
