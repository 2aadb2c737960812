"""Programming flash over a lossy link with the master's PGM retries (docs/protocol.md, the
retry table): a program block whose answer was lost is found in flash, not sent again into
programmed cells; a lost seed/key exchange is repeated from a new seed; and over the fault
campaign's link a bank ends holding exactly the image, or the master says why."""

from __future__ import annotations

from dataclasses import replace

import pytest

from protocol import XcpError
from protocol.constants import ChecksumType, Command, Resource
from protocol.memory_map import BOARD_MAP
from protocol.slave_core import XcpSlave

from .campaigns import CAN_FAULTS, scaled_image
from .faults import FAST_TIMEOUTS, Rig

BANK = BOARD_MAP.segment("FLASH_A")


def _drop_first_answer(rig: Rig, after: Command) -> list[int]:
    """Make the board lose its first answer to ``after`` (the command runs)."""
    dropped: list[int] = []
    handle = rig.power.handle

    def lossy(packet: bytes) -> list[bytes]:
        responses = handle(packet)
        if packet and packet[0] == after and responses and not dropped:
            dropped.append(packet[0])
            return []
        return responses

    rig.power.handle = lossy
    return dropped


def test_a_program_block_whose_answer_is_lost_is_found_in_flash_not_sent_again():
    with Rig("can", timeouts=FAST_TIMEOUTS) as rig:
        data = scaled_image(rig.firmware, 1.2)
        master = rig.master
        master.connect()
        master.unlock(Resource.PGM)
        master.program_start()
        master.program_clear(BANK.address, BANK.size)
        dropped = _drop_first_answer(rig, Command.PROGRAM_NEXT)   # the block's answer
        master.program(BANK.address, data)                          # verified: no error
        assert dropped and bytes(rig.firmware._memory["FLASH_A"][:len(data)]) == data


@pytest.mark.parametrize("kind", [ChecksumType.XCP_ADD_44, ChecksumType.XCP_CRC_16_CITT,
                                  ChecksumType.XCP_ADD_11])
@pytest.mark.parametrize("declared", [True, False])
def test_a_lost_program_answer_is_judged_with_the_checksum_the_board_declares(kind, declared):
    """A foreign board builds another checksum than CRC-32: the block's range is still judged
    (by its BUILD_CHECKSUM where that tells written from erased, else read back), the block
    is not sent again into programmed cells, and the bank holds exactly the data."""
    with Rig("can", timeouts=FAST_TIMEOUTS) as rig:
        rig.power.config = replace(rig.power.config, checksum_type=kind)
        rig.power.slave = XcpSlave(rig.firmware, rig.power.config)
        data = scaled_image(rig.firmware, 1.3)
        master = rig.master
        master.checksum_type = kind if declared else None   # from the board's A2L, or not
        master.connect()
        master.unlock(Resource.PGM)
        master.program_start()
        master.program_clear(BANK.address, BANK.size)
        dropped = _drop_first_answer(rig, Command.PROGRAM_NEXT)
        master.program(BANK.address, data)
        assert dropped and bytes(rig.firmware._memory["FLASH_A"][:len(data)]) == data
        assert master.checksum_type == kind


def test_a_lost_unlock_answer_is_repeated_from_a_new_seed():
    with Rig("can", timeouts=FAST_TIMEOUTS) as rig:
        rig.master.connect()
        dropped = _drop_first_answer(rig, Command.UNLOCK)
        assert not rig.master.unlock(Resource.PGM) & Resource.PGM
        assert dropped
        rig.master.program_start()                    # PGM is really unlocked


def test_programming_over_the_campaign_link_is_exact_or_a_clear_error():
    outcomes = {"ok": 0, "error": 0}
    for seed in range(6):
        with Rig("can", master_faults=CAN_FAULTS, slave_faults=CAN_FAULTS, seed=seed,
                 timeouts=FAST_TIMEOUTS) as rig:
            data = scaled_image(rig.firmware, 1.0 + 0.05 * seed)
            master = rig.master
            try:
                master.connect()
                master.unlock(Resource.PGM)
                master.program_start()
                master.program_clear(BANK.address, BANK.size)
                master.program(BANK.address, data)
            except XcpError as exc:
                assert str(exc) and "\n" not in str(exc)
                outcomes["error"] += 1
                continue
            assert bytes(rig.firmware._memory["FLASH_A"][:len(data)]) == data
            outcomes["ok"] += 1
    assert outcomes["ok"] >= 4, outcomes      # most get through without the flash-level resume
