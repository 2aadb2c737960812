"""Exception hierarchy of the protocol package.

Every error the package raises derives from :class:`ProtocolError`, in one of two branches
that say whose fault it is:

* :class:`XcpError` -- the link or the board: no answer (:class:`XcpTimeoutError`, also a
  :class:`TimeoutError`), the link gone (:class:`XcpLinkLostError`, also a
  :class:`ConnectionError`), a port that cannot be opened (:class:`XcpTransportError`, also a
  :class:`ConnectionError`), a refusal (:class:`XcpResponseError` with the standard
  ``ERR_*`` code), a malformed packet or frame, a failed end-to-end check;
* :class:`DataError` (also a :class:`ValueError`) -- the data or the arguments: a bad
  argument (:class:`XcpArgumentError`), and, defined beside the data they guard, a bad
  coefficient image (``protocol.image.ImageError``), a controller outside the DSP format
  (``protocol.dsp_format.FormatError``), an unknown item or a value that does not fit it
  (``protocol.memory_map.MemoryMapError``), an A2L file (``protocol.a2l.A2lError``).

A board backend refuses an access with :class:`XcpSlaveError`; the slave core turns it into
the matching error packet, which the master raises as :class:`XcpResponseError`.

Every class takes ``(message, code=None)`` in that order; ``code`` is the standard XCP error
code when there is one.
"""

from __future__ import annotations

from protocol.constants import PID_ERROR

__all__ = [
    "ProtocolError",
    "XcpError",
    "XcpTimeoutError",
    "XcpLinkLostError",
    "XcpTransportError",
    "XcpResponseError",
    "XcpPacketError",
    "XcpFramingError",
    "XcpVerifyError",
    "XcpSlaveError",
    "DataError",
    "XcpArgumentError",
]


class ProtocolError(Exception):
    """Base class of every error raised by the protocol package.

    Parameters
    ----------
    message : str
        One line for the operator.
    code : int or None
        The standard XCP error code (ERR_*) when there is one.
    """

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


# -- the link or the board ---------------------------------------------------------------------
class XcpError(ProtocolError):
    """The link or the board failed: no answer, a refusal, a malformed packet, a mismatch."""


class XcpTimeoutError(XcpError, TimeoutError):
    """No (complete) response arrived within the standard timeout, even after SYNCH recovery."""


class XcpLinkLostError(XcpTimeoutError, ConnectionError):
    """The slave does not even answer SYNCH: the link is down or the slave disconnected.
    Nothing is repeated after it."""


class XcpTransportError(XcpError, ConnectionError):
    """The transport cannot be opened: a serial device or URL that does not exist or is busy."""


class XcpResponseError(XcpError):
    """The slave answered a command with an XCP error packet (PID 0xFE).

    Parameters
    ----------
    message : str
        One line for the operator.
    code : int
        The standard error code (``ERR_*``).
    command : int or None
        The command code the slave refused.
    payload : bytes
        The bytes of the error packet after the error code (some errors carry data, e.g. the
        expected element count of ERR_SEQUENCE or the maximum block of BUILD_CHECKSUM).
    """

    def __init__(
        self, message: str, code: int, command: int | None = None, payload: bytes = b""
    ) -> None:
        super().__init__(message, code)
        self.command = command
        self.payload = payload

    @property
    def packet(self) -> bytes:
        """The whole error packet: PID, code, payload (for the layouts of protocol.packets)."""
        return bytes([PID_ERROR, int(self.code or 0) & 0xFF]) + self.payload


class XcpPacketError(XcpError):
    """A packet is malformed: too short, wrong packet identifier, inconsistent fields."""


class XcpFramingError(XcpError):
    """A transport frame is malformed: bad length, checksum, counter, escape sequence."""


class XcpVerifyError(XcpError):
    """An end-to-end check failed: the slave's checksum differs from the host's."""


class XcpSlaveError(XcpError):
    """Raised by a :class:`~protocol.slave_core.SlaveBackend` to refuse an access.

    The slave core answers the command with an error packet carrying ``code``.

    Parameters
    ----------
    message : str
        What was refused, for the board's log.
    code : int
        The standard error code to answer with, e.g. ``ErrorCode.ERR_WRITE_PROTECTED``.

    Raises
    ------
    TypeError
        If ``code`` is not an integer (the arguments given in the old order, code first).
    """

    def __init__(self, message: str, code: int) -> None:
        if isinstance(code, bool) or not isinstance(code, int):
            raise TypeError(f"XcpSlaveError(message, code): code must be an ERR_* integer, "
                            f"got {code!r}")
        super().__init__(message, code)


# -- the data or the arguments -----------------------------------------------------------------
class DataError(ProtocolError, ValueError):
    """Bad data or a bad argument, not a link failure: an image, a DSP format, a memory map
    or its values, an A2L file, an argument of the protocol API."""


class XcpArgumentError(DataError):
    """The caller passed a bad argument (a field out of range, a bad length, a read-only item,
    a bad transport option)."""
