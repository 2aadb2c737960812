"""Error paths, faults between master and board, and random packets, against the real
firmware: every transfer is bit-exact or ends in a clear error, and the board stays
consistent."""

from __future__ import annotations

import random
import time
import uuid

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from emulator.board import serve_can_board, slave_config
from emulator.firmware import Firmware
from protocol import image
from protocol.can_transport import CanTransport
from protocol.constants import PID_ERROR, PID_RESPONSE, Command, ErrorCode
from protocol.errors import XcpError, XcpResponseError
from protocol.master import Master, Timeouts
from protocol.memory_map import BOARD_MAP, Mode
from protocol.slave_core import XcpSlave

CAL = BOARD_MAP.segment("CAL")


class FaultyTransport:
    """Wraps the master's transport; drops, duplicates, delays or truncates packets."""

    def __init__(self, inner, rate: float, seed: int) -> None:
        self.inner, self.rate, self.rng = inner, rate, random.Random(seed)
        self.faults = 0

    def _fault(self) -> str | None:
        if self.rng.random() < self.rate:
            self.faults += 1
            return self.rng.choice(["drop", "dup", "delay", "truncate"])
        return None

    def send(self, packet: bytes) -> None:
        f = self._fault()
        if f == "drop":
            return
        if f == "truncate" and len(packet) > 1:
            packet = packet[: self.rng.randrange(1, len(packet))]
        if f == "delay":
            time.sleep(0.03)
        self.inner.send(packet)
        if f == "dup":
            self.inner.send(packet)

    def receive(self, timeout: float) -> bytes | None:
        packet = self.inner.receive(timeout)
        f = self._fault() if packet is not None else None
        if f == "drop":
            return None
        if f == "truncate" and len(packet) > 1:
            return packet[: self.rng.randrange(1, len(packet))]
        return packet

    def flush(self) -> int:
        return self.inner.flush()

    def close(self) -> None:
        self.inner.close()


@pytest.fixture
def can_pair():
    channel = f"faults-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    yield buses
    for b in buses:
        b.shutdown()


def test_faulty_link_never_corrupts_silently(can_pair):
    board_bus, master_bus = can_pair
    board = serve_can_board(board_bus)
    try:
        good = image.pack(board.firmware.controller(), 500_000)
        outcomes = {"ok": 0, "error": 0}
        for seed in range(6):
            faulty = FaultyTransport(CanTransport(master_bus), rate=0.03, seed=seed)
            master = Master(faulty, memory_map=BOARD_MAP,
                            timeouts=Timeouts(t1=0.1, t2=0.2, t7=0.3))
            try:
                master.connect()
                master.verified_download(CAL.address, good)
                back = master.verified_upload(CAL.address, len(good))
                assert back == good                 # verified means bit-exact
                outcomes["ok"] += 1
            except XcpError as exc:
                assert str(exc)                     # a clear error, never silence
                outcomes["error"] += 1
            CanTransport(master_bus).flush()
        # the board is consistent afterwards: a clean master sees a valid page and a live board
        clean = Master(CanTransport(master_bus), memory_map=BOARD_MAP)
        clean.connect()
        page = clean.verified_upload(CAL.address, len(good))
        # the only image ever sent is `good`: whatever landed is it, or detectably torn
        assert page == good or image.validate(page) is not None
        clean.verified_download(CAL.address, good)
        assert clean.verified_upload(CAL.address, len(good)) == good
        assert clean.read("id_board") == "FS-DVD-EMU"
        assert outcomes["ok"] + outcomes["error"] == 6
    finally:
        board.stop()


def test_busy_board_answers_busy_while_capturing(can_pair):
    board_bus, master_bus = can_pair
    board = serve_can_board(board_bus, realtime=True)
    try:
        master = Master(CanTransport(master_bus), memory_map=BOARD_MAP,
                        timeouts=Timeouts(t7=0.2))
        master.connect()
        master.write("mode", Mode.REGULATE)
        master.write("capture_channels", 0b1)
        master.write("capture_decimation", 8)
        master.write("capture_samples", 150_000)   # 2.4 s of board time, paced to wall time
        # (long enough that a loaded machine still sends the next commands while it runs)
        master.write("capture_control", 1)
        with pytest.raises(XcpResponseError) as exc:
            master.upload(BOARD_MAP.item("capture_buffer").address, 16)
        assert exc.value.code == ErrorCode.ERR_CMD_BUSY
        with pytest.raises(XcpResponseError) as exc:
            master.write("rpm", 3600)
        assert exc.value.code == ErrorCode.ERR_CMD_BUSY
        assert master.read("capture_status") & 1     # status stays readable
        assert board.firmware.wait_idle(15)
        assert len(master.upload(BOARD_MAP.item("capture_buffer").address, 16)) == 16
    finally:
        board.stop()


def _slave() -> XcpSlave:
    return XcpSlave(_FIRMWARE, slave_config("can"))


_FIRMWARE = Firmware()


def _check_responses(responses: list[bytes]) -> None:
    for r in responses:
        assert r and r[0] in (PID_RESPONSE, PID_ERROR)
        if r[0] == PID_ERROR:
            assert r[1] in set(ErrorCode), f"non-standard error code 0x{r[1]:02X}"


def test_error_paths_on_the_firmware():
    slave = _slave()
    assert slave.handle(bytes([Command.CONNECT, 0]))[0][0] == PID_RESPONSE
    r = slave.handle(bytes([0xC5]))                  # not a command this board knows
    assert r[0][:2] == bytes([PID_ERROR, ErrorCode.ERR_CMD_UNKNOWN])
    r = slave.handle(bytes([Command.SET_MTA, 0]))    # too short
    assert r[0][:2] == bytes([PID_ERROR, ErrorCode.ERR_CMD_SYNTAX])
    r = slave.handle(bytes([Command.DOWNLOAD_NEXT, 2, 0, 0]))   # no block in progress
    assert r[0][0] == PID_ERROR and r[0][1] == ErrorCode.ERR_SEQUENCE
    r = slave.handle(bytes([Command.PROGRAM_CLEAR, 0, 0, 0, 0, 0x10, 0, 0]))
    assert r[0][:2] == bytes([PID_ERROR, ErrorCode.ERR_ACCESS_LOCKED])
    slave.handle(bytes([Command.DISCONNECT]))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(min_size=0, max_size=8), min_size=1, max_size=12))
def test_random_packets_get_standard_answers(packets):
    slave = _slave()
    slave.handle(bytes([Command.CONNECT, 0]))
    for p in packets:
        _check_responses(slave.handle(p))
    # the board survives: it still identifies itself
    slave.handle(bytes([Command.CONNECT, 0]))
    addr = BOARD_MAP.item("id_board").address
    slave.handle(bytes([Command.SET_MTA, 0, 0, 0]) + addr.to_bytes(4, "little"))
    r = slave.handle(bytes([Command.UPLOAD, 4]))
    assert r[0][1:5] == b"FS-D"
    _FIRMWARE.close()
