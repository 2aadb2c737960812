"""A pseudo-terminal for the emulated board's serial link: the board serves the pty's
controlling side, the bench opens the other side's path (``/dev/pts/N``) like any serial port.

Only on POSIX systems (``os.openpty``).
"""

from __future__ import annotations

import fcntl
import os
import select
import struct
import termios
import tty

from emulator.errors import EmulatorError


class PtyPort:
    """The controlling side of a new pty, with the small pyserial-like interface the SxI
    transport uses (``read``, ``write``, ``timeout``, ``in_waiting``, ``close``, ``name``).

    The other side is put in raw mode (no echo, no line editing, no newline translation) and
    kept open, so the link survives the bench closing and reopening its end.

    Raises
    ------
    EmulatorError
        If the system cannot create a pty.
    """

    def __init__(self) -> None:
        try:
            self._fd, self._peer = os.openpty()
        except (AttributeError, OSError) as exc:
            raise EmulatorError(f"cannot create a pseudo-terminal: {exc}") from exc
        tty.setraw(self._peer)
        tty.setraw(self._fd)
        self.name = os.ttyname(self._peer)
        self.timeout: float | None = 0.01
        self._closed = False

    @property
    def in_waiting(self) -> int:
        """Bytes ready to read."""
        buf = fcntl.ioctl(self._fd, termios.FIONREAD, struct.pack("i", 0))
        return struct.unpack("i", buf)[0]

    def read(self, n: int = 1) -> bytes:
        """Up to ``n`` bytes, waiting at most ``timeout`` seconds for the first."""
        ready, _, _ = select.select([self._fd], [], [], self.timeout)
        if not ready:
            return b""
        try:
            return os.read(self._fd, max(1, n))
        except OSError:  # the peer side hung up: nothing to read
            return b""

    def write(self, data: bytes) -> int:
        """Write all of ``data``; returns its length."""
        view = memoryview(bytes(data))
        while view:
            _, ready, _ = select.select([], [self._fd], [], 1.0)
            if not ready:
                raise EmulatorError(f"pty {self.name}: nobody reads the other side")
            n = os.write(self._fd, view)
            view = view[n:]
        return len(data)

    def close(self) -> None:
        """Close both sides."""
        if not self._closed:
            self._closed = True
            os.close(self._fd)
            os.close(self._peer)
