"""``fineseek flash`` on the embedded board: exit codes, one line per error, the state report."""

from __future__ import annotations

import json

import pytest

from bench.cli import main
from emulator.firmware import Firmware
from protocol import image
from protocol.dsp_format import FixedPointController

from .campaigns import scaled_image


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    d = tmp_path_factory.mktemp("images")
    fw = Firmware()
    good = d / "good.img"                             # the factory loop at 2.5 x its gain:
    good.write_bytes(scaled_image(fw, 2.5))          # tracking error 0.6 mm/s, within 1
    slow = d / "slow.img"
    slow.write_bytes(scaled_image(fw, 0.3))          # 0.3 x its gain: misses the tolerance
    ref = fw.controller()
    wild = d / "wild.img"                             # 100 x the gain: unstable
    wild.write_bytes(image.pack(FixedPointController(ref.sections, ref.shifts, ref.gain * 100,
                                                     ref.fmt), 500_000))
    corrupt = d / "corrupt.img"
    corrupt.write_bytes(good.read_bytes()[:-1] + b"\x00")
    fw.close()
    return {"good": good, "slow": slow, "wild": wild, "corrupt": corrupt,
            "missing": d / "nothing.img"}


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["flash", *argv, "--fast"])
    out, err = capsys.readouterr()
    return code, out, err


def test_state_reports_a_factory_board(capsys):
    code, out, _ = run(capsys, "--state", "--json")
    state = json.loads(out)
    assert code == 0 and state["boot_source"] == 3 and state["selected_bank"] is None
    assert state["banks"]["A"]["erased"] and state["interrupted"] == []


@pytest.mark.parametrize("which, match", [("missing", "No such file"),
                                          ("corrupt", "not a valid coefficient image: CRC")])
def test_missing_or_corrupt_image_is_a_usage_error(capsys, images, which, match):
    code, _, err = run(capsys, str(images[which]))
    assert code == 2 and match in err and err.count("\n") == 1


def test_unstable_image_is_refused_by_the_interlocks(capsys, images):
    code, _, err = run(capsys, str(images["wild"]), "--k-c", "1.6")
    assert code == 1 and "interlock stability: the loop is unstable" in err
    assert err.count("\n") == 1


def test_a_failed_ram_trial_exits_1_and_leaves_flash_untouched(capsys, images):
    code, _, err = run(capsys, str(images["slow"]), "--k-c", "1.6")
    assert code == 1 and "RAM trial: seek test failed (tracking error during the move" in err
    assert "> tolerance 1 mm/s" in err
    assert "flash untouched" in err and err.count("\n") == 1


def test_a_passing_image_is_committed_and_verified(capsys, images):
    code, out, _ = run(capsys, str(images["good"]), "--k-c", "1.6", "--json")
    result = json.loads(out)
    assert code == 0 and result["verified"] and result["bank"] == 1
    assert result["found"]["boot_source"] == 3 and result["final"]["boot_source"] == 1
    assert [s["passed"] for s in result["seeks"]] == [True, True]    # RAM trial and health
    assert result["steps"].index("verify") < result["steps"].index("commit")


def test_rollback_without_a_bank_is_a_usage_error(capsys):
    code, _, err = run(capsys, "--rollback")
    assert code == 2 and "factory controller" in err


def test_image_and_rollback_exclude_each_other(capsys, images):
    code, _, err = run(capsys, str(images["good"]), "--state")
    assert code == 2 and "take no IMAGE" in err


def test_the_embedded_board_keeps_its_flash_between_commands(capsys, images, tmp_path):
    flash_file = tmp_path / "board.flash"
    where = ("--flash-file", str(flash_file))
    code, _, _ = run(capsys, str(images["good"]), "--k-c", "1.6", *where)
    assert code == 0 and flash_file.exists()
    code, out, _ = run(capsys, "--state", "--json", *where)
    state = json.loads(out)
    assert code == 0 and state["boot_source"] == 1 and state["banks"]["A"]["valid"]
    # rollback means something now: nothing to go back to but the factory board's erased B
    code, _, err = run(capsys, "--rollback", *where)
    assert code == 2 and "bank B erased: nothing to roll back to" in err
    # and a reset flash file is a factory-fresh board again
    code, out, _ = run(capsys, "--state", "--json", "--reset-flash", *where)
    assert code == 0 and json.loads(out)["boot_source"] == 3


def test_a_flash_file_that_is_not_one_is_a_usage_error(capsys, tmp_path):
    bogus = tmp_path / "bogus.flash"
    bogus.write_text("hello\n")
    code, _, err = run(capsys, "--state", "--flash-file", str(bogus))
    assert code == 2 and "not a fineseek flash file" in err and err.count("\n") == 1


def test_where_the_embedded_board_keeps_its_flash(monkeypatch, tmp_path):
    """The documented place, a file of its own for a foreign board's flash layout (its A2L),
    and ``:memory:`` for a flash erased at every start (the campaign's drives)."""
    from bench.connection import IN_MEMORY, embedded_flash_file
    from protocol.a2l_import import read_board_a2l
    from protocol.memory_map import BOARD_MAP

    monkeypatch.delenv("FINESEEK_FLASH_FILE", raising=False)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    own = tmp_path / "state" / "fineseek" / "embedded-board.flash"
    assert embedded_flash_file() == own == embedded_flash_file(None, BOARD_MAP)
    foreign = embedded_flash_file(None, read_board_a2l("tests/data/foreign.a2l").memory_map)
    assert foreign.parent == own.parent and foreign != own
    assert embedded_flash_file(IN_MEMORY) is None
    monkeypatch.setenv("FINESEEK_FLASH_FILE", IN_MEMORY)
    assert embedded_flash_file() is None
    assert embedded_flash_file(str(tmp_path / "x.flash")) == tmp_path / "x.flash"


def test_a_flash_in_memory_is_a_factory_fresh_board_every_time(capsys, images):
    code, _, _ = run(capsys, str(images["good"]), "--k-c", "1.6", "--flash-file", ":memory:")
    assert code == 0
    code, out, _ = run(capsys, "--state", "--json", "--flash-file", ":memory:")
    assert code == 0 and json.loads(out)["boot_source"] == 3
