"""Scenario files: the TRUE drive the emulator runs (actuator, driver, disk, converters, DSP).

A scenario is a TOML file with the sections and keys of ``default_scenario.toml`` (documented
key by key in docs/scenario.md). Every key is optional in a user's file: missing keys keep the
built-in default (the paper's DVD 12X drive). Unknown sections or keys, wrong types and
out-of-range values raise :class:`~emulator.errors.ScenarioError` naming the key.

Units follow the key names: SI unless the name says otherwise (``harmonics_mm_s``,
``track_pitch_um``); properties on :class:`Scenario` give the SI values the kernel uses.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from emulator.errors import ScenarioError


@dataclass(frozen=True)
class ActuatorConfig:
    """True fine actuator, eq. (1): ``P_f(s) = k s / (s^2 + alpha s + beta)`` in (m/s)/A."""

    k: float
    alpha: float
    beta: float


@dataclass(frozen=True)
class DriverConfig:
    """Voltage-to-current driver ``kv wc / (s + wc)`` (A/V) with its output current clipped."""

    kv: float
    cutoff_hz: float
    current_limit_a: float


@dataclass(frozen=True)
class DiskConfig:
    """Velocity disturbance of the disk (harmonics of rotation, noise, bias)."""

    rpm: float
    reference_rpm: float
    harmonics_mm_s: tuple[float, ...]
    variation: float
    seed: int
    noise_mm_s: float
    bias_mm_s: float


@dataclass(frozen=True)
class AdcConfig:
    """The v_m and u_f converters."""

    bits: int
    rate_hz: float
    vm_full_scale_m_s: float
    uf_full_scale_v: float
    uf_noise_v: float


@dataclass(frozen=True)
class DspConfig:
    """The board's controller loop (docs/dsp_format.md)."""

    loop_rate_hz: float
    delay_ticks: int
    dac_bits: int


@dataclass(frozen=True)
class SeekConfig:
    """The fine seek reference profile."""

    track_pitch_um: float
    tracks: int
    peak_velocity_mm_s: float
    sled_time_constant_ms: float


# (section, key) -> (lower bound, upper bound, bound inclusive?) for numeric checks.
_POSITIVE = (0.0, math.inf, False)
_NON_NEGATIVE = (0.0, math.inf, True)
_LIMITS: dict[tuple[str, str], tuple[float, float, bool]] = {
    ("actuator", "k"): _POSITIVE,
    ("actuator", "alpha"): _POSITIVE,
    ("actuator", "beta"): _POSITIVE,
    ("driver", "kv"): _POSITIVE,
    ("driver", "cutoff_hz"): _POSITIVE,
    ("driver", "current_limit_a"): _POSITIVE,
    ("disk", "rpm"): _NON_NEGATIVE,
    ("disk", "reference_rpm"): _POSITIVE,
    ("disk", "variation"): (0.0, 1.0, True),
    ("disk", "seed"): _NON_NEGATIVE,
    ("disk", "noise_mm_s"): _NON_NEGATIVE,
    ("adc", "bits"): (2, 16, True),
    ("adc", "rate_hz"): _POSITIVE,
    ("adc", "vm_full_scale_m_s"): _POSITIVE,
    ("adc", "uf_full_scale_v"): _POSITIVE,
    ("adc", "uf_noise_v"): _NON_NEGATIVE,
    ("dsp", "loop_rate_hz"): _POSITIVE,
    ("dsp", "delay_ticks"): (0, 64, True),
    ("dsp", "dac_bits"): (2, 16, True),
    ("seek", "track_pitch_um"): _POSITIVE,
    ("seek", "peak_velocity_mm_s"): _POSITIVE,
    ("seek", "sled_time_constant_ms"): _NON_NEGATIVE,
}

_SECTIONS: dict[str, type] = {
    "actuator": ActuatorConfig,
    "driver": DriverConfig,
    "disk": DiskConfig,
    "adc": AdcConfig,
    "dsp": DspConfig,
    "seek": SeekConfig,
}


def _check_value(section: str, key: str, annotation: Any, value: Any) -> Any:
    """Coerce one TOML value to the declared type or raise ScenarioError naming the key."""
    name = f"[{section}] {key}"
    if annotation in (float, "float"):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{name} must be a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ScenarioError(f"{name} must be finite, got {value!r}")
    elif annotation in (int, "int"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    else:  # tuple[float, ...]
        if not isinstance(value, list | tuple):
            raise ScenarioError(f"{name} must be a list of numbers, got {type(value).__name__}")
        items = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise ScenarioError(f"{name}[{i}] must be a number, got {item!r}")
            if not math.isfinite(item) or item < 0:
                raise ScenarioError(f"{name}[{i}] must be finite and >= 0, got {item!r}")
            items.append(float(item))
        return tuple(items)
    limits = _LIMITS.get((section, key))
    if limits is not None:
        lo, hi, inclusive = limits
        ok = (lo <= value <= hi) if inclusive else (lo < value <= hi)
        if not ok:
            bound = f"[{lo}, {hi}]" if inclusive else f"({lo}, {hi}]"
            raise ScenarioError(f"{name} = {value!r} is outside {bound}")
    return value


def _build_section(section: str, cls: type, data: Any, base: Any) -> Any:
    if not isinstance(data, dict):
        raise ScenarioError(f"[{section}] must be a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    for key in data:
        if key not in known:
            raise ScenarioError(
                f"unknown key [{section}] {key} (known: {', '.join(sorted(known))})")
    values = {}
    for f in fields(cls):
        if f.name in data:
            annotation = hints[f.name]
            if isinstance(annotation, types.GenericAlias):
                annotation = "list"
            values[f.name] = _check_value(section, f.name, annotation, data[f.name])
        elif base is not None:
            values[f.name] = getattr(base, f.name)
        else:
            raise ScenarioError(f"missing key [{section}] {f.name}")
    return cls(**values)


@dataclass(frozen=True)
class Scenario:
    """One emulated drive: the truth the kernel runs.

    Build it with :meth:`default`, :meth:`load` or :meth:`from_dict`; derive variants with
    :meth:`replace`. Sections are frozen dataclasses with the TOML keys as attributes.
    """

    actuator: ActuatorConfig
    driver: DriverConfig
    disk: DiskConfig
    adc: AdcConfig
    dsp: DspConfig
    seek: SeekConfig
    source: str = field(default="<default>", compare=False)

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def default(cls) -> Scenario:
        """The built-in scenario (the paper's DVD drive at 12X), ``default_scenario.toml``."""
        text = resources.files("emulator").joinpath("default_scenario.toml").read_text()
        return cls._from_data(tomllib.loads(text), base=None, source="<default>")

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read a scenario TOML file; keys it omits keep the built-in default.

        Raises
        ------
        ScenarioError
            The file is missing or not TOML, or a key is unknown, of the wrong type or out of
            range (the message names the file and the key).
        """
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ScenarioError(f"{path}: no such scenario file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{path}: cannot read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
        try:
            return cls._from_data(data, base=cls.default(), source=str(path))
        except ScenarioError as exc:
            raise ScenarioError(f"{path}: {exc}") from None

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: Scenario | None = None) -> Scenario:
        """Build from plain data (the layout of :meth:`to_dict`); omitted keys come from
        ``base`` (default: the built-in scenario)."""
        return cls._from_data(data, base=base or cls.default(), source="<dict>")

    @classmethod
    def _from_data(cls, data: Any, base: Scenario | None, source: str) -> Scenario:
        if not isinstance(data, dict):
            raise ScenarioError("a scenario must be a table of sections")
        for section in data:
            if section not in _SECTIONS:
                raise ScenarioError(
                    f"unknown section [{section}] (known: {', '.join(_SECTIONS)})")
        built = {
            name: _build_section(name, sec_cls, data.get(name, {}),
                                 getattr(base, name) if base is not None else None)
            for name, sec_cls in _SECTIONS.items()
        }
        scenario = cls(**built, source=source)
        scenario._check_consistency()
        return scenario

    def _check_consistency(self) -> None:
        if self.adc.rate_hz != self.dsp.loop_rate_hz:
            raise ScenarioError(
                f"[adc] rate_hz = {self.adc.rate_hz} must equal [dsp] loop_rate_hz = "
                f"{self.dsp.loop_rate_hz} (one controller update per ADC sample)")
        if self.driver.cutoff_hz >= self.dsp.loop_rate_hz / 2:
            raise ScenarioError(
                f"[driver] cutoff_hz = {self.driver.cutoff_hz} must be below the Nyquist "
                f"frequency {self.dsp.loop_rate_hz / 2} Hz")
        nyquist_harmonics = self.dsp.loop_rate_hz / 2 / max(self.disk.rpm / 60.0, 1e-9)
        if len(self.disk.harmonics_mm_s) >= nyquist_harmonics:
            raise ScenarioError("[disk] harmonics_mm_s reaches beyond the Nyquist frequency")

    def replace(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some keys changed, e.g. ``sc.replace(disk={"rpm": 3600})``.

        Raises
        ------
        ScenarioError
            For an unknown section or key, or a bad value (named).
        """
        for name, values in sections.items():
            if name not in _SECTIONS:
                raise ScenarioError(f"unknown section [{name}] (known: {', '.join(_SECTIONS)})")
            if not isinstance(values, dict):
                raise ScenarioError(f"[{name}] replacement must be a dict of keys")
        out = self._from_data(sections, base=self, source=self.source)
        return dataclasses.replace(out, source=self.source)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain TOML-able data (lists for tuples), the layout of the scenario file."""
        out: dict[str, dict[str, Any]] = {}
        for name in _SECTIONS:
            sec = dataclasses.asdict(getattr(self, name))
            out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in sec.items()}
        return out

    def to_toml(self) -> str:
        """The scenario as TOML text that :meth:`load` reads back to an equal scenario."""
        lines: list[str] = []
        for name, sec in self.to_dict().items():
            lines.append(f"[{name}]")
            for key, value in sec.items():
                if isinstance(value, list):
                    text = "[" + ", ".join(repr(float(v)) for v in value) + "]"
                else:
                    text = repr(value)
                lines.append(f"{key} = {text}")
            lines.append("")
        return "\n".join(lines)

    # -- derived SI quantities --------------------------------------------------------------
    @property
    def tick_s(self) -> float:
        """Loop period (s)."""
        return 1.0 / self.dsp.loop_rate_hz

    @property
    def rotation_hz(self) -> float:
        """Disk rotation frequency (Hz)."""
        return self.disk.rpm / 60.0

    @property
    def vm_lsb_m_s(self) -> float:
        """v_m ADC LSB (m/s per code)."""
        return self.adc.vm_full_scale_m_s / 2 ** (self.adc.bits - 1)

    @property
    def uf_lsb_v(self) -> float:
        """u_f ADC LSB (V per code)."""
        return self.adc.uf_full_scale_v / 2 ** (self.adc.bits - 1)

    @property
    def dac_lsb_v(self) -> float:
        """Controller output DAC LSB (V per code)."""
        return self.adc.uf_full_scale_v / 2 ** (self.dsp.dac_bits - 1)

    @property
    def track_pitch_m(self) -> float:
        """Track pitch (m)."""
        return self.seek.track_pitch_um * 1e-6
