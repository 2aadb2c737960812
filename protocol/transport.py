"""What every XCP transport offers, and the slave-side serving loop shared by all of them."""

from __future__ import annotations

import logging
import threading
from typing import Protocol, runtime_checkable

from protocol.slave_core import XcpSlave

__all__ = ["Transport", "serve", "SlaveServer"]

log = logging.getLogger(__name__)


@runtime_checkable
class Transport(Protocol):
    """One end of an XCP link carrying whole packets.

    ``send`` returns when the packet has left (with wire time on: when it would have left
    the real wire). ``receive`` returns the next packet or None after ``timeout`` seconds.
    ``flush`` discards packets already received (stale responses) and returns how many.
    """

    def send(self, packet: bytes) -> None: ...

    def receive(self, timeout: float) -> bytes | None: ...

    def flush(self) -> int: ...

    def close(self) -> None: ...


def serve(
    transport: Transport,
    slave: XcpSlave,
    stop_event: threading.Event,
    poll_s: float = 0.02,
) -> None:
    """Feed ``slave`` the packets ``transport`` receives and send its responses.

    Returns when ``stop_event`` is set (checked every ``poll_s`` seconds at least).
    """
    log.info("XCP slave serving on %s", type(transport).__name__)
    while not stop_event.is_set():
        packet = transport.receive(poll_s)
        if packet is None:
            continue
        for response in slave.handle(packet):
            transport.send(response)
    log.info("XCP slave stopped")


class SlaveServer:
    """Run :func:`serve` in a background thread; ``stop()`` ends it (also a context manager).

    Parameters
    ----------
    transport : Transport
        The slave end of the link.
    slave : XcpSlave
        The command processor.
    name : str
        Thread name, for logs.
    """

    def __init__(self, transport: Transport, slave: XcpSlave, name: str = "xcp-slave") -> None:
        self.transport = transport
        self.slave = slave
        self.stop_event = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        try:
            serve(self.transport, self.slave, self.stop_event)
        except BaseException as exc:  # recorded for the owner; the thread must not vanish
            log.exception("XCP slave thread failed")
            self.error = exc

    def start(self) -> SlaveServer:
        """Start serving; returns self."""
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop serving and wait for the thread (at most ``timeout`` seconds)."""
        self.stop_event.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        """Whether the serving thread is alive."""
        return self._thread.is_alive()

    def __enter__(self) -> SlaveServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
