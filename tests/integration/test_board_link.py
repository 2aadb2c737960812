"""One suite, run three ways (see conftest): what the bench does with a board, end to end."""

from __future__ import annotations

import time
import zlib

import numpy as np
import pytest

from protocol import image
from protocol.constants import CalPageMode, ErrorCode, IdType, Resource
from protocol.dsp_format import FixedPointController
from protocol.errors import XcpArgumentError, XcpError, XcpResponseError
from protocol.memory_map import (
    BOARD_MAP,
    ControllerSource,
    MemoryMapError,
    Mode,
    Status,
    boot_record,
)

CAL = BOARD_MAP.segment("CAL")
BANKS = {ControllerSource.BANK_A: BOARD_MAP.segment("FLASH_A"),
         ControllerSource.BANK_B: BOARD_MAP.segment("FLASH_B")}
BOOT = BOARD_MAP.segment("BOOT")
VM_LSB = 0.2 / 2048


def _wait_capture(master, timeout_s: float = 30.0) -> int:
    deadline = time.monotonic() + timeout_s
    while (status := master.read("capture_status")) & Status.BUSY:
        assert time.monotonic() < deadline, "capture never finished"
        time.sleep(0.01)
    return status


def _capture(master, n: int, mask: int) -> np.ndarray:
    master.write("capture_channels", mask)
    master.write("capture_samples", n)
    master.write("capture_control", 1)
    assert _wait_capture(master) == Status.DONE, master.read("capture_error")
    words = n * bin(mask).count("1")
    raw = master.upload(BOARD_MAP.item("capture_buffer").address, 2 * words)
    return np.frombuffer(raw, "<i2").reshape(-1, n)


def test_connect_and_identify(link):
    master, _ = link
    assert master.max_cto >= 8 and master.byte_order == "little"
    assert master.slave_block_mode
    assert master.resources & Resource.PGM
    assert master.get_id(IdType.ASCII).startswith(b"FS-DVD-EMU")
    assert master.read("id_format_name") == "FSQ29-DF1"
    assert master.read("id_loop_rate") == 500_000
    assert master.read("id_vm_full_scale") == pytest.approx(0.2)
    # the board hands out its own A2L, and it lists the map
    a2l = master.get_id(IdType.ASAM_MC2_UPLOAD).decode()
    assert "/begin CHARACTERISTIC cal_coefficients" in a2l


def test_parameters_by_name_with_limits(link):
    master, _ = link
    master.write("rpm", 3600)
    assert master.read("rpm") == 3600
    master.write("rpm", 7200)
    with pytest.raises(MemoryMapError, match="rpm: 50000 rev/min is outside"):
        master.write("rpm", 50_000)            # refused by the master before the wire
    with pytest.raises(MemoryMapError, match="rpm: 3600.5 is not an integer"):
        master.write("rpm", 3600.5)            # not truncated to 3600
    with pytest.raises(MemoryMapError, match="mode: 5 is outside"):
        master.write("mode", 5)
    with pytest.raises(MemoryMapError, match="boot_active_bank: 0 is not one of 1=BANK_A"):
        BOARD_MAP.item("boot_active_bank").encode(0)   # the enumeration, not only the limits
    with pytest.raises(XcpArgumentError):
        master.write("id_board", "X")          # read only
    # the board refuses on its own what the master let through raw
    with pytest.raises(XcpResponseError) as exc:
        master.download(BOARD_MAP.item("rpm").address, (50_000).to_bytes(2, "little"))
    assert exc.value.code == ErrorCode.ERR_OUT_OF_RANGE
    assert master.read("rpm") == 7200
    with pytest.raises(XcpResponseError) as exc:
        master.upload(0x0F00_0000, 4)
    assert exc.value.code == ErrorCode.ERR_OUT_OF_RANGE
    with pytest.raises(XcpResponseError) as exc:
        master.download(BOARD_MAP.item("board_time").address, bytes(8))
    assert exc.value.code == ErrorCode.ERR_WRITE_PROTECTED


def test_injection_capture_is_the_physics(link):
    master, _ = link
    f_hz, amp = 625.0, 1e-2
    master.write("mode", Mode.INJECT)
    master.write("injection_frequency", f_hz)
    master.write("injection_amplitude", amp)
    master.write("capture_decimation", 1)
    vm, inj = _capture(master, 8000, 0b1001).astype(float) * VM_LSB
    t = np.arange(inj.size) / 500_000
    basis = np.exp(-2j * np.pi * f_hz * t)
    assert 2 * abs(np.mean(inj * basis)) == pytest.approx(amp, rel=3e-3)
    assert master.read("capture_valid") == 8000
    assert master.read("capture_rate") == pytest.approx(500_000)
    # the loop answers the injection: v_m carries it (|T| of order one near crossover)
    assert 0.3 < abs(np.mean(vm * basis)) / abs(np.mean(inj * basis)) < 3


def test_working_page_download_runs_the_new_controller(link):
    master, _ = link
    current = image.unpack(master.upload(CAL.address, image.image_size()))
    ctl = current.controller
    new = FixedPointController(ctl.sections, ctl.shifts, ctl.gain // 2, ctl.fmt)
    data = image.pack(new, 500_000)
    master.set_cal_page(CalPageMode.ECU | CalPageMode.XCP, 0, 0)
    master.verified_download(CAL.address, data)
    master.write("mode", Mode.REGULATE)
    _capture(master, 100, 0b1)
    assert master.read("controller_crc") == zlib.crc32(data[:-4])
    assert master.read("gain") == ctl.gain // 2
    assert master.read("controller_source") == ControllerSource.RAM
    assert image.unpack(master.verified_upload(CAL.address, len(data))).controller.gain == \
        ctl.gain // 2
    master.copy_cal_page(0, 1, 0, 0)             # back to the booted reference


def test_flash_the_inactive_bank_switch_and_reboot(link):
    master, _ = link
    booted = master.read("boot_source")
    target = (ControllerSource.BANK_B if booted == ControllerSource.BANK_A
              else ControllerSource.BANK_A)
    bank = BANKS[target]
    ref = image.unpack(master.upload(CAL.address, image.image_size())).controller
    new = FixedPointController(ref.sections, ref.shifts, ref.gain + 1000, ref.fmt)
    data = image.pack(new, 500_000)
    with pytest.raises(XcpResponseError) as exc:
        master.program_start()                 # PGM is protected until unlocked
    assert exc.value.code == ErrorCode.ERR_ACCESS_LOCKED
    master.unlock(Resource.PGM)
    master.program_start()
    if booted in BANKS:                         # the bank in use is never erased
        with pytest.raises(XcpResponseError) as exc:
            master.program_clear(BANKS[booted].address, BANKS[booted].size)
        assert exc.value.code == ErrorCode.ERR_ACCESS_DENIED
        master.program_start()
    master.program_clear(bank.address, bank.size)
    master.program(bank.address, data)         # verified with BUILD_CHECKSUM
    master.program_clear(BOOT.address, BOOT.size)
    master.program(BOOT.address, boot_record(int(target), int(time.time()) & 0xFFFF))
    master.program_reset()
    for _ in range(50):                        # the board reboots; CONNECT again
        try:
            master.connect()
            break
        except XcpError:
            time.sleep(0.1)
    assert master.read("boot_source") == target
    assert master.read("gain") == ref.gain + 1000
    crc = master.build_checksum(bank.address, len(data))[1]
    assert crc == zlib.crc32(data)
