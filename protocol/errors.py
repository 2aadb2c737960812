"""Exception hierarchy of the protocol package.

Every error the protocol package raises derives from :class:`XcpError`. A slave that answers
with an XCP error packet surfaces on the master as :class:`XcpResponseError` carrying the
standard ``ERR_*`` code; a board backend signals a refused access to the slave core with
:class:`XcpSlaveError`, which the core turns into the matching error packet.
"""

from __future__ import annotations


class XcpError(Exception):
    """Base class of every error raised by the protocol package.

    Parameters
    ----------
    message : str
        One line for the operator.
    code : int or None
        The standard XCP error code (ERR_*) when the slave answered with one.
    """

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


class XcpTimeoutError(XcpError):
    """No (complete) response arrived within the standard timeout, even after SYNCH recovery."""


class XcpLinkLostError(XcpTimeoutError):
    """The slave does not even answer SYNCH: the link is down or the slave disconnected.
    Nothing is repeated after it."""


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


class XcpPacketError(XcpError):
    """A packet is malformed: too short, wrong packet identifier, inconsistent fields."""


class XcpFramingError(XcpError):
    """A transport frame is malformed: bad length, checksum, counter, escape sequence."""


class XcpVerifyError(XcpError):
    """An end-to-end check failed: the slave's checksum differs from the host's."""


class XcpArgumentError(XcpError, ValueError):
    """The caller passed a bad argument (unknown item, value outside limits, read-only item)."""


class XcpSlaveError(XcpError):
    """Raised by a :class:`~protocol.slave_core.SlaveBackend` to refuse an access.

    The slave core answers the command with an error packet carrying ``code``.

    Parameters
    ----------
    code : int
        The standard error code to answer with, e.g. ``ErrorCode.ERR_WRITE_PROTECTED``.
    message : str
        What was refused, for the board's log.
    """

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message, code)
