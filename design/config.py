"""The design configuration: a TOML file, documented key by key in docs/design.md.

:meth:`DesignConfig.default` is the paper's DVD 12X drive (``design/default_design.toml``);
:meth:`DesignConfig.load` reads a file whose tables override the defaults key by key, so a
file needs to hold only what differs. Unknown tables, unknown keys and wrong types are a
:class:`~design.errors.ConfigError` naming the key.

The tables ``[plant]``, ``[uncertainty]``, ``[weight]``, ``[requirements]``,
``[implementation]``, ``[unmodelled]`` and ``[synthesis]`` are validated here. The tables listed in
:data:`DELEGATED_SECTIONS` belong to other design modules (gain adjustment, estimation, weight
fit, discretization, seek simulation); they are kept as plain dictionaries in
:attr:`DesignConfig.sections` and validated by the module that reads them.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from design.errors import ConfigError
from design.plant import Actuator, Bounds, Plant
from design.unmodelled import UnmodelledDynamics

__all__ = ["DesignConfig", "SynthesisOptions", "Implementation", "DELEGATED_SECTIONS",
           "DEFAULT_CONFIG_PATH"]

DEFAULT_CONFIG_PATH = Path(__file__).with_name("default_design.toml")

#: Tables read by other design modules; kept verbatim in ``DesignConfig.sections``.
DELEGATED_SECTIONS = ("gain_adjustment", "estimation", "weight_fit", "discretization", "seek")


@dataclass(frozen=True)
class Implementation:
    """The board the controller must run on (``[implementation]``).

    Attributes
    ----------
    loop_rate_hz : float
        Controller update rate [Hz].
    delay_ticks : int
        Computation delay [ticks]: the DAC takes the value computed this many ticks earlier.
    current_limit_a : float
        Driver current limit [A].
    vm_noise_rms_m_s : float
        Broadband noise on the measured velocity as the controller sees it [m/s rms].
    max_sections : int
        Second-order sections the board runs: the controller's order is at most twice this.
    """

    loop_rate_hz: float = 500e3
    delay_ticks: int = 1
    current_limit_a: float = 0.5
    vm_noise_rms_m_s: float = 0.05e-3
    max_sections: int = 4

    def effective_delay_s(self, driver_cutoff_hz: float | None) -> float:
        """Lag the synthesis model leaves out, as an equivalent delay [s].

        The computation delay, half a tick of zero-order hold, and the driver's low-pass
        (phase ``-atan(f/f_c) ~ -f/f_c`` rad below its corner, i.e. a delay ``1/(2 pi f_c)``).
        """
        tau = (self.delay_ticks + 0.5) / self.loop_rate_hz
        if driver_cutoff_hz is not None:
            tau += 1.0 / (2.0 * math.pi * driver_cutoff_hz)
        return tau


@dataclass(frozen=True)
class SynthesisOptions:
    """Options of the robust synthesis (``[synthesis]``); see docs/design.md.

    Attributes
    ----------
    implementable : bool
        ``True``: add the channels that keep the controller buildable on the board (the cover
        of the unmodelled dynamics on ``T``, the ``K S`` bound of noise into the current limit,
        optionally ``||S|| <= max_sensitivity``). ``False``: the paper's problem as posed
        (``W S`` only).
    lambda_decades : float
        Width of the scalar lambda search [decades], centred on ``|W(0)|^2``.
    lambda_tolerance : float
        Width of the final lambda bracket [decades].
    dscale_iterations : int
        Most synthesis/analysis alternations of the per-channel multipliers.
    dscale_tolerance : float
        Stop when the certified gamma improves by less than this fraction [-].
    dscale_max_ratio : float
        Largest ratio between two multipliers [-].
    coupling_margin : float
        ``[[Y, (1 + margin) I], [(1 + margin) I, X]] >= 0`` in the synthesis LMI [-].
    lyapunov_bound : float
        ``X, Y <= bound I`` in the synthesis LMI (scaled units).
    time_scale_rad_s : float
        Frequency unit of the scaled problem [rad/s].
    max_sensitivity : float
        Bound on ``||S||inf`` in implementable mode [-]; 0 leaves it out of the LMI.
    noise_crest : float
        Peak-to-rms ratio of the v_m noise used for the control-effort bound [-].
    samples : int
        Random members of the uncertainty box checked after synthesis.
    seed : int
        Seed of those samples.
    implementation : Implementation
        The board's facts the implementable channels are derived from.
    unmodelled : UnmodelledDynamics
        The high-frequency dynamics the implementable design must tolerate.
    """

    implementable: bool = True
    lambda_decades: float = 8.0
    lambda_tolerance: float = 0.25
    dscale_iterations: int = 4
    dscale_tolerance: float = 0.002
    dscale_max_ratio: float = 1e6
    coupling_margin: float = 1e-3
    lyapunov_bound: float = 1e3
    time_scale_rad_s: float = 1e3
    max_sensitivity: float = 0.0
    noise_crest: float = 4.0
    samples: int = 64
    seed: int = 0
    implementation: Implementation = field(default_factory=Implementation)
    unmodelled: UnmodelledDynamics = field(default_factory=UnmodelledDynamics)

    def __post_init__(self) -> None:
        if not self.lambda_decades >= 8.0:
            raise ConfigError(f"synthesis.lambda_decades must be >= 8, got {self.lambda_decades}")
        for name in ("lambda_tolerance", "time_scale_rad_s", "noise_crest", "lyapunov_bound"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"synthesis.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.coupling_margin < 1.0:
            raise ConfigError("synthesis.coupling_margin must be in [0, 1), got "
                              f"{self.coupling_margin}")
        if not 0.0 < self.dscale_tolerance < 1.0:
            raise ConfigError("synthesis.dscale_tolerance must be in (0, 1), got "
                              f"{self.dscale_tolerance}")
        if self.dscale_iterations < 1:
            raise ConfigError("synthesis.dscale_iterations must be >= 1")
        if not self.dscale_max_ratio >= 1.0:
            raise ConfigError("synthesis.dscale_max_ratio must be >= 1")
        if not (self.max_sensitivity == 0.0 or self.max_sensitivity > 1.0):
            raise ConfigError("synthesis.max_sensitivity must be 0 (off) or > 1 (S(0) = 1 for "
                              f"this plant), got {self.max_sensitivity}")
        if self.samples < 0:
            raise ConfigError(f"synthesis.samples must be >= 0, got {self.samples}")


@dataclass
class DesignConfig:
    """A complete design configuration.

    Attributes
    ----------
    plant : Plant
        Nominal actuator, uncertainty box, driver.
    weight : tuple of (list of float, list of float) or None
        ``W(s)`` numerator and denominator (descending powers of s), or ``None`` to fit it.
    tolerance_m_s : float
        Residual velocity the track-following can accept [m/s].
    design_fraction : float
        ``v_emx = design_fraction * tolerance_m_s`` (the paper's 1/3).
    synthesis : SynthesisOptions
        Synthesis options, including the board's :class:`Implementation`.
    sections : dict
        Tables of the other design modules (:data:`DELEGATED_SECTIONS`), unvalidated here.
    """

    plant: Plant
    weight: tuple[list[float], list[float]] | None
    tolerance_m_s: float
    design_fraction: float
    synthesis: SynthesisOptions
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def v_emx_m_s(self) -> float:
        """Design limit of the velocity error ``v_emx`` [m/s]."""
        return self.design_fraction * self.tolerance_m_s

    @property
    def implementation(self) -> Implementation:
        """The board's facts (``[implementation]``)."""
        return self.synthesis.implementation

    def weight_tf(self):
        """``W(s)`` as a python-control transfer function, or ``None`` if it is to be fitted."""
        if self.weight is None:
            return None
        import control

        return control.tf(self.weight[0], self.weight[1])

    def section(self, name: str) -> dict[str, Any]:
        """The raw table ``[name]`` of a delegated section (empty if the file has none)."""
        if name not in DELEGATED_SECTIONS:
            raise ConfigError(f"[{name}] is not a delegated section; known: "
                              f"{', '.join(DELEGATED_SECTIONS)}")
        return copy.deepcopy(self.sections.get(name, {}))

    # -- construction ---------------------------------------------------------------------------

    @classmethod
    def default(cls) -> DesignConfig:
        """The paper's DVD 12X drive (``design/default_design.toml``)."""
        return cls.from_dict(_read_toml(DEFAULT_CONFIG_PATH))

    @classmethod
    def load(cls, path: str | Path) -> DesignConfig:
        """Read a TOML file; its tables override the defaults key by key."""
        data = _read_toml(Path(path))
        return cls.from_dict(_merge(_read_toml(DEFAULT_CONFIG_PATH), data, source=str(path)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DesignConfig:
        """Build from a complete dictionary of tables (as the default file holds)."""
        known = set(_SCHEMA) | set(DELEGATED_SECTIONS) | {"weight"}
        for name, table in data.items():
            if name not in known:
                raise ConfigError(f"unknown section [{name}]; known: {', '.join(sorted(known))}")
            if not isinstance(table, dict):
                raise ConfigError(f"[{name}] must be a table")
        for name in _SCHEMA:
            if name not in data:
                raise ConfigError(f"missing section [{name}]")
        t = {name: _typed(name, data[name]) for name in _SCHEMA}

        try:
            nominal = Actuator(t["plant"]["k"], t["plant"]["alpha"], t["plant"]["beta"])
            bounds = Bounds(t["uncertainty"]["k"], t["uncertainty"]["alpha"],
                            t["uncertainty"]["beta"])
            cutoff = t["plant"].get("driver_cutoff_hz")
            plant = Plant(nominal, bounds, t["plant"]["kv"], cutoff)
        except ConfigError:
            raise
        except Exception as exc:  # DesignError from the model: name the section
            raise ConfigError(f"[plant]/[uncertainty]: {exc}") from exc

        weight = _weight(data.get("weight"))
        req = t["requirements"]
        if not req["tolerance_mm_s"] > 0.0:
            raise ConfigError("requirements.tolerance_mm_s must be > 0")
        if not 0.0 < req["design_fraction"] <= 1.0:
            raise ConfigError("requirements.design_fraction must be in (0, 1]")

        imp = t["implementation"]
        implementation = Implementation(
            loop_rate_hz=imp["loop_rate_hz"], delay_ticks=imp["delay_ticks"],
            current_limit_a=imp["current_limit_a"],
            vm_noise_rms_m_s=imp["vm_noise_rms_mm_s"] * 1e-3,
            max_sections=imp["max_sections"])
        for key in ("loop_rate_hz", "current_limit_a", "vm_noise_rms_mm_s"):
            if not imp[key] > 0.0:
                raise ConfigError(f"implementation.{key} must be > 0, got {imp[key]}")
        if imp["delay_ticks"] < 0:
            raise ConfigError("implementation.delay_ticks must be >= 0")
        if imp["max_sections"] < 1:
            raise ConfigError("implementation.max_sections must be >= 1")
        um = t["unmodelled"]
        try:
            unmodelled = UnmodelledDynamics(
                band_hz=(um["band_low_hz"], um["band_high_hz"]), q_min=um["q_min"],
                q_max=um["q_max"], mode_gain=um["mode_gain"],
                delay_s=implementation.effective_delay_s(None), driver_cutoff_hz=cutoff,
                cover_margin=um["cover_margin"], cover_order=um["cover_order"],
                sweep_modes=um["sweep_modes"], sweep_q=um["sweep_q"],
                min_phase_margin_deg=um["min_phase_margin_deg"])
        except ConfigError as exc:
            raise ConfigError(f"[unmodelled]: {exc}") from exc
        synthesis = SynthesisOptions(**t["synthesis"], implementation=implementation,
                                     unmodelled=unmodelled)
        sections = {name: copy.deepcopy(data[name]) for name in DELEGATED_SECTIONS
                    if name in data}
        return cls(plant, weight, req["tolerance_mm_s"] * 1e-3, req["design_fraction"],
                   synthesis, sections)


# -- schema and helpers -------------------------------------------------------------------------

_SCHEMA: dict[str, dict[str, type]] = {
    "plant": {"k": float, "alpha": float, "beta": float, "kv": float,
              "driver_cutoff_hz": float},
    "uncertainty": {"k": float, "alpha": float, "beta": float},
    "requirements": {"tolerance_mm_s": float, "design_fraction": float},
    "implementation": {"loop_rate_hz": float, "delay_ticks": int, "current_limit_a": float,
                       "vm_noise_rms_mm_s": float, "max_sections": int},
    "unmodelled": {"band_low_hz": float, "band_high_hz": float, "q_min": float, "q_max": float,
                   "mode_gain": float, "cover_margin": float, "cover_order": int,
                   "sweep_modes": int, "sweep_q": int, "min_phase_margin_deg": float},
    "synthesis": {f.name: f.type for f in fields(SynthesisOptions)
                  if f.name not in ("implementation", "unmodelled")},
}
_TYPES = {"bool": bool, "float": float, "int": int}
_OPTIONAL = {("plant", "driver_cutoff_hz")}


def _typed(section: str, table: dict[str, Any]) -> dict[str, Any]:
    schema = _SCHEMA[section]
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key not in schema:
            raise ConfigError(f"unknown key {section}.{key}; known: {', '.join(schema)}")
        want = schema[key]
        want = _TYPES.get(want, want) if isinstance(want, str) else want
        out[key] = _coerce(f"{section}.{key}", value, want)
    for key in schema:
        if key not in out and (section, key) not in _OPTIONAL:
            raise ConfigError(f"missing key {section}.{key}")
    return out


def _coerce(name: str, value: Any, want: type) -> Any:
    if want is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if want is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{name} must be finite, got {value!r}")
    return value


def _weight(table: dict[str, Any] | None) -> tuple[list[float], list[float]] | None:
    if not table:
        return None
    for key in table:
        if key not in ("num", "den"):
            raise ConfigError(f"unknown key weight.{key}; known: num, den")
    if "num" not in table or "den" not in table:
        raise ConfigError("[weight] needs both num and den (or leave the table out to fit W)")
    num = [_coerce(f"weight.num[{i}]", v, float) for i, v in enumerate(_list("num", table))]
    den = [_coerce(f"weight.den[{i}]", v, float) for i, v in enumerate(_list("den", table))]
    if not den or den[0] == 0.0:
        raise ConfigError("weight.den must start with a non-zero leading coefficient")
    if len(num) > len(den):
        raise ConfigError("weight W(s) must be proper: len(weight.num) <= len(weight.den)")
    if not any(num):
        raise ConfigError("weight.num must not be all zeros")
    return num, den


def _list(key: str, table: dict[str, Any]) -> list[Any]:
    value = table[key]
    if not isinstance(value, list):
        raise ConfigError(f"weight.{key} must be a list of numbers, got {value!r}")
    return value


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"design configuration not found: {path}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"design configuration {path}: cannot read: {exc}") from exc


def _merge(base: dict[str, Any], override: dict[str, Any], source: str) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for name, table in override.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: top-level key {name!r} must be a table [{name}]")
        if name == "weight":  # a weight is replaced as a whole, never mixed with the default's
            out[name] = copy.deepcopy(table)
            continue
        out.setdefault(name, {}).update(copy.deepcopy(table))
    return out
