"""ASAM XCP link to a fine seek DSP board: packet codec, transports, master and slave cores,
the board's memory map and its A2L export, and the coefficient image format.

This package imports nothing else of fineseek's. The transports (python-can, pyserial) are
imported on first use: ``protocol.CanTransport``, ``protocol.SerialTransport`` ...
"""

from __future__ import annotations

import importlib
from typing import Any

from protocol.constants import (
    CalPageMode,
    ChecksumType,
    Command,
    ErrorCode,
    IdType,
    Resource,
)
from protocol.errors import (
    DataError,
    ProtocolError,
    XcpArgumentError,
    XcpError,
    XcpFramingError,
    XcpLinkLostError,
    XcpPacketError,
    XcpResponseError,
    XcpSlaveError,
    XcpTimeoutError,
    XcpTransportError,
    XcpVerifyError,
)
from protocol.master import Master, Timeouts
from protocol.seed_key import KeyFunction, default_key_function, hmac_key_function
from protocol.slave_core import SlaveBackend, SlaveConfig, XcpSlave
from protocol.transport import SlaveServer, Transport, serve
from protocol.wire_time import WirePacer, WireTimeModel

_LAZY = {
    "CanIds": "protocol.can_transport",
    "CanTransport": "protocol.can_transport",
    "serve_can": "protocol.can_transport",
    "SxiFraming": "protocol.sxi",
    "SerialTransport": "protocol.sxi",
    "serve_serial": "protocol.sxi",
}

__all__ = [
    "CalPageMode",
    "ChecksumType",
    "Command",
    "ErrorCode",
    "IdType",
    "Resource",
    "DataError",
    "ProtocolError",
    "XcpArgumentError",
    "XcpError",
    "XcpFramingError",
    "XcpLinkLostError",
    "XcpPacketError",
    "XcpResponseError",
    "XcpSlaveError",
    "XcpTimeoutError",
    "XcpTransportError",
    "XcpVerifyError",
    "Master",
    "Timeouts",
    "KeyFunction",
    "default_key_function",
    "hmac_key_function",
    "SlaveBackend",
    "SlaveConfig",
    "XcpSlave",
    "SlaveServer",
    "Transport",
    "serve",
    "WirePacer",
    "WireTimeModel",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'protocol' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
