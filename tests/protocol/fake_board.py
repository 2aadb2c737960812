"""A small in-memory board behind the slave core, for testing the XCP core alone.

Memory (byte addresses):

* 0x0000_1000 .. +64   identification/status, read only
* 0x1000_0000 .. +4096 calibration RAM (working page 0 of segment 0), read/write
* 0x1000_1000 .. +4096 reference page (page 1 of segment 0), read only, COPY_CAL_PAGE target
* 0x8000_0000 .. +8192 flash: erased to 0xFF by PROGRAM_CLEAR (1 KiB sectors), programming
  can only clear bits, like NOR flash
* 0x9000_0000 .. +16   read-protected (ERR_ACCESS_DENIED)
"""

from __future__ import annotations

import os

from protocol.constants import CalPageMode, Command, ErrorCode, Resource
from protocol.errors import XcpSlaveError
from protocol.memory_map import Item, MemoryMap, Segment
from protocol.seed_key import default_key_function
from protocol.slave_core import SlaveBackend

ID_BASE, ID_SIZE = 0x0000_1000, 64
RAM_BASE, RAM_SIZE = 0x1000_0000, 4096
REF_BASE = RAM_BASE + RAM_SIZE
FLASH_BASE, FLASH_SIZE, SECTOR = 0x8000_0000, 8192, 1024
SECRET_BASE = 0x9000_0000


class FakeBoard(SlaveBackend):
    def __init__(self, key_function=default_key_function, ident: bytes = b"FAKE-BOARD 1.0"):
        self.ident_area = bytearray(ident.ljust(ID_SIZE, b"\x00"))
        self.ram = bytearray(os.urandom(RAM_SIZE))
        self.reference = bytearray(RAM_SIZE)
        self.flash = bytearray(b"\xff" * FLASH_SIZE)
        self.key_function = key_function
        self.ident = ident
        self.seed: bytes | None = None
        self.busy_commands: set[Command] = set()
        self.pages = {CalPageMode.ECU: 0, CalPageMode.XCP: 0}
        self.programming = False
        self.resets = 0
        self.seed_length = 4

    # memory ------------------------------------------------------------------------------
    def _region(self, address: int, n: int) -> tuple[bytearray, int, bool]:
        for base, buf, writable in (
            (ID_BASE, self.ident_area, False),
            (RAM_BASE, self.ram, True),
            (REF_BASE, self.reference, False),
            (FLASH_BASE, self.flash, False),
        ):
            if base <= address and address + n <= base + len(buf):
                return buf, address - base, writable
        if SECRET_BASE <= address < SECRET_BASE + 16:
            raise XcpSlaveError("secret area", ErrorCode.ERR_ACCESS_DENIED)
        raise XcpSlaveError(f"0x{address:08X}+{n} unmapped", ErrorCode.ERR_OUT_OF_RANGE)

    def read(self, address: int, n: int) -> bytes:
        buf, offset, _ = self._region(address, n)
        return bytes(buf[offset : offset + n])

    def write(self, address: int, data: bytes) -> None:
        buf, offset, writable = self._region(address, len(data))
        if not writable:
            raise XcpSlaveError(f"0x{address:08X} read only", ErrorCode.ERR_WRITE_PROTECTED)
        buf[offset : offset + len(data)] = data

    # seed and key ------------------------------------------------------------------------
    def get_seed(self, resource: Resource) -> bytes:
        self.seed = os.urandom(self.seed_length)
        return self.seed

    def unlock(self, resource: Resource, key: bytes) -> bool:
        ok = self.seed is not None and key == self.key_function(resource, self.seed)
        self.seed = None
        return ok

    # pages -------------------------------------------------------------------------------
    def set_cal_page(self, mode, segment, page):
        if segment != 0:
            raise XcpSlaveError(f"segment {segment}", ErrorCode.ERR_SEGMENT_NOT_VALID)
        if page not in (0, 1):
            raise XcpSlaveError(f"page {page}", ErrorCode.ERR_PAGE_NOT_VALID)
        if not mode & (CalPageMode.ECU | CalPageMode.XCP):
            raise XcpSlaveError(f"mode {mode}", ErrorCode.ERR_MODE_NOT_VALID)
        for bit in (CalPageMode.ECU, CalPageMode.XCP):
            if mode & bit:
                self.pages[bit] = page

    def get_cal_page(self, mode, segment):
        if segment != 0:
            raise XcpSlaveError(f"segment {segment}", ErrorCode.ERR_SEGMENT_NOT_VALID)
        return self.pages[mode]

    def copy_cal_page(self, source_segment, source_page, dest_segment, dest_page):
        if source_segment != 0 or dest_segment != 0:
            raise XcpSlaveError("segment", ErrorCode.ERR_SEGMENT_NOT_VALID)
        pages = {0: self.ram, 1: self.reference}
        if source_page not in pages or dest_page not in pages:
            raise XcpSlaveError("page", ErrorCode.ERR_PAGE_NOT_VALID)
        if dest_page == 1:
            raise XcpSlaveError("reference page is read only", ErrorCode.ERR_WRITE_PROTECTED)
        pages[dest_page][:] = pages[source_page]

    # programming -------------------------------------------------------------------------
    def program_start(self):
        self.programming = True

    def _flash_range(self, address, n):
        if not (FLASH_BASE <= address and address + n <= FLASH_BASE + FLASH_SIZE):
            raise XcpSlaveError("outside flash", ErrorCode.ERR_OUT_OF_RANGE)
        return address - FLASH_BASE

    def program_clear(self, address, length):
        offset = self._flash_range(address, length)
        if offset % SECTOR or length % SECTOR:
            raise XcpSlaveError("erase whole 1 KiB sectors", ErrorCode.ERR_OUT_OF_RANGE)
        self.flash[offset : offset + length] = b"\xff" * length

    def program(self, address, data):
        offset = self._flash_range(address, len(data))
        for i, byte in enumerate(data):
            self.flash[offset + i] &= byte

    def program_reset(self):
        self.programming = False
        self.resets += 1

    # status ------------------------------------------------------------------------------
    def busy(self, command):
        return command in self.busy_commands

    def identification(self, id_type):
        if id_type == 0:
            return self.ident
        if id_type == 1:
            return b"fake_board_with_a_long_a2l_file_name_for_upload_mode"
        return None


#: the fake board's memory, described the way a real board's map is (protocol.memory_map)
FAKE_MAP = MemoryMap(
    [Segment("ID", ID_BASE, ID_SIZE, "ROM", "R", "identification"),
     Segment("RAM", RAM_BASE, RAM_SIZE, "RAM", "RW", "calibration RAM", cal_segment=0)],
    [
        Item("board_name", ID_BASE, "|S16", 1, "", 0, 0, "R", "ID", "board and firmware"),
        Item("gain", RAM_BASE, "<f4", 1, "", -10.0, 10.0, "RW", "RAM", "loop gain"),
        Item("rpm", RAM_BASE + 4, "<u2", 1, "1/min", 0, 12000, "RW", "RAM", "disk speed"),
        Item("offset", RAM_BASE + 8, "<i4", 1, "m/s", -1000, 1000, "RW", "RAM", "offset"),
        Item("table", RAM_BASE + 64, "<i4", 100, "", -(2**31), 2**31 - 1, "RW", "RAM",
             "a table"),
    ],
    version=1,
)
