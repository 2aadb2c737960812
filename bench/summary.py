"""``summary.json``: the machine-readable result of a bench run (contract in docs/summary.md).

The summary is plain JSON that later tools and checks read without fineseek. Every top-level
key is always present; a section whose step did not run (the run stopped earlier, or a
stand-alone command does only part of the work) is ``null``. Inside a section that is present,
every key of the contract is required. Extra keys are allowed everywhere (forward
compatibility) and are preserved, but never required.

Units are those of the key names: ``_hz`` hertz, ``_mm_s`` millimetres per second, ``_s``
seconds; ``k_c``, ``k_delta``, ``gamma``, ``lambda`` are dimensionless; the controller is in
V per (m/s) (``u_f = C (v_r - v_m)``).

:func:`write_summary` validates before it writes and replaces the file atomically;
:func:`read_summary` validates what it reads. Both raise :class:`SummaryError` (a
:class:`~bench.errors.UsageError`, exit code 2) with one line naming the offending key.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from bench.errors import UsageError
from bench.files import atomic_write

__all__ = [
    "OUTCOMES",
    "READABLE_VERSIONS",
    "SCHEMA_VERSION",
    "SECTIONS",
    "SummaryError",
    "build_summary",
    "discrete_section",
    "read_summary",
    "to_jsonable",
    "validate_section",
    "validate_summary",
    "write_summary",
]

SCHEMA_VERSION = 3
"""Version of the summary contract. Version 2 scores the seek test's tracking error and gives
each seek figure its verdict (``seek.checks``), and adds ``seek_comparison``; version 3 adds
``identification`` (the loop as measured by the stepped sine); files of versions 1 and 2 are
still read (without the sections they did not have)."""

READABLE_VERSIONS = (1, 2, 3)
"""Schema versions :func:`read_summary` accepts."""

OUTCOMES = ("PASS", "FAIL", "ERROR", "ABORTED")
"""Allowed values of ``outcome`` (see :class:`bench.steps.Outcome`)."""


class SummaryError(UsageError):
    """A summary does not follow the contract (missing key, wrong type, bad JSON)."""


# ---------------------------------------------------------------------------------------------
# Value checkers: each returns None when the value is acceptable, else a short description of
# what was expected. Kept tiny and explicit rather than pulling in a schema library.

Checker = Callable[[Any], str | None]


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _number(*, low: float | None = None, strict_low: bool = False) -> Checker:
    def check(v: Any) -> str | None:
        if not _is_number(v):
            return "a finite number"
        if low is not None and (v <= low if strict_low else v < low):
            return f"a number {'>' if strict_low else '>='} {low:g}"
        return None

    return check


def _integer(*, low: int | None = None, high: int | None = None) -> Checker:
    def check(v: Any) -> str | None:
        if not isinstance(v, int) or isinstance(v, bool):
            return "an integer"
        if low is not None and v < low:
            return f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
        if high is not None and v > high:
            return f"an integer <= {high}" if low is None else f"an integer in [{low}, {high}]"
        return None

    return check


def _boolean(v: Any) -> str | None:
    return None if isinstance(v, bool) else "true or false"


def _string(v: Any) -> str | None:
    return None if isinstance(v, str) and v != "" else "a non-empty string"


def _nullable(inner: Checker) -> Checker:
    def check(v: Any) -> str | None:
        if v is None:
            return None
        err = inner(v)
        return None if err is None else f"{err} or null"

    return check


def _one_of(*values: str) -> Checker:
    def check(v: Any) -> str | None:
        return None if v in values else "one of " + ", ".join(values)

    return check


def _polynomial(v: Any) -> str | None:
    if not isinstance(v, list) or not v or not all(_is_number(c) for c in v):
        return "a non-empty list of finite numbers (highest power first)"
    if v[0] == 0:
        return "a polynomial whose leading coefficient is not 0"
    return None


def _numbers(n: int) -> Checker:
    def check(v: Any) -> str | None:
        if not isinstance(v, list) or len(v) != n or not all(_is_number(c) for c in v):
            return f"a list of {n} finite numbers"
        return None

    return check


def _crossovers(v: Any) -> str | None:
    expected = "a frequency > 0 or an ascending list of them (empty: no gain crossover)"
    if _is_number(v):
        return None if v > 0 else expected
    if not isinstance(v, list) or not all(_is_number(x) and x > 0 for x in v):
        return expected
    return None if all(a < b for a, b in zip(v, v[1:], strict=False)) else expected


# A schema is a mapping key -> checker, or key -> nested schema (a dict). Lists of records and
# maps keyed by free-form strings are handled by the helpers below.

_HARMONIC = {"frequency_hz": _number(low=0, strict_low=True), "amplitude_mm_s": _number(low=0)}
_SECTION = {"b": _numbers(3), "a": _numbers(2), "shift": _integer()}

SECTIONS: dict[str, dict[str, Any]] = {
    "gain_adjustment": {
        "k_c": _number(low=0, strict_low=True),
        "k_delta": _number(low=0, strict_low=True),
        "iterations": _integer(low=0),
        "frequency_hz": _number(low=0, strict_low=True),
    },
    "identification": {},   # the stepped sine; checked by _check_identification
    "disturbance": {},  # rpm -> {harmonics, disks}; checked by _check_disturbance
    "weight": {"num": _polynomial, "den": _polynomial},
    "controller": {
        "num": _polynomial,
        "den": _polynomial,
        "order": _integer(low=0),
        "gamma": _number(low=0),
        "lambda": _number(low=0),
        "robust_gamma_worst": _number(low=0),
        "crossover_hz": _crossovers,
    },
    "discrete": {
        "rate_hz": _number(low=0, strict_low=True),
        "format": _string,
        "sections": [_SECTION],  # a list of records
    },
    "flash": {
        "bank": _integer(low=0),
        "crc32": _integer(low=0, high=0xFFFFFFFF),
        "verified": _boolean,
    },
    "seek": {},             # checked by _check_seek (the figures, their checks, the verdict)
    "seek_comparison": {},  # checked by _check_seek_comparison
}
"""The result sections of the contract, each ``null`` when its step did not run."""

# The seek test's figures (mm/s), each with its check: the limit it must stay within and the
# verdict. bench.seek_test produces them; the contract is written out here.
_SEEK_FIGURES = ("tracking_error_mm_s", "max_error_mm_s", "residual_mm_s")
_SEEK_CHECK = {"label": _string, "limit": _string,
               "limit_mm_s": _number(low=0, strict_low=True), "pass": _boolean}
_SEEK = {
    "tracks": _integer(low=1),
    **{key: _number(low=0) for key in _SEEK_FIGURES},
    "pass": _boolean,
    "checks": {key: _SEEK_CHECK for key in _SEEK_FIGURES},
    "verdict": _string,
}
_SEEK_V1 = {"tracks": _integer(low=1), "max_error_mm_s": _number(low=0),
            "residual_mm_s": _number(low=0), "pass": _boolean}

_MEASUREMENT = {
    "value": lambda v: None if v is None or isinstance(v, str | bool) or _is_number(v)
    else "a finite number, a boolean, a string or null",
    "unit": _nullable(_string),
    "low": _nullable(_number()),
    "high": _nullable(_number()),
    "pass": _nullable(_boolean),
    "step": _string,
    "doc": lambda v: None if isinstance(v, str) else "a string",
}

_TOP = {
    "schema_version": _integer(low=1),
    "outcome": _one_of(*OUTCOMES),
    "error": _nullable(_string),
    "software_version": _string,
    "scenario": _string,
    "board": _nullable(_string),
    "firmware": _nullable(_string),
    "started_utc": _string,
    "finished_utc": _nullable(_string),
}


class _Invalid(Exception):
    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"key '{key}': {problem}")
        self.key = key


def _describe(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "an object"
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    return type(v).__name__ + f" {v!r}"


def _check_record(obj: Any, schema: Mapping[str, Any], where: str) -> None:
    if not isinstance(obj, dict):
        raise _Invalid(where, f"expected an object, got {_describe(obj)}")
    for key, spec in schema.items():
        path = f"{where}.{key}" if where else key
        if key not in obj:
            raise _Invalid(path, "missing")
        value = obj[key]
        if isinstance(spec, dict):
            _check_record(value, spec, path)
        elif isinstance(spec, list):
            if not isinstance(value, list):
                raise _Invalid(path, f"expected a list, got {_describe(value)}")
            for i, item in enumerate(value):
                _check_record(item, spec[0], f"{path}[{i}]")
        else:
            problem = spec(value)
            if problem is not None:
                raise _Invalid(path, f"expected {problem}, got {_describe(value)}")


def _check_string_map(obj: Any, where: str, check_key: Callable[[str], str | None],
                      check_value: Callable[[Any, str], None]) -> None:
    if not isinstance(obj, dict):
        raise _Invalid(where, f"expected an object, got {_describe(obj)}")
    for key, value in obj.items():
        problem = check_key(key)
        if problem is not None:
            raise _Invalid(f"{where}.{key}", problem)
        check_value(value, f"{where}.{key}")


def _rpm_key(key: str) -> str | None:
    try:
        rpm = float(key)
    except ValueError:
        return "the key must be the rotation speed in rpm, as a string such as \"7200\""
    if not math.isfinite(rpm) or rpm <= 0:
        return "the rotation speed must be a positive number of rpm"
    return None


def _check_disturbance(obj: Any) -> None:
    def entry(value: Any, path: str) -> None:
        _check_record(value, {"harmonics": [_HARMONIC], "disks": _integer(low=1)}, path)

    _check_string_map(obj, "disturbance", _rpm_key, entry)
    if not obj:
        raise _Invalid("disturbance", "expected at least one rotation speed, got an empty object")


def _check_seek(obj: Any, where: str = "seek", version: int = SCHEMA_VERSION) -> None:
    """A seek test's record; from version 2 on, every check's verdict must agree with its
    figure and limit, and ``pass`` with the checks."""
    if version < 2:
        _check_record(obj, _SEEK_V1, where)
        return
    _check_record(obj, _SEEK, where)
    for key in _SEEK_FIGURES:
        check = obj["checks"][key]
        within = obj[key] <= check["limit_mm_s"]
        if check["pass"] is not within:
            raise _Invalid(f"{where}.checks.{key}.pass",
                           f"{check['pass']} disagrees with {key} = {obj[key]:g} against "
                           f"the limit {check['limit_mm_s']:g}")
    verdicts = all(obj["checks"][key]["pass"] for key in _SEEK_FIGURES)
    if obj["pass"] is not verdicts:
        raise _Invalid(f"{where}.pass", f"{obj['pass']} disagrees with the checks "
                                        f"(all pass: {verdicts})")


def _check_seek_comparison(obj: Any) -> None:
    if not isinstance(obj, dict):
        raise _Invalid("seek_comparison", f"expected an object, got {_describe(obj)}")
    for key in ("designed", "paper"):
        if key not in obj:
            raise _Invalid(f"seek_comparison.{key}", "missing")
    if obj["designed"] is not None:
        _check_seek(obj["designed"], "seek_comparison.designed")
    _check_seek(obj["paper"], "seek_comparison.paper")


def _interval(v: Any) -> str | None:
    if not isinstance(v, list) or len(v) != 2 or not all(_is_number(x) for x in v) \
            or v[0] > v[1]:
        return "an interval [low, high] of finite numbers, low <= high"
    return None


def _ascending_hz(v: Any) -> str | None:
    expected = "an ascending list of frequencies > 0 (empty: no gain crossover)"
    if not isinstance(v, list) or not all(_is_number(x) and x > 0 for x in v):
        return expected
    return None if all(a < b for a, b in zip(v, v[1:], strict=False)) else expected


_MARGINS = {"phase_margin_deg": _nullable(_number()), "gain_margin_db": _nullable(_number()),
            "crossover_hz": _ascending_hz, "stability_margin": _number(low=0)}
_IDENTIFIED = {
    **{key: _number(low=0, strict_low=True) for key in ("k", "alpha", "beta", "k_c")},
    **{f"{key}_std": _number(low=0) for key in ("k", "alpha", "beta")},
    **{f"{key}_ci": _interval for key in ("k", "alpha", "beta", "k_c")},
    "confidence": lambda v: None if _is_number(v) and 0 < v < 1 else "a number in (0, 1)",
}
_IDENTIFICATION = {
    "points": _integer(low=1),
    "rpm": _number(low=0),
    "band_hz": _interval,
    "board_time_s": _number(low=0),
    "coherence_min": lambda v: None if _is_number(v) and 0 <= v <= 1 else "a number in [0, 1]",
    "identified": _IDENTIFIED,
}


def _check_identification(obj: Any) -> None:
    """The stepped sine's identification: each coefficient inside its own interval, the
    measured margins required, the models' margins optional (null)."""
    _check_record(obj, _IDENTIFICATION, "identification")
    ident = obj["identified"]
    for key in ("k", "alpha", "beta", "k_c"):
        lo, hi = ident[f"{key}_ci"]
        if not lo <= ident[key] <= hi:
            raise _Invalid(f"identification.identified.{key}_ci",
                           f"[{lo:g}, {hi:g}] does not hold {key} = {ident[key]:g}")
    margins = obj.get("margins")
    if not isinstance(margins, dict):
        raise _Invalid("identification.margins", f"expected an object, got {_describe(margins)}")
    if "measured" not in margins:
        raise _Invalid("identification.margins.measured", "missing")
    for name, value in margins.items():
        if value is None and name != "measured":
            continue
        _check_record(value, _MARGINS, f"identification.margins.{name}")


_CUSTOM: dict[str, Callable[[Any], None]] = {
    "disturbance": _check_disturbance,
    "seek": _check_seek,
    "seek_comparison": _check_seek_comparison,
    "identification": _check_identification,
}


def _check_durations(obj: Any) -> None:
    def duration(value: Any, path: str) -> None:
        problem = _number(low=0)(value)
        if problem is not None:
            raise _Invalid(path, f"expected {problem} (seconds), got {_describe(value)}")

    _check_string_map(obj, "durations_s", lambda k: None if k else "empty step name", duration)


def _check_measurements(obj: Any) -> None:
    def measurement(value: Any, path: str) -> None:
        _check_record(value, _MEASUREMENT, path)

    _check_string_map(obj, "measurements", lambda k: None if k else "empty name", measurement)


def _validate(data: Any) -> None:
    if not isinstance(data, dict):
        raise _Invalid("(top level)", f"expected an object, got {_describe(data)}")
    _check_record(data, _TOP, "")
    version = data["schema_version"]
    if version not in READABLE_VERSIONS:
        raise _Invalid("schema_version", f"{version} is not a version this fineseek reads "
                                         f"({', '.join(map(str, READABLE_VERSIONS))})")
    for name, schema in SECTIONS.items():
        if name == "seek_comparison" and version < 2 and name not in data:
            continue  # version 1 had no comparison
        if name == "identification" and version < 3 and name not in data:
            continue  # versions 1 and 2 had no stepped sine
        if name not in data:
            raise _Invalid(name, "missing (use null when the step did not run)")
        section = data[name]
        if section is None:
            continue
        if name == "seek":
            _check_seek(section, version=version)
        elif name in _CUSTOM:
            _CUSTOM[name](section)
        else:
            _check_record(section, schema, name)
    for name, check in (("durations_s", _check_durations),
                        ("measurements", _check_measurements)):
        if name not in data:
            raise _Invalid(name, "missing")
        check(data[name])


def validate_section(name: str, data: Any) -> None:
    """Check one result section (``"seek"``, ``"controller"``, ...) against the contract.

    Parameters
    ----------
    name : str
        A key of :data:`SECTIONS`.
    data : object
        The section's content (plain JSON types).

    Raises
    ------
    SummaryError
        When ``name`` is not a section of the contract or ``data`` breaks it.
    """
    if name not in SECTIONS:
        raise SummaryError(
            f"summary: unknown section {name!r} (known: {', '.join(SECTIONS)})"
        )
    try:
        if name in _CUSTOM:
            _CUSTOM[name](data)
        else:
            _check_record(data, SECTIONS[name], name)
    except _Invalid as exc:
        raise SummaryError(f"summary: {exc}") from None


def validate_summary(data: Any) -> None:
    """Check that ``data`` follows the summary contract.

    Parameters
    ----------
    data : object
        The decoded JSON (dicts, lists, str, int, float, bool, None).

    Raises
    ------
    SummaryError
        On the first violation, with one line naming the key (``controller.gamma``).
    """
    try:
        _validate(data)
    except _Invalid as exc:
        raise SummaryError(f"summary: {exc}") from None


# ---------------------------------------------------------------------------------------------
# Conversion, building, writing, reading


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars and arrays, tuples and mappings to plain JSON types.

    Parameters
    ----------
    value : object
        Nested data that may hold numpy values (``np.float64``, ``np.ndarray``, ...).

    Returns
    -------
    object
        The same data made of dict, list, str, int, float, bool and None only.
    """
    if value is None or type(value) in (str, bool, int, float):
        return value
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    tolist = getattr(value, "tolist", None)  # numpy scalar or array, without importing numpy
    if callable(tolist):
        return to_jsonable(tolist())
    for plain in (bool, int, float, str):  # subclasses: StrEnum, IntEnum, ...
        if isinstance(value, plain):
            return plain(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"cannot store a {type(value).__name__} in summary.json")


def build_summary(
    *,
    outcome: str,
    software_version: str,
    scenario: str,
    started_utc: str,
    finished_utc: str | None = None,
    error: str | None = None,
    board: str | None = None,
    firmware: str | None = None,
    sections: Mapping[str, Mapping[str, Any] | None] | None = None,
    durations_s: Mapping[str, float] | None = None,
    measurements: Mapping[str, Mapping[str, Any]] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble a summary dictionary with every top-level key of the contract.

    Parameters
    ----------
    outcome : {"PASS", "FAIL", "ERROR", "ABORTED"}
        The run's outcome.
    software_version, scenario : str
        fineseek's version; the scenario's name or file path.
    started_utc, finished_utc : str
        ISO 8601 UTC timestamps of the run.
    error : str, optional
        One line describing why the run ended in ERROR, FAIL or ABORTED.
    board, firmware : str, optional
        Board identification and firmware version as the board reported them.
    sections : mapping, optional
        Result sections by name (see :data:`SECTIONS`); missing sections become ``null``.
    durations_s : mapping, optional
        Wall time of each step in seconds.
    measurements : mapping, optional
        Declared measurements by name (``value``, ``unit``, ``low``, ``high``, ``pass``,
        ``step``, ``doc``).
    extra : mapping, optional
        Additional top-level keys (must not collide with the contract's).

    Returns
    -------
    dict
        The summary, not yet validated (:func:`write_summary` validates).
    """
    sections = dict(sections or {})
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        raise ValueError(f"unknown summary section(s): {', '.join(sorted(unknown))}")
    data: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "outcome": outcome,
        "error": error,
        "software_version": software_version,
        "scenario": scenario,
        "board": board,
        "firmware": firmware,
        "started_utc": started_utc,
        "finished_utc": finished_utc,
    }
    for name in SECTIONS:
        data[name] = sections.get(name)
    data["durations_s"] = dict(durations_s or {})
    data["measurements"] = {k: dict(v) for k, v in (measurements or {}).items()}
    for key, value in (extra or {}).items():
        if key in data:
            raise ValueError(f"extra summary key {key!r} collides with the contract")
        data[key] = value
    return to_jsonable(data)


def discrete_section(rate_hz: float, format_name: str, sections: Any, shifts: Any,
                     gain: int | None = None) -> dict[str, Any]:
    """The ``discrete`` section from an integer realization.

    Parameters
    ----------
    rate_hz : float
        The board's loop rate in Hz.
    format_name : str
        The board's fixed-point format identifier (``"FSQ29-DF1"``).
    sections : array_like, shape (n, 5)
        Integer coefficients ``b0 b1 b2 a1 a2`` of each second-order section (a0 = 1 implied),
        as design.json's ``discrete.sections`` holds them.
    shifts : array_like, shape (n,)
        Numerator shift of each section.
    gain : int, optional
        The gain register.

    Returns
    -------
    dict
        ``{"rate_hz", "format", "sections": [{"b": [..3], "a": [..2], "shift"}], "gain"}``.
    """
    rows = to_jsonable(sections)
    shift_list = to_jsonable(shifts)
    if not isinstance(rows, list) or not all(isinstance(r, list) and len(r) == 5 for r in rows):
        raise SummaryError("summary: discrete sections must be rows of 5 coefficients "
                           "(b0 b1 b2 a1 a2)")
    if not isinstance(shift_list, list) or len(shift_list) != len(rows):
        raise SummaryError(f"summary: {len(rows)} discrete sections but "
                           f"{len(shift_list) if isinstance(shift_list, list) else 'no'} shifts")
    out: dict[str, Any] = {
        "rate_hz": to_jsonable(rate_hz), "format": format_name,
        "sections": [{"b": r[:3], "a": r[3:], "shift": sh} for r, sh in zip(rows, shift_list,
                                                                           strict=True)],
    }
    if gain is not None:
        out["gain"] = to_jsonable(gain)
    validate_section("discrete", out)
    return out


def write_summary(path: str | os.PathLike[str], summary: Mapping[str, Any]) -> Path:
    """Validate ``summary`` and write it as JSON to ``path``, atomically.

    Parameters
    ----------
    path : path-like
        Destination, normally ``RUN_DIR/summary.json``. Its directory must exist.
    summary : mapping
        A summary (see :func:`build_summary`); numpy values are converted.

    Returns
    -------
    pathlib.Path
        The written path.

    Raises
    ------
    SummaryError
        When the summary breaks the contract; nothing is written then.
    """
    data = to_jsonable(summary)
    validate_summary(data)
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    return atomic_write(path, text)


def read_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate a ``summary.json``.

    Parameters
    ----------
    path : path-like
        The summary file.

    Returns
    -------
    dict
        The decoded summary.

    Raises
    ------
    SummaryError
        One line naming the file and the problem: missing, unreadable, not JSON, or the key
        that breaks the contract.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SummaryError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SummaryError(f"{path}: cannot read: {exc}") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise SummaryError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    except ValueError as exc:
        raise SummaryError(f"{path}: {exc}") from None
    try:
        _validate(data)
    except _Invalid as exc:
        raise SummaryError(f"{path}: {exc}") from None
    return data


def _reject_constant(name: str) -> Any:
    raise ValueError(f"not valid JSON ({name} is not a JSON number)")
