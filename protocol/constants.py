"""Numbers defined by ASAM MCD-1 XCP 1.x: command codes, packet identifiers, error codes,
resource bits, communication-mode bits and checksum types."""

from __future__ import annotations

from enum import IntEnum, IntFlag

#: Packet identifier of a positive response (RES).
PID_RESPONSE = 0xFF
#: Packet identifier of an error packet (ERR).
PID_ERROR = 0xFE
#: Packet identifier of an event packet (EV).
PID_EVENT = 0xFD
#: Packet identifier of a service request packet (SERV).
PID_SERVICE = 0xFC


class Command(IntEnum):
    """Command codes (first byte of a command packet)."""

    CONNECT = 0xFF
    DISCONNECT = 0xFE
    GET_STATUS = 0xFD
    SYNCH = 0xFC
    GET_COMM_MODE_INFO = 0xFB
    GET_ID = 0xFA
    SET_REQUEST = 0xF9
    GET_SEED = 0xF8
    UNLOCK = 0xF7
    SET_MTA = 0xF6
    UPLOAD = 0xF5
    SHORT_UPLOAD = 0xF4
    BUILD_CHECKSUM = 0xF3
    TRANSPORT_LAYER_CMD = 0xF2
    USER_CMD = 0xF1
    DOWNLOAD = 0xF0
    DOWNLOAD_NEXT = 0xEF
    DOWNLOAD_MAX = 0xEE
    SHORT_DOWNLOAD = 0xED
    MODIFY_BITS = 0xEC
    SET_CAL_PAGE = 0xEB
    GET_CAL_PAGE = 0xEA
    GET_PAG_PROCESSOR_INFO = 0xE9
    GET_SEGMENT_INFO = 0xE8
    GET_PAGE_INFO = 0xE7
    SET_SEGMENT_MODE = 0xE6
    GET_SEGMENT_MODE = 0xE5
    COPY_CAL_PAGE = 0xE4
    PROGRAM_START = 0xD2
    PROGRAM_CLEAR = 0xD1
    PROGRAM = 0xD0
    PROGRAM_RESET = 0xCF
    GET_PGM_PROCESSOR_INFO = 0xCE
    GET_SECTOR_INFO = 0xCD
    PROGRAM_PREPARE = 0xCC
    PROGRAM_FORMAT = 0xCB
    PROGRAM_NEXT = 0xCA
    PROGRAM_MAX = 0xC9
    PROGRAM_VERIFY = 0xC8


class ErrorCode(IntEnum):
    """Standard error codes (second byte of an error packet)."""

    ERR_CMD_SYNCH = 0x00
    ERR_CMD_BUSY = 0x10
    ERR_DAQ_ACTIVE = 0x11
    ERR_PGM_ACTIVE = 0x12
    ERR_CMD_UNKNOWN = 0x20
    ERR_CMD_SYNTAX = 0x21
    ERR_OUT_OF_RANGE = 0x22
    ERR_WRITE_PROTECTED = 0x23
    ERR_ACCESS_DENIED = 0x24
    ERR_ACCESS_LOCKED = 0x25
    ERR_PAGE_NOT_VALID = 0x26
    ERR_MODE_NOT_VALID = 0x27
    ERR_SEGMENT_NOT_VALID = 0x28
    ERR_SEQUENCE = 0x29
    ERR_DAQ_CONFIG = 0x2A
    ERR_MEMORY_OVERFLOW = 0x30
    ERR_GENERIC = 0x31
    ERR_VERIFY = 0x32
    ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE = 0x33


#: One line per error code, for messages to the operator.
ERROR_DESCRIPTIONS: dict[int, str] = {
    ErrorCode.ERR_CMD_SYNCH: "command processor synchronisation",
    ErrorCode.ERR_CMD_BUSY: "command was not executed: the slave is busy",
    ErrorCode.ERR_DAQ_ACTIVE: "command rejected because DAQ is running",
    ErrorCode.ERR_PGM_ACTIVE: "command rejected because PGM is running",
    ErrorCode.ERR_CMD_UNKNOWN: "unknown or unsupported command",
    ErrorCode.ERR_CMD_SYNTAX: "command syntax invalid (wrong length or field)",
    ErrorCode.ERR_OUT_OF_RANGE: "command parameter(s) out of range",
    ErrorCode.ERR_WRITE_PROTECTED: "the memory location is write protected",
    ErrorCode.ERR_ACCESS_DENIED: "the memory location is not accessible",
    ErrorCode.ERR_ACCESS_LOCKED: "access denied, seed and key are required",
    ErrorCode.ERR_PAGE_NOT_VALID: "selected page not available",
    ErrorCode.ERR_MODE_NOT_VALID: "selected page mode not available",
    ErrorCode.ERR_SEGMENT_NOT_VALID: "selected segment not valid",
    ErrorCode.ERR_SEQUENCE: "sequence error",
    ErrorCode.ERR_DAQ_CONFIG: "DAQ configuration not valid",
    ErrorCode.ERR_MEMORY_OVERFLOW: "memory overflow error",
    ErrorCode.ERR_GENERIC: "generic error",
    ErrorCode.ERR_VERIFY: "the slave internal program verify routine detected an error",
    ErrorCode.ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE: "access to the resource is temporarily "
    "not possible",
}


def error_name(code: int) -> str:
    """Return ``ERR_*`` for a standard code, ``ERR_0xNN`` for an unknown one."""
    try:
        return ErrorCode(code).name
    except ValueError:
        return f"ERR_0x{code:02X}"


def command_name(code: int) -> str:
    """Return the command's standard name, ``CMD_0xNN`` for an unknown code."""
    try:
        return Command(code).name
    except ValueError:
        return f"CMD_0x{code:02X}"


class Resource(IntFlag):
    """Resource bits (CONNECT response RESOURCE, GET_SEED/UNLOCK protection status)."""

    CAL_PAG = 0x01
    DAQ = 0x04
    STIM = 0x08
    PGM = 0x10


class CommModeBasic(IntFlag):
    """COMM_MODE_BASIC bits of the CONNECT response."""

    BYTE_ORDER_MOTOROLA = 0x01
    ADDRESS_GRANULARITY_0 = 0x02
    ADDRESS_GRANULARITY_1 = 0x04
    SLAVE_BLOCK_MODE = 0x40
    OPTIONAL = 0x80


class CommModeOptional(IntFlag):
    """COMM_MODE_OPTIONAL bits of GET_COMM_MODE_INFO (and COMM_MODE_PGM of PROGRAM_START)."""

    MASTER_BLOCK_MODE = 0x01
    INTERLEAVED_MODE = 0x02
    SLAVE_BLOCK_MODE = 0x40


class CalPageMode(IntFlag):
    """Mode bits of SET_CAL_PAGE / GET_CAL_PAGE."""

    ECU = 0x01
    XCP = 0x02
    ALL = 0x80


class ChecksumType(IntEnum):
    """Checksum types of BUILD_CHECKSUM."""

    XCP_ADD_11 = 0x01
    XCP_ADD_12 = 0x02
    XCP_ADD_14 = 0x03
    XCP_ADD_22 = 0x04
    XCP_ADD_24 = 0x05
    XCP_ADD_44 = 0x06
    XCP_CRC_16 = 0x07
    XCP_CRC_16_CITT = 0x08
    XCP_CRC_32 = 0x09
    XCP_USER_DEFINED = 0xFF


class IdType(IntEnum):
    """Requested identification types of GET_ID."""

    ASCII = 0
    ASAM_MC2_FILENAME = 1
    ASAM_MC2_PATH = 2
    ASAM_MC2_URL = 3
    ASAM_MC2_UPLOAD = 4


#: Protocol layer version reported in CONNECT (major byte of XCP 1.x).
PROTOCOL_LAYER_VERSION = 0x01
#: Transport layer version reported in CONNECT.
TRANSPORT_LAYER_VERSION = 0x01
