"""The run's MCAP file as other tools read it: registry-conformant encodings, one time base
(board time, the wall clock in metadata), and a Foxglove layout beside it."""

from __future__ import annotations

import json
import logging

import pytest

from bench.recording import LAYOUT_FILE, Recording, foxglove_layout, read_recording
from emulator import Scenario, simulate

from .mcap_conformance import check_mcap, check_one_time_base


@pytest.fixture(scope="module")
def two_captures():
    sc = Scenario.default()
    a = simulate(sc, 0.01, mode="regulate", settle_s=0.0)
    b = simulate(sc, 0.01, mode="inject", injection_hz=700.0, injection_m_s=2e-3,
                 settle_s=0.0)
    return a, b


def test_a_recording_conforms_and_its_log_sits_between_the_captures(tmp_path, two_captures):
    a, b = two_captures
    # the second capture later on the board's clock, as a board's captures are
    b.start_s = a.start_s + 1.0
    path = tmp_path / "x.mcap"
    with Recording(path) as rec:
        rec.note_board_time(0.0)
        rec.add_capture(a, name="first")
        rec.add_log("between the captures", level=logging.INFO)
        rec.add_capture(b, name="second")
        rec.add_attachment("image.bin", b"\x00\x01")
    found = check_mcap(path)
    check_one_time_base(found)
    log_t = found["topics"]["/log"][0]
    assert found["topics"]["/first/raw/vm"][1] < log_t < found["topics"]["/second/raw/vm"][0]
    syncs = json.loads(found["metadata"]["time_base"]["board_time_syncs"])
    assert syncs[0]["board_time_s"] == 0.0 and syncs[0]["wall_clock_unix_s"] > 1.6e9
    # the bench's own reader still reads it
    back = read_recording(path)
    assert set(back.captures) == {"first", "second"}


def test_the_layout_plots_every_capture_and_the_log():
    layout = foxglove_layout(["gain_adjustment_1", "sweep_001"])
    config = layout["configById"]
    paths = [p["value"] for panel in config.values() for p in panel.get("paths", [])]
    assert "/sweep_001/plot.vm_mm_s" in paths and "/gain_adjustment_1/plot.uf_mv" in paths
    assert any(panel.get("topicToRender") == "/log" for panel in config.values())

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + \
            leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(config)


def test_the_runs_recording_conforms_on_one_time_base(default_run):
    found = check_mcap(default_run / "session.mcap")
    check_one_time_base(found)
    layout = json.loads((default_run / LAYOUT_FILE).read_text())
    recorded = {t.split("/")[1] for t in found["topics"] if t.endswith("/plot")}
    plotted = {p["value"].split("/")[1] for panel in layout["configById"].values()
               for p in panel.get("paths", [])}
    assert plotted == recorded
