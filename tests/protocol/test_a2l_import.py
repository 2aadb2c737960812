"""Reading a board from its A2L file (protocol.a2l_import, over pya2ldb): fineseek's own export
reads back as the emulated board's map; tests/data/foreign.a2l as the board it describes;
names tables; files fineseek cannot use are refused by name."""

import struct
from pathlib import Path

import pytest

from protocol.a2l import A2lError, LinkDescription, write_a2l
from protocol.a2l_import import read_board_a2l, read_names
from protocol.constants import ChecksumType
from protocol.memory_map import BOARD_MAP

DATA = Path(__file__).parent.parent / "data"
FOREIGN = DATA / "foreign.a2l"


@pytest.fixture(scope="module")
def foreign():
    return read_board_a2l(FOREIGN)


def test_the_default_export_reads_back_as_the_board_map(tmp_path):
    path = tmp_path / "board.a2l"
    path.write_text(write_a2l())
    board = read_board_a2l(path)
    for it in BOARD_MAP:
        assert board.memory_map.item(it.name) == it
    assert board.memory_map.segments == BOARD_MAP.segments
    assert board.link == LinkDescription(max_dto_can=8, max_dto_sxi=255)
    assert board.checksum_type == ChecksumType.XCP_CRC_32
    assert board.transports == ("can", "sxi") and not board.fd


def test_foreign_layout_differs_everywhere(foreign):
    mmap = foreign.memory_map
    for it in BOARD_MAP:
        assert mmap.item(it.name).address != it.address, it.name
    for seg in BOARD_MAP.segments:
        assert mmap.segment(seg.name).address != seg.address, seg.name
    assert mmap.segment("CAL").cal_segment == 1
    assert mmap.segment("FLASH_A").sector_size == 0x2000
    assert mmap.segment("CAL").address == 0x2000_0000      # as the file writes it


def test_foreign_link(foreign):
    link = foreign.link
    ids = link.can_ids()
    assert (ids.master_to_slave, ids.slave_to_master, ids.extended) == (0x1ABC0001,
                                                                        0x1ABC0002, True)
    assert foreign.fd and link.can_max_dlc == 32 and link.max_cto_can == 32
    assert link.can_bitrate == 500_000 and link.can_fd_data_bitrate == 2_000_000
    framing = link.framing()
    assert (framing.header, framing.checksum) == ("len_byte", "byte")
    assert link.sxi_baudrate == 460_800 and link.max_cto_sxi == 128
    assert foreign.checksum_type == ChecksumType.XCP_CRC_16_CITT
    assert foreign.timeouts_s[0] == 0.5 and link.max_bs == 32


def test_foreign_conversions_and_byte_order(foreign):
    mmap = foreign.memory_map
    # LINEAR 2 rev/min per count: 7200 rev/min is the raw 3600
    assert mmap.item("rpm").encode(7200) == struct.pack("<H", 3600)
    assert mmap.item("rpm").decode(struct.pack("<H", 1800)) == 3600
    # RAT_FUNC: picometres
    assert mmap.item("id_track_pitch").decode(struct.pack("<I", 740_000)) == \
        pytest.approx(0.74e-6)
    # BYTE_ORDER MSB_FIRST
    assert mmap.item("gain").encode(65536) == struct.pack(">i", 65536)
    assert mmap.item("board_time").decode(struct.pack(">d", 12.5)) == 12.5
    # limits stay physical
    with pytest.raises(Exception, match="outside"):
        mmap.item("rpm").encode(12002)


def _edited(tmp_path, *pairs):
    text = FOREIGN.read_text()
    for old, new in pairs:
        assert old in text
        text = text.replace(old, new)
    (tmp_path / "foreign_xcp.a2l").write_text((DATA / "foreign_xcp.a2l").read_text())
    path = tmp_path / "vendor.a2l"
    path.write_text(text)
    return path


def test_names_table_binds_other_symbols(tmp_path):
    path = _edited(tmp_path, ("CHARACTERISTIC rpm ", "CHARACTERISTIC nSpindle_rpm "),
                   ("MEMORY_SEGMENT CAL ", "MEMORY_SEGMENT CalRam "))
    with pytest.raises(A2lError, match="CAL"):
        read_board_a2l(path)
    names = tmp_path / "names.toml"
    names.write_text('rpm = "nSpindle_rpm"\nCAL = "CalRam"\n')
    board = read_board_a2l(path, read_names(names))
    assert board.memory_map.item("rpm").address == read_board_a2l(FOREIGN).memory_map.item(
        "rpm").address
    assert board.names == {"rpm": "nSpindle_rpm", "CAL": "CalRam"}


def test_missing_item_named(tmp_path):
    path = _edited(tmp_path, ("CHARACTERISTIC rpm ", "CHARACTERISTIC nSpindle_rpm "))
    with pytest.raises(A2lError, match=r"no CHARACTERISTIC or MEASUREMENT for rpm.*--a2l-names"):
        read_board_a2l(path)


def test_names_table_of_unknown_names(tmp_path):
    names = tmp_path / "names.toml"
    names.write_text('spindle = "nSpindle"\n')
    with pytest.raises(A2lError, match="spindle"):
        read_board_a2l(FOREIGN, read_names(names))
    names.write_text("rpm = 5\n")
    with pytest.raises(A2lError, match="in quotes"):
        read_names(names)


@pytest.mark.parametrize("old, new, message", [
    ("XCP_CRC_16_CITT MAX_BLOCK_SIZE", "XCP_USER_DEFINED MAX_BLOCK_SIZE", "XCP_USER_DEFINED"),
    ('LINEAR "%6.0" "rev/min"\n      COEFFS_LINEAR 2 0',
     'FORM "%6.0" "rev/min"\n      /begin FORMULA "X1*2" /end FORMULA', "FORM"),
    ('CM_rpm 600 12000\n      PHYS_UNIT "rev/min"', 'CM_rpm 600 12000\n      PHYS_UNIT "rev/s"',
     "rev/s"),
    ("/end MOD_COMMON", "", "not a valid A2L file"),
    ('CM_rpm 600 12000\n      PHYS_UNIT "rev/min"',
     'CM_rpm 600 12000\n      ECU_ADDRESS_EXTENSION 2\n      PHYS_UNIT "rev/min"',
     "ECU_ADDRESS_EXTENSION"),
    ('CM_rpm 600 12000\n      PHYS_UNIT "rev/min"',
     'CM_rpm 600 12000\n      BIT_MASK 0x0F\n      PHYS_UNIT "rev/min"', "BIT_MASK"),
])
def test_unusable_files_refused_by_name(tmp_path, old, new, message):
    path = _edited(tmp_path, (old, new))
    with pytest.raises(A2lError, match=message):
        read_board_a2l(path)


def test_no_such_file(tmp_path):
    with pytest.raises(A2lError, match="no such A2L file"):
        read_board_a2l(tmp_path / "nothing.a2l")


def test_export_of_the_foreign_map_reads_back(tmp_path, foreign):
    path = tmp_path / "again.a2l"
    path.write_text(write_a2l(foreign.memory_map, foreign.link))
    again = read_board_a2l(path)
    assert again.memory_map.items == foreign.memory_map.items
    assert again.link == foreign.link
