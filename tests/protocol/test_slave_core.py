"""The slave core fed packets directly: the standard's responses and error paths."""

import struct

import pytest

from protocol.constants import Command, ErrorCode, Resource
from protocol.seed_key import default_key_function
from protocol.slave_core import SlaveConfig, XcpSlave
from tests.protocol.fake_board import FLASH_BASE, ID_BASE, RAM_BASE, SECRET_BASE, FakeBoard


def h(text: str) -> bytes:
    return bytes.fromhex(text)


def mta(address: int) -> bytes:
    return struct.pack("<BHBI", 0xF6, 0, 0, address)


@pytest.fixture
def board():
    return FakeBoard()


@pytest.fixture
def slave(board):
    s = XcpSlave(board, SlaveConfig(max_cto=8, max_dto=8))
    assert s.handle(h("ff 00"))[0][0] == 0xFF
    return s


def error_code(responses):
    assert len(responses) == 1 and responses[0][0] == 0xFE, responses
    return responses[0][1]


def test_connect_reports_properties():
    s = XcpSlave(FakeBoard(), SlaveConfig(max_cto=64, max_dto=64))
    (resp,) = s.handle(h("ff 00"))
    resource, basic, max_cto, max_dto = struct.unpack_from("<BBBH", resp, 1)
    assert resource == Resource.CAL_PAG | Resource.PGM  # DAQ/STIM not offered
    assert basic & 0x01 == 0 and basic & 0x06 == 0  # Intel, BYTE granularity
    assert basic & 0x40 and basic & 0x80  # slave block mode, optional info
    assert (max_cto, max_dto) == (64, 64)
    # GET_STATUS: PGM protected from the start
    (status,) = s.handle(h("fd"))
    assert status[2] == Resource.PGM


def test_disconnected_slave_stays_silent_except_for_connect(board):
    s = XcpSlave(board)
    assert s.handle(h("fd")) == []
    assert s.handle(mta(RAM_BASE)) == []
    assert s.handle(h("ff 00"))
    assert s.handle(h("fe")) == [h("ff")]
    assert s.handle(h("fd")) == []


def test_unknown_and_unsupported_commands(slave):
    assert error_code(slave.handle(h("c0 01"))) == ErrorCode.ERR_CMD_UNKNOWN
    assert error_code(slave.handle(h("e2 00 00 00"))) == ErrorCode.ERR_CMD_UNKNOWN  # DAQ
    assert error_code(slave.handle(h("f1 01"))) == ErrorCode.ERR_CMD_UNKNOWN  # USER_CMD


def test_wrong_length_is_syntax_error(slave):
    assert error_code(slave.handle(h("f6 00 00"))) == ErrorCode.ERR_CMD_SYNTAX
    assert error_code(slave.handle(h("f0 05 01 02"))) == ErrorCode.ERR_CMD_SYNTAX
    assert error_code(slave.handle(h("f5"))) == ErrorCode.ERR_CMD_SYNTAX


def test_address_out_of_range_denied_and_write_protected(slave):
    slave.handle(mta(0x4000_0000))
    assert error_code(slave.handle(h("f5 04"))) == ErrorCode.ERR_OUT_OF_RANGE
    slave.handle(mta(SECRET_BASE))
    assert error_code(slave.handle(h("f5 04"))) == ErrorCode.ERR_ACCESS_DENIED
    slave.handle(mta(ID_BASE))
    assert error_code(slave.handle(h("f0 02 41 42"))) == ErrorCode.ERR_WRITE_PROTECTED
    # address extension other than 0
    assert error_code(slave.handle(h("f6 00 00 01 00 00 00 10"))) == ErrorCode.ERR_OUT_OF_RANGE


def test_upload_in_slave_block_mode_splits_into_max_cto_packets(slave, board):
    slave.handle(mta(RAM_BASE))
    responses = slave.handle(h("f5 14"))  # 20 bytes: 7 + 7 + 6
    assert [len(r) for r in responses] == [8, 8, 7]
    assert all(r[0] == 0xFF for r in responses)
    assert b"".join(r[1:] for r in responses) == bytes(board.ram[:20])
    assert slave.mta == RAM_BASE + 20  # post-incremented


def test_upload_beyond_max_cto_without_slave_block_mode_is_refused(board):
    s = XcpSlave(board, SlaveConfig(slave_block_mode=False))
    s.handle(h("ff 00"))
    s.handle(mta(RAM_BASE))
    assert error_code(s.handle(h("f5 08"))) == ErrorCode.ERR_OUT_OF_RANGE
    assert len(s.handle(h("f5 07"))[0]) == 8


def test_master_block_download_writes_only_when_complete(slave, board):
    before = bytes(board.ram[:14])
    slave.handle(mta(RAM_BASE))
    assert slave.handle(h("f0 0e 01 02 03 04 05 06")) == []  # 14 bytes, 6 here
    assert slave.handle(h("ef 08 07 08 09 0a 0b 0c")) == []
    assert bytes(board.ram[:14]) == before
    assert slave.handle(h("ef 02 0d 0e")) == [h("ff")]
    assert bytes(board.ram[:14]) == bytes(range(1, 15))


def test_lost_download_next_is_a_sequence_error_and_writes_nothing(slave, board):
    before = bytes(board.ram[:14])
    slave.handle(mta(RAM_BASE))
    slave.handle(h("f0 0e 01 02 03 04 05 06"))
    responses = slave.handle(h("ef 02 0d 0e"))  # the middle packet was lost
    assert error_code(responses) == ErrorCode.ERR_SEQUENCE
    assert responses[0][2] == 8  # the remaining count the slave expected
    assert bytes(board.ram[:14]) == before
    assert error_code(slave.handle(h("ef 02 0d 0e"))) == ErrorCode.ERR_SEQUENCE


def test_other_command_inside_a_block_is_a_sequence_error(slave):
    slave.handle(mta(RAM_BASE))
    slave.handle(h("f0 0e 01 02 03 04 05 06"))
    assert error_code(slave.handle(h("fd"))) == ErrorCode.ERR_SEQUENCE


def test_block_larger_than_max_bs_is_refused(board):
    s = XcpSlave(board, SlaveConfig(max_bs=2))
    s.handle(h("ff 00"))
    s.handle(mta(RAM_BASE))
    assert error_code(s.handle(h("f0 0d") + bytes(6))) == ErrorCode.ERR_OUT_OF_RANGE
    assert s.handle(h("f0 0c") + bytes(6)) == []


def test_short_upload_download_and_download_max(slave, board):
    slave.handle(h("ee 01 02 03 04 05 06 07"))  # DOWNLOAD_MAX at MTA 0: unmapped
    slave.handle(mta(RAM_BASE))
    assert slave.handle(h("ee 01 02 03 04 05 06 07")) == [h("ff")]
    (resp,) = slave.handle(struct.pack("<BBBBI", 0xF4, 7, 0, 0, RAM_BASE))
    assert resp == h("ff 01 02 03 04 05 06 07")
    s64 = XcpSlave(board, SlaveConfig(max_cto=16))
    s64.handle(h("ff 00"))
    assert s64.handle(struct.pack("<BBBBI", 0xED, 2, 0, 0, RAM_BASE + 100) + b"\xaa\xbb")
    assert board.ram[100:102] == b"\xaa\xbb"


def test_build_checksum_is_the_standard_crc32(slave, board):
    board.ram[:9] = b"123456789"
    slave.handle(mta(RAM_BASE))
    (resp,) = slave.handle(struct.pack("<B3xI", 0xF3, 9))
    kind, _, value = struct.unpack_from("<BHI", resp, 1)
    assert kind == 0x09 and value == 0xCBF43926  # the CRC-32 check value


def test_build_checksum_too_large_reports_the_maximum(board):
    s = XcpSlave(board, SlaveConfig(max_checksum_block=1024))
    s.handle(h("ff 00"))
    s.handle(mta(RAM_BASE))
    (resp,) = s.handle(struct.pack("<B3xI", 0xF3, 2048))
    assert resp[:2] == h("fe 22")
    assert struct.unpack_from("<I", resp, 4)[0] == 1024


def test_pgm_is_locked_until_seed_and_key(slave, board):
    assert error_code(slave.handle(h("d2"))) == ErrorCode.ERR_ACCESS_LOCKED
    assert error_code(slave.handle(h("f7 04 00 00 00 00"))) == ErrorCode.ERR_SEQUENCE
    (seed_resp,) = slave.handle(h("f8 00 10"))
    assert seed_resp[1] == 4
    key = default_key_function(Resource.PGM, seed_resp[2:6])
    responses = [slave.handle(bytes([0xF7, 8 - i]) + key[i : i + 6]) for i in (0, 6)]
    assert responses[0] == [h("ff 10")]  # first part accepted, PGM still locked
    assert responses[1] == [h("ff 00")]
    assert slave.handle(h("d2"))[0][0] == 0xFF


def test_wrong_key_disconnects(slave):
    slave.handle(h("f8 00 10"))
    assert error_code(slave.handle(h("f7 04 00 00 00 00"))) == ErrorCode.ERR_ACCESS_LOCKED
    assert not slave.connected
    assert slave.handle(h("fd")) == []


def test_seed_of_unprotected_resource_has_length_zero(slave):
    assert slave.handle(h("f8 00 01")) == [h("ff 00")]
    assert error_code(slave.handle(h("f8 00 04"))) == ErrorCode.ERR_OUT_OF_RANGE  # DAQ


def test_long_seed_comes_in_parts(board):
    board.seed_length = 20
    s = XcpSlave(board)
    s.handle(h("ff 00"))
    parts = [s.handle(h("f8 00 10"))[0]]
    while len(parts) < 10 and parts[-1][1] > 6:
        parts.append(s.handle(h("f8 01 10"))[0])
    assert [p[1] for p in parts] == [20, 14, 8, 2]  # remaining length before each part
    assert b"".join(p[2 : 2 + min(6, p[1])] for p in parts) == board.seed
    assert error_code(s.handle(h("f8 01 10"))) == ErrorCode.ERR_SEQUENCE  # nothing left


def test_programming_sequence_and_out_of_sequence(slave, board):
    assert error_code(slave.handle(h("d0 02 aa bb"))) == ErrorCode.ERR_ACCESS_LOCKED
    seed = slave.handle(h("f8 00 10"))[0][2:6]
    key = default_key_function(Resource.PGM, seed)
    slave.handle(h("f7 08") + key[:6])
    slave.handle(h("f7 02") + key[6:])
    assert error_code(slave.handle(struct.pack("<BB2xI", 0xD1, 0, 1024))) == ErrorCode.ERR_SEQUENCE
    assert slave.handle(h("d2"))[0][0] == 0xFF
    slave.handle(mta(FLASH_BASE))
    assert slave.handle(struct.pack("<BB2xI", 0xD1, 0, 1024)) == [h("ff")]
    slave.handle(mta(FLASH_BASE))
    assert slave.handle(h("d0 02 12 34")) == [h("ff")]
    assert board.flash[:3] == b"\x12\x34\xff"
    assert error_code(slave.handle(h("f0 01 00"))) == ErrorCode.ERR_PGM_ACTIVE
    assert slave.handle(h("cf")) == [h("ff")]
    assert board.resets == 1 and not slave.connected


def test_busy_board_answers_busy_but_still_reports_status(slave, board):
    board.busy_commands = {Command.SHORT_UPLOAD}
    packet = struct.pack("<BBBBI", 0xF4, 4, 0, 0, RAM_BASE)
    assert error_code(slave.handle(packet)) == ErrorCode.ERR_CMD_BUSY
    assert slave.handle(h("fd"))[0][0] == 0xFF
    board.busy_commands = set()
    assert slave.handle(packet)[0][0] == 0xFF


def test_cal_page_commands_map_backend_errors(slave, board):
    assert slave.handle(h("eb 03 00 01")) == [h("ff")]
    assert slave.handle(h("ea 01 00")) == [h("ff 00 00 01")]
    assert error_code(slave.handle(h("eb 03 07 01"))) == ErrorCode.ERR_SEGMENT_NOT_VALID
    assert error_code(slave.handle(h("eb 03 00 09"))) == ErrorCode.ERR_PAGE_NOT_VALID
    assert error_code(slave.handle(h("ea 03 00"))) == ErrorCode.ERR_MODE_NOT_VALID
    board.reference[:4] = b"REF!"
    assert slave.handle(h("e4 00 01 00 00")) == [h("ff")]
    assert board.ram[:4] == b"REF!"


def test_get_id_short_in_response_long_by_upload(board):
    s = XcpSlave(board, SlaveConfig(max_cto=32))
    s.handle(h("ff 00"))
    (short,) = s.handle(h("fa 00"))
    assert short[1] == 1 and short[8:] == board.ident
    (long_,) = s.handle(h("fa 01"))
    length = struct.unpack_from("<I", long_, 4)[0]
    assert long_[1] == 0 and length == len(board.identification(1))
    data = b"".join(r[1:] for r in s.handle(bytes([0xF5, length])))
    assert data == board.identification(1)


def test_backend_bug_becomes_err_generic_and_slave_survives(slave, board):
    def broken(address, n):
        raise RuntimeError("firmware bug")

    board.read = broken
    slave.handle(mta(RAM_BASE))
    assert error_code(slave.handle(h("f5 04"))) == ErrorCode.ERR_GENERIC
    assert slave.handle(h("fd"))[0][0] == 0xFF


def test_synch_answers_err_cmd_synch_and_aborts_a_block(slave, board):
    slave.handle(mta(RAM_BASE))
    slave.handle(h("f0 0e 01 02 03 04 05 06"))
    assert slave.handle(h("fc")) == [h("fe 00")]
    assert error_code(slave.handle(h("ef 08") + bytes(6))) == ErrorCode.ERR_SEQUENCE
