"""Wire time: CAN frame lengths against the bit-level definition, and the pacer."""

import os

import pytest

from protocol.wire_time import WirePacer, WireTimeModel, can_dlc_length


def reference_stuffed_length(bits):
    """Insert stuff bits as a transmitter does and return the length (independent of the
    model's counter): after five equal bits, the complement; it counts in the next run."""
    out, run, last = [], 0, None
    for bit in bits:
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            out.append(1 - bit)
            last, run = 1 - bit, 1
    return len(out)


def classic_bits(can_id, data):
    bits = [0] + [(can_id >> (10 - i)) & 1 for i in range(11)] + [0, 0, 0]
    bits += [(len(data) >> (3 - i)) & 1 for i in range(4)]
    bits += [(b >> (7 - i)) & 1 for b in data for i in range(8)]
    crc = 0
    for bit in bits:
        top = ((crc >> 14) & 1) ^ bit
        crc = ((crc << 1) & 0x7FFF) ^ (0x4599 if top else 0)
    return bits + [(crc >> (14 - i)) & 1 for i in range(15)]


def test_classic_frame_matches_a_literal_bit_stream():
    model = WireTimeModel("can", 500_000)
    for _ in range(50):
        data = os.urandom(8)
        stuffed = reference_stuffed_length(classic_bits(0x7F1, data))
        # + CRC delimiter, ACK slot and delimiter, EOF (7), intermission (3)
        assert model.can_frame_bits(0x7F1, data) == (stuffed + 13, 0)


def test_classic_frame_bounds_of_the_standard():
    model = WireTimeModel("can", 1_000_000)
    for n in range(9):
        for data in (bytes(n), bytes([0xFF]) * n, os.urandom(n)):
            bits, _ = model.can_frame_bits(0x7F0, data)
            # 47 + 8n bits unstuffed (with intermission), at most (34 + 8n - 1) // 4 stuff bits
            assert 47 + 8 * n <= bits <= 47 + 8 * n + (34 + 8 * n - 1) // 4
    assert model.can_frame_time(0x7F1, bytes([0x55]) * 8) == pytest.approx(111e-6, abs=4e-6)


def test_extended_identifier_costs_20_more_bits_unstuffed():
    std = WireTimeModel("can", 1e6).can_frame_bits(0x155, bytes([0x55]) * 8)[0]
    ext = WireTimeModel("can", 1e6, extended_id=True).can_frame_bits(0x155, bytes([0x55]) * 8)[0]
    assert 18 <= ext - std <= 26


def test_can_fd_bit_rate_switch():
    slow = WireTimeModel("canfd", 1e6)
    fast = WireTimeModel("canfd", 1e6, 5e6)
    data = os.urandom(64)
    nominal, data_bits = fast.can_frame_bits(0x7F1, data)
    total_no_brs, _ = slow.can_frame_bits(0x7F1, data)
    assert nominal + data_bits == total_no_brs
    # 64 bytes: 512 data bits + CRC-21 field, all at the data rate
    assert 512 + 21 < data_bits < 512 + 21 + 40 + 512 // 4
    assert fast.can_frame_time(0x7F1, data) < slow.can_frame_time(0x7F1, data) / 2.5


def test_dlc_rounding():
    assert [can_dlc_length(n, True) for n in (0, 8, 9, 13, 17, 33, 49, 64)] == [
        0, 8, 12, 16, 20, 48, 64, 64
    ]
    with pytest.raises(ValueError):
        can_dlc_length(9, False)


def test_serial_ten_bits_per_byte():
    assert WireTimeModel("sxi", 115200).serial_time(1152) == pytest.approx(0.1)


class FakeClock:
    def __init__(self):
        self.now = 100.0
        self.slept = []

    def clock(self):
        return self.now

    def sleep(self, seconds):
        self.slept.append(seconds)
        self.now += seconds + 300e-6  # a sleep that overshoots by 300 us


def test_pacer_chains_frames_without_accumulating_sleep_overshoot():
    clock = FakeClock()
    pacer = WirePacer(max_lead_s=0.002, clock=clock.clock, sleep=clock.sleep)
    for _ in range(1000):
        pacer.spend(100e-6)
    # 1000 frames of 100 us take 100 ms of wire: the clock ran to within the lead of it
    elapsed = clock.now - 100.0
    assert 0.098 - 1e-9 <= elapsed <= 0.1 + 300e-6
    assert len(clock.slept) < 100  # few long sleeps, not one per frame
    assert pacer.busy_s == pytest.approx(0.1)


def test_pacer_treats_a_gap_as_idle_wire():
    clock = FakeClock()
    pacer = WirePacer(max_lead_s=0.0, clock=clock.clock, sleep=clock.sleep)
    pacer.spend(1e-3)
    clock.now += 1.0  # nothing sent for a second
    start = clock.now
    pacer.spend(1e-3)
    assert pacer.free_at == pytest.approx(start + 1e-3)


def test_can_fd_dynamic_stuffing_matches_a_literal_bit_stream():
    model = WireTimeModel("canfd", 1e6)
    for _ in range(30):
        data = os.urandom(64)
        arb = [0] + [(0x7F1 >> (10 - i)) & 1 for i in range(11)] + [0, 0, 1, 0, 1]
        dyn = arb + [0, 1, 1, 1, 1] + [(b >> (7 - i)) & 1 for b in data for i in range(8)]
        # stuff count + CRC-21 with fixed stuff bits (4 + 21 + 7), then the 13 tail bits
        expected = reference_stuffed_length(dyn) + 4 + 21 + 7 + 13
        assert model.can_frame_bits(0x7F1, data) == (expected, 0)


@pytest.mark.parametrize("kind", ["can", "sxi"])
def test_with_wire_time_a_transfer_never_beats_the_wire(kind):
    import time

    from protocol.master import Master
    from tests.protocol.fake_board import RAM_BASE, FakeBoard
    from tests.protocol.links import can_link, serial_link

    n = 1000
    if kind == "can":
        link = can_link(FakeBoard(), wire=WireTimeModel("can", 125_000))
        # at least n/7 response frames of at least 47 + 64 bits (unstuffed, 8 bytes)
        floor_s = (n // 7) * 111 / 125_000
    else:
        link = serial_link(FakeBoard(), wire=WireTimeModel("sxi", 115_200), baudrate=115_200)
        floor_s = n * 10 / 115_200  # the data bytes alone, 10 bit times each
    with link as (transport, _):
        master = Master(transport)
        master.connect()
        time.sleep(0.01)
        start = time.monotonic()
        master.upload(RAM_BASE, n, verify=False)
        elapsed = time.monotonic() - start
    assert elapsed >= floor_s - transport.pacer.max_lead_s
