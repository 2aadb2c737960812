"""The packet layouts and the codec against the byte layouts of ASAM MCD-1 XCP 1.x (Intel
byte order): every command's packet and response, as both ends build and read them."""

import pytest

from protocol.constants import Command, CommModeBasic, ErrorCode, Resource
from protocol.errors import XcpArgumentError, XcpPacketError, XcpResponseError
from protocol.packets import (
    BUILD_CHECKSUM,
    CHECKSUM_LIMIT_ERROR,
    CONNECT,
    COPY_CAL_PAGE,
    DOWNLOAD,
    DOWNLOAD_MAX,
    DOWNLOAD_NEXT,
    GET_CAL_PAGE,
    GET_COMM_MODE_INFO,
    GET_ID,
    GET_SEED,
    GET_STATUS,
    LAYOUTS,
    PROGRAM,
    PROGRAM_CLEAR,
    PROGRAM_NEXT,
    PROGRAM_START,
    SEQUENCE_ERROR,
    SET_CAL_PAGE,
    SET_MTA,
    SHORT_DOWNLOAD,
    SHORT_UPLOAD,
    SYNCH,
    SYNCH_ANSWER,
    UNLOCK,
    UPLOAD,
    USER_CMD,
    decode_checksum,
    decode_comm_mode_info,
    decode_connect,
    decode_get_id,
    decode_status,
    response_payload,
)
from protocol.slave_core import XcpSlave
from tests.protocol.fake_board import FakeBoard


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# (layout, fields, the standard's bytes)
STANDARD = [
    (CONNECT.request, {"mode": 0}, "ff 00"),
    (CONNECT.response, {"resource": 0x11, "comm_mode_basic": 0xC0, "max_cto": 8, "max_dto": 8,
                        "protocol_layer_version": 1, "transport_layer_version": 1},
     "ff 11 c0 08 08 00 01 01"),
    (GET_STATUS.response, {"session_status": 0, "protection": Resource.PGM, "state_number": 0,
                           "session_configuration_id": 0x1234}, "ff 00 10 00 34 12"),
    (SYNCH.request, {}, "fc"),
    (SYNCH.response, {"code": ErrorCode.ERR_CMD_SYNCH}, "fe 00"),
    (GET_COMM_MODE_INFO.response, {"comm_mode_optional": 1, "max_bs": 255, "min_st_100us": 0,
                                   "queue_size": 0, "driver_version": 0x10},
     "ff 00 01 00 ff 00 00 10"),
    (GET_ID.request, {"id_type": 1}, "fa 01"),
    (GET_ID.response, {"mode": 1, "length": 3, "data": b"ABC"}, "ff 01 00 00 03 00 00 00 41 42 43"),
    (GET_SEED.request, {"mode": 0, "resource": Resource.PGM}, "f8 00 10"),
    (GET_SEED.response, {"length": 8, "data": b"\x01\x02"}, "ff 08 01 02"),
    (UNLOCK.request, {"length": 2, "data": b"\xaa\xbb"}, "f7 02 aa bb"),
    (UNLOCK.response, {"protection": 0}, "ff 00"),
    (SET_MTA.request, {"extension": 0, "address": 0x12345678}, "f6 00 00 00 78 56 34 12"),
    (UPLOAD.request, {"n": 252}, "f5 fc"),
    (UPLOAD.response, {"data": b"\x01\x02"}, "ff 01 02"),
    (SHORT_UPLOAD.request, {"n": 4, "extension": 0, "address": 0x1000}, "f4 04 00 00 00 10 00 00"),
    (BUILD_CHECKSUM.request, {"block_size": 0x100}, "f3 00 00 00 00 01 00 00"),
    (BUILD_CHECKSUM.response, {"checksum_type": 9, "checksum": 0xCBF43926},
     "ff 09 00 00 26 39 f4 cb"),
    (USER_CMD.request, {"sub_command": 7, "data": b"\x01"}, "f1 07 01"),
    (DOWNLOAD.request, {"n": 3, "data": b"abc"}, "f0 03 61 62 63"),
    (DOWNLOAD_NEXT.request, {"remaining": 9, "data": b"abcdef"}, "ef 09 61 62 63 64 65 66"),
    (DOWNLOAD_MAX.request, {"data": b"abcdefg"}, "ee 61 62 63 64 65 66 67"),
    (SHORT_DOWNLOAD.request, {"n": 2, "extension": 0, "address": 0x1000,
                              "data": b"\x01\x02"},
     "ed 02 00 00 00 10 00 00 01 02"),
    (SET_CAL_PAGE.request, {"mode": 0x83, "segment": 0, "page": 1}, "eb 83 00 01"),
    (GET_CAL_PAGE.request, {"mode": 1, "segment": 0}, "ea 01 00"),
    (GET_CAL_PAGE.response, {"page": 1}, "ff 00 00 01"),
    (COPY_CAL_PAGE.request, {"source_segment": 0, "source_page": 1, "dest_segment": 0,
                             "dest_page": 0}, "e4 00 01 00 00"),
    (PROGRAM_START.response, {"comm_mode_pgm": 0x41, "max_cto_pgm": 8, "max_bs_pgm": 255,
                              "min_st_pgm_100us": 0, "queue_size_pgm": 0},
     "ff 00 41 08 ff 00 00"),
    (PROGRAM_CLEAR.request, {"mode": 0, "length": 0x400}, "d1 00 00 00 00 04 00 00"),
    (PROGRAM.request, {"n": 0}, "d0 00"),
    (PROGRAM_NEXT.request, {"remaining": 6, "data": b"abcdef"}, "ca 06 61 62 63 64 65 66"),
    (SEQUENCE_ERROR, {"code": ErrorCode.ERR_SEQUENCE, "remaining": 5}, "fe 29 05"),
    (CHECKSUM_LIMIT_ERROR, {"code": ErrorCode.ERR_OUT_OF_RANGE, "max_block": 1024},
     "fe 22 00 00 00 04 00 00"),
]


@pytest.mark.parametrize("layout, fields, expected", STANDARD,
                         ids=[layout.name for layout, _, _ in STANDARD])
def test_each_layout_packs_and_unpacks_the_standard_bytes(layout, fields, expected):
    assert layout.pack(**fields) == h(expected)
    expected_fields = {**fields, **({"data": fields.get("data", b"")} if layout.data else {})}
    assert layout.unpack(h(expected))._asdict() == expected_fields


def test_every_command_the_slave_serves_has_one_layout():
    served = set(XcpSlave(FakeBoard())._handlers)
    assert served == set(LAYOUTS)
    for command, layouts in LAYOUTS.items():
        assert layouts.command == command and layouts.request.first == command


def test_the_slave_answers_synch_with_the_answer_the_master_waits_for():
    slave = XcpSlave(FakeBoard())
    slave.handle(CONNECT.request.pack(mode=0))
    assert slave.handle(SYNCH.request.pack()) == [SYNCH_ANSWER] == [h("fe 00")]


def test_address_extension_and_clear_mode_default_to_0():
    assert SET_MTA.request.pack(address=0x1000) == h("f6 00 00 00 00 10 00 00")
    assert PROGRAM_CLEAR.request.pack(length=0x400) == h("d1 00 00 00 00 04 00 00")


def test_layouts_reject_fields_out_of_range_naming_them():
    with pytest.raises(XcpArgumentError, match="SET_MTA address must be 0..4294967295"):
        SET_MTA.request.pack(address=1 << 32)
    with pytest.raises(XcpArgumentError, match="UPLOAD n must be 0..255"):
        UPLOAD.request.pack(n=256)
    with pytest.raises(XcpArgumentError, match="SET_CAL_PAGE: page missing"):
        SET_CAL_PAGE.request.pack(mode=1, segment=0)
    with pytest.raises(XcpArgumentError, match="must be an integer"):
        UPLOAD.request.pack(n=1.5)
    with pytest.raises(XcpArgumentError, match="carries no data"):
        SET_MTA.request.pack(address=0, data=b"x")


def test_a_short_or_foreign_packet_is_a_packet_error_and_an_error_packet_a_refusal():
    with pytest.raises(XcpPacketError, match="SET_MTA needs 8 bytes, got 3"):
        SET_MTA.request.unpack(h("f6 00 00"))
    with pytest.raises(XcpResponseError, match="BUILD_CHECKSUM refused: ERR_OUT_OF_RANGE"):
        BUILD_CHECKSUM.response.unpack(h("fe 22 00 00 00 04 00 00"))
    with pytest.raises(XcpPacketError, match="PID 0xFD"):
        BUILD_CHECKSUM.response.unpack(h("fd 00 00 00 00 00 00 00"))


def test_connect_response_intel_byte_granularity():
    info = decode_connect(h("ff 15 c0 08 08 00 01 01"))
    assert info.resource == Resource.CAL_PAG | Resource.DAQ | Resource.PGM
    assert info.max_cto == 8 and info.max_dto == 8
    assert info.byte_order == "little" and info.address_granularity == 1
    assert info.slave_block_mode and info.optional_info
    assert (info.protocol_layer_version, info.transport_layer_version) == (1, 1)


def test_connect_response_motorola_word_and_16_bit_max_dto():
    info = decode_connect(h("ff 01 03 40 00 01 01 01"))
    assert info.byte_order == "big"
    assert info.address_granularity == 2
    assert info.max_dto == 0x100  # MAX_DTO is a little-endian WORD here
    assert not info.comm_mode_basic & CommModeBasic.SLAVE_BLOCK_MODE


def test_other_responses():
    comm = decode_comm_mode_info(h("ff 00 01 00 ff 00 00 10"))
    assert comm.master_block_mode and comm.max_bs == 255 and comm.driver_version == 0x10
    status = decode_status(h("ff 00 10 00 00 00"))
    assert status.protection == Resource.PGM
    ident = decode_get_id(h("ff 01 00 00 03 00 00 00 41 42 43"))
    assert ident.in_response and ident.data == b"ABC"
    assert decode_checksum(h("ff 09 00 00 26 39 f4 cb")) == (0x09, 0xCBF43926)


def test_error_packet_raises_with_standard_code_and_payload():
    with pytest.raises(XcpResponseError, match="ERR_ACCESS_LOCKED") as info:
        response_payload(h("fe 25"), Command.PROGRAM_START)
    assert info.value.code == ErrorCode.ERR_ACCESS_LOCKED
    assert info.value.command == Command.PROGRAM_START
    with pytest.raises(XcpResponseError) as info:
        response_payload(h("fe 29 05"), Command.DOWNLOAD_NEXT)
    assert info.value.payload == b"\x05"


@pytest.mark.parametrize("packet", ["", "ff 15 c0", "fd 00", "12 34 56 78 9a bc de f0"])
def test_malformed_connect_responses_raise_packet_error(packet):
    with pytest.raises(XcpPacketError):
        decode_connect(h(packet))


def test_get_id_announcing_more_than_it_carries_is_rejected():
    with pytest.raises(XcpPacketError, match="announces 9"):
        decode_get_id(h("ff 01 00 00 09 00 00 00 41"))
