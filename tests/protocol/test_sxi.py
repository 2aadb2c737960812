"""XCP on SxI framing: layouts, every variant, resynchronization, and real serial ports."""

import fcntl
import itertools
import os
import random
import select
import struct
import termios
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import XcpArgumentError, XcpFramingError, XcpTransportError
from protocol.master import Master, Timeouts
from protocol.slave_core import SlaveConfig, XcpSlave
from protocol.sxi import (
    SerialTransport,
    SxiDeframer,
    SxiFramer,
    SxiFraming,
    decode_frame,
    serve_serial,
)
from tests.protocol.fake_board import RAM_BASE, FakeBoard

HEADERS = ["len_byte", "len_ctr_byte", "len_fill_byte", "len_word", "len_ctr_word",
           "len_fill_word"]
CHECKSUMS = ["none", "byte", "word"]
VARIANTS = [SxiFraming(hd, cs, se) for hd, cs, se in
            itertools.product(HEADERS, CHECKSUMS, (False, True))]


def test_default_frame_layout():
    # LEN=3, CTR=0 (words, little endian), packet, FILL to even length, 16-bit word sum
    assert SxiFramer().encode(b"\xff\x01\x02") == bytes.fromhex("03 00 00 00 ff 01 02 00 04 02")
    framer = SxiFramer(SxiFraming("len_byte", "byte"))
    assert framer.encode(b"\xff\x01") == bytes.fromhex("02 ff 01 02")


def test_counter_increments_per_frame():
    framer = SxiFramer()
    frames = [framer.encode(b"\xff") for _ in range(3)]
    assert [struct.unpack_from("<H", f, 2)[0] for f in frames] == [0, 1, 2]


@pytest.mark.parametrize("framing", VARIANTS, ids=lambda f: f"{f.header}-{f.checksum}-"
                         f"{'sync' if f.sync_esc else 'plain'}")
def test_every_variant_round_trips(framing):
    rng = random.Random(1)
    framer, deframer = SxiFramer(framing), SxiDeframer(framing)
    packets = [bytes([0xFF, 0x00, 0x01]) + rng.randbytes(rng.randrange(0, 250))
               for _ in range(20)]
    stream = b"".join(framer.encode(p) for p in packets)
    out = []
    for i in range(0, len(stream), 7):  # bytes arrive in arbitrary pieces
        out += deframer.feed(stream[i : i + 7], 0.0)
    assert out == packets
    assert not deframer.errors


def test_resynchronizes_after_garbage_lost_byte_and_partial_frame():
    framer, deframer = SxiFramer(), SxiDeframer()
    a, b, c, d = (framer.encode(bytes([0xFF, i]) * 5) for i in range(4))
    lost = b[:5] + b[6:]  # one byte of b lost on the line
    out = deframer.feed(b"\x13\x37\xff" + a + lost + c, now=0.0)
    assert out[0] == a[4:14] and out[-1] == c[4:14]
    assert bytes([0xFF, 1]) * 5 not in out
    # a partial frame, then silence longer than the inter-byte timeout, then a frame
    assert deframer.feed(d[:6], now=1.0) == []
    assert deframer.feed(framer.encode(b"\xfe\x00"), now=1.5) == [b"\xfe\x00"]
    assert deframer.errors["timeout"] == 1


def test_a_reader_away_longer_than_the_timeout_loses_nothing_that_was_waiting():
    """On a loaded host the reader can be descheduled in the middle of a frame; the rest of
    the frame was waiting in the port, not late: it completes the frame. A line found idle
    for longer than the timeout still drops the partial frame."""
    framer, deframer = SxiFramer(), SxiDeframer(inter_byte_timeout_s=0.02)
    frame = framer.encode(b"\xff" + bytes(range(40)))
    assert deframer.feed(frame[:10], now=0.0) == []
    assert deframer.feed(frame[10:], now=0.5, queued=True) == [b"\xff" + bytes(range(40))]
    assert deframer.errors["timeout"] == 0
    assert deframer.feed(frame[:10], now=1.0) == []
    assert deframer.feed(b"", now=1.05) == [] and deframer.errors["timeout"] == 1


def test_whole_frame_behind_a_dead_one_is_found_at_the_timeout():
    framer, deframer = SxiFramer(), SxiDeframer(inter_byte_timeout_s=0.01)
    dead = framer.encode(b"\xff" * 40)[:20]  # announces 40 bytes, 20 arrive
    good = framer.encode(b"\xff\x42")
    assert deframer.feed(dead + good, now=0.0) == []  # could still be the dead frame's bytes
    assert deframer.feed(b"", now=0.05) == [b"\xff\x42"]


def test_counter_duplicate_dropped_and_jump_reported():
    framer, deframer = SxiFramer(), SxiDeframer()
    first = framer.encode(b"\xff\x01")
    assert deframer.feed(first + first, 0.0) == [b"\xff\x01"]
    assert deframer.errors["duplicate"] == 1
    framer.encode(b"\xff\x02")  # this one is lost
    assert deframer.feed(framer.encode(b"\xff\x03"), 0.0) == [b"\xff\x03"]
    assert deframer.errors["lost"] == 1


def test_sync_esc_escapes_sync_and_esc_bytes():
    framing = SxiFraming(sync_esc=True)
    frame = SxiFramer(framing).encode(bytes([0xFF, 0x01, 0x00, 0x02]))
    assert frame[0] == 0x01 and frame[1:].count(0x01) == frame[1:].count(b"\x00\x01")
    assert decode_frame(frame, framing) == bytes([0xFF, 0x01, 0x00, 0x02])


def test_decode_frame_names_the_fault():
    frame = bytearray(SxiFramer().encode(b"\xff\x01\x02"))
    frame[5] ^= 0x10
    with pytest.raises(XcpFramingError, match="checksum"):
        decode_frame(bytes(frame))
    with pytest.raises(XcpArgumentError, match="header"):
        SxiFraming(header="len_dword")
    with pytest.raises(XcpArgumentError, match="1..255"):
        SxiFramer().encode(bytes(256))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.binary(max_size=600), st.sampled_from(VARIANTS))
def test_deframer_never_crashes_on_random_bytes(data, framing):
    deframer = SxiDeframer(framing)
    for packet in deframer.feed(data, 0.0) + deframer.feed(b"", 1.0):
        assert 1 <= len(packet) <= 255


@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    st.lists(st.binary(min_size=1, max_size=60), min_size=2, max_size=8),
    st.lists(st.tuples(st.sampled_from(["flip", "insert", "delete"]), st.integers(0, 10**6),
                       st.integers(0, 255)), min_size=1, max_size=3),
)
def test_damaged_stream_never_yields_a_packet_that_was_not_sent(packets, damage):
    framer, deframer = SxiFramer(), SxiDeframer()
    stream = bytearray(b"".join(framer.encode(p) for p in packets))
    for kind, where, value in damage:
        i = where % len(stream)
        if kind == "flip":
            stream[i] ^= 1 << (value % 8)
        elif kind == "insert":
            stream.insert(i, value)
        elif len(stream) > 1:
            del stream[i]
    out = deframer.feed(bytes(stream), 0.0) + deframer.feed(b"", 1.0)
    assert all(p in packets for p in out)


def test_serial_transport_over_pyserial_loop_url():
    transport = SerialTransport("loop://", baudrate=115200)
    try:
        transport.send(b"\xff\x01\x02\x03")
        transport.send(b"\xfe\x20")
        assert transport.receive(0.5) == b"\xff\x01\x02\x03"
        assert transport.receive(0.5) == b"\xfe\x20"
        assert transport.receive(0.01) is None
    finally:
        transport.close()


def test_bad_url_is_a_data_error_and_a_missing_device_a_link_error(tmp_path):
    with pytest.raises(XcpArgumentError, match="serial port 'nosuchscheme://x'"):
        SerialTransport("nosuchscheme://x")
    missing = str(tmp_path / "ttyUSB9")
    with pytest.raises(XcpTransportError, match="cannot open serial port") as info:
        SerialTransport(missing)
    assert isinstance(info.value, ConnectionError)


class FdPort:
    """The controlling side of a pty as a minimal pyserial-like port."""

    def __init__(self, fd):
        self.fd = fd
        self.timeout = 0.01

    @property
    def in_waiting(self):
        buf = fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0")
        return struct.unpack("i", buf)[0]

    def read(self, n=1):
        ready, _, _ = select.select([self.fd], [], [], self.timeout)
        return os.read(self.fd, n) if ready else b""

    def write(self, data):
        return os.write(self.fd, data)

    def close(self):
        pass


def test_master_and_slave_over_a_real_pty():
    controller, device = os.openpty()
    board = FakeBoard()
    stop = threading.Event()
    slave = XcpSlave(board, SlaveConfig(max_cto=255, max_dto=255))
    thread = threading.Thread(target=serve_serial, args=(FdPort(controller), slave),
                              kwargs={"stop_event": stop}, daemon=True)
    thread.start()
    transport = SerialTransport(os.ttyname(device), baudrate=921600)
    try:
        master = Master(transport, timeouts=Timeouts(t1=0.5))
        master.connect()
        data = os.urandom(2000)
        master.download(RAM_BASE, data)
        assert bytes(board.ram[:2000]) == data
        assert master.upload(RAM_BASE, 2000) == data
        master.disconnect()
    finally:
        stop.set()
        thread.join(2)
        transport.close()
        os.close(controller)
        os.close(device)
