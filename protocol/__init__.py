"""ASAM XCP link to a fine seek DSP board: packet codec, transports, master and slave cores,
the board's memory map and its A2L export, and the coefficient image format.

This package imports nothing else of fineseek's.
"""

from protocol.errors import XcpError

__all__ = ["XcpError"]
