"""The files other tools read, each opened with its reference reader: MDF4 with asammdf,
the .mat file with scipy.io.loadmat, the coefficient image's Intel HEX with intelhex and its
S-records with bincopy (and record by record, checksums included)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io
from asammdf import MDF

from bench.recording import read_recording
from protocol import image
from protocol.memory_map import BOARD_MAP

from .conftest import run_cli

CAL = BOARD_MAP.segment("CAL").address


def test_every_capture_as_mdf4_with_its_codes_conversions_and_units(sweep_run, tmp_path):
    out, _ = sweep_run
    assert run_cli("export", out, "--mdf", "--out", tmp_path) == 0
    recorded = read_recording(out / "session.mcap").captures
    mdf = MDF(tmp_path / "session.mf4")
    try:
        groups = {g.channel_group.acq_name: i for i, g in enumerate(mdf.groups)}
        assert set(groups) == set(recorded)
        for name, cap in recorded.items():
            i = groups[name]
            for ch, codes in cap.codes.items():
                raw = mdf.get(ch, group=i, raw=True)
                assert raw.samples.dtype == codes.dtype
                assert np.array_equal(raw.samples, codes)            # lossless
                phys = mdf.get(ch, group=i)
                unit, scale = ("mV", 1e3) if ch == "uf" else ("mm/s", 1e3)
                assert phys.unit == unit
                assert np.allclose(phys.samples, codes * cap.lsb[ch] * scale, rtol=1e-12)
                # the recording's time base: board time of each sample
                assert np.allclose(phys.timestamps,
                                   cap.start_s + np.arange(codes.size) / cap.rate_hz,
                                   rtol=0, atol=1e-9)
    finally:
        mdf.close()


def test_capture_writes_mdf4_beside_its_mcap(tmp_path, capsys):
    assert run_cli("capture", "--fast", "--seconds", "0.01", "--out", tmp_path / "c.mcap",
                   "--mdf", tmp_path / "mdf" / "c.mf4") == 0
    cap = read_recording(tmp_path / "c.mcap").captures["capture"]
    mdf = MDF(tmp_path / "mdf" / "c.mf4")
    try:
        assert np.array_equal(mdf.get("vm", raw=True).samples, cap.codes["vm"])
        assert mdf.get("uf").unit == "mV"
    finally:
        mdf.close()


def test_the_mat_file_holds_the_design_the_board_registers_and_the_identified_plant(
        identify_run, tmp_path):
    m = scipy.io.loadmat(identify_run / "design.mat")
    design = json.loads((identify_run / "design.json").read_text())
    sweep = json.loads((identify_run / "sweep.json").read_text())
    q = design["discrete"]
    assert m["Q_sections"].tolist() == q["sections"]
    assert m["Q_shifts"].ravel().tolist() == q["shifts"]
    assert int(m["Q_gain"].item()) == q["gain"]
    assert m["C_num"].ravel() == pytest.approx(design["controller"]["num"])
    ident = sweep["identification"]["identified"]
    for key in ("k", "alpha", "beta"):
        assert float(m[f"id_{key}"].item()) == pytest.approx(ident[key], rel=1e-12)
    g = np.array([complex(*p["G"]) for p in sweep["points"]])
    assert m["meas_G"].ravel() == pytest.approx(g)
    # the export writes the same file again from the run directory alone
    assert run_cli("export", identify_run, "--mat", "--out", tmp_path) == 0
    again = scipy.io.loadmat(tmp_path / "design.mat")
    for key in ("id_k", "id_alpha", "id_beta", "id_ci", "Q_sections", "meas_G"):
        assert np.array_equal(again[key], m[key]), key


def _srec_records(text: str) -> dict[int, bytes]:
    """S3 data records by address, each checked against its own checksum."""
    data = {}
    for line in text.split():
        assert line[0] == "S"
        body = bytes.fromhex(line[2:])
        assert body[0] == len(body) - 1
        assert (sum(body[:-1]) + body[-1]) & 0xFF == 0xFF, line      # ones' complement
        if line[1] == "3":
            data[int.from_bytes(body[1:5], "big")] = body[5:-1]
    return data


def test_hex_and_s_records_hold_the_image_byte_for_byte_at_the_calibration_address(
        default_run, tmp_path):
    import bincopy
    from intelhex import IntelHex

    img = (default_run / "coefficients.img").read_bytes()
    image.unpack(img)
    ih = IntelHex(str(default_run / "coefficients.hex"))
    assert ih.minaddr() == CAL and ih.maxaddr() == CAL + len(img) - 1
    assert ih.tobinstr(start=CAL, size=len(img)) == img
    srec = (default_run / "coefficients.s19").read_text()
    f = bincopy.BinFile()
    f.add_srec(srec)
    assert f.minimum_address == CAL and f.as_binary() == img
    records = _srec_records(srec)
    joined = b"".join(records[a] for a in sorted(records))
    assert min(records) == CAL and joined == img
    # and from an existing run directory, at an address given
    assert run_cli("export", default_run, "--hex", "--address", "0x20000", "--out",
                   tmp_path) == 0
    ih = IntelHex(str(tmp_path / "coefficients.hex"))
    assert ih.minaddr() == 0x20000 and ih.tobinstr(start=0x20000, size=len(img)) == img


@pytest.mark.parametrize("args, message", [
    (("--mat",), "design.json: no such file"),
    (("--hex", "--address", "zero"), "--address 'zero'"),
])
def test_export_errors_are_one_line_and_write_nothing(tmp_path, capsys, args, message):
    run = tmp_path / "run"
    run.mkdir()
    (run / "coefficients.img").write_bytes(b"\0" * 8)
    assert run_cli("export", run, *args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert sorted(p.name for p in run.iterdir()) == ["coefficients.img"]


def test_export_of_a_missing_directory_is_a_usage_error(tmp_path, capsys):
    assert run_cli("export", tmp_path / "nope") == 2
    assert "no such run directory" in capsys.readouterr().err


def test_export_checks_every_input_before_it_writes_anything(sweep_run, tmp_path, capsys):
    """A sweep directory has no design: --mat is refused by name; a design.json or sweep.json
    that is not one is one line, exit 2, and not even the MDF4 asked beside it is written."""
    out, _ = sweep_run
    run = tmp_path / "sweep"
    run.mkdir()
    for name in ("session.mcap", "sweep.json"):
        (run / name).write_bytes((out / name).read_bytes())
    before = sorted(p.name for p in run.iterdir())
    assert run_cli("export", run, "--mdf", "--mat") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "design.json: no such file" in err[0]
    (run / "design.json").write_text('{"k_c": 1.6}')
    assert run_cli("export", run, "--mdf", "--mat") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "design.json" in err[0] and "controller" in err[0]
    (run / "sweep.json").write_text('{"rpm": 7200}')
    assert run_cli("export", run, "--mdf", "--mat") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sweep.json" in err[0] and "Traceback" not in err[0]
    assert sorted(p.name for p in run.iterdir()) == sorted(before + ["design.json"])
    # what the directory has the inputs for: the captures alone
    assert run_cli("export", run, "--mdf") == 0
    assert (run / "session.mf4").is_file() and not list(run.glob("*.part"))
