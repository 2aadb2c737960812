"""The codec against the byte layouts of ASAM MCD-1 XCP 1.x (Intel byte order)."""

import pytest

from protocol.constants import Command, CommModeBasic, ErrorCode, Resource
from protocol.errors import XcpArgumentError, XcpPacketError, XcpResponseError
from protocol.packets import (
    decode_checksum,
    decode_comm_mode_info,
    decode_connect,
    decode_get_id,
    decode_status,
    encode,
    encode_build_checksum,
    encode_program_clear,
    encode_set_mta,
    encode_short_download,
    encode_short_upload,
    response_payload,
)


def h(text: str) -> bytes:
    return bytes.fromhex(text)


@pytest.mark.parametrize(
    "packet, expected",
    [
        (encode(Command.CONNECT, 0), "ff 00"),
        (encode_set_mta(0x12345678), "f6 00 00 00 78 56 34 12"),
        (encode_short_upload(0x00001000, 4), "f4 04 00 00 00 10 00 00"),
        (encode_short_download(0x00001000, b"\x01\x02"), "ed 02 00 00 00 10 00 00 01 02"),
        (encode_build_checksum(0x100), "f3 00 00 00 00 01 00 00"),
        (encode_program_clear(0x400), "d1 00 00 00 00 04 00 00"),
        (encode(Command.UPLOAD, 252), "f5 fc"),
        (encode(Command.GET_SEED, 0, Resource.PGM), "f8 00 10"),
        (encode(Command.DOWNLOAD, 3, data=b"abc"), "f0 03 61 62 63"),
    ],
)
def test_command_layouts(packet, expected):
    assert packet == h(expected)


def test_encoders_reject_out_of_range_fields():
    with pytest.raises(XcpArgumentError, match="address"):
        encode_set_mta(1 << 32)
    with pytest.raises(XcpArgumentError, match="0..255"):
        encode(Command.UPLOAD, 256)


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
