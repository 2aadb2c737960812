"""Every XCP checksum type against independent references, and a master verifying transfers
with a slave that builds each of them."""

import os
import zlib

import crccheck.checksum
import crccheck.crc
import pytest

from protocol import checksum
from protocol.constants import ChecksumType
from protocol.errors import XcpArgumentError, XcpVerifyError
from protocol.master import Master, Timeouts
from protocol.slave_core import SlaveConfig
from tests.protocol.fake_board import RAM_BASE, FakeBoard
from tests.protocol.links import can_link

T = ChecksumType

# independent implementations: crccheck's catalogue of CRCs and checksums, zlib, and plain sums
REFERENCE = {
    T.XCP_ADD_11: lambda d: crccheck.checksum.Checksum8.calc(d),
    T.XCP_ADD_12: lambda d: sum(d) % 2**16,
    T.XCP_ADD_14: lambda d: sum(d) % 2**32,
    T.XCP_ADD_22: lambda d: crccheck.checksum.Checksum16.calc(d, byteorder="little"),
    T.XCP_ADD_24: lambda d: sum(int.from_bytes(d[i:i + 2], "little")
                                for i in range(0, len(d), 2)) % 2**32,
    T.XCP_ADD_44: lambda d: crccheck.checksum.Checksum32.calc(d, byteorder="little"),
    T.XCP_CRC_16: lambda d: crccheck.crc.Crc16Arc.calc(d),
    T.XCP_CRC_16_CITT: lambda d: crccheck.crc.Crc16CcittFalse.calc(d),
    T.XCP_CRC_32: lambda d: zlib.crc32(d),
}

# the standard's check values (CRC catalogue: the CRC of b"123456789")
CHECK = {T.XCP_CRC_16: 0xBB3D, T.XCP_CRC_16_CITT: 0x29B1, T.XCP_CRC_32: 0xCBF43926}

# pyxcp's published vectors for 0x01..0x10, 0xF1..0xFF, 0x00 (Intel byte order, and the
# word sums in Motorola byte order)
PYXCP = bytes(range(1, 17)) + bytes(range(0xF1, 0x100)) + b"\x00"
PYXCP_VALUES = {T.XCP_ADD_11: 0x10, T.XCP_ADD_12: 0x0F10, T.XCP_ADD_14: 0x00000F10,
                T.XCP_ADD_22: 0x1800, T.XCP_ADD_24: 0x00071800, T.XCP_ADD_44: 0x140C03F8,
                T.XCP_CRC_16: 0xC76A, T.XCP_CRC_16_CITT: 0x9D50, T.XCP_CRC_32: 0x89CD97CE}
PYXCP_BIG = {T.XCP_ADD_22: 0x0710, T.XCP_ADD_24: 0x00080710, T.XCP_ADD_44: 0xFC040B10}


def test_every_type_but_user_defined_is_computable():
    assert set(checksum.TYPES) == set(REFERENCE)


@pytest.mark.parametrize("kind", list(REFERENCE), ids=lambda k: k.name)
@pytest.mark.parametrize("size", [0, 4, 64, 1000, 4096 + 12])
def test_matches_reference(kind, size):
    data = os.urandom(size)
    assert checksum.compute(kind, data) == REFERENCE[kind](data)


@pytest.mark.parametrize("kind", list(CHECK), ids=lambda k: k.name)
def test_crc_check_values(kind):
    assert checksum.compute(kind, b"123456789") == CHECK[kind]


@pytest.mark.parametrize("kind", list(PYXCP_VALUES), ids=lambda k: k.name)
def test_published_vectors(kind):
    assert checksum.compute(kind, PYXCP) == PYXCP_VALUES[kind]


@pytest.mark.parametrize("kind", list(PYXCP_BIG), ids=lambda k: k.name)
def test_published_vectors_big_endian(kind):
    assert checksum.compute(kind, PYXCP, "big") == PYXCP_BIG[kind]


def test_big_endian_words():
    data = os.urandom(64)
    assert checksum.compute(T.XCP_ADD_22, data, "big") == \
        crccheck.checksum.Checksum16.calc(data, byteorder="big")


def test_user_defined_and_ragged_blocks_refused():
    with pytest.raises(XcpArgumentError, match="XCP_USER_DEFINED"):
        checksum.compute(T.XCP_USER_DEFINED, b"abcd")
    with pytest.raises(XcpArgumentError, match="XCP_ADD_44"):
        checksum.compute(T.XCP_ADD_44, b"abcdef")
    with pytest.raises(XcpArgumentError, match="not one of XCP's"):
        checksum.parse_type("XCP_CRC_8")
    assert checksum.parse_type("xcp_crc_16_citt") == T.XCP_CRC_16_CITT


FAST = Timeouts(t1=0.3, t2=0.5)


@pytest.mark.parametrize("kind", list(REFERENCE), ids=lambda k: k.name)
def test_master_verifies_with_the_slaves_type(kind):
    board = FakeBoard()
    config = SlaveConfig(max_cto=8, max_dto=8, checksum_type=kind)
    with can_link(board, config=config) as (transport, _slave), \
            Master(transport, timeouts=FAST) as m:
        data = os.urandom(301)                     # ragged for every word sum
        m.download(RAM_BASE + 3, data)
        assert bytes(board.ram[3:304]) == data
        assert m.upload(RAM_BASE + 1, 203) == bytes(board.ram[1:204])
        assert m.checksum_type == kind
        assert m.build_checksum(RAM_BASE, 64) == (kind, REFERENCE[kind](bytes(board.ram[:64])))


def test_word_sum_slave_refuses_a_ragged_block():
    board = FakeBoard()
    config = SlaveConfig(max_cto=8, max_dto=8, checksum_type=T.XCP_ADD_44)
    with can_link(board, config=config) as (transport, _slave), \
            Master(transport, timeouts=FAST) as m:
        with pytest.raises(Exception, match="ERR_OUT_OF_RANGE"):
            m.build_checksum(RAM_BASE, 6)


def test_user_defined_slave_cannot_be_verified():
    from protocol.constants import Command
    from protocol.packets import BUILD_CHECKSUM

    board = FakeBoard()
    with can_link(board) as (transport, slave), Master(transport, timeouts=FAST) as m:
        # a vendor's board: its BUILD_CHECKSUM answers with its own function's type
        slave._handlers[Command.BUILD_CHECKSUM] = lambda packet: [
            BUILD_CHECKSUM.response.pack(checksum_type=T.XCP_USER_DEFINED, checksum=0)]
        with pytest.raises(XcpVerifyError, match="XCP_USER_DEFINED"):
            m.upload(RAM_BASE, 64)
