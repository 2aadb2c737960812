"""MCAP recordings of captures: raw converter codes losslessly, their scaling, the run's
metadata, a log channel, attachments, and decimated channels a viewer can plot.

Layout of a file written by :class:`Recording` (docs/emulator.md has the full table):

``/<capture>/raw/<channel>``
    One topic per code channel (``vm``, ``uf``, ``vr``, ``inj``, ``dac``). Each message is
    one batch of about 1 ms of consecutive samples as little-endian integers of the channel's
    ``dtype`` (schema ``fineseek.RawCodes`` with schema encoding ``x-fineseek.text``: its data
    is a plain-text description of the layout; message encoding ``x-fineseek.raw``, custom
    encodings carry the ``x-`` prefix the MCAP registry asks for); the message ``log_time`` is
    the time of the batch's first sample and ``sequence`` its first sample index. The channel
    metadata carries ``dtype``, ``lsb``, ``unit``, ``rate_hz``, ``n_samples`` and ``start_s``.
``/<capture>/plot``
    JSON messages (schema ``fineseek.CapturePlot``, jsonschema) of block means at about
    ``plot_rate_hz``: ``vm_mm_s``, ``uf_mv``, ``vr_mm_s``, ``inj_mm_s``. Lossy; for the eye.
``/log``
    JSON messages in Foxglove's ``foxglove.Log`` schema (calibration and flash events).
Metadata records
    ``fineseek`` (software version), ``time_base`` (below), ``capture/<capture>`` (rate,
    start, mode, run parameters, truth harmonics as JSON), ``scaling/<capture>`` (LSB and unit
    per channel), ``scenario`` (the scenario as TOML) and whatever
    :meth:`Recording.add_metadata` adds.
Attachments
    As added (each carries the MCAP CRC-32); ``create_time`` is wall-clock time.

Time base. Every message's ``log_time`` and ``publish_time`` (and every attachment's
``log_time``) is **board time**: seconds since the board started, as its ``capture_time`` and
``board_time`` registers count, in nanoseconds. A capture's samples sit at
``start_s + i / rate_hz``; an event on ``/log`` at the board time the bench last saw when it
happened (the ``board_time`` register at identification, then the end of the latest capture),
so on one timeline each event follows the capture it came after. The wall clock is in the
``time_base`` metadata record: ``wall_clock_start_utc`` and ``wall_clock_start_unix_s`` (when
the recording was created) and ``board_time_syncs`` (pairs of board time and wall-clock Unix
time the bench observed together). An emulated board with ``--fast`` runs its clock faster
than the wall's, which is why the two are not mixed on one axis.

Files are written to a temporary name in the destination folder and renamed into place when
the recording closes without error, so a crash never leaves a half-written file.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import UsageError
from bench.files import AtomicFile
from bench.units import MM_PER_M, MV_PER_V

log = logging.getLogger(__name__)

RAW_SCHEMA = "fineseek.RawCodes"
#: message encoding of the raw channels (custom: the ``x-`` prefix of the MCAP registry)
RAW_ENCODING = "x-fineseek.raw"
#: schema encoding of ``fineseek.RawCodes``: its data is a UTF-8 text description
RAW_SCHEMA_ENCODING = "x-fineseek.text"
#: what every ``log_time`` in a recording is (the ``time_base`` metadata record)
TIME_BASE = ("board time: seconds since the board started (its capture_time and board_time "
             "registers), as nanoseconds in log_time and publish_time")
RAW_SCHEMA_TEXT = (b"Consecutive samples of one converter channel as little-endian integers of the "
                   b"channel metadata's numpy dtype; SI value = code * lsb (channel metadata).")
PLOT_SCHEMA = "fineseek.CapturePlot"
PLOT_FIELDS = {"vm_mm_s": ("vm", MM_PER_M), "uf_mv": ("uf", MV_PER_V),
               "vr_mm_s": ("vr", MM_PER_M), "inj_mm_s": ("inj", MM_PER_M)}
LOG_SCHEMA = "foxglove.Log"
_LOG_LEVELS = {logging.DEBUG: 1, logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4,
               logging.CRITICAL: 5}
_UNITS = {"vm": "m/s", "uf": "V", "vr": "m/s", "inj": "m/s", "dac": "V"}


class RecordingError(UsageError):
    """A recording is missing, unreadable, corrupt, or lacks what was asked for."""


def software_version() -> str:
    """The installed fineseek version."""
    try:
        return importlib_metadata.version("fineseek")
    except importlib_metadata.PackageNotFoundError:  # pragma: no cover - source tree only
        return "unknown"


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


class Recording:
    """Writes one MCAP file; use as a context manager.

    Parameters
    ----------
    path : str or Path
        Destination (``.mcap``). Its folder is created if needed.
    batch_s : float
        Duration of one raw message (s); about 1 ms keeps framing overhead near 3 %.
    plot_rate_hz : float
        Rate of the decimated plot channel (Hz).

    Examples
    --------
    >>> with Recording("runs/sim.mcap") as rec:            # doctest: +SKIP
    ...     rec.add_capture(cap, scenario=sc.to_toml())
    """

    def __init__(self, path: str | Path, batch_s: float = 1e-3,
                 plot_rate_hz: float = 5000.0) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.batch_s = float(batch_s)
        self.plot_rate_hz = float(plot_rate_hz)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = AtomicFile(self.path)
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create: {exc}") from None
        self._stream = self._file.stream
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD,
                              enable_data_crcs=True)
        self._writer.start(profile="", library=f"fineseek {software_version()}")
        self._schemas: dict[str, int] = {}
        self._log_channel: int | None = None
        self._captures: list[str] = []
        self._closed = False
        self._wall_start_s = time.time()
        self._syncs: list[tuple[float, float]] = []
        self._last_ns = 0
        self._writer.add_metadata("fineseek", {"software_version": software_version(),
                                               "created_unix_s": f"{self._wall_start_s:.3f}"})

    # -- context manager --------------------------------------------------------------------
    def __enter__(self) -> Recording:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> Path:
        """Finish the file and move it into place; returns the path."""
        if self._closed:
            return self.path
        self._closed = True
        try:
            self._writer.add_metadata("time_base", self._time_base())
            self._writer.finish()
            self._file.commit()
        except OSError as exc:
            self._file.discard()
            raise RecordingError(f"{self.path}: cannot write: {exc}") from None
        log.info("wrote %s", self.path)
        return self.path

    def abort(self) -> None:
        """Drop the partial file (the destination is left as it was)."""
        if not self._closed:
            self._closed = True
            self._file.discard()

    # -- time base --------------------------------------------------------------------------
    @property
    def captures(self) -> list[str]:
        """Names of the captures written so far, in order."""
        return list(self._captures)

    @property
    def latest_time_s(self) -> float:
        """The latest board time written to the file so far, s."""
        return self._last_ns / 1e9

    def note_board_time(self, board_time_s: float, wall_time_s: float | None = None) -> None:
        """Record that the board's clock read ``board_time_s`` at wall-clock ``wall_time_s``
        (Unix seconds, default now): the ``board_time_syncs`` of the ``time_base`` record."""
        self._syncs.append((float(board_time_s), time.time() if wall_time_s is None
                            else float(wall_time_s)))

    def _time_base(self) -> dict[str, str]:
        from datetime import UTC, datetime

        start = datetime.fromtimestamp(self._wall_start_s, UTC)
        return {"log_time": TIME_BASE,
                "wall_clock_start_utc": start.isoformat(timespec="milliseconds")
                .replace("+00:00", "Z"),
                "wall_clock_start_unix_s": f"{self._wall_start_s:.6f}",
                "board_time_syncs": json.dumps([{"board_time_s": b, "wall_clock_unix_s": w}
                                                for b, w in self._syncs])}

    def _stamp(self, seconds: float) -> int:
        t = _ns(seconds)
        self._last_ns = max(self._last_ns, t)
        return t

    # -- records ----------------------------------------------------------------------------
    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name, encoding, data)
        return self._schemas[name]

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """A metadata record; values are converted to strings (dicts and lists as JSON)."""
        self._writer.add_metadata(name, {str(k): v if isinstance(v, str) else json.dumps(v)
                                         for k, v in data.items()})

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream",
                       time_s: float | None = None) -> None:
        """Attach a file (e.g. the coefficient image, design results); MCAP adds a CRC-32.

        ``time_s`` is its ``log_time`` in board time (s; default: the latest time written so
        far); ``create_time`` is the wall clock."""
        t = self._last_ns if time_s is None else self._stamp(time_s)
        self._writer.add_attachment(create_time=_ns(time.time()), log_time=t, name=name,
                                    media_type=media_type, data=bytes(data))

    def add_log(self, message: str, level: int = logging.INFO, time_s: float | None = None,
                name: str = "fineseek") -> None:
        """An event on the ``/log`` channel (Foxglove's Log schema); ``time_s`` is the board
        time of the event (s; default: the latest time written so far)."""
        if self._log_channel is None:
            schema = self._schema(LOG_SCHEMA, "jsonschema", json.dumps(_LOG_JSON_SCHEMA).encode())
            self._log_channel = self._writer.register_channel("/log", "json", schema)
        t = self._last_ns if time_s is None else self._stamp(time_s)
        body = {"timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
                "level": _LOG_LEVELS.get(level, 2), "message": str(message), "name": name,
                "file": "", "line": 0}
        self._writer.add_message(self._log_channel, log_time=t, publish_time=t,
                                 data=json.dumps(body).encode())

    def add_capture(self, capture: Any, name: str = "capture",
                    scenario: str | None = None) -> None:
        """Write one :class:`emulator.Capture` (or any object with ``codes``, ``lsb``,
        ``rate_hz``, ``start_s``, ``mode``, ``meta``): raw codes, scaling, plot channel.

        Parameters
        ----------
        capture : Capture
            The capture.
        name : str
            Topic prefix, unique within the file.
        scenario : str, optional
            The scenario as TOML text, stored as the ``scenario`` metadata record.
        """
        if not name or "/" in name:
            raise RecordingError(f"capture name {name!r} must be non-empty without '/'")
        if name in self._captures:
            raise RecordingError(f"capture {name!r} is already in {self.path}")
        self._captures.append(name)
        rate = float(capture.rate_hz)
        start_s = float(capture.start_s)
        n = len(capture.codes["vm"])
        batch = max(1, round(self.batch_s * rate))
        raw_schema = self._schema(RAW_SCHEMA, RAW_SCHEMA_ENCODING, RAW_SCHEMA_TEXT)
        for channel, codes in capture.codes.items():
            codes = np.asarray(codes)
            dtype = codes.dtype.newbyteorder("<")
            meta = {"dtype": dtype.str, "lsb": repr(float(capture.lsb[channel])),
                    "unit": _UNITS.get(channel, ""), "rate_hz": repr(rate),
                    "n_samples": str(n), "start_s": repr(start_s)}
            cid = self._writer.register_channel(f"/{name}/raw/{channel}", RAW_ENCODING,
                                                raw_schema, meta)
            data = codes.astype(dtype, copy=False)
            for first in range(0, n, batch):
                t = self._stamp(start_s + first / rate)
                self._writer.add_message(cid, log_time=t, publish_time=t, sequence=first,
                                         data=data[first:first + batch].tobytes())
        self._add_plot(capture, name, rate, start_s, n)
        self._stamp(start_s + n / rate)          # what follows the capture comes after it
        meta = {"rate_hz": rate, "start_s": start_s, "n_samples": n,
                "mode": getattr(capture, "mode", ""), "run": _plain(getattr(capture, "meta", {}))}
        truth = getattr(capture, "truth", {}) or {}
        for key in ("vd_harmonics", "rpm", "disk", "bias_m_s", "noise_m_s", "saturation"):
            if key in truth:
                meta[f"truth_{key}"] = _plain(truth[key])
        self.add_metadata(f"capture/{name}", meta)
        self.add_metadata(f"scaling/{name}", {ch: {"lsb": float(capture.lsb[ch]),
                                                    "unit": _UNITS.get(ch, "")}
                                              for ch in capture.codes})
        if scenario is not None:
            self._writer.add_metadata("scenario", {"toml": scenario})

    def _add_plot(self, capture: Any, name: str, rate: float, start_s: float, n: int) -> None:
        schema = self._schema(PLOT_SCHEMA, "jsonschema", json.dumps(_PLOT_JSON_SCHEMA).encode())
        cid = self._writer.register_channel(f"/{name}/plot", "json", schema,
                                            {"decimation": "block mean"})
        step = max(1, round(rate / self.plot_rate_hz))
        m = n // step
        if m == 0:
            return
        means = {}
        for field_name, (channel, scale) in PLOT_FIELDS.items():
            if channel in capture.codes:
                codes = np.asarray(capture.codes[channel][:m * step], dtype=float)
                block_mean = codes.reshape(m, step).mean(axis=1)
                means[field_name] = block_mean * capture.lsb[channel] * scale
        for i in range(m):
            t = self._stamp(start_s + (i * step + (step - 1) / 2) / rate)
            body = {k: round(float(v[i]), 6) for k, v in means.items()}
            self._writer.add_message(cid, log_time=t, publish_time=t, sequence=i,
                                     data=json.dumps(body).encode())


def _plain(value: Any) -> Any:
    """numpy values and arrays as JSON-able Python data."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


_PLOT_JSON_SCHEMA = {
    "title": PLOT_SCHEMA,
    "description": "Block means of one capture for plotting (lossy; raw codes are on /raw/*).",
    "type": "object",
    "properties": {
        "vm_mm_s": {"type": "number", "description": "measured velocity v_m, mm/s"},
        "uf_mv": {"type": "number", "description": "controller output u_f, mV"},
        "vr_mm_s": {"type": "number", "description": "reference velocity v_r, mm/s"},
        "inj_mm_s": {"type": "number", "description": "injection, mm/s"},
    },
}

_LOG_JSON_SCHEMA = {
    "title": LOG_SCHEMA,
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                       "nsec": {"type": "integer"}}},
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
    },
}


# -- a Foxglove layout -----------------------------------------------------------------------

#: the file name of the layout written beside a run's recording
LAYOUT_FILE = "foxglove_layout.json"

_LAYOUT_PANELS = (("vm_mm_s", "measured velocity v_m [mm/s]", "#1f4e9a"),
                  ("uf_mv", "controller output u_f [mV]", "#c0392b"),
                  ("inj_mm_s", "injection and reference [mm/s]", "#2e8b57"))


def foxglove_layout(captures: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """A Foxglove layout for a recording with these captures: three plots (v_m, u_f, the
    injection and the reference) of every capture's ``/<capture>/plot`` channel on the
    recording's one timeline (board time, ``log_time``), and the ``/log`` panel.

    Parameters
    ----------
    captures : sequence of str
        Capture names, in recording order.

    Returns
    -------
    dict
        The layout as Foxglove imports it (``configById``, ``layout``, ...).
    """
    config: dict[str, Any] = {}
    ids = []
    for i, (field_name, title, color) in enumerate(_LAYOUT_PANELS):
        fields = [field_name] if field_name != "inj_mm_s" else ["inj_mm_s", "vr_mm_s"]
        paths = [{"value": f"/{name}/plot.{f}", "enabled": True, "color": color,
                  "label": f"{name} {f.split('_')[0]}", "timestampMethod": "receiveTime"}
                 for name in captures for f in fields]
        pid = f"Plot!fineseek{i}"
        config[pid] = {"title": title, "paths": paths, "showLegend": False,
                       "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True,
                       "xAxisVal": "timestamp"}
        ids.append(pid)
    config["RosOut!fineseeklog"] = {"title": "events (/log)", "topicToRender": "/log",
                                    "searchTerms": [], "minLogLevel": 1}
    plots: Any = ids[-1]
    for n, pid in enumerate(reversed(ids[:-1]), start=2):   # equal heights: 1/n on top
        plots = {"first": pid, "second": plots, "direction": "column",
                 "splitPercentage": round(100.0 / n, 3)}
    return {"configById": config, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0},
            "layout": {"first": plots, "second": "RosOut!fineseeklog", "direction": "row",
                       "splitPercentage": 70.0}}


def write_layout(path: str | Path, captures: list[str] | tuple[str, ...]) -> Path:
    """Write :func:`foxglove_layout` as JSON to ``path`` (atomically)."""
    from bench.files import atomic_write

    return atomic_write(path, json.dumps(foxglove_layout(captures), indent=2) + "\n")


# -- reading --------------------------------------------------------------------------------
@dataclass
class RecordedCapture:
    """A capture read back: codes bit-exact, their scaling, and its metadata.

    Attributes
    ----------
    rate_hz, start_s : float
    codes : dict of str to ndarray
        The integer codes with the dtypes they were written with.
    lsb : dict of str to float
        SI value per code.
    units : dict of str to str
    meta : dict
        The ``capture/<name>`` metadata (mode, run parameters, truth harmonics...).
    """

    rate_hz: float
    start_s: float
    codes: dict[str, np.ndarray]
    lsb: dict[str, float]
    units: dict[str, str]
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(next(iter(self.codes.values())).shape[0])

    def si(self, channel: str) -> np.ndarray:
        """A channel in SI units (``units[channel]``)."""
        return self.codes[channel] * self.lsb[channel]


@dataclass
class RecordingContents:
    """Everything :func:`read_recording` found in a file."""

    captures: dict[str, RecordedCapture]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    logs: list[dict[str, Any]]

    @property
    def scenario_toml(self) -> str | None:
        """The scenario TOML text, if the file has one."""
        return self.metadata.get("scenario", {}).get("toml")


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of a recording, without reading its messages.

    Raises
    ------
    RecordingError
        The file is missing or not a readable MCAP file.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    try:
        with path.open("rb") as stream:
            return {m.name: dict(m.metadata) for m in make_reader(stream).iter_metadata()}
    except (McapError, OSError, ValueError, KeyError, EOFError, AssertionError) as exc:
        raise RecordingError(f"{path}: not a readable MCAP recording ({exc})") from None


def read_recording(path: str | Path) -> RecordingContents:
    """Read a recording written by :class:`Recording`.

    Raises
    ------
    RecordingError
        The file is missing, not MCAP, truncated or corrupt, or a raw channel is incomplete.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    try:
        with path.open("rb") as stream:
            reader = make_reader(stream, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                raise RecordingError(f"{path}: no summary section (truncated recording?)")
            raw: dict[str, dict[str, list[tuple[int, bytes]]]] = {}
            chan_meta: dict[tuple[str, str], dict[str, str]] = {}
            logs: list[dict[str, Any]] = []
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                parts = channel.topic.strip("/").split("/")
                if len(parts) == 3 and parts[1] == "raw":
                    raw.setdefault(parts[0], {}).setdefault(parts[2], []).append(
                        (message.sequence, message.data))
                    chan_meta[(parts[0], parts[2])] = dict(channel.metadata)
                elif channel.topic == "/log":
                    logs.append(json.loads(message.data))
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    except RecordingError:
        raise
    except (McapError, OSError, ValueError, KeyError, EOFError, AssertionError) as exc:
        raise RecordingError(f"{path}: not a readable MCAP recording ({exc})") from None
    except Exception as exc:  # zstd and struct errors from a damaged chunk
        raise RecordingError(f"{path}: corrupt recording ({type(exc).__name__}: {exc})") from None

    captures = {}
    for name, channels in raw.items():
        codes, lsb, units = {}, {}, {}
        rate = start = None
        for ch, batches in channels.items():
            meta = chan_meta[(name, ch)]
            try:
                dtype = np.dtype(meta["dtype"])
                n = int(meta["n_samples"])
                rate, start = float(meta["rate_hz"]), float(meta["start_s"])
                lsb[ch] = float(meta["lsb"])
            except (KeyError, TypeError, ValueError) as exc:
                raise RecordingError(f"{path}: /{name}/raw/{ch} has bad metadata ({exc})") from None
            units[ch] = meta.get("unit", "")
            batches.sort(key=lambda b: b[0])
            arr = np.frombuffer(b"".join(d for _, d in batches), dtype=dtype)
            expected_first = 0
            for first, d in batches:
                if first != expected_first:
                    raise RecordingError(
                        f"{path}: /{name}/raw/{ch} misses samples at {expected_first}")
                expected_first += len(d) // dtype.itemsize
            if arr.size != n:
                raise RecordingError(
                    f"{path}: /{name}/raw/{ch} holds {arr.size} samples, metadata says {n}")
            codes[ch] = arr.astype(dtype.newbyteorder("="))
        cap_meta = {}
        for k, v in metadata.get(f"capture/{name}", {}).items():
            try:
                cap_meta[k] = json.loads(v)
            except json.JSONDecodeError:
                cap_meta[k] = v
        captures[name] = RecordedCapture(rate_hz=rate or 0.0, start_s=start or 0.0, codes=codes,
                                         lsb=lsb, units=units, meta=cap_meta)
    return RecordingContents(captures=captures, metadata=metadata, attachments=attachments,
                             logs=logs)
