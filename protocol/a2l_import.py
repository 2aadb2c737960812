"""A board described by its A2L file: the memory map and the XCP link parameters, read with
pya2ldb (the A2L database of pyxcp's author: a C++ parser with the preprocessor's
``/include``, every ASAP2 keyword, and IF_DATA parsed by the file's own A2ML).

:func:`read_board_a2l` finds fineseek's items and segments in the file by their memory-map
names (or the symbols a names table binds them to) and takes from it:

* per item: the address, the data type (FNC_VALUES of the record layout for a
  CHARACTERISTIC), the element count (MATRIX_DIM, NUMBER, ARRAY_SIZE), the byte order (the
  item's BYTE_ORDER, else MOD_COMMON's), the limits, read only or not, the unit, and the
  conversion of its COMPU_METHOD (IDENTICAL, LINEAR, RAT_FUNC without squared terms, TAB_VERB
  with its COMPU_VTAB);
* per segment (MOD_PAR MEMORY_SEGMENT): address, size, kind, the calibration segment number
  (IF_DATA XCP SEGMENT), the BUILD_CHECKSUM type (its CHECKSUM block), the flash sector size
  (IF_DATA XCP PGM SECTOR);
* the link (IF_DATA XCP of the MODULE): PROTOCOL_LAYER (timeouts, MAX_CTO, MAX_DTO, byte
  order, granularity, block mode), XCP_ON_CAN (identifiers, bit 31 marking an extended one,
  baud rate, sample points, CAN_FD), XCP_ON_SxI (baud rate, parity, stop bits, header,
  checksum, SYNC/ESC framing), each transport's own PROTOCOL_LAYER.

What fineseek needs and does not find, or finds in a form it cannot use (another protocol
byte order, FORM conversions, a user-defined checksum ...), is an :class:`A2lError` naming
it. Items and segments fineseek does not use are ignored, whatever they are.

Examples
--------
>>> board = read_board_a2l("foreign.a2l")                          # doctest: +SKIP
>>> board.memory_map.item("rpm").address, board.link.can_ids()      # doctest: +SKIP
"""

from __future__ import annotations

import logging
import os
import re
import sys
import tempfile
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from protocol.a2l import A2lError, LinkDescription
from protocol.checksum import parse_type
from protocol.constants import ChecksumType
from protocol.errors import XcpArgumentError
from protocol.memory_map import BOARD_MAP, Conversion, Item, MemoryMap, MemoryMapError, Segment

log = logging.getLogger(__name__)

__all__ = ["BoardA2l", "read_board_a2l", "read_names", "A2lError"]

_DTYPE = {"UBYTE": "u1", "SBYTE": "i1", "UWORD": "u2", "SWORD": "i2", "ULONG": "u4",
          "SLONG": "i4", "A_UINT64": "u8", "A_INT64": "i8", "FLOAT16_IEEE": "f2",
          "FLOAT32_IEEE": "f4", "FLOAT64_IEEE": "f8"}
_KIND = {"RAM": "RAM", "REGISTER": "RAM", "ROM": "ROM", "EPROM": "ROM", "FLASH": "FLASH",
         "EEPROM": "FLASH"}
_SXI_HEADER = {"HEADER_LEN_BYTE": "len_byte", "HEADER_LEN_CTR_BYTE": "len_ctr_byte",
               "HEADER_LEN_FILL_BYTE": "len_fill_byte", "HEADER_LEN_WORD": "len_word",
               "HEADER_LEN_CTR_WORD": "len_ctr_word", "HEADER_LEN_FILL_WORD": "len_fill_word"}
_SXI_CHECKSUM = {"NO_CHECKSUM": "none", "CHECKSUM_BYTE": "byte", "CHECKSUM_WORD": "word"}


@dataclass(frozen=True)
class BoardA2l:
    """What an A2L file says about a board.

    Attributes
    ----------
    path : str
        The file.
    memory_map : MemoryMap
        fineseek's items and segments where the file puts them.
    link : LinkDescription
        The XCP link parameters (the defaults where the file says nothing).
    checksum_type : ChecksumType
        What the board's BUILD_CHECKSUM builds.
    transports : tuple of str
        The transports the file describes (``"can"``, ``"sxi"``).
    fd : bool
        Whether XCP_ON_CAN describes CAN FD (a CAN_FD block).
    timeouts_s : tuple of 7 float
        T1..T7 of the PROTOCOL_LAYER, s.
    names : dict of str to str
        The symbols the names table bound (fineseek name -> A2L symbol).
    """

    path: str
    memory_map: MemoryMap
    link: LinkDescription
    checksum_type: ChecksumType
    transports: tuple[str, ...]
    fd: bool
    timeouts_s: tuple[float, ...]
    names: dict[str, str]

    def describe(self) -> str:
        """One line: the file and what it sets."""
        ln = self.link
        parts = [f"{len(self.memory_map)} items", self.checksum_type.name]
        if "can" in self.transports:
            parts.append(f"CAN{' FD' if self.fd else ''} ids 0x{ln.can_id_master:X}/"
                         f"0x{ln.can_id_slave:X}, MAX_CTO {ln.max_cto_can}")
        if "sxi" in self.transports:
            parts.append(f"SxI {ln.sxi_header}/{ln.sxi_checksum} at {ln.sxi_baudrate} baud, "
                         f"MAX_CTO {ln.max_cto_sxi}")
        return f"{self.path}: " + ", ".join(parts)


def read_names(path: str | os.PathLike) -> dict[str, str]:
    """A names table: TOML of ``fineseek_name = "A2L_SYMBOL"`` lines.

    Raises
    ------
    A2lError
        A file that cannot be read, is not TOML, or holds anything but strings.
    """
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise A2lError(f"names file {path}: {exc}") from None
    bad = [k for k, v in data.items() if not isinstance(v, str)]
    if bad:
        raise A2lError(f"names file {path}: {bad[0]} must be an A2L symbol in quotes "
                       '(fineseek_name = "A2L_SYMBOL")')
    return dict(data)


# ----------------------------------------------------------------------------------------------
# pya2ldb


def _quiet_pya2l() -> None:
    """pya2ldb logs every import at INFO through loggers of its own level: keep its records
    out of the application's log (its errors reach the caller as :class:`A2lError`)."""
    top = logging.getLogger("pya2l")
    top.propagate = False
    if not any(isinstance(h, logging.NullHandler) for h in top.handlers):
        top.addHandler(logging.NullHandler())


def _import_pya2l() -> Any:
    hook = sys.excepthook
    try:
        import pya2l
    except ImportError as exc:
        raise A2lError("reading an A2L file needs the optional A2L parser (pya2ldb, GPL-2.0): "
                       "pip install 'fineseek[a2l]'") from exc
    finally:
        sys.excepthook = hook  # pya2l installs rich's traceback printer on import
    _quiet_pya2l()
    return pya2l


def _parse(path: Path) -> Any:
    """The pya2ldb session of ``path`` (in memory); what its C++ parser reports as an error
    on the process's stdout/stderr becomes an :class:`A2lError`."""
    pya2l = _import_pya2l()
    with tempfile.TemporaryFile(mode="w+b") as sink:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        failure: str | None = None
        session = None
        try:
            session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False,
                                       loglevel="ERROR", encoding="latin-1")
        except Exception as exc:  # noqa: BLE001 - the parser's own exception types vary
            failure = str(exc).strip().splitlines()[0] if str(exc).strip() else repr(exc)
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        _quiet_pya2l()
        sink.seek(0)
        said = sink.read().decode("utf-8", "replace")
    errors = [line for line in said.splitlines() if re.search(r"\berror\b", line, re.I)]
    if failure is not None or errors:
        what = errors[0] if errors else failure
        what = re.sub(r"^\[[^]]*\]\s*(\[[^]]*\]\s*)*", "", what or "").strip()
        raise A2lError(f"{path}: not a valid A2L file: {what}")
    return session


# ----------------------------------------------------------------------------------------------
# items


def _conversion(item_name: str, cm: Any) -> tuple[Conversion | None, dict[int, str], str]:
    """(conversion, enumeration values, unit) of a COMPU_METHOD (inspect API object)."""
    if cm is None or isinstance(cm, str) or type(cm).__name__ == "NoCompuMethod":
        return None, {}, ""
    kind = cm.conversionType
    unit = cm.unit or ""
    if kind == "IDENTICAL":
        return None, {}, unit
    if kind == "LINEAR":
        c = cm.coeffs_linear
        conv = Conversion.linear(float(c.a), float(c.b), cm.name)
        return (None if conv.identity else conv), {}, unit
    if kind == "RAT_FUNC":
        c = cm.coeffs
        if c.a or c.d:
            raise A2lError(f"{item_name}: COMPU_METHOD {cm.name} is a RAT_FUNC with squared "
                           "terms (a or d not 0): fineseek converts LINEAR and RAT_FUNC "
                           "(a = d = 0) only")
        if float(c.e) == 0 and float(c.f) == 0:
            raise A2lError(f"{item_name}: COMPU_METHOD {cm.name}: e = f = 0")
        conv = Conversion((float(c.b), float(c.c)), (float(c.e), float(c.f)), cm.name)
        return (None if conv.identity else conv), {}, unit
    if kind == "TAB_VERB" and cm.tab_verb is not None:
        values = {int(k): str(v) for k, v in zip(cm.tab_verb.in_values, cm.tab_verb.text_values,
                                                  strict=False)}
        return None, values, unit
    raise A2lError(f"{item_name}: COMPU_METHOD {cm.name} of type {kind} is not supported "
                   "(IDENTICAL, LINEAR, RAT_FUNC without squared terms, TAB_VERB are)")


def _count(matrix_dim: Any, *others: Any) -> int:
    if matrix_dim is not None:
        n = 1
        for d in (matrix_dim.x, matrix_dim.y, matrix_dim.z):
            if d:
                n *= int(d)
        return n
    for other in others:
        if other:
            return int(other)
    return 1


def _order(byte_order: str | None, default: str, name: str) -> str:
    order = byte_order or default
    if order in ("MSB_LAST", "LITTLE_ENDIAN"):
        return "<"
    if order in ("MSB_FIRST", "BIG_ENDIAN"):
        return ">"
    raise A2lError(f"{name}: byte order {order} is not supported (MSB_LAST or MSB_FIRST)")


def _item(session: Any, inspect: Any, model: Any, name: str, symbol: str, default: Item,
          mod_order: str) -> Item | None:
    """fineseek item ``name`` from A2L object ``symbol``, or None if the file has no such
    object."""
    obj = None
    if session.query(model.Characteristic).filter_by(name=symbol).first() is not None:
        obj, kind = inspect.Characteristic(session, symbol), "CHARACTERISTIC"
    elif session.query(model.Measurement).filter_by(name=symbol).first() is not None:
        obj, kind = inspect.Measurement(session, symbol), "MEASUREMENT"
    if obj is None:
        return None
    label = name if name == symbol else f"{name} ({symbol})"
    cm = obj.compuMethod
    ref = getattr(obj, "_conversionRef", None) or getattr(obj, "conversion", None)
    if cm is None and ref and ref != "NO_COMPU_METHOD":   # pya2ldb could not build it
        raw = session.query(model.CompuMethod).filter_by(name=ref).first()
        if raw is None:
            raise A2lError(f"{label}: its COMPU_METHOD {ref} is not in the file")
        raise A2lError(f"{label}: COMPU_METHOD {ref} of type {raw.conversionType} is not "
                       "supported (IDENTICAL, LINEAR, RAT_FUNC without squared terms, "
                       "TAB_VERB are)")
    conversion, values, unit = _conversion(label, cm)
    if int(getattr(obj, "ecuAddressExtension", 0) or 0):
        raise A2lError(f"{label}: ECU_ADDRESS_EXTENSION {obj.ecuAddressExtension}: fineseek "
                       "addresses with extension 0 only")
    if getattr(obj, "bitMask", None) not in (None, 0):
        raise A2lError(f"{label}: BIT_MASK 0x{int(obj.bitMask):X}: fineseek reads whole "
                       "values, not bits of one")
    if kind == "CHARACTERISTIC":
        if obj.type not in ("VALUE", "VAL_BLK", "ASCII"):
            raise A2lError(f"{label}: CHARACTERISTIC of type {obj.type}: fineseek reads "
                           "VALUE, VAL_BLK and ASCII")
        datatype = obj.deposit.fncValues.data_type if obj.deposit.fncValues else None
        count = _count(obj.matrixDim, obj.number)
        address, writable = int(obj.address), not obj.readOnly
        if obj.type == "ASCII":
            datatype, count = "ASCII", _count(None, obj.number, obj.matrixDim and
                                               _count(obj.matrixDim))
    else:
        datatype = obj.datatype
        count = _count(obj.matrixDim, obj.arraySize)
        # pya2ldb's inspect.Measurement.readWrite is True whatever the file says (it tests
        # the model's boolean against None): read the model's READ_WRITE flag itself
        address, writable = int(obj.ecuAddress or 0), bool(obj.measurement.read_write)
        if obj.ecuAddress is None:
            raise A2lError(f"{label}: MEASUREMENT without ECU_ADDRESS")
    if datatype == "ASCII" or (default.is_string and datatype == "UBYTE"):
        dtype, count = f"|S{count}", 1
        conversion, values = None, {}
    else:
        if datatype not in _DTYPE:
            raise A2lError(f"{label}: data type {datatype} is not supported")
        code = _DTYPE[datatype]
        dtype = ("<" if code[1] == "1" else _order(obj.byteOrder, mod_order, label)) + code
    unit = obj.physUnit or unit
    if unit and default.unit and unit != default.unit:
        raise A2lError(f"{label}: its physical unit is {unit!r}, fineseek's is "
                       f"{default.unit!r}: a COMPU_METHOD must convert to {default.unit}")
    lower, upper = float(obj.lowerLimit), float(obj.upperLimit)
    if dtype.startswith("|S"):
        lower = upper = 0.0
    return Item(name=name, address=address, dtype=dtype, count=count, unit=default.unit,
                minimum=lower, maximum=upper, access="RW" if writable else "R", page="",
                description=obj.longIdentifier or default.description,
                values=values or dict(default.values), bitfield=default.bitfield,
                conversion=conversion)


# ----------------------------------------------------------------------------------------------
# IF_DATA


def _find(tree: Any, key: str) -> list[Any]:
    """Every value stored under ``key`` anywhere in a parsed IF_DATA tree."""
    found: list[Any] = []
    if isinstance(tree, Mapping):
        for k, v in tree.items():
            if k == key:
                found.append(v)
            else:
                found.extend(_find(v, key))
    elif isinstance(tree, list | tuple):
        for v in tree:
            found.extend(_find(v, key))
    return found


def _tags(value: Any) -> dict[str, Any]:
    """The taggedstruct (a dict) inside a parsed struct."""
    if isinstance(value, Mapping):
        return dict(value)
    out: dict[str, Any] = {}
    if isinstance(value, list | tuple):
        for v in value:
            if isinstance(v, Mapping):
                out.update(v)
    return out


def _flat(value: Any) -> list[Any]:
    """The scalar fields of a parsed struct, in order (nested structs flattened)."""
    out: list[Any] = []
    if isinstance(value, list | tuple):
        for v in value:
            if isinstance(v, list | tuple):
                out.extend(_flat(v))
            elif not isinstance(v, Mapping):
                out.append(v)
    return out


def _protocol_layer(pl: Any, where: str) -> dict[str, Any]:
    f = _flat(pl)
    if len(f) < 12:
        raise A2lError(f"{where}: PROTOCOL_LAYER has {len(f)} of its 12 fields")
    if f[10] != "BYTE_ORDER_MSB_LAST":
        raise A2lError(f"{where}: PROTOCOL_LAYER byte order {f[10]}: fineseek speaks XCP in "
                       "Intel byte order (BYTE_ORDER_MSB_LAST) only")
    if f[11] != "ADDRESS_GRANULARITY_BYTE":
        raise A2lError(f"{where}: {f[11]}: fineseek supports ADDRESS_GRANULARITY_BYTE only")
    out: dict[str, Any] = {"timeouts_ms": tuple(int(x) for x in f[1:8]),
                           "max_cto": int(f[8]), "max_dto": int(f[9])}
    block = _tags(_tags(pl).get("COMMUNICATION_MODE_SUPPORTED", {})).get("BLOCK")
    master = _tags(block).get("MASTER") if block is not None else None
    if master:
        out["max_bs"], out["min_st_100us"] = int(master[0]), int(master[1])
    return out


def _link(session: Any, model: Any, path: Path) -> tuple[dict[str, Any], tuple[str, ...], bool]:
    """LinkDescription fields from the MODULE's IF_DATA XCP."""
    module = session.query(model.Module).first()
    trees = session.parse_ifdata(module.if_data) if module is not None and module.if_data \
        else []
    trees = [t for t in trees if isinstance(t, Mapping) and any(k.startswith("XCP") for k in t)]
    if module is not None and module.if_data and not trees:
        log.warning("%s: IF_DATA XCP cannot be read (no A2ML for it?): the link parameters "
                    "are fineseek's defaults", path)
    kw: dict[str, Any] = {}
    transports: list[str] = []
    fd = False
    if not trees:
        return kw, (), fd
    tree = trees[0]
    cans, sxis = _find(tree, "XCP_ON_CAN"), _find(tree, "XCP_ON_SxI")
    common = [pl for pl in _find(tree, "PROTOCOL_LAYER")]
    # the MODULE's own PROTOCOL_LAYER: the first one not inside a transport
    outer = [pl for pl in common if not any(pl is x for t in cans + sxis
                                            for x in _find(t, "PROTOCOL_LAYER"))]
    base = _protocol_layer(outer[0], f"{path}") if outer else {}
    if base:
        kw.update(timeouts_ms=base["timeouts_ms"], max_bs=base.get("max_bs", 255),
                  min_st_100us=base.get("min_st_100us", 0))
    if cans:
        can = cans[0]
        transports.append("can")
        tags = _tags(_tags(can) or (can[0] if isinstance(can, list) and can else {}))
        if not tags and isinstance(can, list) and can and isinstance(can[0], list):
            tags = _tags(can[0])
        for key, field in (("CAN_ID_MASTER", "can_id_master"), ("CAN_ID_SLAVE", "can_id_slave"),
                           ("BAUDRATE", "can_bitrate"), ("SAMPLE_POINT", "can_sample_point")):
            if key in tags:
                kw[field] = int(tags[key])
        own = _find(can, "PROTOCOL_LAYER")
        layer = _protocol_layer(own[0], f"{path} XCP_ON_CAN") if own else base
        if "CAN_FD" in tags:
            fd = True
            fdt = _tags(tags["CAN_FD"])
            kw["can_max_dlc"] = int(fdt.get("MAX_DLC", 64))
            kw["can_fd_data_bitrate"] = int(fdt.get("CAN_FD_DATA_TRANSFER_BAUDRATE",
                                                    kw.get("can_bitrate", 1_000_000)))
            if "SAMPLE_POINT" in fdt:
                kw["can_fd_sample_point"] = int(fdt["SAMPLE_POINT"])
        if layer:
            kw["max_cto_can"] = layer["max_cto"]
            kw["max_dto_can"] = layer["max_dto"]
    if sxis:
        sxi = sxis[0]
        transports.append("sxi")
        head = sxi[0] if isinstance(sxi, list) and sxi and isinstance(sxi[0], list) else sxi
        fields = _flat(head)
        names = [f for f in fields if isinstance(f, str)]
        numbers = [f for f in fields if isinstance(f, int | float) and not isinstance(f, bool)]
        if len(numbers) >= 2:
            kw["sxi_baudrate"] = int(numbers[1])
        header = next((n for n in names if n in _SXI_HEADER), None)
        check = next((n for n in names if n in _SXI_CHECKSUM), None)
        if header:
            kw["sxi_header"] = header
        if check:
            kw["sxi_checksum"] = check
        asynch = _tags(head).get("ASYNCH_FULL_DUPLEX_MODE")
        if asynch is not None:
            flat = _flat(asynch)
            if flat:
                kw["sxi_parity"] = str(flat[0])
            if len(flat) > 1:
                kw["sxi_stop_bits"] = str(flat[1])
            framing = _tags(asynch).get("FRAMING")
            if framing:
                kw["sxi_sync_esc"] = (int(framing[0]), int(framing[1]))
        own = _find(sxi, "PROTOCOL_LAYER")
        layer = _protocol_layer(own[0], f"{path} XCP_ON_SxI") if own else base
        if layer:
            kw["max_cto_sxi"] = layer["max_cto"]
            kw["max_dto_sxi"] = layer["max_dto"]
    return kw, tuple(transports), fd


def _segments(session: Any, inspect: Any, path: Path, names: Mapping[str, str],
              default: MemoryMap) -> tuple[list[Segment], ChecksumType | None, dict[str, str]]:
    mod_par = inspect.ModPar.get(session)
    found = {s.name: s for s in mod_par.memorySegments}
    module = session.query(_model().Module).first()
    trees = session.parse_ifdata(module.if_data) if module is not None and module.if_data \
        else []
    sectors = [_flat(s) for t in trees for s in _sector_list(t)]
    out: list[Segment] = []
    checksum: ChecksumType | None = None
    missing: list[str] = []
    bound: dict[str, str] = {}
    for seg in default.segments:
        symbol = names.get(seg.name, seg.name)
        a2l = found.get(symbol)
        if a2l is None:
            missing.append(seg.name if symbol == seg.name else f"{seg.name} ({symbol})")
            continue
        if symbol != seg.name:
            bound[seg.name] = symbol
        kind = _KIND.get(getattr(a2l.memoryType, "name", str(a2l.memoryType)))
        if kind is None:
            raise A2lError(f"{path}: MEMORY_SEGMENT {symbol} of memory type "
                           f"{a2l.memoryType} cannot hold {seg.name}")
        cal_segment = None
        for parsed in getattr(a2l.if_data, "if_data_parsed", None) or []:
            for s in _find(parsed, "SEGMENT"):
                flat = _flat(s)
                if flat:
                    cal_segment = int(flat[0])
                for c in _find(s, "CHECKSUM"):
                    name = _flat(c)[0] if _flat(c) else None
                    try:
                        kind_ = parse_type(str(name))
                    except XcpArgumentError as exc:
                        raise A2lError(f"{path}: MEMORY_SEGMENT {symbol}: {exc}") from None
                    if checksum is None or seg.name == "CAL":
                        checksum = kind_
        size = int(a2l.size)
        sector = 0
        if kind == "FLASH":
            inside = [int(s[3]) for s in sectors if len(s) >= 4
                      and int(a2l.address) <= int(s[2]) < int(a2l.address) + size]
            sector = inside[0] if inside else size
        prg = getattr(a2l.prgType, "name", str(a2l.prgType))
        access = "RW" if kind == "RAM" and prg in ("DATA", "CALIBRATION_VARIABLES") else "R"
        out.append(Segment(seg.name, int(a2l.address), size, kind, access,
                           a2l.longIdentifier or seg.description,
                           cal_segment if seg.cal_segment is not None else None, sector))
    if missing:
        raise A2lError(f"{path}: no MEMORY_SEGMENT for {', '.join(missing)} (bind them with "
                       "--a2l-names)")
    return out, checksum, bound


def _sector_list(tree: Any) -> list[Any]:
    out: list[Any] = []
    for pgm in _find(tree, "PGM"):
        for sec in _find(pgm, "SECTOR"):
            if sec and isinstance(sec[0], list):
                out.extend(sec)
            else:
                out.append(sec)
    return out


def _model() -> Any:
    from pya2l import model

    return model


# ----------------------------------------------------------------------------------------------


def read_board_a2l(path: str | os.PathLike, names: Mapping[str, str] | None = None,
                   default: MemoryMap = BOARD_MAP) -> BoardA2l:
    """Read a board's memory map and XCP link parameters from its A2L file.

    Parameters
    ----------
    path : str or Path
        The A2L file (``/include`` resolved from its directory).
    names : mapping, optional
        fineseek name -> A2L symbol, for items and segments the file calls otherwise
        (:func:`read_names`).
    default : MemoryMap
        The items and segments to find (fineseek's, by default) and what the file cannot say
        (enumerations' meaning, bit fields, fineseek's units).

    Returns
    -------
    BoardA2l

    Raises
    ------
    A2lError
        The file cannot be read or parsed, an item or segment is missing, or described in a
        form fineseek cannot use (the message names it).
    """
    path = Path(path)
    if not path.is_file():
        raise A2lError(f"{path}: no such A2L file")
    names = dict(names or {})
    known = {it.name for it in default} | {s.name for s in default.segments}
    unknown = sorted(set(names) - known)
    if unknown:
        raise A2lError(f"names table binds {unknown[0]!r}, which is not a fineseek item or "
                       "segment name")
    session = _parse(path)
    try:
        return _read(session, path, names, default)
    except MemoryMapError as exc:
        raise A2lError(f"{path}: {exc}") from None
    finally:
        session.close()


def _read(session: Any, path: Path, names: dict[str, str], default: MemoryMap) -> BoardA2l:
    from pya2l.api import inspect

    model = _model()
    if session.query(model.Module).first() is None:
        raise A2lError(f"{path}: no MODULE")
    mod_common = inspect.ModCommon.get(session)
    mod_order = getattr(mod_common, "byteOrder", None) or "MSB_LAST"
    segments, checksum, bound = _segments(session, inspect, path, names, default)
    items: list[Item] = []
    missing: list[str] = []
    for it in default:
        symbol = names.get(it.name, it.name)
        item = _item(session, inspect, model, it.name, symbol, it, mod_order)
        if item is None:
            missing.append(it.name if symbol == it.name else f"{it.name} ({symbol})")
            continue
        if symbol != it.name:
            bound[it.name] = symbol
        page = next((s for s in segments if s.contains(item.address, item.size)), None)
        if page is None:
            raise A2lError(f"{path}: {it.name} at 0x{item.address:X}+{item.size} lies in none "
                           "of the segments " + ", ".join(s.name for s in segments))
        if item.writable and page.access != "RW":
            page_rw = replace(page, access="RW")
            segments[segments.index(page)] = page_rw
            page = page_rw
        items.append(replace(item, page=page.name))
    if missing:
        raise A2lError(f"{path}: no CHARACTERISTIC or MEASUREMENT for "
                       f"{', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''} "
                       f"({len(missing)} of {len(default)}; bind them with --a2l-names)")
    _check_layout(path, segments, items, default)
    version = default.version
    mod_par = inspect.ModPar.get(session)
    if mod_par.version and str(mod_par.version).strip().isdigit():
        version = int(str(mod_par.version).strip())
    mmap = MemoryMap(segments, items, version)
    kw, transports, fd = _link(session, model, path)
    kw["checksum_type"] = (checksum or ChecksumType.XCP_CRC_32).name
    link = LinkDescription(**kw)
    try:
        link.validate()
    except XcpArgumentError as exc:
        raise A2lError(f"{path}: {exc}") from None
    board = BoardA2l(str(path), mmap, link, checksum or ChecksumType.XCP_CRC_32, transports,
                     fd, tuple(t / 1000 for t in link.timeouts_ms), bound)
    log.info("A2L %s", board.describe())
    return board


def _check_layout(path: Path, segments: list[Segment], items: list[Item],
                  default: MemoryMap) -> None:
    """The coefficient image and the boot record are written whole at the start of their
    segments: their fields must sit where fineseek's formats put them."""
    by_name = {s.name: s for s in segments}
    for it in items:
        ref = default.item(it.name)
        if ref.page not in ("CAL", "BOOT"):
            continue
        want = ref.address - default.segment(ref.page).address
        got = it.address - by_name[ref.page].address
        if got != want or np.dtype(it.dtype).str.lstrip("<|") != np.dtype(ref.dtype).str.lstrip(
                "<|") or it.count != ref.count:
            raise A2lError(f"{path}: {it.name} must be a {ref.dtype} x {ref.count} at offset "
                           f"0x{want:X} of {ref.page} (fineseek writes the "
                           f"{'coefficient image' if ref.page == 'CAL' else 'boot record'} "
                           f"whole), not a {it.dtype} x {it.count} at 0x{got:X}")
