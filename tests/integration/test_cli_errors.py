"""What every `fineseek` command does when things go wrong: a value out of range, a board that
never answers, a link lost in the middle of a session, a bad file. Each ends with one line
``fineseek: error: ...`` (no traceback), the README's exit code (2 usage or a bad file, 3 the
link or the board) and no half-written output file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.cli import main
from bench.errors import CheckFailed
from bench.steps import Session, Step
from emulator.board import serve_serial_board
from emulator.board_pty import PtyPort
from emulator.firmware import Firmware
from protocol import XcpLinkLostError, image
from protocol.constants import Command
from protocol.dsp_format import FixedPointController

SHORT = ("--timeout", "0.1")


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str) -> str:
    """The single ``fineseek: error:`` line (log warnings may precede it), no traceback."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("fineseek: error:")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def image_file(tmp_path_factory) -> Path:
    """A valid coefficient image (the factory controller at 1.1 x its gain)."""
    fw = Firmware()
    ref = fw.controller()
    fw.close()
    path = tmp_path_factory.mktemp("img") / "coefficients.img"
    path.write_bytes(image.pack(FixedPointController(ref.sections, ref.shifts,
                                                     round(ref.gain * 1.1), ref.fmt), 500_000))
    return path


@pytest.fixture
def silent_pty():
    """A serial line nobody answers on."""
    port = PtyPort()
    yield port.name
    port.close()


class MuteAfterConnect:
    """Answer the connect sequence (CONNECT, GET_COMM_MODE_INFO, GET_STATUS), then nothing:
    the board's link dies while a command runs."""

    def __init__(self, handle) -> None:
        self.handle = handle
        self.mute = False

    def __call__(self, packet: bytes) -> list[bytes]:
        if self.mute or not packet:
            return []
        responses = self.handle(packet)
        if packet[0] == Command.GET_STATUS:
            self.mute = True
        return responses


@pytest.fixture
def dying_board():
    """An emulated board on a pty whose link goes silent right after CONNECT."""
    port = PtyPort()
    board = serve_serial_board(port)
    board.slave.handle = MuteAfterConnect(board.slave.handle)
    yield port.name
    board.stop()
    port.close()


# -- commands that talk to a board -------------------------------------------------------------
#: command line (without the link options) and the output it must not leave behind
LINK_COMMANDS = {
    "info": (["info"], None),
    "capture": (["capture", "--out", "{tmp}/c.mcap"], "c.mcap"),
    "seek": (["seek", "--out", "{tmp}/s.mcap"], "s.mcap"),
    "adjust": (["adjust", "--out", "{tmp}/adjust.json"], "adjust.json"),
    "flash-state": (["flash", "--state"], None),
    "flash": (["flash", "{image}", "--k-c", "1.6"], None),
}


def _argv(name: str, tmp_path: Path, image_file: Path) -> tuple[list[str], Path | None]:
    argv, out = LINK_COMMANDS[name]
    argv = [a.format(tmp=tmp_path, image=image_file) for a in argv]
    return argv, (tmp_path / out if out else None)


@pytest.mark.parametrize("name", sorted(LINK_COMMANDS))
def test_a_board_that_never_answers_is_a_link_error(capsys, tmp_path, image_file, silent_pty,
                                                    name):
    argv, out = _argv(name, tmp_path, image_file)
    code, _, err = run_cli(capsys, *argv, "--serial", silent_pty, *SHORT)
    assert code == 3
    assert "does not answer CONNECT" in one_error_line(err)
    assert out is None or not out.exists()


@pytest.mark.parametrize("name", sorted(LINK_COMMANDS))
def test_a_link_lost_during_a_command_is_one_line_and_exit_3(capsys, tmp_path, image_file,
                                                             dying_board, name):
    argv, out = _argv(name, tmp_path, image_file)
    code, _, err = run_cli(capsys, *argv, "--serial", dying_board, *SHORT)
    assert code == 3
    assert "SYNCH" in one_error_line(err)          # XcpLinkLostError: the slave went silent
    assert out is None or not out.exists()


def test_a_run_that_loses_its_board_ends_in_error_with_exit_3(capsys, tmp_path, dying_board):
    out = tmp_path / "run"
    code, stdout, _ = run_cli(capsys, "run", "--out", out, "--serial", dying_board, *SHORT)
    assert code == 3
    assert stdout.startswith("fineseek run: ERROR (identify: ")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "ERROR"


def test_a_sweep_that_loses_its_board_ends_in_error_with_exit_3(capsys, tmp_path, dying_board):
    out = tmp_path / "sweep"
    code, stdout, _ = run_cli(capsys, "sweep", "--out", out, "--serial", dying_board, *SHORT)
    assert code == 3
    assert stdout.startswith("fineseek sweep: ERROR (")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "ERROR" and summary["identification"] is None
    assert not (out / "sweep.json").exists() and not list(out.rglob("*.part"))


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_session_against_a_board_that_never_answers_writes_nothing(capsys, tmp_path,
                                                                     silent_pty, command):
    out = tmp_path / command
    code, _, err = run_cli(capsys, command, "--out", out, "--serial", silent_pty, *SHORT)
    assert code == 3 and "does not answer CONNECT" in one_error_line(err)
    assert not out.exists()


def test_a_serial_device_that_does_not_exist_is_a_link_error(capsys, tmp_path):
    code, _, err = run_cli(capsys, "info", "--serial", tmp_path / "ttyUSB9", *SHORT)
    assert code == 3 and "cannot open serial port" in one_error_line(err)
    code, _, err = run_cli(capsys, "emulate", "--serial", tmp_path / "ttyUSB9")
    assert code == 3 and "cannot open serial port" in one_error_line(err)


# -- values out of range -----------------------------------------------------------------------
@pytest.mark.parametrize("argv, output, words", [
    (["capture", "--fast", "--rpm", "-5", "--out", "{tmp}/c.mcap"], "c.mcap",
     "rpm: -5 rev/min is outside [600, 12000]"),
    (["capture", "--fast", "--decimation", "5000", "--out", "{tmp}/c.mcap"], "c.mcap",
     "capture_decimation: 5000 is outside [1, 1024]"),
    (["seek", "--fast", "--rpm", "-5", "--out", "{tmp}/s.mcap"], "s.mcap",
     "rpm: -5 rev/min is outside"),
    (["adjust", "--fast", "--rpm", "-5", "--out", "{tmp}/adjust.json"], "adjust.json",
     "rpm: -5 rev/min is outside"),
    (["info", "--fast", "--timeout", "-1"], None, "--timeout: -1 is not positive"),
    (["run", "--fast", "--timeout", "-1", "--out", "{tmp}/run"], "run",
     "--timeout: -1 is not positive"),
    (["flash", "{image}", "--fast", "--k-c", "-1"], None, "--k-c -1.0: must be positive"),
    (["estimate", "{image}", "--k-c", "-1", "--out", "{tmp}/d.json"], "d.json",
     "--k-c must be > 0"),
    (["simulate", "--seconds", "-1", "--out", "{tmp}/sim.mcap"], "sim.mcap",
     "--seconds must be > 0"),
    (["emulate", "--can", "virtual:fineseek-range", "--bitrate", "-5"], None,
     "--bitrate: -5 is not positive"),
    (["emulate", "--can", "virtual:fineseek-x"], None, "virtual bus lives inside one process"),
    (["info", "--can", "virtual:fineseek-x"], None, "virtual bus lives inside one process"),
    (["a2l", "--bitrate", "-5", "-o", "{tmp}/b.a2l"], "b.a2l", "--bitrate: -5 is not positive"),
    (["a2l", "--can-bitrate", "-5", "-o", "{tmp}/b.a2l"], "b.a2l", "-5 is not positive"),
    (["a2l", "--can-ids", "0x7F0,0x900", "-o", "{tmp}/b.a2l"], "b.a2l", "0x900"),
    (["a2l", "--baud", "0", "-o", "{tmp}/b.a2l"], "b.a2l", "0 is not positive"),
    (["run", "--serial", "/dev/null", "--scenario", "{tmp}/none.toml", "--out", "{tmp}/run"],
     "run", "--scenario set up the embedded emulated board"),
    (["info", "--can", "socketcan:can9", "--fast"], None, "--fast set up the embedded"),
    (["flash", "--state", "--serial", "/dev/null", "--reset-flash"], None,
     "--reset-flash set up the embedded"),
    (["flash", "--state", "--can", "socketcan:can9", "--flash-file", "{tmp}/b.flash"], None,
     "--flash-file set up the embedded"),
    (["sweep", "--serial", "/dev/null", "--fast", "--out", "{tmp}/sw"], "sw",
     "--fast set up the embedded"),
    (["sweep", "--fast", "--rpm", "-5", "--out", "{tmp}/sw"], "sw", "--rpm -5"),
    (["sweep", "--fast", "--a2l", "{tmp}/none.a2l", "--out", "{tmp}/sw"], "sw",
     "no such A2L file"),
    (["export", "{tmp}", "--hex", "--address", "0x1_0000_0000"], None, "32-bit range"),
    (["info", "--a2l", "{tmp}/none.a2l"], None, "no such A2L file"),
    (["info", "--a2l-names", "{tmp}/none.toml"], None, "--a2l-names needs --a2l"),
    (["info", "--key-library", "{tmp}/none.so"], None, "--key-library"),
    (["a2l", "--can-ids", "0x7F0", "-o", "{tmp}/b.a2l"], "b.a2l", "expected two integers"),
], ids=lambda v: v[0] if isinstance(v, list) else None)
def test_a_value_out_of_range_is_a_usage_error(capsys, tmp_path, image_file, argv, output,
                                               words):
    argv = [a.format(tmp=tmp_path, image=image_file) for a in argv]
    code, _, err = run_cli(capsys, *argv)
    assert code == 2
    assert words in one_error_line(err)
    assert output is None or not (tmp_path / output).exists()


# -- bad files ---------------------------------------------------------------------------------
@pytest.fixture
def bad_files(tmp_path) -> dict[str, Path]:
    scenario = tmp_path / "scenario.toml"
    scenario.write_text("[disk]\nrpm = 'fast'\n")
    config = tmp_path / "design.toml"
    config.write_text("[seek]\npeak_speed = 3\n")
    img = tmp_path / "bad.img"
    img.write_bytes(b"FSCI" + bytes(148))
    slow = tmp_path / "slow.toml"
    slow.write_text("[disk]\nrpm = 300.0\n")
    mcap = tmp_path / "bad.mcap"
    mcap.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    return {"scenario": scenario, "slow": slow, "config": config, "image": img, "mcap": mcap,
            "dir": tmp_path / "no-such-run"}


@pytest.mark.parametrize("argv, output, words", [
    (["info", "--fast", "--scenario", "{scenario}"], None, "[disk] rpm must be a number"),
    (["capture", "--fast", "--scenario", "{scenario}", "--out", "{tmp}/c.mcap"], "c.mcap",
     "[disk] rpm must be a number"),
    (["seek", "--fast", "--scenario", "{slow}"], None,
     "the scenario does not fit the board's registers: rpm: 300 rev/min is outside"),
    (["seek", "--fast", "--config", "{config}"], None, "peak_speed"),
    (["adjust", "--fast", "--config", "{config}", "--out", "{tmp}/adjust.json"], "adjust.json",
     "peak_speed"),
    (["run", "--fast", "--config", "{config}", "--out", "{tmp}/run"], "run", "peak_speed"),
    (["flash", "{image}", "--fast"], None, "not a valid coefficient image"),
    (["estimate", "{mcap}", "--k-c", "1.6", "--out", "{tmp}/d.json"], "d.json", "bad.mcap"),
    (["design", "--config", "{scenario}", "--out", "{tmp}/design.json"], "design.json",
     "unknown section [disk]"),
    (["report", "{dir}"], None, "no such run directory"),
    (["simulate", "--scenario", "{scenario}", "--out", "{tmp}/sim.mcap"], "sim.mcap",
     "[disk] rpm must be a number"),
    (["emulate", "--scenario", "{scenario}", "--serial", "pty"], None,
     "[disk] rpm must be a number"),
    (["a2l", "-o", "{tmp}/no/such/dir/b.a2l"], None, "cannot write"),
], ids=lambda v: v[0] if isinstance(v, list) else None)
def test_a_bad_file_is_a_usage_error(capsys, tmp_path, bad_files, argv, output, words):
    argv = [a.format(tmp=tmp_path, **bad_files) for a in argv]
    code, _, err = run_cli(capsys, *argv)
    assert code == 2
    assert words in one_error_line(err)
    assert output is None or not (tmp_path / output).exists()


# -- the same table inside a run ---------------------------------------------------------------
@pytest.mark.parametrize("exc, outcome, code", [
    (image.ImageError("bad magic b'JUNK': not a coefficient image"), "ERROR", 2),
    (XcpLinkLostError("the slave does not answer SYNCH"), "ERROR", 3),
    (CheckFailed("seek out of tolerance"), "FAIL", 1),
])
def test_a_run_step_error_gets_the_cli_exit_code(tmp_path, exc, outcome, code):
    """A bad image inside a run is a data error (2), not a link failure (3)."""
    def boom(ctx):
        raise exc

    result = Session([Step("flash", boom)], out_dir=tmp_path / "run", scenario="default",
                     software_version="0.1.0").run()
    assert (result.outcome.value, result.exit_code) == (outcome, code)
    assert result.error == f"flash: {exc}"


def test_emulate_refuses_a_flash_file_that_is_not_one_or_is_in_use(capsys, tmp_path):
    junk = tmp_path / "junk.flash"
    junk.write_text("not flash\n")
    code, _, err = run_cli(capsys, "emulate", "--serial", "pty", "--fast", "--flash-file", junk)
    assert code == 2 and "not a fineseek flash file" in one_error_line(err)
    held = tmp_path / "held.flash"
    board = Firmware(flash_file=held)              # another board runs on it
    try:
        code, _, err = run_cli(capsys, "emulate", "--serial", "pty", "--fast",
                               "--flash-file", held)
        assert code == 3 and "in use by another board" in one_error_line(err)
    finally:
        board.close()
