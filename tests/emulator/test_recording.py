"""MCAP captures: lossless codes, scaling and metadata, plottable channels, clear errors."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from mcap.reader import make_reader

from bench.recording import Recording, RecordingError, read_recording
from emulator import Scenario, simulate


@pytest.fixture(scope="module")
def capture():
    return simulate(Scenario.default(), 0.02, mode="inject", injection_hz=700.0,
                    injection_m_s=2e-3, settle_s=0.01)


def test_codes_round_trip_bit_exactly_with_scaling_and_metadata(tmp_path, capture, scenario):
    path = tmp_path / "cap.mcap"
    with Recording(path) as rec:
        rec.add_capture(capture, name="inject", scenario=scenario.to_toml())
        rec.add_log("calibration page written", level=logging.WARNING, time_s=0.5)
        rec.add_attachment("image.bin", b"\x01\x02\x03", "application/octet-stream")
    back = read_recording(path)
    got = back.captures["inject"]
    for ch, codes in capture.codes.items():
        assert got.codes[ch].dtype == codes.dtype
        assert np.array_equal(got.codes[ch], codes)
        assert got.lsb[ch] == capture.lsb[ch]
    assert got.rate_hz == capture.rate_hz and got.start_s == capture.start_s
    assert np.allclose(got.si("vm"), capture.vm, rtol=0, atol=0)
    assert got.units["vm"] == "m/s" and got.units["uf"] == "V"
    assert got.meta["run"]["injection_hz"] == 700.0
    assert np.allclose(got.meta["truth_vd_harmonics"]["amplitude_m_s"],
                       capture.truth["vd_harmonics"]["amplitude_m_s"])
    assert Scenario.from_dict(__import__("tomllib").loads(back.scenario_toml)) == scenario
    assert back.metadata["fineseek"]["software_version"]
    assert back.attachments["image.bin"] == b"\x01\x02\x03"
    assert back.logs[0]["message"] == "calibration page written" and back.logs[0]["level"] == 3


def test_raw_batches_are_about_a_millisecond_and_plot_channel_is_json(tmp_path, capture):
    path = tmp_path / "cap.mcap"
    with Recording(path) as rec:
        rec.add_capture(capture)
    with path.open("rb") as f:
        reader = make_reader(f)
        sizes, plots, schemas = [], [], {}
        for schema, channel, message in reader.iter_messages():
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            if channel.topic == "/capture/raw/vm":
                sizes.append(len(message.data) // 2)
            if channel.topic == "/capture/plot":
                plots.append(json.loads(message.data))
    assert set(sizes[:-1]) == {500}                               # 1 ms at 500 kHz
    assert sum(sizes) == len(capture)
    assert schemas["/capture/plot"] == ("fineseek.CapturePlot", "jsonschema", "json")
    vm_plot = np.array([p["vm_mm_s"] for p in plots])
    assert vm_plot.size == len(capture) // 100                     # 5 kHz of block means
    assert np.allclose(vm_plot, capture.vm.reshape(-1, 100).mean(axis=1) * 1e3, atol=1e-6)


def test_failed_recording_leaves_no_file(tmp_path, capture):
    path = tmp_path / "cap.mcap"
    with pytest.raises(RuntimeError), Recording(path) as rec:
        rec.add_capture(capture)
        raise RuntimeError("board vanished")
    assert list(tmp_path.iterdir()) == []


def test_missing_truncated_and_foreign_files_are_clear_errors(tmp_path, capture):
    with pytest.raises(RecordingError, match="no such recording"):
        read_recording(tmp_path / "none.mcap")
    path = tmp_path / "cap.mcap"
    with Recording(path) as rec:
        rec.add_capture(capture)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="cut.mcap"):
        read_recording(cut)
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(RecordingError, match="bad.mcap"):
        read_recording(bad)
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(RecordingError, match="notes.mcap"):
        read_recording(text)
