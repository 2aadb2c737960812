"""Interlocks: what the bench refuses to send, and what the board refuses on its own."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest

from bench.board_client import read_identity
from bench.interlocks import (
    InterlockError,
    SeekSpec,
    check_seek_current,
    check_stability,
    check_values,
    run_interlocks,
)
from design.config import DesignConfig
from design.fixedpoint import QuantizedController
from emulator.firmware import Firmware, KeyPolicy
from protocol import image
from protocol.constants import Command, ErrorCode, Resource
from protocol.errors import XcpResponseError
from protocol.memory_map import BOARD_MAP, CaptureError, Mode
from protocol.seed_key import default_key_function

from .campaigns import scaled_image
from .faults import Rig, capture


@pytest.fixture(scope="module")
def board():
    fw = Firmware()
    yield fw, read_identity(fw.get).format
    fw.close()


@pytest.fixture(scope="module")
def plant():
    # the designer's plant after the gain adjustment (the scenario's truth is 1.6 x nominal)
    return DesignConfig.default().plant.scaled(1.6)


def test_the_factory_controller_passes_every_interlock(board, plant):
    fw, fmt = board
    controller, report = run_interlocks(image.pack(fw.controller(), 500_000), fmt, plant)
    assert set(report.spectral_radius) == {"nominal"} | {
        f"vertex k{a} alpha{b} beta{c}" for a in "+-" for b in "+-" for c in "+-"}
    assert max(report.spectral_radius.values()) < 1
    assert 0 < max(report.peak_current_a.values()) < 0.5


@pytest.mark.parametrize("bad, match", [
    (math.nan, "non-finite"), (math.inf, "non-finite"), (0.5, "integers"),
    (2.0**31, "overflows the board's 32-bit word"), (-(2.0**31) - 1, "overflows"),
])
def test_non_finite_and_overflowing_codes_are_refused(board, bad, match):
    _, fmt = board
    sections = np.array([[1 << 29, 0, 0, 0, 0]], dtype=float)
    sections[0, 1] = bad
    with pytest.raises(InterlockError, match=match) as exc:
        check_values(sections, [0], 65536, fmt)
    assert exc.value.exit_code == 1 and "\n" not in str(exc.value)


def test_format_limits_are_refused(board):
    _, fmt = board
    one = [1 << 29, 0, 0, 0, 0]
    with pytest.raises(InterlockError, match="shift is outside -16..16"):
        check_values([one], [17], 65536, fmt)
    with pytest.raises(InterlockError, match="board runs 1..4"):
        check_values([one] * 5, [0] * 5, 65536, fmt)
    with pytest.raises(InterlockError, match="gain .* overflows"):
        check_values([one], [0], 2.0**31, fmt)


def critical_gain(plant_tf, fmt) -> float:
    """Proportional gain (V per m/s) at which the sampled loop (ZOH, driver pole, delay)
    reaches -1: 1 / |G| where its phase first crosses -180 deg (python-control's frequency
    response, independently of the interlock's closed-loop poles)."""
    import control

    dt = 1 / fmt.loop_rate_hz
    g = control.c2d(control.ss(plant_tf), dt, method="zoh")
    loop = control.ss(control.tf([1], [1] + [0] * fmt.delay_ticks, dt)) * g
    w = np.geomspace(1e-4, 0.999 * np.pi, 20_000) / dt
    h = loop.frequency_response(w).complex.ravel()
    i = np.argmax(np.unwrap(np.angle(h)) < -np.pi)
    return float(1 / abs(h[i]))


def proportional(fmt, k_v_per_m_s: float) -> QuantizedController:
    return QuantizedController(np.array([[1 << 29, 0, 0, 0, 0]]), np.array([0]),
                               round(k_v_per_m_s * fmt.code_per_phys * 2**16), fmt)


def test_unstable_loop_is_refused_naming_the_plant(board, plant):
    _, fmt = board
    k_crit = critical_gain(plant.tf(plant.nominal, driver=True), fmt)
    stable = check_stability(proportional(fmt, 0.5 * k_crit), plant, fmt)
    assert max(stable.spectral_radius.values()) < 1
    with pytest.raises(InterlockError, match="unstable with the nominal plant"):
        check_stability(proportional(fmt, 2.0 * k_crit), plant, fmt)


def test_a_loop_stable_only_at_the_nominal_plant_is_refused_at_a_vertex(board, plant):
    _, fmt = board
    k_nominal = critical_gain(plant.tf(plant.nominal, driver=True), fmt)
    k_vertex = min(critical_gain(plant.tf(v, driver=True), fmt) for v in plant.vertices())
    assert k_vertex < 0.95 * k_nominal          # the +10 % k corners tolerate less gain
    gain = 0.5 * (k_vertex + k_nominal)
    with pytest.raises(InterlockError, match=r"unstable with the vertex k\+"):
        check_stability(proportional(fmt, gain), plant, fmt)


def test_a_seek_beyond_the_current_limit_is_refused(board, plant):
    fw, fmt = board
    data = image.pack(fw.controller(), 500_000)
    controller, _ = run_interlocks(data, fmt, plant, checks=("image",))
    # physics: a raised cosine over D at peak v_p peaks at a = pi v_p^2 / (2 D); above the
    # resonance the actuator needs i ~ a / k, so a short seek at a high peak exceeds 0.5 A
    spec = SeekSpec(tracks=5, peak_velocity_m_s=0.15, current_limit_a=0.5)
    a_peak = math.pi * spec.peak_velocity_m_s**2 / (2 * 5 * spec.track_pitch_m)
    assert a_peak / plant.nominal.k > 0.5                   # physics says: too much current
    with pytest.raises(InterlockError, match="current limit"):
        check_seek_current(controller, plant, fmt, spec)
    relaxed = SeekSpec(tracks=200, peak_velocity_m_s=0.06)
    a_relaxed = math.pi * 0.06**2 / (2 * 200 * relaxed.track_pitch_m)
    assert a_relaxed / plant.nominal.k < 0.1
    report = check_seek_current(controller, plant, fmt, relaxed)
    assert max(report.peak_current_a.values()) < 0.5


def test_image_for_another_board_is_refused(board, plant):
    fw, fmt = board
    data = image.pack(fw.controller(), 250_000)              # discretized at another rate
    with pytest.raises(InterlockError, match="discretized at 250000 Hz"):
        run_interlocks(data, fmt, plant)


# -- the board's own checks ------------------------------------------------------------------

def _resign(data: bytearray) -> bytes:
    data[-4:] = struct.pack("<I", zlib.crc32(bytes(data[:-4])))
    return bytes(data)


@pytest.mark.parametrize("tamper, why", [
    (lambda d: d.__setitem__(0, ord("X")), "magic"),
    (lambda d: d.__setitem__(70, d[70] ^ 1), "crc"),                      # not re-signed
    (lambda d: (d.__setitem__(40, 9), _resign(d)), "section count"),      # re-signed
    (lambda d: (d.__setitem__(slice(144, 145), b"\x40"), _resign(d)), "shift range"),
])
def test_the_board_refuses_to_run_a_bad_image(tamper, why):
    with Rig("canfd") as rig:
        rig.master.connect()
        good = scaled_image(rig.firmware, 1.1)
        bad = bytearray(good)
        tamper(bad)
        assert image.validate(bytes(bad)) is not None, why
        running = rig.master.read("controller_crc")
        rig.master.download(BOARD_MAP.segment("CAL").address, bytes(bad), verify=True)
        with pytest.raises(RuntimeError, match=f"capture_error {int(CaptureError.IMAGE_INVALID)}"):
            capture(rig.master, Mode.REGULATE, 100, 1)
        assert rig.master.read("controller_crc") == running    # the old controller still runs


def test_programming_needs_the_unlock_and_wrong_keys_are_rate_limited():
    now = [0.0]
    fw = Firmware(clock=lambda: now[0], key_policy=KeyPolicy(lockout_s=0.5, max_lockout_s=4))
    with Rig("canfd", firmware=fw) as rig:
        m = rig.master
        m.connect()
        with pytest.raises(XcpResponseError) as exc:
            m.program_start()
        assert exc.value.code == ErrorCode.ERR_ACCESS_LOCKED
        m.key_function = lambda resource, seed: b"\x00" * 8
        lockouts = []
        for _ in range(5):
            m.connect()
            with pytest.raises(XcpResponseError) as exc:
                m.unlock(Resource.PGM)
            assert exc.value.code == ErrorCode.ERR_ACCESS_LOCKED      # wrong key
            m.connect()
            with pytest.raises(XcpResponseError) as exc:              # locked out for a while
                m.unlock(Resource.PGM)
            assert exc.value.code == ErrorCode.ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE
            t0 = now[0]
            while True:                                              # when does it reopen?
                now[0] += 0.125
                try:
                    m._command(bytes([Command.GET_SEED, 0, int(Resource.PGM)]))
                    break
                except XcpResponseError:
                    pass
            lockouts.append(now[0] - t0)
        assert lockouts == pytest.approx([0.5, 1.0, 2.0, 4.0, 4.0], abs=0.13)   # doubling, capped
        m.key_function = default_key_function
        m.connect()
        m.unlock(Resource.PGM)                                        # the right key works
        m.program_start()


def test_no_command_writes_outside_writable_memory():
    with Rig("canfd") as rig:
        m = rig.master
        m.connect()
        before = {k: bytes(v) for k, v in rig.firmware._memory.items()}
        writable = [s for s in BOARD_MAP.segments if s.access == "RW"]
        probes = [0, 0x0FFF, BOARD_MAP.segment("ID").address, BOARD_MAP.segment("STATUS").address,
                  BOARD_MAP.segment("FLASH_A").address, BOARD_MAP.segment("BOOT").address,
                  BOARD_MAP.segment("CAPTURE").address, 0x00200000, 0xFFFFFFF0]
        straddling = [(seg.end - 2, n) for seg in writable for n in (4, 40)]
        for address, n in [(a, n) for a in probes for n in (1, 4, 40)] + straddling:
            n = min(n, 6)     # one raw DOWNLOAD packet on CAN FD, bypassing the master's checks
            m._command(bytes([Command.SET_MTA, 0, 0, 0]) + address.to_bytes(4, "little"))
            with pytest.raises(XcpResponseError) as exc:
                m._command(bytes([Command.DOWNLOAD, n]) + b"\x5a" * n)
            assert exc.value.code in (ErrorCode.ERR_OUT_OF_RANGE, ErrorCode.ERR_WRITE_PROTECTED,
                                      ErrorCode.ERR_ACCESS_DENIED), hex(address)
        m._command(bytes([Command.SET_MTA, 0, 0, 0])
                   + BOARD_MAP.segment("FLASH_B").address.to_bytes(4, "little"))
        with pytest.raises(XcpResponseError) as exc:   # PROGRAM without the unlock
            m._command(bytes([Command.PROGRAM, 4]) + b"\x00" * 4)
        assert exc.value.code == ErrorCode.ERR_ACCESS_LOCKED
        after = {k: bytes(v) for k, v in rig.firmware._memory.items()}
        for name in ("ID", "STATUS", "FLASH_A", "FLASH_B", "BOOT", "CAPTURE"):
            assert after[name] == before[name], name
