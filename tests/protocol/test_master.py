"""The Master against the slave core over python-can's virtual bus, the embedded board's
in-process bus pair and a serial line."""

import os
import zlib

import numpy as np
import pytest

from protocol.constants import CalPageMode, Command, ErrorCode, IdType, Resource
from protocol.errors import (
    XcpArgumentError,
    XcpError,
    XcpResponseError,
    XcpTimeoutError,
    XcpVerifyError,
)
from protocol.master import Master, Timeouts
from protocol.memory_map import MemoryMapError
from protocol.seed_key import hmac_key_function
from protocol.slave_core import SlaveConfig
from tests.protocol.fake_board import (
    FAKE_MAP,
    FLASH_BASE,
    ID_BASE,
    RAM_BASE,
    REF_BASE,
    FakeBoard,
)
from tests.protocol.links import can_link, serial_link

FAST = Timeouts(t1=0.2, t2=0.5, t3=0.5, t4=0.5, t5=0.2, t7=0.2)

LINKS = {
    "can": lambda board, **kw: can_link(board, **kw),
    "can-29bit": lambda board, **kw: can_link(board, extended=True, **kw),
    "canfd": lambda board, **kw: can_link(board, fd=True, **kw),
    "can-pair": lambda board, **kw: can_link(board, pair=True, **kw),
    "canfd-pair": lambda board, **kw: can_link(board, fd=True, pair=True, **kw),
    "sxi": lambda board, **kw: serial_link(board, **kw),
}


@pytest.fixture(params=sorted(LINKS))
def link(request):
    return LINKS[request.param]


@pytest.fixture
def board():
    return FakeBoard()


def test_connect_exposes_slave_properties(link, board):
    with link(board) as (transport, slave):
        with Master(transport, timeouts=FAST) as master:
            assert master.max_cto == slave.MAX_CTO and master.max_dto == slave.MAX_DTO
            assert master.slave_block_mode and master.master_block_mode
            assert master.max_bs == 255
            assert master.resources == Resource.CAL_PAG | Resource.PGM
            assert master.protection == Resource.PGM
            assert master.byte_order == "little" and master.address_granularity == 1
        assert not slave.connected


def test_bulk_transfers_are_bit_exact_with_progress(link, board):
    data = os.urandom(3001)
    seen = []
    with link(board) as (transport, _), Master(transport, timeouts=FAST) as master:
        master.download(RAM_BASE + 3, data, progress=lambda d, t: seen.append((d, t)))
        assert bytes(board.ram[3:3004]) == data
        done = [d for d, _ in seen]
        assert seen[-1] == (3001, 3001) and done == sorted(set(done))
        seen.clear()
        assert master.upload(RAM_BASE + 3, 3001, progress=lambda d, t: seen.append(d)) == data
        assert seen[-1] == 3001
        kind, crc = master.build_checksum(RAM_BASE + 3, 3001)
        assert (kind, crc) == (0x09, zlib.crc32(data))


def test_without_block_modes_the_master_falls_back(board):
    config = SlaveConfig(slave_block_mode=False, master_block_mode=False)
    data = os.urandom(500)
    with can_link(board, config=config) as (transport, _), Master(transport) as master:
        assert not master.slave_block_mode and not master.master_block_mode
        master.download(RAM_BASE, data)
        assert master.upload(RAM_BASE, 500) == data
        assert bytes(board.ram[:500]) == data


def test_verified_upload_detects_a_board_that_lies_about_memory(board):
    with can_link(board) as (transport, _), Master(transport, timeouts=FAST) as master:
        original_read = board.read

        def flaky(address, n):  # data path corrupt, checksum path right
            data = bytearray(original_read(address, n))
            if n <= 252:
                data[0] ^= 0xFF
            return bytes(data)

        board.read = flaky
        with pytest.raises(XcpVerifyError, match="XCP_CRC_32"):
            master.upload(RAM_BASE, 1000)
        assert master.stats["verify_failures"] == 2  # repeated once, then reported


def test_read_write_by_name_with_types_units_limits(link, board):
    with link(board) as (transport, _), Master(transport, FAKE_MAP, timeouts=FAST) as master:
        master.write("gain", 2.5)
        assert np.frombuffer(bytes(board.ram[0:4]), "<f4")[0] == 2.5
        assert master.read("gain") == 2.5
        master.write("rpm", 7200)
        assert isinstance(master.read("rpm"), int) and master.read("rpm") == 7200
        table = np.arange(-50, 50, dtype=np.int64) * 1000
        master.write("table", table)
        np.testing.assert_array_equal(master.read("table"), table)
        assert master.read("board_name") == "FAKE-BOARD 1.0"
        with pytest.raises(MemoryMapError, match=r"rpm: 13000 1/min is outside \[0, 12000\]"):
            master.write("rpm", 13000)
        with pytest.raises(MemoryMapError, match="offset: 1.5 is not an integer"):
            master.write("offset", 1.5)
        with pytest.raises(XcpArgumentError, match="read-only"):
            master.write("board_name", "X")
        with pytest.raises(MemoryMapError, match="expected 100"):
            master.write("table", [1, 2, 3])
        with pytest.raises(MemoryMapError, match="no item"):
            master.read("nonexistent")
        assert master.read("rpm") == 7200  # nothing bad reached the board


def test_read_many_matches_single_reads(board):
    with can_link(board) as (transport, _), Master(transport, FAKE_MAP, timeouts=FAST) as master:
        master.write("gain", -3.25)
        master.write("rpm", 5400)
        master.write("offset", -7)
        values = master.read_many(["offset", "gain", "rpm", "board_name"], max_span=64)
        assert values == {"offset": -7, "gain": -3.25, "rpm": 5400,
                          "board_name": "FAKE-BOARD 1.0"}
        assert list(values) == ["offset", "gain", "rpm", "board_name"]


def test_slave_errors_surface_with_their_code(board):
    with can_link(board) as (transport, _), Master(transport, timeouts=FAST) as master:
        with pytest.raises(XcpResponseError) as info:
            master.download(ID_BASE, b"\x00\x01")
        assert info.value.code == ErrorCode.ERR_WRITE_PROTECTED
        with pytest.raises(XcpResponseError) as info:
            master.upload(0x4000_0000, 4)
        assert info.value.code == ErrorCode.ERR_OUT_OF_RANGE
        with pytest.raises(XcpResponseError) as info:
            master.program_start()
        assert info.value.code == ErrorCode.ERR_ACCESS_LOCKED
        assert master.get_status().protection == Resource.PGM  # session intact


def test_unlock_and_programming_sequence(link, board):
    image = os.urandom(2000)
    with link(board) as (transport, slave), Master(transport, timeouts=FAST) as master:
        assert master.unlock(Resource.PGM) == Resource(0)
        info = master.program_start()
        assert info.master_block_mode
        master.program_clear(FLASH_BASE, 2048)
        master.program(FLASH_BASE, image)
        assert bytes(board.flash[:2000]) == image
        master.program_reset()
        assert board.resets == 1 and not slave.connected
        master.connect()  # after the reboot, PGM is locked again
        assert master.protection == Resource.PGM


def test_programming_unerased_flash_fails_verification(board):
    with can_link(board) as (transport, _), Master(transport, timeouts=FAST) as master:
        master.unlock(Resource.PGM)
        master.program_start()
        master.program_clear(FLASH_BASE, 1024)
        master.program(FLASH_BASE, bytes([0x0F]) * 600)
        with pytest.raises(XcpVerifyError):
            master.program(FLASH_BASE, bytes([0xF0]) * 600)  # NOR flash cannot set bits


def test_wrong_key_is_reported_and_ends_the_session(board):
    with can_link(board) as (transport, slave):
        master = Master(transport, key_function=hmac_key_function(b"wrong secret"),
                        timeouts=FAST)
        master.connect()
        with pytest.raises(XcpResponseError, match="rejected the key") as info:
            master.unlock(Resource.PGM)
        assert info.value.code == ErrorCode.ERR_ACCESS_LOCKED
        assert not slave.connected
        with pytest.raises(XcpError, match="not connected"):
            master.get_status()


def test_long_seed_and_key_in_several_packets(board):
    board.seed_length = 30
    board.key_function = hmac_key_function(length=20)
    with can_link(board) as (transport, _):
        master = Master(transport, key_function=hmac_key_function(length=20), timeouts=FAST)
        with master:
            assert master.unlock(Resource.PGM) == Resource(0)


def test_calibration_pages(board):
    with can_link(board) as (transport, _), Master(transport, timeouts=FAST) as master:
        master.set_cal_page(CalPageMode.ECU | CalPageMode.XCP, 0, 1)
        assert master.get_cal_page(CalPageMode.ECU, 0) == 1
        board.reference[:] = os.urandom(len(board.reference))
        master.copy_cal_page(0, 1, 0, 0)
        assert master.upload(RAM_BASE, 4096) == master.upload(REF_BASE, 4096)
        with pytest.raises(XcpResponseError) as info:
            master.set_cal_page(CalPageMode.ECU, 3, 0)
        assert info.value.code == ErrorCode.ERR_SEGMENT_NOT_VALID


def test_get_id_in_response_and_by_upload(link, board):
    with link(board) as (transport, _), Master(transport, timeouts=FAST) as master:
        assert master.get_id(IdType.ASCII) == board.ident
        assert master.get_id(IdType.ASAM_MC2_FILENAME) == board.identification(1)
        assert master.get_id(IdType.ASAM_MC2_URL) == b""


def test_busy_is_repeated_within_t7_then_reported(board):
    board.busy_commands = {Command.SHORT_UPLOAD}
    with can_link(board) as (transport, _), Master(transport, timeouts=FAST) as master:
        with pytest.raises(XcpResponseError) as info:
            master.upload(RAM_BASE, 4)
        assert info.value.code == ErrorCode.ERR_CMD_BUSY
        board.busy_commands = set()
        assert master.upload(RAM_BASE, 4) == bytes(board.ram[:4])


def test_silent_slave_times_out_with_a_clear_error():
    class Mute:
        def send(self, packet):
            pass

        def receive(self, timeout):
            return None

        def flush(self):
            return 0

        def close(self):
            pass

    master = Master(Mute(), timeouts=Timeouts(t1=0.01))
    with pytest.raises(XcpTimeoutError, match="CONNECT"):
        master.connect()
    with pytest.raises(XcpError, match="not connected"):
        master.upload(RAM_BASE, 4)


def test_master_needs_a_memory_map_for_names(board):
    with can_link(board) as (transport, _), Master(transport, timeouts=FAST) as master:
        with pytest.raises(XcpArgumentError, match="no memory map"):
            master.read("gain")
