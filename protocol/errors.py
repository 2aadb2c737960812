"""Exception hierarchy of the protocol package."""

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
