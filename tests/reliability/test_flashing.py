"""The flash procedure against the emulated board: what an operator sees when a flash goes
right, when the RAM trial or the health check fails, on --ram-only and --rollback, and what
the bench reports about a board it finds half-flashed."""

from __future__ import annotations

import zlib

import pytest

from bench.errors import CheckFailed
from bench.flashing import SeekVerdict, flash, read_state, rollback
from bench.interlocks import InterlockError
from protocol import image
from protocol.dsp_format import FixedPointController
from protocol.memory_map import BOARD_MAP, ControllerSource, boot_record

from .faults import Rig, board_seek_test

BANK = {1: BOARD_MAP.segment("FLASH_A"), 2: BOARD_MAP.segment("FLASH_B")}
BOOT = BOARD_MAP.segment("BOOT")


def scaled_image(firmware, factor: float) -> bytes:
    """The factory controller with its gain register scaled: a distinct, sane image."""
    ref = firmware.controller()
    return image.pack(FixedPointController(ref.sections, ref.shifts, round(ref.gain * factor),
                                           ref.fmt), 500_000)


@pytest.fixture
def rig():
    with Rig("canfd") as r:
        r.master.connect()
        yield r


def flash_memory(firmware, bank: int, n: int = image.image_size()) -> bytes:
    """What the board's flash bank holds (read directly, not over XCP)."""
    return bytes(firmware._memory[BANK[bank].name][:n])


def test_flash_commits_to_the_inactive_bank_and_the_board_boots_it(rig):
    events = []
    data = scaled_image(rig.firmware, 1.1)
    result = flash(rig.master, data, board_seek_test(), on_event=lambda *e: events.append(e))
    # a factory board: bank A is inactive, and after the reset the board boots it
    assert result.found.boot_source == ControllerSource.FACTORY
    assert result.bank == ControllerSource.BANK_A
    assert result.crc32 == zlib.crc32(data[:-4])
    assert result.verified
    assert rig.firmware.boot_source == ControllerSource.BANK_A
    assert flash_memory(rig.firmware, 1) == data
    assert rig.master.read("controller_crc") == zlib.crc32(data[:-4])
    # every step is an event, in the conventional order, commit after verify
    kinds = [k for k, _, _ in events]
    order = ["flash.state", "flash.check", "flash.ram-trial", "flash.ram-seek", "flash.unlock",
             "flash.program", "flash.verify", "flash.commit", "flash.reset", "flash.reverify",
             "flash.health", "flash.done"]
    assert [k for k in kinds if k in order] == order
    assert result.summary() == {"bank": 1, "crc32": zlib.crc32(data[:-4]), "verified": True}

    # the next flash goes to bank B and leaves A (the rollback image) untouched
    second = scaled_image(rig.firmware, 1.2)
    result = flash(rig.master, second, board_seek_test())
    assert result.bank == ControllerSource.BANK_B
    assert flash_memory(rig.firmware, 1) == data
    assert flash_memory(rig.firmware, 2) == second


def test_ram_only_leaves_the_flash_untouched(rig):
    data = scaled_image(rig.firmware, 0.9)
    before = {b: flash_memory(rig.firmware, b, BANK[b].size) for b in BANK}
    result = flash(rig.master, data, board_seek_test(), ram_only=True)
    assert result.bank == 0 and result.verified
    assert "unlock" not in result.steps and "program" not in result.steps
    assert {b: flash_memory(rig.firmware, b, BANK[b].size) for b in BANK} == before
    # the trial image is what the loop runs now, from the RAM page
    assert rig.master.read("controller_crc") == zlib.crc32(data[:-4])
    assert rig.master.read("controller_source") == ControllerSource.RAM


def test_failed_ram_trial_never_touches_flash(rig):
    data = scaled_image(rig.firmware, 1.1)
    before = {b: flash_memory(rig.firmware, b, BANK[b].size) for b in BANK}
    with pytest.raises(CheckFailed, match="RAM trial: seek test failed"):
        flash(rig.master, data, lambda m: SeekVerdict(False, "error 3 mm/s"))
    assert {b: flash_memory(rig.firmware, b, BANK[b].size) for b in BANK} == before
    # the working page holds the booted reference again
    page = rig.master.upload(BOARD_MAP.segment("CAL").address, len(data))
    assert page == rig.firmware._reference[:len(data)] and page != data


def test_failed_health_check_reverts_to_the_old_bank(rig):
    old = scaled_image(rig.firmware, 1.1)
    flash(rig.master, old, board_seek_test())
    calls = []
    real = board_seek_test()

    def seek_fails_from_flash(master):
        calls.append(real(master))
        return SeekVerdict(len(calls) == 1, "simulated")       # RAM trial ok, health fails

    new = scaled_image(rig.firmware, 1.3)
    with pytest.raises(CheckFailed, match="reverted to bank A"):
        flash(rig.master, new, seek_fails_from_flash)
    assert rig.firmware.boot_source == ControllerSource.BANK_A
    assert rig.master.read("controller_crc") == zlib.crc32(old[:-4])
    assert flash_memory(rig.firmware, 2) == new      # B keeps the refused image, unselected


def test_rollback_switches_to_the_other_valid_bank(rig):
    a, b = scaled_image(rig.firmware, 1.1), scaled_image(rig.firmware, 1.2)
    flash(rig.master, a, board_seek_test())
    flash(rig.master, b, board_seek_test())
    result = rollback(rig.master)
    assert result.bank == ControllerSource.BANK_A
    assert rig.master.read("controller_crc") == zlib.crc32(a[:-4])
    result = rollback(rig.master)
    assert result.bank == ControllerSource.BANK_B
    assert rig.master.read("controller_crc") == zlib.crc32(b[:-4])


def test_rollback_refuses_when_there_is_nothing_to_go_back_to(rig):
    from bench.errors import UsageError

    with pytest.raises(UsageError, match="factory controller"):
        rollback(rig.master)
    flash(rig.master, scaled_image(rig.firmware, 1.1), board_seek_test())
    with pytest.raises(UsageError, match="bank B erased: nothing to roll back to"):
        rollback(rig.master)


def test_bad_image_is_refused_before_anything_is_sent(rig):
    bad = bytearray(scaled_image(rig.firmware, 1.1))
    bad[70] ^= 0x01                                  # one coefficient bit: CRC mismatch
    page = rig.master.upload(BOARD_MAP.segment("CAL").address, len(bad))
    with pytest.raises(InterlockError, match="CRC-32 mismatch"):
        flash(rig.master, bytes(bad), board_seek_test())
    assert rig.master.upload(BOARD_MAP.segment("CAL").address, len(bad)) == page


def _program_directly(firmware, segment, data: bytes) -> None:
    """Put bytes in flash as an interrupted bench would have left them."""
    mem = firmware._memory[segment.name]
    mem[:] = b"\xff" * len(mem)
    mem[:len(data)] = data


def test_state_reports_a_torn_bank_and_a_resumed_flash_repairs_it(rig):
    data = scaled_image(rig.firmware, 1.1)
    flash(rig.master, data, board_seek_test())               # bank A
    new = scaled_image(rig.firmware, 1.2)
    _program_directly(rig.firmware, BANK[2], new[:60])        # cut mid-programming
    state = read_state(rig.master)
    assert state.interrupted == ("torn-bank",)
    assert not state.banks[2].valid and not state.banks[2].erased
    assert "bank B INVALID" in state.describe()
    result = flash(rig.master, new, board_seek_test())
    assert result.bank == 2 and result.resumed is None       # reprogrammed from scratch
    assert read_state(rig.master).interrupted == ()


def test_state_reports_a_missing_boot_record_and_the_flash_resumes_at_the_commit(rig):
    old, new = scaled_image(rig.firmware, 1.1), scaled_image(rig.firmware, 1.2)
    flash(rig.master, old, board_seek_test())                 # bank A, record A
    _program_directly(rig.firmware, BANK[2], new)             # B programmed ...
    _program_directly(rig.firmware, BOOT, b"")                # ... record erased, then cut
    rig.firmware.boot()
    rig.master.connect()
    state = read_state(rig.master)
    assert state.interrupted == ("no-boot-record",)
    assert state.selected_bank is None and state.boot_source == ControllerSource.BANK_A
    result = flash(rig.master, new, board_seek_test())
    assert result.resumed == "programmed" and "program" not in result.steps
    assert result.bank == 2 and rig.firmware.boot_source == ControllerSource.BANK_B


def test_state_reports_a_pending_reset_and_the_flash_only_resets(rig):
    old, new = scaled_image(rig.firmware, 1.1), scaled_image(rig.firmware, 1.2)
    flash(rig.master, old, board_seek_test())
    _program_directly(rig.firmware, BANK[2], new)
    _program_directly(rig.firmware, BOOT, boot_record(2, 7))  # committed, bench died
    state = read_state(rig.master)
    assert state.interrupted == ("pending-reset",)
    result = flash(rig.master, new, board_seek_test())
    assert result.resumed == "pending-reset" and "commit" not in result.steps
    assert rig.firmware.boot_source == ControllerSource.BANK_B
    assert read_state(rig.master).boot_sequence == 7


def test_rollback_of_an_interrupted_attempt_keeps_the_running_controller(rig):
    old, new = scaled_image(rig.firmware, 1.1), scaled_image(rig.firmware, 1.2)
    flash(rig.master, old, board_seek_test())
    _program_directly(rig.firmware, BANK[2], new[:100])
    _program_directly(rig.firmware, BOOT, b"")
    rig.firmware.boot()
    rig.master.connect()
    result = rollback(rig.master)
    assert result.bank == ControllerSource.BANK_A
    state = read_state(rig.master)
    assert state.interrupted == () and state.banks[2].erased     # torn bank cleaned up
    assert state.running_crc == zlib.crc32(old[:-4])
