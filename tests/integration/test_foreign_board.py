"""A foreign board end to end: tests/data/foreign.a2l describes a board that differs from the
emulated board's defaults in every way fineseek reads from an A2L (addresses, conversions,
byte order, CAN identifiers, MAX_CTO, SxI framing, calibration segment, flash sectors,
checksum type) and whose seed/key is a vendor library. ``fineseek emulate`` serves it in
one process, ``fineseek run`` drives it in another, both configured only from that file and
the library; the run passes with the figures of the default board."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from bench.board_client import BoardClient
from emulator.board import serve_can_board
from protocol import Master
from protocol.a2l_import import read_board_a2l
from protocol.can_transport import CanTransport
from protocol.constants import Resource
from protocol.seed_key import load_key_library
from tests.key_library import key_library  # noqa: F401 - fixture

DATA = Path(__file__).parent.parent / "data"
FOREIGN = DATA / "foreign.a2l"
FINESEEK = [sys.executable, "-m", "bench.cli"]
ROOT = Path(__file__).parent.parent.parent


@contextmanager
def emulated(*args: str):
    """``fineseek emulate --serial pty --fast ARGS`` in its own process: yields its pty."""
    proc = subprocess.Popen([*FINESEEK, "emulate", "--serial", "pty", "--fast", "--json",
                             *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)
    try:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"emulate did not start: {proc.stderr.read()}")
        endpoint = json.loads(line)["endpoint"]
        yield endpoint.split()[1]
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run(pty: str, out: Path, *args: str) -> tuple[int, dict]:
    proc = subprocess.run([*FINESEEK, "run", "--serial", pty, "--out", str(out), "--json",
                           *args], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    summary = json.loads((out / "summary.json").read_text()) if \
        (out / "summary.json").exists() else {}
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc.returncode, summary


FIGURES = [("gain_adjustment", "k_c"), ("controller", "gamma"), ("controller", "order"),
           ("controller", "crossover_hz"), ("seek", "tracking_error_mm_s"),
           ("seek", "residual_mm_s"), ("seek", "pass"), ("flash", "crc32"),
           ("flash", "verified")]


def test_foreign_board_runs_like_the_default_board(tmp_path, key_library):  # noqa: F811
    foreign = ["--a2l", str(FOREIGN), "--key-library", str(key_library)]
    with emulated(*foreign) as pty:
        code, fx = run(pty, tmp_path / "foreign", *foreign)
    assert code == 0 and fx["outcome"] == "PASS", fx.get("error")
    with emulated() as pty:
        code, ref = run(pty, tmp_path / "default")
    assert code == 0
    for section, key in FIGURES:
        assert fx[section][key] == ref[section][key], (section, key)
    assert fx["disturbance"] == ref["disturbance"]


def test_the_foreign_board_needs_its_file(key_library):  # noqa: F811
    foreign = ["--a2l", str(FOREIGN), "--key-library", str(key_library)]
    with emulated(*foreign) as pty:
        # the default SxI framing: nothing the board understands
        proc = subprocess.run([*FINESEEK, "info", "--serial", pty, "--timeout", "0.3"],
                              capture_output=True, text=True, cwd=ROOT)
        assert proc.returncode == 3 and "does not answer CONNECT" in proc.stderr
        # with the file: its state (reading it needs no key)
        proc = subprocess.run([*FINESEEK, "flash", "--state", "--serial", pty, "--a2l",
                               str(FOREIGN), "--json"], capture_output=True, text=True,
                              cwd=ROOT)
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout)["boot_source"] == 3     # FACTORY: a fresh board


def test_foreign_board_on_can_fd_with_extended_ids(key_library):  # noqa: F811
    """The same file on CAN FD in one process: 29-bit identifiers, MAX_CTO 32, the key
    library on both ends; the client reads through the board's own map."""
    board_a2l = read_board_a2l(FOREIGN)
    keys = load_key_library(key_library)
    channel = f"foreign-{os.getpid()}"
    board_bus = can.Bus(interface="virtual", channel=channel, fd=True)
    master_bus = can.Bus(interface="virtual", channel=channel, fd=True)
    seen: list[can.Message] = []
    try:
        with serve_can_board(board_bus, fd=True, a2l=board_a2l, key_function=keys):
            ids = board_a2l.link.can_ids()
            transport = CanTransport(master_bus, ids, fd=True)
            sniff = can.Bus(interface="virtual", channel=channel, fd=True)
            with Master(transport, board_a2l.memory_map, key_function=keys) as m:
                assert m.max_cto == 32
                client = BoardClient(m)
                ident = client.identify()
                assert ident.track_pitch_m == pytest.approx(0.74e-6)
                m.write("rpm", 3600)
                assert m.read("rpm") == 3600
                assert not m.unlock(Resource.PGM) & Resource.PGM
                assert m.build_checksum(board_a2l.memory_map.segment("CAL").address, 16)[0] \
                    == board_a2l.checksum_type
                cap = client.capture("regulate", 200, decimation=10)
                assert cap.n_samples == 200
                assert client.running_controller().ecu_page == 0
            while (msg := sniff.recv(0)) is not None:
                seen.append(msg)
            sniff.shutdown()
    finally:
        board_bus.shutdown()
        master_bus.shutdown()
    assert seen and all(msg.is_extended_id for msg in seen)
    assert {msg.arbitration_id for msg in seen} == {0x1ABC0001, 0x1ABC0002}


def test_parity_from_the_a2l_reaches_the_line(tmp_path, capsys):
    """ASYNCH_FULL_DUPLEX_MODE's parity and stop bits are applied to the serial line; a pty
    does not take them, which is one line and exit 3."""
    from bench.cli import main
    from emulator.board_pty import PtyPort

    (tmp_path / "foreign_xcp.a2l").write_text((DATA / "foreign_xcp.a2l").read_text().replace(
        "PARITY_NONE ONE_STOP_BIT", "PARITY_EVEN TWO_STOP_BITS"))
    (tmp_path / "foreign.a2l").write_text(FOREIGN.read_text())
    assert read_board_a2l(tmp_path / "foreign.a2l").link.serial_options == \
        {"parity": "E", "stopbits": 2}
    port = PtyPort()
    try:
        assert main(["info", "--serial", port.name, "--a2l", str(tmp_path / "foreign.a2l")]) == 3
    finally:
        port.close()
    err = capsys.readouterr().err
    assert "parity E and 2 stop bit(s)" in err and err.count("\n") == 1
