"""The single-step commands (info, adjust, capture, estimate, seek) on the embedded board, and
what every command does with bad input: the right exit code, one clear line, nothing
half-written."""

from __future__ import annotations

import json
import signal
import socket
import time

import numpy as np
import pytest

from bench.recording import read_recording
from bench.summary import read_summary

from .conftest import run_cli, spawn


def test_info_reads_back_the_factory_controller(capsys):
    assert run_cli("info", "--fast", "--json") == 0
    data = json.loads(capsys.readouterr().out)
    assert data["identification"]["dsp"]["name"] == "FSQ29-DF1"
    assert data["controller"]["source"] == "RAM"           # a copy of the booted image
    assert data["status"]["boot_source"] == "FACTORY"
    from emulator import factory_controller

    fc = factory_controller()
    assert data["controller"]["sections"] == fc.sections.tolist()
    assert data["controller"]["gain"] == fc.gain


def test_adjust_capture_estimate_chain(tmp_path, capsys):
    adj = tmp_path / "adjust.json"
    assert run_cli("adjust", "--fast", "--out", adj) == 0
    k_c = json.loads(adj.read_text())["k_c"]
    assert k_c == pytest.approx(918.4 / 574.0, rel=0.01)
    caps = []
    for disk in (0, 1):
        path = tmp_path / f"disk{disk}.mcap"
        assert run_cli("capture", "--fast", "--rpm", "7200", "--disk", str(disk),
                       "--seconds", "0.1", "--out", path) == 0
        caps.append(path)
    rec = read_recording(caps[0]).captures["capture"]
    assert rec.codes["vm"].dtype == np.int16 and len(rec) == 5000
    assert rec.meta["run"]["rpm"] == 7200 and rec.meta["run"]["disk"] == 0
    out = tmp_path / "disturbance.json"
    assert run_cli("estimate", *caps, "--adjust", adj, "--out", out) == 0
    data = json.loads(out.read_text())
    from emulator import Scenario
    from emulator.disturbance import disk_harmonics

    truth = np.mean([disk_harmonics(Scenario.default(), d, 7200).amplitude_m_s
                     for d in (0, 1)], axis=0)
    est = np.array([h["amplitude_mm_s"] for h in data["speeds"]["7200"]["harmonics"]]) * 1e-3
    assert np.max(np.abs(est[:4] / truth[:4] - 1)) < 0.03
    assert data["k_c"] == pytest.approx(k_c)
    # without --k-c or --adjust: ./adjust.json, as `adjust` wrote it, else K_c = 1 (as a run
    # without a gain adjustment)
    import os

    here = os.getcwd()
    try:
        os.chdir(tmp_path)
        assert run_cli("estimate", *caps, "--out", tmp_path / "d2.json") == 0
        assert json.loads((tmp_path / "d2.json").read_text())["k_c"] == pytest.approx(k_c)
        os.chdir(tmp_path / "..")
        other = tmp_path.parent / f"{tmp_path.name}-none"
        other.mkdir()
        os.chdir(other)
        assert run_cli("estimate", *caps, "--out", other / "d3.json") == 0
        assert json.loads((other / "d3.json").read_text())["k_c"] == 1.0
    finally:
        os.chdir(here)
    # the disturbance file feeds `fineseek design`
    design = tmp_path / "design.json"
    cfg = tmp_path / "design.toml"
    cfg.write_text("[synthesis]\nimplementable = true\n")
    img = tmp_path / "coefficients.img"
    assert run_cli("design", "--config", cfg, "--disturbance", out, "--out", design,
                   "--image", img) == 0
    assert json.loads(design.read_text())["controller"]["robust_gamma_worst"] < 1
    # the image goes onto the board's RAM page and survives the seek test there
    assert run_cli("flash", img, "--ram-only", "--fast") == 0


def test_seek_command_scores_the_factory_controller(capsys):
    code = run_cli("seek", "--fast", "--json")
    data = json.loads(capsys.readouterr().out)
    assert code == (0 if data["pass"] else 1)
    assert data["tracks"] == 200
    assert data["max_error_mm_s"] > 0 and data["residual_mm_s"] > 0


def test_a_seek_out_of_tolerance_exits_1_and_names_the_check(tmp_path, capsys):
    """A 0.05 mm/s tolerance: no controller follows a 15 mm/s move that closely."""
    cfg = tmp_path / "tight.toml"
    cfg.write_text("[requirements]\ntolerance_mm_s = 0.05\n")
    assert run_cli("seek", "--fast", "--config", cfg) == 1
    out = capsys.readouterr().out
    assert out.startswith("seek 200 tracks") and ": FAIL" in out.splitlines()[0]
    tracking = next(ln for ln in out.splitlines() if "tracking error during the move" in ln)
    assert "(<= tolerance 0.050 mm/s)" in tracking and tracking.endswith("FAIL")
    assert run_cli("seek", "--fast", "--config", cfg, "--json") == 1
    data = json.loads(capsys.readouterr().out)
    assert data["pass"] is False
    assert data["checks"]["tracking_error_mm_s"] == {
        "label": "tracking error during the move", "limit": "tolerance",
        "limit_mm_s": pytest.approx(0.05), "pass": False}
    assert data["verdict"].startswith("FAIL: tracking error during the move")


def test_a_run_whose_seek_misses_the_tolerance_exits_1_with_its_limits_reported(
        tmp_path, monkeypatch, capsys):
    """The design is made for the configuration's tolerance; the seek test is then held to
    0.05 mm/s, which no controller meets: the run stops at the RAM trial, flashes nothing,
    names the check, and the summary and the report carry the limit it was held to."""
    import dataclasses

    import bench.plan

    real = bench.plan.run_plan

    def tight(cfg):
        plan = real(cfg)
        return dataclasses.replace(plan, seek=dataclasses.replace(plan.seek,
                                                                  tolerance_m_s=0.05e-3))

    monkeypatch.setattr(bench.plan, "run_plan", tight)
    out = tmp_path / "tight"
    assert run_cli("run", "--fast", "--out", out) == 1
    assert "tracking error during the move" in capsys.readouterr().out
    s = read_summary(out / "summary.json")
    assert s["outcome"] == "FAIL" and s["flash"] is None and s["seek"] is None
    assert "RAM trial: seek test failed (tracking error during the move" in s["error"]
    m = s["measurements"]
    assert m["flash.seek.tracking_error_mm_s"]["high"] == pytest.approx(0.05)
    assert m["flash.seek.tracking_error_mm_s"]["pass"] is False
    assert m["seek.residual_mm_s"]["high"] == pytest.approx(0.05)
    assert m["seek.residual_mm_s"]["pass"] is None                # the final seek never ran
    # the paper's controller (16) ran before the flash: both are reported, scored alike
    comparison = s["seek_comparison"]
    assert comparison["designed"]["source"] == "flash"
    for entry in (comparison["designed"], comparison["paper"]):
        assert entry["checks"]["tracking_error_mm_s"]["limit_mm_s"] == pytest.approx(0.05)
        assert entry["pass"] is False
    assert (out / "figures" / "seek.png").is_file()
    assert (out / "figures" / "seek_comparison.png").is_file()
    report = (out / "report.html").read_text()
    assert "≤ 0.05 mm/s (tolerance)" in report and "paper&#x27;s controller (16)" in report


def test_a_seek_of_zero_tracks_is_a_usage_error(capsys):
    assert run_cli("seek", "--fast", "--tracks", "0") == 2
    assert "at least one track" in _one_line(capsys.readouterr().err)


# -- bad input ------------------------------------------------------------------------------
def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("fineseek: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_missing_config_is_a_usage_error(tmp_path, capsys):
    assert run_cli("run", "--fast", "--config", tmp_path / "nope.toml",
                   "--out", tmp_path / "r") == 2
    assert "nope.toml" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "r").exists()


def test_bad_config_key_is_named(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[seek]\npeak_speed = 3\n")
    assert run_cli("run", "--fast", "--config", cfg, "--out", tmp_path / "r") == 2
    assert "peak_speed" in _one_line(capsys.readouterr().err)


def test_corrupt_scenario_is_a_usage_error(tmp_path, capsys):
    sc = tmp_path / "sc.toml"
    sc.write_text("[disk]\nrpm = 'fast'\n")
    assert run_cli("info", "--scenario", sc, "--fast") == 2
    assert "rpm" in _one_line(capsys.readouterr().err)


def test_board_that_does_not_answer_is_a_link_error(tmp_path, capsys):
    """A TCP listener that never answers stands in for a dead serial board."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    try:
        code = run_cli("info", "--serial", f"socket://127.0.0.1:{port}", "--timeout", "0.2")
    finally:
        server.close()
    assert code == 3
    assert "CONNECT" in _one_line(capsys.readouterr().err)


def test_corrupt_capture_file_is_a_usage_error(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    out = tmp_path / "d.json"
    assert run_cli("estimate", bad, "--k-c", "1.6", "--out", out) == 2
    assert "bad.mcap" in _one_line(capsys.readouterr().err)
    assert not out.exists()


def test_infeasible_design_fails_the_check_and_flashes_nothing(tmp_path, capsys):
    """A weight no loop can meet (|W(0)| = 2, while the plant's zero at s = 0 forces
    S(0) = 1, so ||W S|| >= 2): exit 1, the run stops before the flash, and the summary says
    why."""
    cfg = tmp_path / "tight.toml"
    cfg.write_text("[weight]\nnum = [2000.0]\nden = [1.0, 1000.0]\n")
    out = tmp_path / "r"
    assert run_cli("run", "--fast", "--config", cfg, "--weight-from-config", "--out", out) == 1
    err = capsys.readouterr()
    s = read_summary(out / "summary.json")
    assert s["outcome"] == "FAIL"
    assert s["flash"] is None and s["seek"] is None
    assert not (out / "coefficients.img").exists()
    assert (out / "report.html").is_file()
    assert "FAIL" in err.out


def test_ctrl_c_aborts_cleanly_and_keeps_the_files_consistent(tmp_path):
    out = tmp_path / "r"
    proc = spawn("run", "--out", out)          # realistic timing: slow enough to interrupt
    deadline = time.monotonic() + 60
    while not (out / "session.mcap").exists() and not list(out.glob(".session.mcap.*")):
        assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()
        time.sleep(0.1)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    stdout, err = proc.communicate(timeout=60)
    s = read_summary(out / "summary.json")
    assert proc.returncode == 130, (stdout, err, s["error"])
    assert s["outcome"] == "ABORTED"
    assert not list(out.rglob("*.part")), "a temporary file was left behind"
    read_recording(out / "session.mcap")           # complete and readable


def test_a2l_command_writes_a_file_that_parses_back(tmp_path):
    from protocol.a2l import read_a2l
    from protocol.memory_map import BOARD_MAP

    out = tmp_path / "board.a2l"
    assert run_cli("a2l", "-o", out, "--can-ids", "0x7E0,0x7E8") == 0
    objects = read_a2l(out.read_text())
    for item in BOARD_MAP.items:
        assert item.name in objects, item.name
    assert "0x7E0" in out.read_text() or "0x7e0" in out.read_text().lower()


def test_a2l_into_a_missing_folder_is_a_usage_error(tmp_path, capsys):
    assert run_cli("a2l", "-o", tmp_path / "no" / "such" / "dir" / "board.a2l") == 2
    _one_line(capsys.readouterr().err)


def test_emulate_with_a_bad_can_spec_is_a_usage_error(capsys):
    assert run_cli("emulate", "--can", "socketcan") == 2
    assert "INTERFACE:CHANNEL" in _one_line(capsys.readouterr().err)


# -- the link options, one definition ------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["run", "--baud", "115200"], ["info", "--baudrate", "115200"],
    ["emulate", "--serial", "pty", "--baud", "115200"],
    ["emulate", "--serial", "pty", "--baudrate", "115200"],
    ["a2l", "--baud", "115200"],
])
def test_every_command_takes_the_sxi_rate_by_the_same_name(argv):
    from bench.cli import build_parser

    assert build_parser().parse_args(argv).baud == 115200


def test_a2l_describes_can_fd_alike_by_the_new_and_the_old_spelling(tmp_path):
    new, old = tmp_path / "new.a2l", tmp_path / "old.a2l"
    assert run_cli("a2l", "-o", new, "--fd", "--data-bitrate", "2000000",
                   "--bitrate", "500000") == 0
    assert run_cli("a2l", "-o", old, "--can-fd", "2000000", "--can-bitrate", "500000") == 0
    text = new.read_text()
    assert text == old.read_text()
    assert "500000" in text and "2000000" in text


def test_design_into_a_missing_folder_is_one_line_and_writes_nothing(tmp_path, capsys):
    from pathlib import Path

    import design

    cfg = Path(design.__file__).with_name("default_design.toml")
    out = tmp_path / "no" / "such" / "design.json"
    assert run_cli("design", "--config", cfg, "--out", out) == 2
    assert "cannot write" in _one_line(capsys.readouterr().err)
    assert not out.parent.exists()


def test_design_defaults_as_run_does_and_speaks_json(tmp_path, capsys):
    """No --config: the built-in configuration, the one `fineseek run` uses."""
    out = tmp_path / "design.json"
    assert run_cli("design", "--json", "--out", out) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["output"] == str(out)
    assert printed["controller"] == json.loads(out.read_text())["controller"]
