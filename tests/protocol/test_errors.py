"""The protocol package's error tree: whose fault an error is decides how it is caught and the
exit code the bench gives it, so a bad file must never look like a dead link."""

import pytest

from protocol import (
    DataError,
    ProtocolError,
    XcpArgumentError,
    XcpError,
    XcpLinkLostError,
    XcpResponseError,
    XcpSlaveError,
    XcpTimeoutError,
    XcpTransportError,
)
from protocol.a2l import A2lError, read_a2l
from protocol.constants import ErrorCode
from protocol.dsp_format import FormatError
from protocol.image import ImageError, unpack
from protocol.memory_map import BOARD_MAP, MemoryMapError


@pytest.mark.parametrize("cls", [ImageError, FormatError, A2lError, MemoryMapError,
                                 XcpArgumentError])
def test_data_errors_are_value_errors_not_link_errors(cls):
    assert issubclass(cls, DataError) and issubclass(cls, ValueError)
    assert issubclass(cls, ProtocolError) and not issubclass(cls, XcpError)


def test_what_the_data_modules_raise_is_caught_as_a_value_error():
    with pytest.raises(ValueError, match="not a coefficient image"):
        unpack(b"JUNK" + bytes(200))
    with pytest.raises(ValueError, match="never closed"):
        read_a2l("/begin PROJECT p \"\"")
    with pytest.raises(ValueError, match="outside"):
        BOARD_MAP.item("rpm").encode(-5)


def test_link_errors_carry_the_builtin_kind():
    assert issubclass(XcpTimeoutError, TimeoutError) and issubclass(XcpTimeoutError, XcpError)
    lost = XcpLinkLostError("the slave does not answer SYNCH")
    assert isinstance(lost, ConnectionError) and isinstance(lost, TimeoutError)
    assert str(lost) == "the slave does not answer SYNCH" and lost.code is None
    assert issubclass(XcpTransportError, ConnectionError)


def test_every_error_takes_message_then_code():
    for cls in (XcpError, XcpTimeoutError, XcpSlaveError, DataError):
        exc = cls("what went wrong", ErrorCode.ERR_GENERIC)
        assert str(exc) == "what went wrong" and exc.code == ErrorCode.ERR_GENERIC
    refused = XcpResponseError("refused", ErrorCode.ERR_OUT_OF_RANGE, 0xF3, b"\x00\x00\x10\x00")
    assert refused.packet == bytes([0xFE, 0x22, 0x00, 0x00, 0x10, 0x00])


def test_a_slave_error_given_in_the_old_order_is_refused_at_once():
    with pytest.raises(TypeError, match="code must be an ERR_"):
        XcpSlaveError(ErrorCode.ERR_WRITE_PROTECTED, "read only")  # type: ignore[arg-type]
