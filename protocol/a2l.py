"""ASAM MCD-2 MC (A2L) export of a :class:`~protocol.memory_map.MemoryMap`, and a reader for
the subset it writes.

:func:`write_a2l` describes the board so that a standard XCP tool can load it: MOD_PAR with a
MEMORY_SEGMENT per segment (the calibration segment with its two pages and BUILD_CHECKSUM
type), MOD_COMMON (Intel byte order, natural alignment), one CHARACTERISTIC per writable
parameter, per calibration-page field (the coefficient table as a 5 x sections VAL_BLK) and
per identification constant (read only), one MEASUREMENT per status value, boot-record field
and the capture buffer, COMPU_METHODs per unit and COMPU_VTABs for enumerations, and IF_DATA
XCP with the protocol layer, PAG, PGM (flash sectors), XCP_ON_CAN and XCP_ON_SxI. The A2ML
block declares the subset of the standard's XCP A2ML these IF_DATA blocks use, so parsers
that check IF_DATA against A2ML accept them.

:func:`read_a2l` returns the CHARACTERISTICs and MEASUREMENTs of such a file with their
addresses and types (enough to check an export, or to look at a vendor's file).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from protocol.errors import DataError, XcpArgumentError
from protocol.memory_map import BOARD_MAP, Item, MemoryMap, Segment

ASAP2_VERSION = (1, 71)
XCP_VERSION = 0x0100


class A2lError(DataError):
    """An A2L file cannot be written from, or read into, the form asked for."""


@dataclass(frozen=True)
class LinkDescription:
    """The link parameters the IF_DATA XCP blocks announce (defaults: the emulated board's).

    Attributes
    ----------
    can_id_master, can_id_slave : int
        CAN identifiers master->slave and slave->master (bit 31 set: 29-bit identifier,
        as the standard writes extended identifiers).
    can_bitrate : int
        Arbitration bit rate, bit/s.
    can_fd_data_bitrate : int or None
        Data-phase bit rate of CAN FD, bit/s; None for classic CAN.
    can_max_dlc : int
        Largest CAN FD frame, bytes (8 for classic CAN).
    sxi_baudrate : int
        SxI baud rate, bit/s.
    sxi_header : str
        SxI header variant (standard enum name), default 16-bit LEN + 16-bit CTR.
    sxi_checksum : str
        SxI checksum variant (standard enum name), default 16-bit checksum.
    max_cto_can, max_cto_sxi : int
        MAX_CTO (= MAX_DTO) on CAN (8, or ``can_max_dlc`` for CAN FD) and on SxI, bytes.
    timeouts_ms : tuple of 7 int
        The standard's timeouts t1..t7, ms.
    max_bs : int
        Master block size, packets.
    min_st_100us : int
        Separation time between master block packets, 100 us.
    checksum_type : str
        BUILD_CHECKSUM type of the calibration segment (standard name, e.g. ``XCP_CRC_32``).
    max_dto_can, max_dto_sxi : int or None
        MAX_DTO on CAN and SxI (None: = MAX_CTO).
    can_sample_point, can_fd_sample_point : int or None
        Sample points, % of the bit (written and read, not applied to an adapter).
    sxi_parity, sxi_stop_bits : str
        ``PARITY_NONE``/``PARITY_ODD``/``PARITY_EVEN``, ``ONE_STOP_BIT``/``TWO_STOP_BITS``.
    sxi_sync_esc : tuple of 2 int or None
        SYNC and ESC bytes of the FRAMING block (None: no SYNC/ESC framing).
    """

    can_id_master: int = 0x7F0
    can_id_slave: int = 0x7F1
    can_bitrate: int = 1_000_000
    can_fd_data_bitrate: int | None = None
    can_max_dlc: int = 8
    sxi_baudrate: int = 921_600
    sxi_header: str = "HEADER_LEN_CTR_WORD"
    sxi_checksum: str = "CHECKSUM_WORD"
    max_cto_can: int = 8
    max_cto_sxi: int = 255
    timeouts_ms: tuple[int, int, int, int, int, int, int] = (1000, 1000, 1000, 2000, 1000,
                                                             1000, 2000)
    max_bs: int = 255
    min_st_100us: int = 0
    checksum_type: str = "XCP_CRC_32"
    max_dto_can: int | None = None
    max_dto_sxi: int | None = None
    can_sample_point: int | None = None
    can_fd_sample_point: int | None = None
    sxi_parity: str = "PARITY_NONE"
    sxi_stop_bits: str = "ONE_STOP_BIT"
    sxi_sync_esc: tuple[int, int] | None = None

    def validate(self) -> None:
        """Raise :class:`~protocol.errors.XcpArgumentError` naming the first parameter a
        link cannot have (an identifier out of range, MAX_CTO, a bit rate, a framing name,
        a checksum type)."""
        from protocol.checksum import parse_type

        for name in ("can_id_master", "can_id_slave"):
            value = getattr(self, name)
            ext = bool(value & 0x8000_0000)
            raw = value & 0x7FFF_FFFF
            if value < 0 or raw > (0x1FFFFFFF if ext else 0x7FF):
                raise XcpArgumentError(
                    f"{name} 0x{value:X} is not an {'29' if ext else '11'}-bit CAN identifier"
                    + ("" if ext else " (bit 31 marks an extended one)"))
        if bool(self.can_id_master & 0x8000_0000) != bool(self.can_id_slave & 0x8000_0000):
            raise XcpArgumentError("CAN_ID_MASTER and CAN_ID_SLAVE must both be 11-bit or "
                                   "both extended")
        for name in ("can_bitrate", "sxi_baudrate") + (
                ("can_fd_data_bitrate",) if self.can_fd_data_bitrate is not None else ()):
            if not getattr(self, name) > 0:
                raise XcpArgumentError(f"{name} {getattr(self, name)} is not a positive rate")
        top = self.can_max_dlc if self.can_fd_data_bitrate is not None else 8
        if not 8 <= self.max_cto_can <= top:
            raise XcpArgumentError(f"MAX_CTO {self.max_cto_can} on CAN: 8 .. {top}")
        if not 8 <= self.max_cto_sxi <= 255:
            raise XcpArgumentError(f"MAX_CTO {self.max_cto_sxi} on SxI: 8 .. 255")
        self.framing()
        parse_type(self.checksum_type)

    def can_ids(self):
        """The :class:`~protocol.can_transport.CanIds` of the identifiers (bit 31: 29-bit)."""
        from protocol.can_transport import CanIds

        ext = bool(self.can_id_master & 0x8000_0000)
        return CanIds(self.can_id_master & 0x1FFF_FFFF, self.can_id_slave & 0x1FFF_FFFF,
                      extended=ext)

    def framing(self):
        """The :class:`~protocol.sxi.SxiFraming` of the SxI header, checksum and FRAMING."""
        from protocol.sxi import SxiFraming

        headers = {f"HEADER_{k.upper()}": k for k in ("len_byte", "len_ctr_byte",
                   "len_fill_byte", "len_word", "len_ctr_word", "len_fill_word")}
        checks = {"NO_CHECKSUM": "none", "CHECKSUM_BYTE": "byte", "CHECKSUM_WORD": "word"}
        if self.sxi_header not in headers or self.sxi_checksum not in checks:
            raise XcpArgumentError(f"SxI framing {self.sxi_header} {self.sxi_checksum}: one "
                                   f"of {', '.join(headers)} and {', '.join(checks)}")
        kw: dict = {}
        if self.sxi_sync_esc is not None:
            kw = dict(sync_esc=True, sync=self.sxi_sync_esc[0], esc=self.sxi_sync_esc[1])
        return SxiFraming(header=headers[self.sxi_header], checksum=checks[self.sxi_checksum],
                          **kw)

    @property
    def serial_options(self) -> dict:
        """pyserial's parity and stop bits."""
        parity = {"PARITY_NONE": "N", "PARITY_ODD": "O", "PARITY_EVEN": "E"}
        stop = {"ONE_STOP_BIT": 1, "TWO_STOP_BITS": 2}
        return {"parity": parity.get(self.sxi_parity, "N"),
                "stopbits": stop.get(self.sxi_stop_bits, 1)}


#: the commands the emulated board's XCP slave implements (standard OPTIONAL_CMD names)
SUPPORTED_OPTIONAL = (
    "GET_COMM_MODE_INFO", "GET_ID", "GET_SEED", "UNLOCK", "SET_MTA", "UPLOAD", "SHORT_UPLOAD",
    "BUILD_CHECKSUM", "DOWNLOAD", "DOWNLOAD_NEXT", "DOWNLOAD_MAX", "SHORT_DOWNLOAD",
    "SET_CAL_PAGE", "GET_CAL_PAGE", "COPY_CAL_PAGE", "PROGRAM_START", "PROGRAM_CLEAR",
    "PROGRAM", "PROGRAM_RESET", "PROGRAM_NEXT",
)
_OPTIONAL_CODES = {
    "GET_COMM_MODE_INFO": 0xFB, "GET_ID": 0xFA, "GET_SEED": 0xF8, "UNLOCK": 0xF7,
    "SET_MTA": 0xF6, "UPLOAD": 0xF5, "SHORT_UPLOAD": 0xF4, "BUILD_CHECKSUM": 0xF3,
    "USER_CMD": 0xF1, "DOWNLOAD": 0xF0, "DOWNLOAD_NEXT": 0xEF, "DOWNLOAD_MAX": 0xEE,
    "SHORT_DOWNLOAD": 0xED, "SET_CAL_PAGE": 0xEB, "GET_CAL_PAGE": 0xEA, "COPY_CAL_PAGE": 0xE4,
    "PROGRAM_START": 0xD2, "PROGRAM_CLEAR": 0xD1, "PROGRAM": 0xD0, "PROGRAM_RESET": 0xCF,
    "PROGRAM_NEXT": 0xCA,
}

_A2L_TYPE = {
    "u1": "UBYTE", "i1": "SBYTE", "u2": "UWORD", "i2": "SWORD", "u4": "ULONG", "i4": "SLONG",
    "u8": "A_UINT64", "i8": "A_INT64", "f4": "FLOAT32_IEEE", "f8": "FLOAT64_IEEE",
}
_NUMPY_TYPE = {v: k for k, v in _A2L_TYPE.items()}


def _a2l_type(item: Item) -> str:
    dt = np.dtype(item.dtype)
    if dt.kind == "S":
        return "UBYTE"
    return _A2L_TYPE[f"{dt.kind}{dt.itemsize}"]


def _q(text: str) -> str:
    """An A2L string literal."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _num(x: float) -> str:
    return f"{x:.17g}" if not float(x).is_integer() else str(int(x))


def _unit_method(unit: str) -> str:
    return "CM_" + (re.sub(r"[^A-Za-z0-9]", "_", unit) if unit else "raw")


def _a2ml() -> str:
    """The subset of the standard XCP A2ML that the IF_DATA blocks below use."""
    optional = ",\n".join(f'          "{n}" = {c}' for n, c in _OPTIONAL_CODES.items())
    return f"""    /begin A2ML
      struct Protocol_Layer {{
        uint;  /* XCP protocol layer version */
        uint; uint; uint; uint; uint; uint; uint;  /* T1..T7, ms */
        uchar;  /* MAX_CTO */
        uint;   /* MAX_DTO */
        enum {{ "BYTE_ORDER_MSB_LAST" = 0, "BYTE_ORDER_MSB_FIRST" = 1 }};
        enum {{ "ADDRESS_GRANULARITY_BYTE" = 1, "ADDRESS_GRANULARITY_WORD" = 2,
               "ADDRESS_GRANULARITY_DWORD" = 4 }};
        taggedstruct {{
          ("OPTIONAL_CMD" enum {{
{optional}
          }})*;
          "COMMUNICATION_MODE_SUPPORTED" taggedunion {{
            "BLOCK" taggedstruct {{
              "SLAVE";
              "MASTER" struct {{ uchar; uchar; }};  /* MAX_BS, MIN_ST */
            }};
            "INTERLEAVED" uchar;
          }};
          "SEED_AND_KEY_EXTERNAL_FUNCTION" char[256];
        }};
      }};
      struct Segment {{
        uchar; uchar; uchar; uchar; uchar;  /* number, pages, extension, compression, encryption */
        taggedstruct {{
          block "CHECKSUM" struct {{
            enum {{ "XCP_ADD_11" = 1, "XCP_ADD_12" = 2, "XCP_ADD_14" = 3, "XCP_ADD_22" = 4,
                   "XCP_ADD_24" = 5, "XCP_ADD_44" = 6, "XCP_CRC_16" = 7,
                   "XCP_CRC_16_CITT" = 8, "XCP_CRC_32" = 9, "XCP_USER_DEFINED" = 255 }};
            taggedstruct {{
              "MAX_BLOCK_SIZE" ulong;
              "EXTERNAL_FUNCTION" char[256];
              "MTA_BLOCK_SIZE_ALIGN" uint;
            }};
          }};
          "DEFAULT_PAGE_NUMBER" uchar;
          (block "PAGE" struct {{
            uchar;
            enum {{ "ECU_ACCESS_NOT_ALLOWED" = 0, "ECU_ACCESS_WITHOUT_XCP_ONLY" = 1,
                   "ECU_ACCESS_WITH_XCP_ONLY" = 2, "ECU_ACCESS_DONT_CARE" = 3 }};
            enum {{ "XCP_READ_ACCESS_NOT_ALLOWED" = 0, "XCP_READ_ACCESS_WITHOUT_ECU_ONLY" = 1,
                   "XCP_READ_ACCESS_WITH_ECU_ONLY" = 2, "XCP_READ_ACCESS_DONT_CARE" = 3 }};
            enum {{ "XCP_WRITE_ACCESS_NOT_ALLOWED" = 0, "XCP_WRITE_ACCESS_WITHOUT_ECU_ONLY" = 1,
                   "XCP_WRITE_ACCESS_WITH_ECU_ONLY" = 2, "XCP_WRITE_ACCESS_DONT_CARE" = 3 }};
            taggedstruct {{ "INIT_SEGMENT" uchar; }};
          }})*;
        }};
      }};
      struct Pag {{
        uchar;  /* MAX_SEGMENTS */
        taggedstruct {{ "FREEZE_SUPPORTED"; }};
      }};
      struct Pgm {{
        enum {{ "PGM_MODE_ABSOLUTE" = 1, "PGM_MODE_FUNCTIONAL" = 2,
               "PGM_MODE_ABSOLUTE_AND_FUNCTIONAL" = 3 }};
        uchar;  /* MAX_SECTORS */
        uchar;  /* MAX_CTO_PGM */
        taggedstruct {{
          (block "SECTOR" struct {{
            char[101]; uchar; ulong; ulong; uchar; uchar; uchar;
          }})*;
          "COMMUNICATION_MODE_SUPPORTED" taggedunion {{
            "BLOCK" taggedstruct {{
              "SLAVE";
              "MASTER" struct {{ uchar; uchar; }};
            }};
            "INTERLEAVED" uchar;
          }};
        }};
      }};
      taggedstruct Common_Parameters {{
        block "PROTOCOL_LAYER" struct Protocol_Layer;
        block "SEGMENT" struct Segment;
        block "PAG" struct Pag;
        block "PGM" struct Pgm;
      }};
      struct CAN_Parameters {{
        uint;  /* XCP on CAN version */
        taggedstruct {{
          "CAN_ID_BROADCAST" ulong;
          "CAN_ID_MASTER" ulong;
          "CAN_ID_SLAVE" ulong;
          "BAUDRATE" ulong;
          "SAMPLE_POINT" uchar;
          "MAX_DLC_REQUIRED";
          block "CAN_FD" struct {{
            taggedstruct {{
              "MAX_DLC" uint;
              "CAN_FD_DATA_TRANSFER_BAUDRATE" ulong;
              "SAMPLE_POINT" uchar;
              "MAX_DLC_REQUIRED";
            }};
          }};
        }};
      }};
      struct SxI_Parameters {{
        uint;   /* XCP on SxI version */
        ulong;  /* baud rate, Hz */
        taggedstruct {{
          "ASYNCH_FULL_DUPLEX_MODE" struct {{
            enum {{ "PARITY_NONE" = 0, "PARITY_ODD" = 1, "PARITY_EVEN" = 2 }};
            enum {{ "ONE_STOP_BIT" = 1, "TWO_STOP_BITS" = 2 }};
            taggedstruct {{ block "FRAMING" struct {{ uchar; uchar; }}; }};
          }};
        }};
        enum {{ "HEADER_LEN_BYTE" = 0, "HEADER_LEN_CTR_BYTE" = 1, "HEADER_LEN_FILL_BYTE" = 2,
               "HEADER_LEN_WORD" = 3, "HEADER_LEN_CTR_WORD" = 4, "HEADER_LEN_FILL_WORD" = 5 }};
        enum {{ "NO_CHECKSUM" = 0, "CHECKSUM_BYTE" = 1, "CHECKSUM_WORD" = 2 }};
      }};
      block "IF_DATA" taggedunion if_data {{
        "XCP" struct {{
          taggedstruct Common_Parameters;
          taggedstruct {{
            block "XCP_ON_CAN" struct {{
              struct CAN_Parameters;
              taggedstruct Common_Parameters;
            }};
            block "XCP_ON_SxI" struct {{
              struct SxI_Parameters;
              taggedstruct Common_Parameters;
            }};
          }};
        }};
      }};
    /end A2ML
"""


def _protocol_layer(link: LinkDescription, max_cto: int, indent: str,
                    max_dto: int | None = None) -> str:
    t = " ".join(str(int(x)) for x in link.timeouts_ms)
    cmds = "\n".join(f"{indent}  OPTIONAL_CMD {c}" for c in SUPPORTED_OPTIONAL)
    return (f"{indent}/begin PROTOCOL_LAYER 0x{XCP_VERSION:04X} {t} {max_cto}"
            f" {max_dto or max_cto}"
            f" BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE\n{cmds}\n"
            f"{indent}  COMMUNICATION_MODE_SUPPORTED BLOCK SLAVE MASTER {link.max_bs}"
            f" {link.min_st_100us}\n{indent}/end PROTOCOL_LAYER\n")


def _module_if_data(mmap: MemoryMap, link: LinkDescription) -> str:
    flash = [s for s in mmap.segments if s.kind == "FLASH"]
    sectors = "".join(
        f'        /begin SECTOR {_q(s.name)} {n} 0x{s.address:X} 0x{s.size:X} 0 0 0'
        f" /end SECTOR\n" for n, s in enumerate(flash))
    cal_segments = sum(1 for s in mmap.segments if s.cal_segment is not None)
    can_fd = ""
    if link.can_fd_data_bitrate is not None:
        sp = (f" SAMPLE_POINT {link.can_fd_sample_point}" if link.can_fd_sample_point
              else "")
        can_fd = (f"        /begin CAN_FD MAX_DLC {link.can_max_dlc}"
                  f" CAN_FD_DATA_TRANSFER_BAUDRATE {link.can_fd_data_bitrate}{sp} /end CAN_FD\n")
    return (
        "    /begin IF_DATA XCP\n"
        + _protocol_layer(link, link.max_cto_can, "      ", link.max_dto_can)
        + f"      /begin PAG {cal_segments} /end PAG\n"
        + f"      /begin PGM PGM_MODE_ABSOLUTE {len(flash)} {link.max_cto_can}\n{sectors}"
        + f"        COMMUNICATION_MODE_SUPPORTED BLOCK SLAVE MASTER {link.max_bs}"
          f" {link.min_st_100us}\n      /end PGM\n"
        + f"      /begin XCP_ON_CAN 0x{XCP_VERSION:04X}\n"
          f"        CAN_ID_MASTER 0x{link.can_id_master:X}\n"
          f"        CAN_ID_SLAVE 0x{link.can_id_slave:X}\n"
          f"        BAUDRATE {link.can_bitrate}\n"
          + (f"        SAMPLE_POINT {link.can_sample_point}\n" if link.can_sample_point else "")
          + can_fd
          + "      /end XCP_ON_CAN\n"
        + f"      /begin XCP_ON_SxI 0x{XCP_VERSION:04X} {link.sxi_baudrate}"
          f" ASYNCH_FULL_DUPLEX_MODE {link.sxi_parity} {link.sxi_stop_bits}"
          + (f" /begin FRAMING 0x{link.sxi_sync_esc[0]:02X} 0x{link.sxi_sync_esc[1]:02X}"
             " /end FRAMING" if link.sxi_sync_esc else "")
          + f" {link.sxi_header} {link.sxi_checksum}\n"
        + _protocol_layer(link, link.max_cto_sxi, "        ", link.max_dto_sxi)
        + "      /end XCP_ON_SxI\n"
        + "    /end IF_DATA\n")


def _memory_segment(seg: Segment, checksum_type: str = "XCP_CRC_32") -> str:
    prg = "VARIABLES" if (seg.kind == "RAM" and seg.access == "R") else "DATA"
    mem = {"ROM": "ROM", "RAM": "RAM", "FLASH": "FLASH"}[seg.kind]
    head = (f"      /begin MEMORY_SEGMENT {seg.name} {_q(seg.description)} {prg} {mem} INTERN"
            f" 0x{seg.address:X} 0x{seg.size:X} -1 -1 -1 -1 -1\n")
    if seg.cal_segment is None:
        return head + "      /end MEMORY_SEGMENT\n"
    return (head
            + "        /begin IF_DATA XCP\n"
            + f"          /begin SEGMENT {seg.cal_segment} 2 0 0 0\n"
            + f"            /begin CHECKSUM {checksum_type} MAX_BLOCK_SIZE 0x1000000"
              " /end CHECKSUM\n"
            + "            DEFAULT_PAGE_NUMBER 0\n"
            + "            /begin PAGE 0 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE"
              " XCP_WRITE_ACCESS_DONT_CARE /end PAGE\n"
            + "            /begin PAGE 1 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE"
              " XCP_WRITE_ACCESS_NOT_ALLOWED /end PAGE\n"
            + "          /end SEGMENT\n"
            + "        /end IF_DATA\n"
            + "      /end MEMORY_SEGMENT\n")


def _is_characteristic(item: Item, mmap: MemoryMap) -> bool:
    return item.writable or mmap.segment(item.page).kind == "ROM"


def _matrix_dim(count: int, first: int | None = None) -> str:
    """MATRIX_DIM values (each <= 65535, the A2L uint) whose product is ``count``."""
    dims = [] if first is None else [first]
    rest = count if first is None else count // first
    while rest > 0xFFFF:
        d = next(d for d in range(0xFFFF, 1, -1) if rest % d == 0)
        dims.append(d)
        rest //= d
    dims.append(rest)
    return " ".join(str(d) for d in dims)


def _conversion(item: Item) -> str:
    if item.values or item.conversion is not None:
        return f"CM_{item.name}"
    return _unit_method(item.unit)


def _byte_order(item: Item) -> list[str]:
    return ["      BYTE_ORDER MSB_FIRST"] if np.dtype(item.dtype).byteorder == ">" else []


def _characteristic(item: Item) -> str:
    lines = [f"    /begin CHARACTERISTIC {item.name} {_q(item.description)}"]
    if item.is_string:
        lines.append(f"      ASCII 0x{item.address:X} RL_UBYTE 0 NO_COMPU_METHOD 0 255")
        lines.append(f"      NUMBER {item.size}")
    else:
        kind = "VALUE" if item.count == 1 else "VAL_BLK"
        rl = "RL_" + _a2l_type(item)
        lines.append(f"      {kind} 0x{item.address:X} {rl} 0 {_conversion(item)}"
                     f" {_num(item.minimum)} {_num(item.maximum)}")
        if item.count > 1:
            first = 5 if item.name == "cal_coefficients" else None
            lines.append(f"      MATRIX_DIM {_matrix_dim(item.count, first)}")
    lines += _byte_order(item)
    if not item.writable:
        lines.append("      READ_ONLY")
    if item.unit and not item.is_string:
        lines.append(f"      PHYS_UNIT {_q(item.unit)}")
    lines.append("    /end CHARACTERISTIC\n")
    return "\n".join(lines)


def _measurement(item: Item) -> str:
    lo, hi = (0, 255) if item.is_string else (item.minimum, item.maximum)
    conv = "NO_COMPU_METHOD" if item.is_string else _conversion(item)
    lines = [f"    /begin MEASUREMENT {item.name} {_q(item.description)}",
             f"      {_a2l_type(item)} {conv} 0 0 {_num(lo)} {_num(hi)}",
             f"      ECU_ADDRESS 0x{item.address:X}", *_byte_order(item)]
    n = item.size if item.is_string else item.count
    if n > 1:
        lines.append(f"      MATRIX_DIM {_matrix_dim(n)}")
    if item.unit and not item.is_string:
        lines.append(f"      PHYS_UNIT {_q(item.unit)}")
    lines.append("    /end MEASUREMENT\n")
    return "\n".join(lines)


def _compu(mmap: MemoryMap) -> str:
    out = []
    for it in mmap:
        conv = it.conversion
        if conv is None or it.values:
            continue
        (b, c), (e, f) = conv.num, conv.den
        what = _q(f"{it.name}: raw to {it.unit or 'value'}")
        out.append(f"    /begin COMPU_METHOD CM_{it.name} {what}"
                   f" RAT_FUNC \"%12.9\" {_q(it.unit)}\n"
                   f"      COEFFS 0 {_num(b)} {_num(c)} 0 {_num(e)} {_num(f)}\n"
                   "    /end COMPU_METHOD\n")
    for unit in sorted({it.unit for it in mmap if not it.values and not it.is_string}):
        what = _q("identity, " + (unit or "raw"))
        out.append(f"    /begin COMPU_METHOD {_unit_method(unit)} {what} IDENTICAL \"%12.9\""
                   f" {_q(unit)}\n    /end COMPU_METHOD\n")
    for it in mmap:
        if not it.values:
            continue
        out.append(f"    /begin COMPU_METHOD CM_{it.name} {_q(it.name + ' values')} TAB_VERB"
                   f" \"%3.0\" {_q(it.unit)}\n      COMPU_TAB_REF VT_{it.name}\n"
                   "    /end COMPU_METHOD\n")
        pairs = " ".join(f"{k} {_q(v)}" for k, v in sorted(it.values.items()))
        out.append(f"    /begin COMPU_VTAB VT_{it.name} {_q(it.description)} TAB_VERB"
                   f" {len(it.values)} {pairs}\n    /end COMPU_VTAB\n")
    return "".join(out)


def write_a2l(mmap: MemoryMap = BOARD_MAP, link: LinkDescription | None = None,
              project: str = "fineseek", module: str = "FS_BOARD") -> str:
    """The A2L text describing ``mmap`` on the link ``link``.

    Parameters
    ----------
    mmap : MemoryMap
        The board's memory map (default: the emulated board's).
    link : LinkDescription, optional
        CAN/SxI parameters for IF_DATA XCP (default: the emulated board's defaults).
    project, module : str
        A2L PROJECT and MODULE identifiers.

    Returns
    -------
    str
        The file's text (ASAP2_VERSION 1.71).
    """
    link = link or LinkDescription()
    for name in (project, module):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.]*", name):
            raise A2lError(f"{name!r} is not an A2L identifier")
    record_layouts = sorted({_a2l_type(it) for it in mmap} | {"UBYTE"})

    parts = [
        f"ASAP2_VERSION {ASAP2_VERSION[0]} {ASAP2_VERSION[1]}\n",
        f"/begin PROJECT {project} {_q('fine seek bench board')}\n",
        f"  /begin HEADER {_q('generated by fineseek from the memory map')}\n"
        f"    VERSION {_q(f'layout {mmap.version}')}\n  /end HEADER\n",
        f"  /begin MODULE {module} {_q('fine seek DSP board, XCP slave')}\n",
        _a2ml(),
        f"    /begin MOD_PAR {_q('memory map layout ' + str(mmap.version))}\n",
        f"      VERSION {_q(str(mmap.version))}\n",
        *(_memory_segment(s, link.checksum_type) for s in mmap.segments),
        "    /end MOD_PAR\n",
        f"    /begin MOD_COMMON {_q('Intel byte order, natural alignment')}\n"
        "      BYTE_ORDER MSB_LAST\n      ALIGNMENT_BYTE 1\n      ALIGNMENT_WORD 2\n"
        "      ALIGNMENT_LONG 4\n      ALIGNMENT_INT64 8\n      ALIGNMENT_FLOAT32_IEEE 4\n"
        "      ALIGNMENT_FLOAT64_IEEE 8\n    /end MOD_COMMON\n",
        _module_if_data(mmap, link),
        *(f"    /begin RECORD_LAYOUT RL_{t}\n      FNC_VALUES 1 {t} ROW_DIR DIRECT\n"
          "    /end RECORD_LAYOUT\n" for t in record_layouts),
        _compu(mmap),
        *(_characteristic(it) if _is_characteristic(it, mmap) else _measurement(it)
          for it in mmap),
        "  /end MODULE\n",
        "/end PROJECT\n",
    ]
    return "".join(parts)


# ----------------------------------------------------------------------------------------------
# Reading back


@dataclass
class A2lObject:
    """A CHARACTERISTIC or MEASUREMENT read from an A2L file.

    Attributes
    ----------
    kind : str
        ``'CHARACTERISTIC'`` or ``'MEASUREMENT'``.
    name, description : str
    address : int
    datatype : str
        A2L data type (``'UWORD'``, ``'FLOAT32_IEEE'``...); for CHARACTERISTICs, from the
        record layout's FNC_VALUES.
    count : int
        Number of elements (product of MATRIX_DIM, or NUMBER for ASCII).
    read_only : bool
    lower, upper : float
        Limits.
    unit : str
        PHYS_UNIT, or ``''``.
    """

    kind: str
    name: str
    description: str
    address: int
    datatype: str
    count: int
    read_only: bool
    lower: float
    upper: float
    unit: str = ""
    extra: dict[str, list[str]] = field(default_factory=dict)

    @property
    def dtype(self) -> str | None:
        """The numpy dtype string (little endian), or None for a type without one."""
        code = _NUMPY_TYPE.get(self.datatype)
        return None if code is None else ("<" if code[1] != "1" else "|") + code


_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|/\*.*?\*/|//[^\n]*|\S+', re.S)


def _tokens(text: str) -> list[str]:
    return [t for t in _TOKEN.findall(text) if not t.startswith(("/*", "//"))]


def _unq(t: str) -> str:
    return t[1:-1].replace('\\"', '"').replace("\\\\", "\\") if t.startswith('"') else t


def read_a2l(text: str) -> dict[str, A2lObject]:
    """CHARACTERISTICs and MEASUREMENTs of an A2L file, by name.

    Parameters
    ----------
    text : str
        A2L text (one MODULE; A2ML and IF_DATA blocks are skipped).

    Raises
    ------
    A2lError
        If a block is unbalanced or an object lacks its address.
    """
    toks = _tokens(text)
    layouts: dict[str, str] = {}
    objects: dict[str, A2lObject] = {}
    i = 0
    depth_stack: list[str] = []
    while i < len(toks):
        t = toks[i]
        if t == "/begin":
            if i + 1 >= len(toks):
                raise A2lError("file ends after /begin")
            block = toks[i + 1]
            if block in ("A2ML", "IF_DATA"):
                i = _skip_block(toks, i, block)
                continue
            end = _find_end(toks, i, block)
            body = toks[i + 2:end]
            if block == "RECORD_LAYOUT" and body:
                if "FNC_VALUES" in body:
                    k = body.index("FNC_VALUES")
                    layouts[body[0]] = body[k + 2]
            elif block in ("CHARACTERISTIC", "MEASUREMENT"):
                obj = _object(block, body, layouts)
                objects[obj.name] = obj
                i = end + 2
                continue
            depth_stack.append(block)
            i += 2
            continue
        if t == "/end":
            if not depth_stack or i + 1 >= len(toks) or toks[i + 1] != depth_stack[-1]:
                raise A2lError(f"unbalanced /end {toks[i + 1] if i + 1 < len(toks) else ''}")
            depth_stack.pop()
            i += 2
            continue
        i += 1
    if depth_stack:
        raise A2lError(f"/begin {depth_stack[-1]} is never closed")
    return objects


def _find_end(toks: list[str], start: int, block: str) -> int:
    depth = 0
    for j in range(start, len(toks) - 1):
        if toks[j] == "/begin":
            depth += 1
        elif toks[j] == "/end":
            depth -= 1
            if depth == 0:
                if toks[j + 1] != block:
                    raise A2lError(f"/begin {block} closed by /end {toks[j + 1]}")
                return j
    raise A2lError(f"/begin {block} is never closed")


def _skip_block(toks: list[str], start: int, block: str) -> int:
    if block == "A2ML":  # A2ML has no nested /begin; it ends at /end A2ML
        for j in range(start + 2, len(toks) - 1):
            if toks[j] == "/end" and toks[j + 1] == "A2ML":
                return j + 2
        raise A2lError("/begin A2ML is never closed")
    return _find_end(toks, start, block) + 2


def _object(kind: str, body: list[str], layouts: dict[str, str]) -> A2lObject:
    # strip nested blocks (IF_DATA, ANNOTATION ...) from the body
    flat: list[str] = []
    j = 0
    while j < len(body):
        if body[j] == "/begin":
            j = _find_end(body, j, body[j + 1]) + 2
            continue
        flat.append(body[j])
        j += 1
    try:
        name, desc = flat[0], _unq(flat[1])
        if kind == "CHARACTERISTIC":
            ctype, address, layout = flat[2], int(flat[3], 0), flat[4]
            lower, upper = float(flat[7]), float(flat[8])
            rest = flat[9:]
            datatype = layouts.get(layout, layout)
            count = 1
            if ctype == "ASCII" and "NUMBER" in rest:
                count = int(rest[rest.index("NUMBER") + 1], 0)
            read_only = "READ_ONLY" in rest
        else:
            datatype = flat[2]
            lower, upper = float(flat[6]), float(flat[7])
            rest = flat[8:]
            if "ECU_ADDRESS" not in rest:
                raise A2lError(f"MEASUREMENT {name} has no ECU_ADDRESS")
            address = int(rest[rest.index("ECU_ADDRESS") + 1], 0)
            count = 1
            read_only = "READ_WRITE" not in rest
        if "MATRIX_DIM" in rest:
            k = rest.index("MATRIX_DIM") + 1
            while k < len(rest) and re.fullmatch(r"\d+", rest[k]):
                count *= int(rest[k])
                k += 1
        elif "ARRAY_SIZE" in rest:
            count = int(rest[rest.index("ARRAY_SIZE") + 1], 0)
        unit = _unq(rest[rest.index("PHYS_UNIT") + 1]) if "PHYS_UNIT" in rest else ""
    except (IndexError, ValueError) as exc:
        raise A2lError(f"malformed {kind} {body[:1]}: {exc}") from None
    return A2lObject(kind, name, desc, address, datatype, count, read_only, lower, upper, unit)
