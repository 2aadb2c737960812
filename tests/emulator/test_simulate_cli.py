"""`fineseek simulate` from the command line."""

from __future__ import annotations

import json

import numpy as np

from bench.cli import main
from bench.recording import read_recording


def test_simulate_prints_a_summary_and_writes_the_capture(tmp_path, capsys):
    out = tmp_path / "sim.mcap"
    rc = main(["simulate", "--seconds", "0.05", "--mode", "idle", "--rpm", "3600",
               "--disk", "1", "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    cap = read_recording(out).captures["capture"]
    assert len(cap) == 25000 and summary["rpm"] == 3600 and summary["disk"] == 1
    vm = cap.si("vm")
    assert summary["vm_rms_mm_s"] == round(float(np.sqrt(np.mean(vm**2))) * 1e3, 4)
    # loop open: v_m shows the disk's harmonics as they are (60 Hz at 6X, 3 whole turns)
    first = summary["harmonics"][0]
    assert first["frequency_hz"] == 60.0
    assert abs(first["vm_amplitude_mm_s"] / first["disk_amplitude_mm_s"] - 1) < 0.05


def test_bad_scenario_is_one_line_and_exit_code_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[driver]\nkv = 'high'\n")
    rc = main(["simulate", "--scenario", str(bad), "--out", str(tmp_path / "x.mcap")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "[driver] kv" in err
    assert not (tmp_path / "x.mcap").exists()
