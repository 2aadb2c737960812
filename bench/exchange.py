"""The files engineers exchange with other tools: every capture as MDF4 (CANape, INCA,
asammdf), the design as a MATLAB .mat file, the coefficient image as Intel HEX and Motorola
S-records at the calibration address.

MDF4 (:func:`write_mdf`, asammdf). One channel group per capture (its acquisition name is the
capture's name, as in the MCAP recording: ``sweep_01``, ``disturbance_7200rpm_disk0``, ...);
each channel holds the raw integer codes exactly as the board recorded them (int16 for a
board's captures) with a linear conversion ``physical = a * code`` to the operator's units:
v_m, v_r and the injection in mm/s, u_f in mV, so CANape or INCA shows physical values and the
integers stay lossless. The time channel is board time in seconds, the recording's one time
base (:mod:`bench.recording`); the file's start time is the wall clock when the recording
began.

.mat (:func:`write_design_mat`): :func:`design.designfile.write_mat` (C, W, the discrete
sections, the board's registers, the identified plant and the measured responses), written
through the bench's atomic writer.

HEX and S-records (:func:`write_image_hex`, :func:`write_image_srec`, bincopy): the coefficient
image byte for byte at the calibration segment's address (the ``CAL`` segment of the board's
memory map, where ``fineseek flash`` downloads it); 32 data bytes per record, 32-bit
addresses (Intel HEX extended linear address records; S3 records).

Every file goes through :mod:`bench.files` (never half-written); a file that cannot be
written is a :class:`~bench.errors.UsageError` naming it.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import UsageError
from bench.files import AtomicFile, write_output
from bench.units import MM_PER_M, MV_PER_V

log = logging.getLogger(__name__)

__all__ = ["CHANNEL_INFO", "cal_address", "design_mat_bytes", "mdf_from_recording",
           "write_design_mat",
           "write_image_hex", "write_image_srec", "write_mdf"]

#: per code channel: (SI unit, factor to the shown unit, shown unit, description)
CHANNEL_INFO: dict[str, tuple[str, float, str, str]] = {
    "vm": ("m/s", MM_PER_M, "mm/s", "measured velocity v_m (the v_m ADC)"),
    "uf": ("V", MV_PER_V, "mV", "controller output u_f (the u_f ADC)"),
    "vr": ("m/s", MM_PER_M, "mm/s", "reference velocity v_r (the board's profile)"),
    "inj": ("m/s", MM_PER_M, "mm/s", "injection added to the velocity error"),
    "dac": ("V", MV_PER_V, "mV", "DAC output"),
}


def _open(path: Path) -> AtomicFile:
    try:
        return AtomicFile(path)
    except OSError as exc:
        raise UsageError(f"{path}: cannot write: {exc.strerror or exc}") from None


# -- MDF4 ------------------------------------------------------------------------------------


def write_mdf(path: str | os.PathLike[str], captures: Sequence[tuple[str, Any]], *,
              start_utc: datetime | None = None,
              comment: str = "fineseek captures") -> Path:
    """Write captures as one MDF 4.10 file.

    Parameters
    ----------
    path : path-like
        The ``.mf4`` file.
    captures : sequence of (name, capture)
        Each capture has ``codes`` (channel -> integer array), ``lsb`` (channel -> SI value per
        code), ``rate_hz`` and ``start_s`` (board time of the first sample, s):
        :class:`bench.board_client.BoardCapture`, :class:`bench.recording.RecordedCapture`
        or an emulator capture.
    start_utc : datetime, optional
        The file's start time (default: now).
    comment : str
        The file comment.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    bench.errors.UsageError
        No capture, an unknown channel, or the file cannot be written.
    """
    from asammdf import MDF, Signal

    if not captures:
        raise UsageError(f"{path}: no capture to write")
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{path}: cannot create its folder: {exc.strerror or exc}") from None
    mdf = MDF(version="4.10")
    mdf.header.start_time = start_utc or datetime.now(UTC)
    mdf.header.comment = comment
    for name, cap in captures:
        rate = float(cap.rate_hz)
        signals = []
        n = None
        for ch, codes in cap.codes.items():
            if ch not in CHANNEL_INFO:
                raise UsageError(f"capture {name}: no unit known for channel {ch!r}")
            _si, factor, unit, text = CHANNEL_INFO[ch]
            codes = np.asarray(codes)
            if not np.issubdtype(codes.dtype, np.integer):
                raise UsageError(f"capture {name}: channel {ch} holds no integer codes")
            n = codes.size
            t = float(cap.start_s) + np.arange(n) / rate
            signals.append(Signal(samples=codes, timestamps=t, name=ch, unit=unit,
                                  conversion={"a": float(cap.lsb[ch]) * factor, "b": 0.0},
                                  comment=f"{text}; raw {codes.dtype} codes, physical = "
                                          f"a * code ({unit}); time: board time, s"))
        if signals:
            mdf.append(signals, acq_name=name,
                       comment=f"capture {name}: {n} samples at {rate:g} Hz from board time "
                               f"{float(cap.start_s):.6f} s")
    import io

    buffer = io.BytesIO()     # asammdf writes to a named file or a file-like object
    f = _open(path)
    try:
        mdf.save(buffer, overwrite=True)
        f.stream.write(buffer.getvalue())
        f.commit()
    except BaseException:
        f.discard()
        raise
    finally:
        mdf.close()
    log.info("wrote %s: %d captures", path, len(captures))
    return path


def mdf_from_recording(mcap: str | os.PathLike[str], path: str | os.PathLike[str]) -> Path:
    """Every capture of an MCAP recording (:mod:`bench.recording`) as MDF4 (:func:`write_mdf`),
    the file's start time the recording's wall-clock start."""
    from bench.recording import read_recording

    contents = read_recording(mcap)
    if not contents.captures:
        raise UsageError(f"{mcap}: holds no capture")
    start = None
    base = contents.metadata.get("time_base", {})
    if "wall_clock_start_unix_s" in base:
        start = datetime.fromtimestamp(float(base["wall_clock_start_unix_s"]), UTC)
    return write_mdf(path, list(contents.captures.items()), start_utc=start,
                     comment=f"fineseek captures of {Path(mcap).name}")


# -- .mat ------------------------------------------------------------------------------------


def write_design_mat(path: str | os.PathLike[str], design: Mapping[str, Any],
                     identification: Any = None, sweep: Any = None) -> Path:
    """:func:`design.designfile.write_mat` through the bench's atomic writer.

    Parameters
    ----------
    path : path-like
        The ``.mat`` file.
    design : mapping
        design.json's content.
    identification : design.identify.Identification, optional
        Adds the ``id_*`` variables.
    sweep : design.sweep.SweepResult, optional
        Adds the ``meas_*`` variables.

    Raises
    ------
    design.designfile.DesignFileError
        The design lacks what the file needs (exit 1).
    bench.errors.UsageError
        The file cannot be written (exit 2).
    """
    return write_output(Path(path), design_mat_bytes(design, identification, sweep))


def design_mat_bytes(design: Mapping[str, Any], identification: Any = None,
                     sweep: Any = None) -> bytes:
    """The bytes :func:`write_design_mat` writes (built in a private temporary directory), so
    that a caller can check a design before it writes anything.

    Raises
    ------
    design.designfile.DesignFileError
        The design lacks what the file needs.
    """
    from design.designfile import write_mat

    with tempfile.TemporaryDirectory(prefix=".fineseek-mat-") as tmp:
        written = write_mat(Path(tmp) / "design.mat", design, identified=identification,
                            sweep=sweep)
        return written.read_bytes()


# -- Intel HEX and S-records -----------------------------------------------------------------


def cal_address(memory_map: Any = None) -> int:
    """The calibration segment's address (where the coefficient image goes) in ``memory_map``
    (default: the emulated board's, :data:`protocol.memory_map.BOARD_MAP`)."""
    from protocol.memory_map import BOARD_MAP

    return int((memory_map or BOARD_MAP).segment("CAL").address)


def _binfile(image: bytes, address: int) -> Any:
    import bincopy

    if not image:
        raise UsageError("the coefficient image is empty")
    if address < 0 or address + len(image) > 1 << 32:
        raise UsageError(f"address 0x{address:X} + {len(image)} bytes leaves the 32-bit range")
    f = bincopy.BinFile()
    f.add_binary(bytes(image), address=address)
    return f


def write_image_hex(path: str | os.PathLike[str], image: bytes, address: int) -> Path:
    """The coefficient image as Intel HEX at ``address`` (32 data bytes per record)."""
    text = _binfile(image, address).as_ihex(number_of_data_bytes=32, address_length_bits=32)
    return write_output(path, text)


def write_image_srec(path: str | os.PathLike[str], image: bytes, address: int) -> Path:
    """The coefficient image as Motorola S-records (S3) at ``address``."""
    text = _binfile(image, address).as_srec(number_of_data_bytes=32, address_length_bits=32)
    return write_output(path, text)


def image_files(run_dir: Path, image: bytes, address: int) -> list[Path]:
    """``coefficients.hex`` and ``coefficients.s19`` of ``image`` in ``run_dir``."""
    return [write_image_hex(run_dir / "coefficients.hex", image, address),
            write_image_srec(run_dir / "coefficients.s19", image, address)]


def describe(paths: Sequence[Path]) -> str:
    """``"a, b, c"`` of file names, for one line of output."""
    return ", ".join(str(p) for p in paths)


def metadata_address(mcap: Path) -> int | None:
    """The calibration address a run recorded (metadata ``calibration``), or None."""
    from bench.recording import read_metadata

    meta = read_metadata(mcap).get("calibration", {})
    try:
        return int(meta["address"], 0) if "address" in meta else None
    except (ValueError, TypeError):
        return None
