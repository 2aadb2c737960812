"""The board's memory map: consistent, typed, limited, and in step with the image format."""

from __future__ import annotations

import struct

import pytest

from protocol import DataError, XcpError, image
from protocol.dsp_format import FixedPointController
from protocol.memory_map import (
    BOARD_MAP,
    Item,
    MemoryMap,
    MemoryMapError,
    Segment,
    boot_record,
    parse_boot_record,
)


def test_items_lie_in_their_segments_without_overlap():
    occupied: dict[int, str] = {}
    for it in BOARD_MAP:
        seg = BOARD_MAP.segment(it.page)
        assert seg.address <= it.address and it.address + it.size <= seg.address + seg.size
        for a in range(it.address, it.address + min(it.size, 64)):
            assert a not in occupied, f"{it.name} overlaps {occupied.get(a)}"
            occupied[a] = it.name
        if it.access == "RW":
            assert seg.access == "RW" and seg.kind == "RAM", it.name


def test_segments_do_not_overlap_and_flash_is_written_only_by_programming():
    segs = BOARD_MAP.segments
    for a, b in zip(segs, segs[1:], strict=False):
        assert a.address + a.size <= b.address
    for s in segs:
        if s.kind == "FLASH":
            assert s.access == "R" and s.sector_size > 0 and s.size % s.sector_size == 0
    # the image fits the calibration page and a flash bank
    assert image.image_size() <= BOARD_MAP.segment("CAL").size
    assert image.image_size() <= BOARD_MAP.segment("FLASH_A").size


def test_master_interface_fields():
    it = BOARD_MAP.item("rpm")
    assert (it.dtype, it.count, it.unit, it.access, it.page) == ("<u2", 1, "rev/min", "RW",
                                                                  "PARAM")
    for it in BOARD_MAP:
        assert it.dtype[0] in "<|", f"{it.name} is not explicitly little endian"
        assert it.description


def test_values_are_checked_against_limits_and_enumerations():
    rpm = BOARD_MAP.item("rpm")
    assert rpm.decode(rpm.encode(7200)) == 7200
    assert rpm.encode(3600) == struct.pack("<H", 3600)
    with pytest.raises(MemoryMapError, match="rpm: 20000 rev/min is outside"):
        rpm.encode(20000)
    with pytest.raises(MemoryMapError, match=r"mode: 9 is outside \[0, 4\]"):
        BOARD_MAP.item("mode").encode(9)
    with pytest.raises(MemoryMapError, match="boot_active_bank: 0 is not one of 1=BANK_A"):
        BOARD_MAP.item("boot_active_bank").encode(0)
    with pytest.raises(MemoryMapError, match="not finite"):
        BOARD_MAP.item("injection_frequency").encode(float("nan"))
    # a bit field accepts any combination of its bits
    assert BOARD_MAP.item("capture_channels").encode(0b1011) == b"\x0b"
    with pytest.raises(MemoryMapError, match="expected 20 value"):
        BOARD_MAP.item("cal_coefficients").encode([1, 2, 3])
    with pytest.raises(MemoryMapError, match="no item 'rmp'"):
        BOARD_MAP.item("rmp")
    assert issubclass(MemoryMapError, DataError) and not issubclass(MemoryMapError, XcpError)


def test_one_encoder_rejects_what_it_cannot_store_exactly():
    """The master writes and the board keeps its registers with this one encoder: an integer
    register never receives a truncated float, a string never a non-ASCII one."""
    rpm = BOARD_MAP.item("rpm")
    assert rpm.encode(7200.0) == rpm.encode(7200) == struct.pack("<H", 7200)
    with pytest.raises(MemoryMapError, match=r"rpm: 7200.5 is not an integer \(<u2 holds"):
        rpm.encode(7200.5)
    with pytest.raises(MemoryMapError, match="rpm: 'fast' is not a number"):
        rpm.encode("fast")
    coefficients = BOARD_MAP.item("cal_coefficients")
    big = [2**31 - 1] * coefficients.count
    assert coefficients.decode(coefficients.encode(big)).tolist() == big   # exact at the edge
    with pytest.raises(MemoryMapError, match="not ASCII"):
        BOARD_MAP.item("cal_format_name").encode("FSQ29-DF1\u00e9")
    assert BOARD_MAP.item("injection_frequency").encode(700.25) == struct.pack("<f", 700.25)


def test_calibration_items_sit_where_the_image_puts_its_fields():
    ctl = FixedPointController([[2**29, -5, 7, -(2**30), 2**28], [11, 12, 13, 14, 15]],
                               [3, -2], 123456)
    data = image.pack(ctl, 500_000)
    base = BOARD_MAP.segment("CAL").address

    def field(name):
        it = BOARD_MAP.item(name)
        return it.decode(data[it.address - base:it.end - base])

    assert field("cal_magic") == "FSCI"
    assert field("cal_format_name") == "FSQ29-DF1"
    assert field("cal_loop_rate") == 500_000
    assert field("cal_section_count") == 2
    assert field("cal_gain") == 123456
    assert field("cal_coefficients")[:10].tolist() == ctl.sections.reshape(-1).tolist()
    assert field("cal_shifts")[:2].tolist() == [3, -2]
    assert field("cal_crc") == image.unpack(data).crc32


def test_boot_record_round_trip_and_corruption():
    rec = boot_record(2, 7)
    assert len(rec) == 16 and parse_boot_record(rec) == (2, 7)
    assert parse_boot_record(b"\xff" * 16) is None          # erased flash
    bad = bytearray(rec)
    bad[4] = 1                                              # bank flipped, CRC not updated
    assert parse_boot_record(bytes(bad)) is None
    with pytest.raises(MemoryMapError, match="bank 3"):
        boot_record(3, 0)
    it = BOARD_MAP.item("boot_active_bank")
    assert it.address - BOARD_MAP.segment("BOOT").address == 4


def test_address_lookup():
    rpm = BOARD_MAP.item("rpm")
    assert [i.name for i in BOARD_MAP.items_in(rpm.address, 1)] == ["rpm"]
    assert BOARD_MAP.segment_at(rpm.address).name == "PARAM"
    assert BOARD_MAP.segment_at(0x0F00_0000) is None


def test_inconsistent_definitions_are_refused():
    seg = Segment("S", 0x100, 0x10, "RAM", "RW", "s")
    a = Item("a", 0x100, "<u4", 1, "", 0, 1, "RW", "S", "a")
    b = Item("b", 0x102, "<u2", 1, "", 0, 1, "RW", "S", "b")
    with pytest.raises(MemoryMapError, match="overlap"):
        MemoryMap([seg], [a, b], 1)
    with pytest.raises(MemoryMapError, match="not inside its page"):
        MemoryMap([seg], [Item("c", 0x10E, "<u4", 1, "", 0, 1, "RW", "S", "c")], 1)
    with pytest.raises(MemoryMapError, match="misaligned"):
        MemoryMap([seg], [Item("d", 0x101, "<u4", 1, "", 0, 1, "RW", "S", "d")], 1)
