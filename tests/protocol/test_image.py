"""The coefficient image: layout as documented, round trip, and every corruption caught."""

from __future__ import annotations

import dataclasses
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import DataError, XcpError, image
from protocol.dsp_format import DEFAULT_FORMAT, FixedPointController

RATE = 500_000


def _controller(n: int = 2, gain: int = 3 * 65536 + 77) -> FixedPointController:
    rng = np.random.default_rng(n)
    sections = rng.integers(-(2**31), 2**31, size=(n, 5))
    shifts = rng.integers(-16, 17, size=n)
    return FixedPointController(sections, shifts, gain)


def _recrc(data: bytes | bytearray) -> bytes:
    data = bytearray(data)
    struct.pack_into("<I", data, len(data) - 4, zlib.crc32(data[:-4]))
    return bytes(data)


def test_layout_matches_the_documented_offsets():
    ctl = _controller(3)
    data = image.pack(ctl, RATE)
    assert len(data) == 152  # 64 header + 4*5*4 coefficients + 4 shifts + 4 CRC
    assert data[0:4] == b"FSCI"
    assert struct.unpack_from("<H", data, 4)[0] == 1
    assert data[8:24].rstrip(b"\0") == b"FSQ29-DF1"
    assert data[25] == 29 and data[28] == 4
    assert struct.unpack_from("<I", data, 36)[0] == RATE
    assert data[40] == 3
    assert struct.unpack_from("<i", data, 44)[0] == ctl.gain
    table = struct.unpack_from("<20i", data, 64)
    assert list(table[:15]) == ctl.sections.reshape(-1).tolist()
    assert list(table[15:]) == [2**29, 0, 0, 0, 0]       # unused slot: identity
    assert list(struct.unpack_from("<4b", data, 144)) == ctl.shifts.tolist() + [0]
    assert struct.unpack_from("<I", data, 148)[0] == zlib.crc32(data[:148])


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 4), seed=st.integers(0, 2**32 - 1),
       gain=st.integers(-(2**31), 2**31 - 1), rate=st.integers(1, 2**32 - 1))
def test_round_trip_is_exact(n, seed, gain, rate):
    rng = np.random.default_rng(seed)
    ctl = FixedPointController(rng.integers(-(2**31), 2**31, size=(n, 5)),
                               rng.integers(-16, 17, size=n), gain)
    back = image.unpack(image.pack(ctl, rate))
    assert np.array_equal(back.controller.sections, ctl.sections)
    assert np.array_equal(back.controller.shifts, ctl.shifts)
    assert back.controller.gain == gain and back.loop_rate_hz == rate
    assert back.controller.fmt == DEFAULT_FORMAT


def test_every_single_bit_flip_is_rejected():
    data = image.pack(_controller(4), RATE)
    for byte in range(len(data)):
        for bit in range(8):
            bad = bytearray(data)
            bad[byte] ^= 1 << bit
            with pytest.raises(image.ImageError):
                image.unpack(bytes(bad))


def test_trailing_page_bytes_are_ignored():
    data = image.pack(_controller(1), RATE)
    assert image.unpack(data + b"\xff" * 100).controller.n_sections == 1


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d[:100], "100 bytes; its header implies 152"),
    (lambda d: d[:20], "shorter than its 64-byte header"),
    (lambda d: b"XXXX" + d[4:], "magic"),
    (lambda d: _recrc(d[:4] + b"\x02\x00" + d[6:]), "version 2"),
    (lambda d: _recrc(d[:40] + b"\x00" + d[41:]), "section count 0"),
    (lambda d: _recrc(d[:40] + b"\x05" + d[41:]), "section count 5"),
    (lambda d: _recrc(d[:50] + b"\x01" + d[51:]), "reserved"),
    (lambda d: _recrc(d[:36] + b"\x00\x00\x00\x00" + d[40:]), "loop rate is 0"),
    (lambda d: _recrc(d[:140] + b"\x01" + d[141:]), "unused section slot 3"),
    (lambda d: _recrc(d[:146] + b"\x20" + d[147:]), "shift is outside -16..16"),
    (lambda d: d[:148] + bytes(4), "CRC-32 mismatch: stored 0x00000000"),
])
def test_malformed_images_name_the_problem(mutate, words):
    data = image.pack(_controller(3), RATE)
    bad = mutate(data)
    with pytest.raises(image.ImageError, match=words):
        image.unpack(bad)
    assert image.validate(bad) is not None


def test_an_image_for_another_board_is_refused_with_the_differences_named():
    other = dataclasses.replace(DEFAULT_FORMAT, coef_frac=28)
    ctl = FixedPointController([[2**28, 0, 0, 0, 0]], [0], 65536, other)
    data = image.pack(ctl, RATE)
    assert image.unpack(data).controller.fmt == other
    with pytest.raises(image.ImageError, match=r"coef_frac 28 \(board: 29\)"):
        image.unpack(data, expected_format=DEFAULT_FORMAT)
    with pytest.raises(image.ImageError, match="discretized at 500000 Hz.*250000"):
        image.unpack(data, expected_loop_rate_hz=250_000)


def test_image_errors_are_data_errors_and_pack_checks_its_input():
    assert issubclass(image.ImageError, DataError) and not issubclass(image.ImageError, XcpError)
    with pytest.raises(image.ImageError, match="whole number"):
        image.pack(_controller(1), 500_000.5)
    with pytest.raises(image.ImageError, match="whole number"):
        image.pack(_controller(1), 0)
