"""The embedded board's in-process CAN bus pair (protocol/can_pair.py) as a python-can bus."""

import threading
import time

import can
import pytest

from protocol.can_pair import can_bus_pair


@pytest.fixture
def pair():
    a, b = can_bus_pair("test", fd=True)
    yield a, b
    a.shutdown()
    b.shutdown()


def _msg(can_id: int = 0x123, data: bytes = b"\x01\x02", **kw) -> can.Message:
    return can.Message(arbitration_id=can_id, is_extended_id=False, data=data, **kw)


def test_each_end_receives_what_the_other_sends_in_order_and_not_its_own(pair):
    a, b = pair
    for i in range(5):
        a.send(_msg(data=bytes([i])))
    b.send(_msg(0x321, b"\xff"))
    got = [b.recv(0.1) for _ in range(5)]
    assert [bytes(m.data) for m in got] == [bytes([i]) for i in range(5)]
    assert all(m.is_rx and m.channel == "test" and m.timestamp > 0 for m in got)
    assert b.recv(0.0) is None                       # b's own frame did not come back
    back = a.recv(0.1)
    assert back.arbitration_id == 0x321 and bytes(back.data) == b"\xff"
    assert a.recv(0.0) is None


def test_recv_waits_for_its_timeout_then_returns_none(pair):
    a, _ = pair
    t = time.monotonic()
    assert a.recv(0.05) is None
    assert time.monotonic() - t >= 0.045


def test_a_frame_from_another_thread_ends_a_blocking_recv(pair):
    a, b = pair
    threading.Timer(0.02, lambda: b.send(_msg())).start()
    assert a.recv(timeout=5.0).arbitration_id == 0x123    # woken by the frame, not the timeout


def test_software_filters_apply_and_consume_the_timeout(pair):
    a, b = pair
    a.set_filters([{"can_id": 0x7F1, "can_mask": 0x7FF, "extended": False}])
    b.send(_msg(0x100))
    b.send(_msg(0x7F1, b"\xaa"))
    assert bytes(a.recv(0.1).data) == b"\xaa"                  # 0x100 dropped by the filter
    b.send(_msg(0x100))
    assert a.recv(0.02) is None


def test_fd_frames_pass_an_fd_pair_and_are_refused_by_a_classic_one(pair):
    a, b = pair
    a.send(_msg(data=bytes(64), is_fd=True, bitrate_switch=True))
    m = b.recv(0.1)
    assert m.is_fd and m.bitrate_switch and len(m.data) == 64
    c, d = can_bus_pair("classic")
    try:
        assert c.protocol == can.CanProtocol.CAN_20 and a.protocol == can.CanProtocol.CAN_FD
        with pytest.raises(can.CanOperationError, match="CAN FD frame"):
            c.send(_msg(data=bytes(12), is_fd=True))
    finally:
        c.shutdown()
        d.shutdown()


def test_a_closed_end_refuses_use_and_frames_sent_to_it_are_lost(pair):
    a, b = pair
    b.shutdown()
    a.send(_msg())                                   # nobody listens: lost, no error
    with pytest.raises(can.CanOperationError, match="closed"):
        b.send(_msg())
    with pytest.raises(can.CanOperationError, match="closed"):
        b.recv(0.0)
    assert a.recv(0.0) is None
