"""The board firmware as a model: boot rule, flash rules, captures against physics, the
anti-alias filter against its formula, calibration-page semantics, seed/key lockout."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from emulator.firmware import Firmware, KeyPolicy
from emulator.firmware_capture import decimate, filter_response, warmup_ticks
from protocol import image
from protocol.constants import CalPageMode, ErrorCode, Resource
from protocol.dsp_format import FixedPointController
from protocol.errors import XcpSlaveError
from protocol.memory_map import (
    BOARD_MAP,
    CaptureError,
    ControllerSource,
    Mode,
    Status,
    boot_record,
)
from protocol.seed_key import default_key_function

A = BOARD_MAP.segment("FLASH_A").address
B = BOARD_MAP.segment("FLASH_B").address
BOOT = BOARD_MAP.segment("BOOT").address
CAL = BOARD_MAP.segment("CAL").address
SECTOR = BOARD_MAP.segment("FLASH_A").sector_size


def _write(fw: Firmware, name: str, value) -> None:
    it = BOARD_MAP.item(name)
    fw.write(it.address, it.encode(value))


def _capture(fw: Firmware, **setup) -> np.ndarray:
    for name, value in setup.items():
        _write(fw, name, value)
    _write(fw, "capture_control", 1)
    assert fw.wait_idle(60)
    assert fw.get("capture_status") == Status.DONE, fw.get("capture_error")
    n, mask = fw.get("capture_samples"), fw.get("capture_channels")
    raw = fw.read(BOARD_MAP.item("capture_buffer").address, 2 * n * bin(mask).count("1"))
    return np.frombuffer(raw, "<i2").reshape(-1, n)


def _controller(gain_scale: float = 1.0) -> FixedPointController:
    from emulator.factory import factory_controller

    f = factory_controller()
    return FixedPointController(f.sections, f.shifts, round(f.gain * gain_scale), f.fmt)


@pytest.fixture
def fw():
    board = Firmware()
    yield board
    board.close()


def test_fresh_board_boots_the_factory_controller(fw):
    assert fw.get("boot_source") == ControllerSource.FACTORY
    assert fw.get("controller_source") == ControllerSource.RAM
    # the working page holds the factory image, readable as an image
    img = image.unpack(fw.read(CAL, 0x200))
    assert img.loop_rate_hz == 500_000
    assert fw.get("controller_crc") == img.crc32
    assert fw.get("id_loop_rate") == 500_000 and fw.get("id_format_name") == "FSQ29-DF1"


def _program(fw: Firmware, address: int, data: bytes) -> None:
    fw.program_clear(address, SECTOR)
    fw.program(address, data)


@pytest.mark.parametrize("record, a_valid, b_valid, expected", [
    (None, True, True, ControllerSource.BANK_A),
    (2, True, True, ControllerSource.BANK_B),
    (2, True, False, ControllerSource.BANK_A),     # selected bank corrupt: the other one
    (1, False, True, ControllerSource.BANK_B),
    (1, False, False, ControllerSource.FACTORY),   # nothing valid: the factory controller
])
def test_boot_rule(fw, record, a_valid, b_valid, expected):
    good_a = image.pack(_controller(1.1), 500_000)
    good_b = image.pack(_controller(0.9), 500_000)
    for addr, data, valid in ((A, good_a, a_valid), (B, good_b, b_valid)):
        if not valid:
            data = bytearray(data)
            data[70] ^= 0x04                        # one flipped bit: the CRC catches it
        _program(fw, addr, bytes(data))
    if record is not None:
        _program(fw, BOOT, boot_record(record, 1))
    fw.program_reset()
    assert fw.get("boot_source") == expected
    gains = {ControllerSource.BANK_A: _controller(1.1).gain,
             ControllerSource.BANK_B: _controller(0.9).gain,
             ControllerSource.FACTORY: _controller().gain}
    assert fw.controller().gain == gains[expected] == fw.get("gain")


def test_flash_rules(fw):
    _program(fw, A, image.pack(_controller(1.2), 500_000))
    fw.program_reset()
    assert fw.get("boot_source") == ControllerSource.BANK_A
    with pytest.raises(XcpSlaveError, match="never erased") as exc:
        fw.program_clear(A, SECTOR)
    assert exc.value.code == ErrorCode.ERR_ACCESS_DENIED
    with pytest.raises(XcpSlaveError, match="whole 4096-byte sectors") as exc:
        fw.program_clear(B + 16, 16)
    assert exc.value.code == ErrorCode.ERR_OUT_OF_RANGE
    fw.program_clear(B, SECTOR)
    fw.program(B, b"\x01\x02")
    with pytest.raises(XcpSlaveError, match="not erased") as exc:
        fw.program(B, b"\x03")
    assert exc.value.code == ErrorCode.ERR_SEQUENCE
    with pytest.raises(XcpSlaveError, match="not flash") as exc:
        fw.program(CAL, b"\x00")
    with pytest.raises(XcpSlaveError, match="only through PROGRAM") as exc:
        fw.write(A, b"\x00")
    assert exc.value.code == ErrorCode.ERR_WRITE_PROTECTED
    # after the bank switch is committed, the newly selected valid bank is protected too
    fw.program_clear(B, SECTOR)
    fw.program(B, image.pack(_controller(0.8), 500_000))
    _program(fw, BOOT, boot_record(2, 1))
    with pytest.raises(XcpSlaveError, match="FLASH_B is the bank in use"):
        fw.program_clear(B, SECTOR)


def test_inject_capture_matches_the_injected_sine_and_the_loop_responds(fw):
    f_hz, amp = 700.0, 1e-2
    codes = _capture(fw, mode=Mode.INJECT, injection_frequency=f_hz, injection_amplitude=amp,
                     capture_channels=0b1001, capture_samples=50_000, capture_decimation=1)
    vm, inj = codes.astype(float)
    lsb = 0.2 / 2048
    t = np.arange(inj.size) / 500_000
    basis = np.exp(-2j * np.pi * f_hz * t)
    inj_amp = 2 * abs(np.mean(inj * basis)) * lsb
    assert inj_amp == pytest.approx(amp, rel=2e-3)
    # closed loop: v_m follows the injection with |T| of order one near the loop bandwidth
    t_mag = abs(np.mean((vm - vm.mean()) * basis)) / abs(np.mean(inj * basis))
    assert 0.3 < t_mag < 3.0
    assert fw.get("capture_valid") == 50_000 and fw.get("capture_count") == 1


def test_decimated_capture_equals_the_documented_filter(fw):
    d, amp = 16, 0.1
    rate = 500_000 / d                           # output rate 31.25 kHz, Nyquist 15.625 kHz
    # in band near the edge: attenuated by the formula; above Nyquist: aliased and crushed
    for f_hz, seen_hz, at_most in ((14_000.0, 14_000.0, 0.4), (25_000.0, 6_250.0, 0.02)):
        codes = _capture(fw, mode=Mode.INJECT, injection_frequency=f_hz,
                         injection_amplitude=amp, capture_channels=0b1000,
                         capture_samples=4000, capture_decimation=d)
        inj = codes[0].astype(float) * 0.2 / 2048
        assert fw.get("capture_rate") == pytest.approx(rate)
        t = np.arange(inj.size) / rate
        measured = 2 * abs(np.mean(inj * np.exp(-2j * np.pi * seen_hz * t)))
        expected = amp * abs(filter_response(f_hz, d, 500_000))
        assert expected < at_most * amp
        assert measured == pytest.approx(expected, rel=0.01, abs=0.2 * 0.2 / 2048)


def test_cic_decimator_is_exact_against_a_direct_convolution():
    rng = np.random.default_rng(3)
    x = rng.integers(-2048, 2048, size=5000)
    for d in (1, 2, 5, 16):
        n = (x.size - warmup_ticks(d) - 1) // d + 1
        h = np.ones(1)
        for _ in range(3):
            h = np.convolve(h, np.ones(d))
        full = np.convolve(x, h)[warmup_ticks(d):x.size][::d][:n]
        expected = np.floor(full / d**3 + 0.5).astype(int)
        assert np.array_equal(decimate(x, d, n), expected)


def test_working_page_image_is_loaded_at_capture_start_and_a_corrupt_one_refused(fw):
    new = image.pack(_controller(0.7), 500_000)
    fw.write(CAL, new)
    _capture(fw, mode=Mode.REGULATE, capture_samples=100)
    assert fw.get("controller_crc") == zlib.crc32(new[:-4])
    assert fw.get("gain") == _controller(0.7).gain
    # the gain register written afterwards holds until the image changes
    _write(fw, "gain", 123_456)
    _capture(fw, capture_samples=100)
    assert fw.controller().gain == 123_456
    bad = bytearray(new)
    bad[80] ^= 1
    fw.write(CAL, bytes(bad))
    _write(fw, "capture_control", 1)
    fw.wait_idle(10)
    assert fw.get("capture_status") == Status.ERROR
    assert fw.get("capture_error") == CaptureError.IMAGE_INVALID
    assert fw.controller().gain == 123_456      # the loop kept the last good controller
    # page 1 (the booted reference) runs instantly, whatever page 0 holds
    fw.set_cal_page(CalPageMode.ECU, 0, 1)
    assert fw.get("controller_source") == ControllerSource.FACTORY
    fw.copy_cal_page(0, 1, 0, 0)
    assert image.unpack(fw.read(CAL, 0x200)).controller.gain == _controller().gain


def test_parameter_writes_are_checked_and_atomic(fw):
    rpm = BOARD_MAP.item("rpm")
    with pytest.raises(XcpSlaveError, match="rpm: 20000") as exc:
        fw.write(rpm.address, rpm.encode(7200)[:0] + (20000).to_bytes(2, "little"))
    assert exc.value.code == ErrorCode.ERR_OUT_OF_RANGE
    assert fw.get("rpm") == 7200 and fw.drive.rpm == 7200
    with pytest.raises(XcpSlaveError, match="part of rpm"):
        fw.write(rpm.address, b"\x10")
    # a block write of disk + rpm: both or neither
    disk = BOARD_MAP.item("disk")
    fw.write(disk.address, b"\x03" + (3600).to_bytes(2, "little"))
    assert (fw.drive.disk, fw.drive.rpm) == (3, 3600)
    with pytest.raises(XcpSlaveError) as exc:
        fw.write(BOARD_MAP.item("id_board").address, b"X")
    assert exc.value.code == ErrorCode.ERR_WRITE_PROTECTED
    with pytest.raises(XcpSlaveError) as exc:
        fw.read(0x0F00_0000, 4)
    assert exc.value.code == ErrorCode.ERR_OUT_OF_RANGE
    # a capture set-up that does not fit the buffer fails visibly, without running
    _capture_setup = {"capture_channels": 0b1111, "capture_samples": 100_000}
    for k, v in _capture_setup.items():
        _write(fw, k, v)
    _write(fw, "capture_control", 1)
    assert fw.get("capture_status") == Status.ERROR
    assert fw.get("capture_error") == CaptureError.SETUP


def test_wrong_keys_are_rate_limited():
    now = [100.0]
    fw = Firmware(clock=lambda: now[0], key_policy=KeyPolicy(lockout_s=1.0, max_lockout_s=4.0))
    seed = fw.get_seed(Resource.PGM)
    assert not fw.unlock(Resource.PGM, b"\x00" * 8)
    with pytest.raises(XcpSlaveError) as exc:
        fw.get_seed(Resource.PGM)
    assert exc.value.code == ErrorCode.ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE
    now[0] += 1.01
    seed = fw.get_seed(Resource.PGM)
    assert not fw.unlock(Resource.PGM, b"\x01" * 8)
    now[0] += 1.5                                   # second failure: 2 s lockout
    with pytest.raises(XcpSlaveError):
        fw.get_seed(Resource.PGM)
    now[0] += 0.6
    seed = fw.get_seed(Resource.PGM)
    assert fw.unlock(Resource.PGM, default_key_function(Resource.PGM, seed))
    seed2 = fw.get_seed(Resource.PGM)
    assert seed2 != seed                            # fresh seeds
    fw.close()
