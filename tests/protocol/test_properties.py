"""Random and mutated packets into the slave core and the master's decoders: no crash, no
hang, always a standard response or a typed error."""

import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import packets
from protocol.constants import ErrorCode
from protocol.errors import XcpError
from protocol.master import Master, Timeouts
from protocol.master_core import MasterCore
from protocol.slave_core import SlaveConfig, XcpSlave
from tests.protocol.fake_board import RAM_BASE, FakeBoard

STANDARD_CODES = {int(c) for c in ErrorCode}
VALID = [
    bytes([0xFF, 0]),
    bytes([0xFD]),
    bytes([0xFC]),
    bytes([0xFB]),
    bytes([0xFA, 0]),
    bytes([0xF8, 0, 0x10]),
    bytes([0xF7, 8]) + bytes(6),
    struct.pack("<BHBI", 0xF6, 0, 0, RAM_BASE),
    bytes([0xF5, 20]),
    struct.pack("<BBBBI", 0xF4, 4, 0, 0, RAM_BASE),
    struct.pack("<B3xI", 0xF3, 64),
    bytes([0xF0, 20]) + bytes(6),
    bytes([0xEF, 14]) + bytes(6),
    bytes([0xEE]) + bytes(7),
    bytes([0xEB, 3, 0, 1]),
    bytes([0xEA, 1, 0]),
    bytes([0xE4, 0, 1, 0, 0]),
    bytes([0xD2]),
    struct.pack("<BB2xI", 0xD1, 0, 1024),
    bytes([0xD0, 2, 1, 2]),
    bytes([0xCA, 2, 1, 2]),
    bytes([0xCF]),
    bytes([0xFE]),
]

packet_bytes = st.binary(min_size=0, max_size=70)
mutated = st.tuples(st.sampled_from(VALID), st.lists(
    st.tuples(st.integers(0, 69), st.integers(0, 255)), max_size=4), st.integers(0, 8)
).map(lambda t: bytes(_mutate(*t)))


def _mutate(packet, edits, cut):
    out = bytearray(packet)
    for where, value in edits:
        if out:
            out[where % len(out)] = value
    return out[: max(0, len(out) - cut)] if cut < len(out) else out


def check_responses(responses):
    assert isinstance(responses, list)
    for r in responses:
        assert isinstance(r, bytes) and 1 <= len(r) <= 64
        assert r[0] in (0xFF, 0xFE)
        if r[0] == 0xFE:
            assert r[1] in STANDARD_CODES


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.lists(st.one_of(packet_bytes, mutated, st.sampled_from(VALID)), max_size=25))
def test_slave_answers_anything_with_standard_packets_and_stays_usable(sequence):
    board = FakeBoard()
    slave = XcpSlave(board, SlaveConfig(max_cto=64, max_dto=64))
    slave.handle(bytes([0xFF, 0]))
    for packet in sequence:
        check_responses(slave.handle(packet))
    # whatever happened, a new session works and reads the board's memory exactly
    assert slave.handle(bytes([0xFF, 0]))[0][0] == 0xFF
    (resp,) = slave.handle(struct.pack("<BBBBI", 0xF4, 8, 0, 0, RAM_BASE))
    assert resp == b"\xff" + bytes(board.ram[:8])


DECODERS = [
    packets.decode_connect,
    packets.decode_comm_mode_info,
    packets.decode_status,
    packets.decode_get_id,
    packets.decode_seed,
    packets.decode_unlock,
    packets.decode_checksum,
    packets.decode_cal_page,
    packets.decode_program_start,
]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.sampled_from(DECODERS), st.one_of(packet_bytes, packet_bytes.map(lambda b: b"\xff" + b),
                                            packet_bytes.map(lambda b: b"\xfe" + b)))
def test_master_decoders_return_or_raise_typed_errors(decoder, packet):
    try:
        decoder(packet)
    except XcpError:
        pass


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(packet_bytes, min_size=1, max_size=40), st.integers(1, 255))
def test_upload_reassembly_of_random_responses(responses, n):
    core = MasterCore()
    core.on_connect(packets.decode_connect(bytes.fromhex("ff 11 c0 08 08 00 01 01")))
    (chunk,) = [c for c in core.upload_chunks(RAM_BASE, n)][:1]
    try:
        data = core.upload_data(chunk, responses)
        assert len(data) == chunk.length
    except XcpError:
        pass


class RandomSlave:
    """A transport whose 'slave' answers each command with the next random packets."""

    def __init__(self, answers):
        self.answers = list(answers)
        self.pending = []

    def send(self, packet):
        for _ in range(2):
            if self.answers:
                self.pending.append(self.answers.pop(0))

    def receive(self, timeout):
        return self.pending.pop(0) if self.pending else None

    def flush(self):
        count, self.pending = len(self.pending), []
        return count

    def close(self):
        pass


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.lists(st.one_of(packet_bytes, packet_bytes.map(lambda b: b"\xff" + b),
                          st.just(bytes.fromhex("ff 11 c0 08 08 00 01 01"))), max_size=30))
def test_master_facing_a_random_slave_ends_in_typed_errors(answers):
    master = Master(RandomSlave(answers), timeouts=Timeouts(t1=0.001, t2=0.001, t7=0.001))
    for action in (master.connect, lambda: master.upload(RAM_BASE, 20),
                   lambda: master.download(RAM_BASE, bytes(10)), master.get_status):
        try:
            action()
        except XcpError:
            pass
