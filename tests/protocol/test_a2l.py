"""The A2L export: an independent parser (a2ltool) accepts it strictly, its IF_DATA parses
against its A2ML, and every memory-map item is listed at its address with its type."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from protocol.a2l import A2lError, LinkDescription, read_a2l, write_a2l
from protocol.memory_map import BOARD_MAP


def _a2ltool() -> str:
    exe = Path(sys.executable).with_name("a2ltool")
    found = str(exe) if exe.exists() else shutil.which("a2ltool")
    if not found:
        pytest.skip("a2ltool (test extra) is not installed")
    return found


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([_a2ltool(), *args], capture_output=True, text=True, timeout=60)


@pytest.fixture(scope="module")
def a2l_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("a2l") / "board.a2l"
    path.write_text(write_a2l())
    return path


def test_a2ltool_accepts_the_file_in_strict_mode(a2l_file):
    res = _run(str(a2l_file), "--strict", "--check", "--show-xcp")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "No problems found" in res.stdout
    assert "0x7F0" in res.stdout and "0x7F1" in res.stdout


def test_if_data_blocks_parse_against_the_a2ml(a2l_file, tmp_path):
    # a2ltool drops every IF_DATA block its A2ML cannot parse; ours must all survive
    out = tmp_path / "clean.a2l"
    assert _run(str(a2l_file), "--ifdata-cleanup", "-o", str(out)).returncode == 0
    text = a2l_file.read_text()
    assert text.count("/begin IF_DATA") == out.read_text().count("/begin IF_DATA") == 2
    # ... and it does drop a block that does not match, so the check above can fail
    bad = tmp_path / "bad.a2l"
    bad.write_text(text.replace("ONE_STOP_BIT HEADER_LEN_CTR_WORD", "ONE_STOP_BIT HEADER_XX"))
    assert _run(str(bad), "--ifdata-cleanup", "-o", str(out)).returncode == 0
    assert out.read_text().count("/begin IF_DATA") == 1


def test_can_fd_link_is_described(tmp_path):
    path = tmp_path / "fd.a2l"
    path.write_text(write_a2l(link=LinkDescription(can_fd_data_bitrate=5_000_000,
                                                   can_max_dlc=64, max_cto_can=64)))
    res = _run(str(path), "--strict", "--check", "--show-xcp")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "5000 kbps" in res.stdout and "max DLC: 64" in res.stdout


def test_every_item_is_listed_at_its_address_with_its_type(a2l_file):
    objects = read_a2l(a2l_file.read_text())
    assert set(objects) == {it.name for it in BOARD_MAP}
    for it in BOARD_MAP:
        obj = objects[it.name]
        assert obj.address == it.address, it.name
        if it.is_string:
            assert obj.count == it.size and obj.datatype == "UBYTE", it.name
        else:
            assert obj.count == it.count, it.name
            assert np.dtype(obj.dtype) == np.dtype(it.dtype), it.name
            assert obj.unit == it.unit, it.name
            assert (obj.lower, obj.upper) == (it.minimum, it.maximum), it.name
        assert obj.read_only == (not it.writable), it.name
        expected_kind = ("CHARACTERISTIC" if it.writable or it.page == "ID" else "MEASUREMENT")
        assert obj.kind == expected_kind, it.name


def test_segments_and_the_calibration_pages_are_declared(a2l_file):
    text = a2l_file.read_text()
    for seg in BOARD_MAP.segments:
        assert f"MEMORY_SEGMENT {seg.name} " in text
        assert f"0x{seg.address:X} 0x{seg.size:X}" in text
    assert "/begin SEGMENT 0 2 0 0 0" in text and "XCP_CRC_32" in text
    assert text.count("/begin SECTOR") == 3      # flash banks A, B and the boot record


def test_reader_reports_broken_files():
    with pytest.raises(A2lError, match="never closed"):
        read_a2l("/begin PROJECT p \"\" /begin MODULE m \"\"")
    with pytest.raises(A2lError, match="ECU_ADDRESS"):
        read_a2l('/begin MEASUREMENT x "" UBYTE NO_COMPU_METHOD 0 0 0 1 /end MEASUREMENT')
