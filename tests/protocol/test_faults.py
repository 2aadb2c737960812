"""Faults between master and slave: every transfer is bit-exact or ends in a clear error.

The board's memory is the truth the tests compare with: an upload that returns must return
exactly what the board holds, a download that returns must have written exactly its data.
"""

import os
import random

import pytest

from protocol.errors import XcpError
from protocol.master import Master, Timeouts
from protocol.sxi import SxiFraming
from tests.protocol.fake_board import RAM_BASE, RAM_SIZE, FakeBoard
from tests.protocol.links import FaultyTransport, can_link, serial_link

TIMEOUTS = Timeouts(t1=0.06, t2=0.2, t7=0.1)


def campaign(master, board, rng, operations):
    outcomes = {"ok": 0, "error": 0}
    for _ in range(operations):
        n = rng.choice([5, 40, 300, 900])
        offset = rng.randrange(0, RAM_SIZE - n)
        data = rng.randbytes(n)
        try:
            if not master.core.connected:
                master.connect()
            if rng.random() < 0.5:
                master.download(RAM_BASE + offset, data)
                assert bytes(board.ram[offset : offset + n]) == data, "silent corruption"
            else:
                got = master.upload(RAM_BASE + offset, n)
                assert got == bytes(board.ram[offset : offset + n]), "silent corruption"
            outcomes["ok"] += 1
        except XcpError:
            outcomes["error"] += 1
    return outcomes


def board_is_consistent(transport_owner, master, board):
    """With the faults off, the board answers normally and its memory reads back exactly."""
    transport_owner.enabled = False
    master.connect()
    assert master.get_status() is not None
    assert master.verified_upload(RAM_BASE, RAM_SIZE) == bytes(board.ram)
    data = os.urandom(700)
    master.verified_download(RAM_BASE + 100, data)
    assert bytes(board.ram[100:800]) == data


@pytest.mark.parametrize("side", ["commands", "responses"])
@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_can_frames_dropped_duplicated_delayed_truncated(side, fd):
    board = FakeBoard()
    faulty = {}

    def wrap(transport):
        faulty["t"] = FaultyTransport(transport, rate=0.01, seed=7 if fd else 3)
        return faulty["t"]

    kwargs = {"master_wrapper": wrap} if side == "commands" else {"slave_wrapper": wrap}
    with can_link(board, fd=fd, **kwargs) as (transport, _):
        master = Master(transport, timeouts=TIMEOUTS)
        outcomes = campaign(master, board, random.Random(11), 40)
        assert sum(faulty["t"].injected.values()) > 0
        assert outcomes["ok"] > 30  # repetition recovers most faults
        board_is_consistent(faulty["t"], master, board)


class LineNoise:
    """Corrupt, insert or drop bytes written to a serial port."""

    def __init__(self, rate, seed):
        self.rate = rate
        self.rng = random.Random(seed)
        self.enabled = True
        self.hits = 0

    def __call__(self, data):
        if not self.enabled:
            return data
        out = bytearray()
        for byte in data:
            r = self.rng.random()
            if r < self.rate / 3:
                out.append(byte ^ (1 << self.rng.randrange(8)))
                self.hits += 1
            elif r < 2 * self.rate / 3:
                out += bytes([byte, self.rng.randrange(256)])
                self.hits += 1
            elif r < self.rate:
                self.hits += 1
            else:
                out.append(byte)
        return bytes(out)


@pytest.mark.parametrize("framing", [SxiFraming(), SxiFraming("len_byte", "byte", True)],
                         ids=["len_ctr_word", "sync_esc_byte"])
def test_serial_bytes_corrupted_inserted_dropped(framing):
    board = FakeBoard()
    with serial_link(board, framing=framing) as (transport, _):
        noise = LineNoise(rate=2e-4, seed=5)
        transport.port.tamper = noise
        transport.port.peer.tamper = noise
        master = Master(transport, timeouts=TIMEOUTS)
        outcomes = campaign(master, board, random.Random(13), 40)
        assert noise.hits > 0
        assert outcomes["ok"] > 20
        board_is_consistent(noise, master, board)
