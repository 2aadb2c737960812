"""Two python-can buses joined point to point inside one process.

The embedded board (the emulated board that ``fineseek`` starts when no hardware is named) and
the master live in one process and talk over a link that nobody else can join. python-can's
``virtual`` interface can carry that link, but it is a broadcast bus for any number of
listeners: every frame is deep-copied for each of them and handed over through a
``queue.Queue``, about 17 us a frame between two threads on this project's 2-core machine,
which made the upload of a sweep's captures over classic CAN (630 000 frames) take longer than
the measurement itself. :func:`can_bus_pair` makes the same link from two :class:`CanPairBus`
objects, a python-can backend as small as its base class allows (``_recv_internal`` and
``send``; timeouts, software filtering and the context manager stay :class:`can.BusABC`'s):
each frame goes to the one peer through a ``queue.SimpleQueue``, without a copy, ~5 us.

What the peer receives is the sent :class:`can.Message` object itself, re-stamped like the
virtual bus does (``timestamp`` at the send, ``is_rx``, ``channel``); a sender must not change
a message after :meth:`CanPairBus.send` (fineseek's transports make a new one per frame).
Like the virtual bus, the pair never throttles: wire time is modelled by the transports
(:class:`protocol.wire_time.WirePacer`), and a frame sent while the peer is shut down is lost,
as on a bus with no other node (python-can's virtual bus does the same).
"""

from __future__ import annotations

import queue
import time
from typing import Any

import can

__all__ = ["CanPairBus", "can_bus_pair"]


class CanPairBus(can.BusABC):
    """One end of an in-process point-to-point CAN link; make both with :func:`can_bus_pair`.

    Parameters
    ----------
    inbox : queue.SimpleQueue
        Where the peer puts the frames this end receives.
    channel : str
        Name shown as ``channel_info`` and stamped on received messages.
    fd : bool
        Accept CAN FD frames (a classic pair refuses them as a classic controller would).
    **kwargs
        Passed to :class:`can.BusABC` (``can_filters``).
    """

    def __init__(self, inbox: queue.SimpleQueue, channel: str = "pair", fd: bool = False,
                 **kwargs: Any) -> None:
        self._inbox = inbox
        self._peer: CanPairBus | None = None
        self._open = True
        self._fd = bool(fd)
        self.channel_id = channel
        self.channel_info = f"in-process CAN{' FD' if fd else ''} pair {channel!r}"
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        super().__init__(channel=channel, **kwargs)

    def _check_open(self) -> None:
        if not self._open:
            raise can.CanOperationError("cannot operate on a closed bus")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_open()
        try:
            return self._inbox.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Hand ``msg`` to the peer (``timeout`` is accepted for the API: the pair never
        blocks). Raises :class:`can.CanOperationError` on a closed bus, or for a CAN FD frame
        on a classic pair."""
        self._check_open()
        if msg.is_fd and not self._fd:
            raise can.CanOperationError("CAN FD frame on a classic CAN bus pair")
        peer = self._peer
        if peer is None or not peer._open:
            return  # no node to receive it: lost, as on the virtual bus
        msg.timestamp = time.time()
        msg.channel = peer.channel_id
        msg.is_rx = True
        peer._inbox.put(msg)

    def shutdown(self) -> None:
        """Close this end; the peer keeps working (frames sent to this end are lost)."""
        if self._open:
            self._open = False
        super().shutdown()


def can_bus_pair(channel: str = "pair", fd: bool = False) -> tuple[CanPairBus, CanPairBus]:
    """Two buses, each receiving what the other sends (not its own frames).

    Parameters
    ----------
    channel : str
        Name of the link (both ends show it).
    fd : bool
        CAN FD frames allowed.

    Returns
    -------
    (CanPairBus, CanPairBus)
        The two ends; shut each down when done (both are context managers).
    """
    a = CanPairBus(queue.SimpleQueue(), channel, fd)
    b = CanPairBus(queue.SimpleQueue(), channel, fd)
    a._peer, b._peer = b, a
    return a, b
