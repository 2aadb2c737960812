"""Test links: a master transport connected to an XcpSlave served in a thread.

Three kinds: python-can's virtual bus (classic and FD) and an in-memory serial line made of
two pyserial-like ports; :class:`FaultyTransport` wraps either end to drop, duplicate,
delay, truncate or corrupt packets.
"""

from __future__ import annotations

import itertools
import random
import threading
import time
from collections import deque
from contextlib import contextmanager

import can

from protocol.can_pair import can_bus_pair
from protocol.can_transport import CanIds, CanTransport
from protocol.slave_core import SlaveConfig, XcpSlave
from protocol.sxi import SerialTransport, SxiFraming
from protocol.transport import SlaveServer
from protocol.wire_time import WirePacer, WireTimeModel

_channels = itertools.count()


class PipePort:
    """One end of an in-memory serial line with pyserial's read/write/in_waiting/timeout."""

    def __init__(self) -> None:
        self.timeout = 0.01
        self.peer: PipePort | None = None
        self._buffer = bytearray()
        self._cond = threading.Condition()
        self.tamper = None  # optional callable(bytes) -> bytes applied to what is written

    @classmethod
    def pair(cls) -> tuple[PipePort, PipePort]:
        a, b = cls(), cls()
        a.peer, b.peer = b, a
        return a, b

    @property
    def in_waiting(self) -> int:
        with self._cond:
            return len(self._buffer)

    def write(self, data: bytes) -> int:
        if self.tamper is not None:
            data = self.tamper(bytes(data))
        peer = self.peer
        with peer._cond:
            peer._buffer += data
            peer._cond.notify_all()
        return len(data)

    def read(self, n: int = 1) -> bytes:
        with self._cond:
            if not self._buffer:
                self._cond.wait(self.timeout)
            data = bytes(self._buffer[:n])
            del self._buffer[:n]
            return data

    def close(self) -> None:
        pass


class FaultyTransport:
    """Wrap a transport; with probability ``rate`` a packet sent is dropped, duplicated,
    delayed (held and sent after the next one, or after ``delay_s``), or truncated."""

    def __init__(self, inner, rate: float, seed: int, faults=("drop", "dup", "delay", "trunc")):
        self.inner = inner
        self.rate = rate
        self.rng = random.Random(seed)
        self.faults = faults
        self.injected: dict[str, int] = {f: 0 for f in faults}
        self._held: deque[tuple[float, bytes]] = deque()
        self.enabled = True

    def send(self, packet: bytes) -> None:
        now = time.monotonic()
        while self._held and self._held[0][0] <= now:
            self.inner.send(self._held.popleft()[1])
        if not self.enabled or self.rng.random() >= self.rate:
            self.inner.send(packet)
            return
        fault = self.rng.choice(self.faults)
        self.injected[fault] += 1
        if fault == "drop":
            return
        if fault == "dup":
            self.inner.send(packet)
            self.inner.send(packet)
        elif fault == "delay":
            self._held.append((now + self.rng.uniform(0.0, 0.05), packet))
        elif fault == "trunc":
            self.inner.send(packet[: self.rng.randrange(1, max(2, len(packet)))])

    def receive(self, timeout: float) -> bytes | None:
        return self.inner.receive(timeout)

    def flush(self) -> int:
        return self.inner.flush()

    def close(self) -> None:
        self.inner.close()


@contextmanager
def can_link(backend, fd: bool = False, wire: WireTimeModel | None = None, config=None,
             slave_wrapper=None, master_wrapper=None, extended: bool = False,
             pair: bool = False):
    """Yield (master transport, slave) on a private virtual bus (python-can's ``virtual``
    interface, or with ``pair`` the embedded board's in-process bus pair)."""
    channel = f"xcp-test-{next(_channels)}-{time.monotonic_ns()}"
    if pair:
        master_bus, slave_bus = can_bus_pair(channel, fd=fd)
    else:
        master_bus = can.Bus(interface="virtual", channel=channel, fd=fd)
        slave_bus = can.Bus(interface="virtual", channel=channel, fd=fd)
    pacer = WirePacer() if wire is not None else None
    ids = CanIds(0x18DA00F1, 0x18DAF100, True) if extended else CanIds()
    config = config or SlaveConfig(max_cto=64 if fd else 8, max_dto=64 if fd else 8)
    slave = XcpSlave(backend, config)
    slave_transport = CanTransport(slave_bus, ids, "slave", fd=fd, wire=wire, pacer=pacer)
    master_transport = CanTransport(master_bus, ids, "master", fd=fd, wire=wire, pacer=pacer)
    if slave_wrapper:
        slave_transport = slave_wrapper(slave_transport)
    if master_wrapper:
        master_transport = master_wrapper(master_transport)
    server = SlaveServer(slave_transport, slave).start()
    try:
        yield master_transport, slave
    finally:
        server.stop()
        master_bus.shutdown()
        slave_bus.shutdown()
        assert server.error is None, server.error


@contextmanager
def serial_link(backend, framing: SxiFraming | None = None, wire: WireTimeModel | None = None,
                config=None, slave_wrapper=None, master_wrapper=None, baudrate: int = 921600):
    """Yield (master transport, slave) over an in-memory serial line; the ports are
    reachable as ``transport.port`` for byte-level tampering."""
    master_port, slave_port = PipePort.pair()
    slave = XcpSlave(backend, config or SlaveConfig(max_cto=255, max_dto=255))
    pacer = WirePacer() if wire is not None else None
    slave_transport = SerialTransport(slave_port, framing, baudrate, wire=wire, pacer=pacer)
    master_transport = SerialTransport(master_port, framing, baudrate, wire=wire, pacer=pacer)
    if slave_wrapper:
        slave_transport = slave_wrapper(slave_transport)
    if master_wrapper:
        master_transport = master_wrapper(master_transport)
    server = SlaveServer(slave_transport, slave).start()
    try:
        yield master_transport, slave
    finally:
        server.stop()
        assert server.error is None, server.error
