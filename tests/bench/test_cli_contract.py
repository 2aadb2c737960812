"""The CLI keeps its word: the same option names on every command, ``--json`` everywhere,
one line and exit 2 for bad arguments, a run directory never silently overwritten, and a run
that says what it is doing on a terminal."""

from __future__ import annotations

import io
import json

import pytest

from bench.cli import COMMANDS, build_parser, main
from bench.commands.run import step_printer

OUTPUT_SPELLINGS = {"-o", "--output", "--out"}


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return action.choices


@pytest.mark.parametrize("name", COMMANDS)
def test_every_command_takes_json_and_names_its_output_out(name):
    sub = _subparsers()[name]
    options = sub._option_string_actions
    assert "--json" in options and "--debug" in options
    outputs = {o for o in options if o in OUTPUT_SPELLINGS}
    assert not outputs or "--out" in outputs, f"{name}: {sorted(outputs)}"


LINK_OPTIONS = ("--a2l", "--a2l-names", "--key-library", "--timing", "--filter", "--bus-kwargs",
                "--can", "--serial", "--bitrate", "--fd", "--data-bitrate", "--can-ids",
                "--extended-ids", "--baud")


@pytest.mark.parametrize("name", ["run", "info", "adjust", "sweep", "capture", "flash",
                                  "seek", "emulate"])
def test_every_board_command_and_emulate_share_the_link_options(name):
    options = _subparsers()[name]._option_string_actions
    missing = [o for o in LINK_OPTIONS if o not in options]
    assert not missing, f"{name} lacks {missing}"


def test_bad_arguments_are_one_line(capsys):
    assert main(["info", "--bitrate", "fast"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fineseek: error: info:")
    assert main(["nosuchcommand"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a2l_json(capsys, tmp_path):
    assert main(["a2l", "--json", "--out", str(tmp_path / "b.a2l")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["output"] == str(tmp_path / "b.a2l") and (tmp_path / "b.a2l").exists()
    assert main(["a2l", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["a2l"].startswith("ASAP2_VERSION")


def test_run_refuses_a_run_directory_that_holds_files(capsys, tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    assert main(["run", "--fast", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--force" in err
    assert (tmp_path / "summary.json").read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_sweep_refuses_a_directory_that_holds_files(capsys, tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    assert main(["sweep", "--fast", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not empty" in err and "--force" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_steps_shown_on_a_terminal_only():
    assert step_printer(io.StringIO()) is None
    tty = _Tty()
    hook = step_printer(tty, clock=iter([0.0, 1.5, 4.0]).__next__)
    hook("step", "identify: started", {"step": "identify"})
    hook("calibration", "K_c = 1.6", {})
    hook("step", "identify: passed in 2.500 s", {"step": "identify"})
    lines = tty.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[0].endswith("identify: started") and "1.5 s" in lines[0]
    assert lines[1].endswith("identify: passed in 2.500 s")
