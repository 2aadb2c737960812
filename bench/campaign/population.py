"""The population file of a campaign (docs/campaign.md, "The population file") and the drives
drawn from it.

A population file is TOML with the tables ``[population]`` (``drives``, ``seed``,
``speeds_rpm``), ``[actuator]`` (``k``, ``alpha``, ``beta``) and ``[disk]``
(``eccentricity_um``, ``harmonic_decay``, ``harmonics``, ``noise_mm_s``, ``bias_mm_s``). Every
drawn quantity is either a number (every drive the same) or an inline table naming a
distribution::

    k = { distribution = "normal", mean = 918.4, sd = 45.9, low = 780.0, high = 1060.0 }
    eccentricity_um = { distribution = "loguniform", low = 0.5, high = 3.0 }

Drive ``i`` draws from ``numpy.random.default_rng([seed, i])`` alone, one uniform number per
quantity in the fixed order of :data:`PARAMETERS` (a number takes its draw too), then the
seed of its disk's phases. So a drive is the same whichever machine, worker or order draws
it, and changing one quantity's distribution changes no other quantity of any drive.

The rules of the disk follow :func:`design.population.draw_drives`: the fundamental is the
eccentricity's radial velocity ``2 pi f_rot e`` (it scales with the speed), every further
rotation harmonic the previous one times the drive's decay, the phases uniform (the emulated
disk's own, from its seed). Values are SI in :class:`DriveSpec`; the file's keys carry their
unit in their name where it is not SI (``_um``, ``_mm_s``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any

from bench.errors import UsageError
from bench.units import M_PER_MM, MM_PER_M

__all__ = ["PARAMETERS", "Distribution", "DriveSpec", "Parameter", "Population",
           "draw_drive", "load_population", "parse_population"]

#: Largest number of drives a population may ask for.
MAX_DRIVES = 10_000_000
#: Most rotation harmonics a drawn disk carries.
MAX_HARMONICS = 32
#: The spindle speeds the emulated board's ``rpm`` register takes, rev/min
#: (``protocol.memory_map``: 600 to MAX_RPM).
RPM_RANGE = (600, 12_000)
M_PER_UM = 1e-6
UM_PER_M = 1e6


@dataclass(frozen=True)
class Parameter:
    """One drawn quantity of a drive.

    Attributes
    ----------
    table, key : str
        Where it is in the population file.
    unit : str
        The unit of the file's values.
    si : float
        Factor from the file's unit to SI.
    low, high : float
        Its physical range, in the file's unit.
    low_open : bool
        Whether ``low`` itself is excluded (a gain of 0 is no actuator).
    required : bool
        Whether the file must give it (an optional quantity left out keeps the emulated
        drive's default, docs/scenario.md).
    doc : str
    """

    table: str
    key: str
    unit: str
    si: float = 1.0
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    required: bool = True
    doc: str = ""

    @property
    def name(self) -> str:
        return f"[{self.table}] {self.key}"


#: The drawn quantities, in the order each drive draws them.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("actuator", "k", "(m/s)/A", low=0.0, low_open=True,
              doc="true actuator gain of P_f = k s / (s^2 + alpha s + beta)"),
    Parameter("actuator", "alpha", "1/s", low=0.0, low_open=True, doc="damping"),
    Parameter("actuator", "beta", "1/s^2", low=0.0, low_open=True,
              doc="stiffness (first resonance sqrt(beta) / 2 pi)"),
    Parameter("disk", "eccentricity_um", "um", si=M_PER_UM, low=0.0,
              doc="radial runout; the fundamental is 2 pi f_rot e"),
    Parameter("disk", "harmonic_decay", "1", low=0.0, high=1.0,
              doc="each further rotation harmonic is the previous one times this"),
    Parameter("disk", "noise_mm_s", "mm/s", si=M_PER_MM, low=0.0, required=False,
              doc="broadband v_m measurement noise, rms"),
    Parameter("disk", "bias_mm_s", "mm/s", si=M_PER_MM, required=False,
              doc="DC bias of the v_m channel"),
)

_KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # kind: (required keys, optional keys) besides "distribution"
    "uniform": (("low", "high"), ()),
    "loguniform": (("low", "high"), ()),
    "normal": (("mean", "sd"), ("low", "high")),
}
_TABLES: dict[str, tuple[str, ...]] = {
    "population": ("drives", "seed", "speeds_rpm"),
    "actuator": tuple(p.key for p in PARAMETERS if p.table == "actuator"),
    "disk": tuple(p.key for p in PARAMETERS if p.table == "disk") + ("harmonics",),
}


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise UsageError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _integer(where: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise UsageError(f"{where} must be an integer, got {value!r}")
    if not low <= value <= high:
        raise UsageError(f"{where} = {value} is outside [{low}, {high}]")
    return int(value)


@dataclass(frozen=True)
class Distribution:
    """A drawn quantity's distribution, in the file's unit.

    Attributes
    ----------
    kind : {"fixed", "uniform", "loguniform", "normal"}
    a, b : float
        fixed: the value (``a``); uniform and loguniform: ``low``, ``high``; normal: ``mean``,
        ``sd``.
    low, high : float
        Truncation of the normal distribution (infinite: none); the range otherwise.
    """

    kind: str
    a: float
    b: float = math.nan
    low: float = -math.inf
    high: float = math.inf

    def value(self, u: float) -> float:
        """The quantile at ``u`` in [0, 1) (inverse transform: one uniform draw per value)."""
        if self.kind == "fixed":
            return self.a
        if self.kind == "uniform":
            return self.a + u * (self.b - self.a)
        if self.kind == "loguniform":
            return math.exp(math.log(self.a) + u * (math.log(self.b) - math.log(self.a)))
        dist = NormalDist(self.a, self.b)
        lo = dist.cdf(self.low) if math.isfinite(self.low) else 0.0
        hi = dist.cdf(self.high) if math.isfinite(self.high) else 1.0
        p = min(max(lo + u * (hi - lo), 2.0 ** -60), 1.0 - 2.0 ** -53)
        return min(max(dist.inv_cdf(p), self.low), self.high)

    @property
    def support(self) -> tuple[float, float]:
        """The smallest and largest value it can take."""
        if self.kind == "fixed":
            return self.a, self.a
        if self.kind == "normal":
            return self.low, self.high
        return self.a, self.b

    def describe(self) -> str:
        """``"normal(mean 918.4, sd 45.9) in [780, 1060]"``, for the report."""
        if self.kind == "fixed":
            return f"{self.a:.6g}"
        if self.kind == "normal":
            cut = "" if self.support == (-math.inf, math.inf) else \
                f" in [{self.low:.6g}, {self.high:.6g}]"
            return f"normal(mean {self.a:.6g}, sd {self.b:.6g}){cut}"
        return f"{self.kind}({self.a:.6g}, {self.b:.6g})"

    def to_dict(self) -> dict[str, Any]:
        """As the file writes it (for campaign.json)."""
        if self.kind == "fixed":
            return {"distribution": "fixed", "value": self.a}
        if self.kind == "normal":
            out: dict[str, Any] = {"distribution": "normal", "mean": self.a, "sd": self.b}
            if math.isfinite(self.low):
                out["low"] = self.low
            if math.isfinite(self.high):
                out["high"] = self.high
            return out
        return {"distribution": self.kind, "low": self.a, "high": self.b}


def _distribution(p: Parameter, value: Any) -> Distribution:
    where = p.name
    if not isinstance(value, Mapping):
        dist = Distribution("fixed", _number(where, value))
    else:
        kind = value.get("distribution")
        if kind not in _KINDS:
            raise UsageError(f"{where}: distribution must be one of {', '.join(_KINDS)} (or a "
                             f"number), got {kind!r}")
        required, optional = _KINDS[kind]
        unknown = sorted(set(value) - {"distribution", *required, *optional})
        if unknown:
            raise UsageError(f"{where}: unknown key {unknown[0]!r} for a {kind} distribution; "
                             f"known: {', '.join(required + optional)}")
        missing = [k for k in required if k not in value]
        if missing:
            raise UsageError(f"{where}: a {kind} distribution needs {missing[0]!r}")
        v = {k: _number(f"{where}.{k}", value[k]) for k in required + optional if k in value}
        if kind == "normal":
            if not v["sd"] > 0:
                raise UsageError(f"{where}.sd must be > 0, got {v['sd']!r}")
            lo, hi = v.get("low", -math.inf), v.get("high", math.inf)
            if not lo < hi:
                raise UsageError(f"{where}: low {lo!r} must be below high {hi!r}")
            dist = Distribution("normal", v["mean"], v["sd"], lo, hi)
        else:
            if not v["low"] < v["high"]:
                raise UsageError(f"{where}: low {v['low']!r} must be below high {v['high']!r}")
            if kind == "loguniform" and not v["low"] > 0:
                raise UsageError(f"{where}: a loguniform distribution needs low > 0, got "
                                 f"{v['low']!r}")
            dist = Distribution(kind, v["low"], v["high"])
    lo, hi = dist.support
    below = lo <= p.low if p.low_open else lo < p.low
    if below or hi > p.high:
        bound = f"({p.low:g}" if p.low_open else f"[{p.low:g}"
        hint = " (give the normal distribution low and high)" if dist.kind == "normal" else ""
        raise UsageError(f"{where}: {dist.describe()} reaches outside its range {bound}, "
                         f"{p.high:g}] {p.unit}{hint}")
    return dist


@dataclass(frozen=True)
class Population:
    """A parsed population file.

    Attributes
    ----------
    drives : int
        Number of drives.
    seed : int
        The campaign's seed; drive ``i`` draws from ``(seed, i)`` alone.
    speeds_rpm : tuple of float or None
        Every drive's seek test runs at each of these speeds, rev/min (None: the design
        configuration's design speed).
    harmonics : int
        Rotation harmonics of every disk.
    distributions : tuple of (Distribution or None)
        One per :data:`PARAMETERS`, in that order; None where the file leaves an optional
        quantity out.
    source : str
        The file it came from.
    text : str
        The file's text (copied into the campaign directory).
    """

    drives: int
    seed: int
    speeds_rpm: tuple[float, ...] | None
    harmonics: int
    distributions: tuple[Distribution | None, ...]
    source: str = "<text>"
    text: str = ""

    def distribution(self, key: str) -> Distribution | None:
        """The distribution of the quantity ``key`` (``"k"``, ``"eccentricity_um"``, ...)."""
        for p, d in zip(PARAMETERS, self.distributions, strict=True):
            if p.key == key:
                return d
        raise KeyError(key)

    def with_speeds(self, speeds_rpm: tuple[float, ...]) -> Population:
        """The same population with its speeds resolved (the design speed when the file
        gives none)."""
        import dataclasses

        return dataclasses.replace(self, speeds_rpm=tuple(float(s) for s in speeds_rpm))

    def to_dict(self) -> dict[str, Any]:
        """The parsed file (campaign.json's ``population``)."""
        return {"source": self.source, "drives": self.drives, "seed": self.seed,
                "speeds_rpm": None if self.speeds_rpm is None else list(self.speeds_rpm),
                "harmonics": self.harmonics,
                "parameters": {f"{p.table}.{p.key}": None if d is None else d.to_dict()
                               for p, d in zip(PARAMETERS, self.distributions, strict=True)}}


def parse_population(text: str, source: str = "<text>") -> Population:
    """Parse and check a population file's text (docs/campaign.md).

    Raises
    ------
    bench.errors.UsageError
        Not TOML, an unknown table or key, a missing key, a wrong type or a value or
        distribution outside its range: one line naming the key (exit 2).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"not valid TOML: {exc}") from None
    for table, value in data.items():
        if table not in _TABLES:
            raise UsageError(f"unknown table [{table}]; known: {', '.join(_TABLES)}")
        if not isinstance(value, Mapping):
            raise UsageError(f"[{table}] must be a table")
        unknown = sorted(set(value) - set(_TABLES[table]))
        if unknown:
            raise UsageError(f"unknown key [{table}] {unknown[0]}; known: "
                             f"{', '.join(_TABLES[table])}")
    pop = data.get("population", {})
    for key in ("drives", "seed"):
        if key not in pop:
            raise UsageError(f"[population] {key} is missing")
    drives = _integer("[population] drives", pop["drives"], 1, MAX_DRIVES)
    seed = _integer("[population] seed", pop["seed"], 0, 2**63 - 1)
    speeds = None
    if "speeds_rpm" in pop:
        raw = pop["speeds_rpm"]
        if not isinstance(raw, list) or not raw:
            raise UsageError("[population] speeds_rpm must be a non-empty list of rev/min")
        speeds = []
        for i, s in enumerate(raw):
            where = f"[population] speeds_rpm[{i}]"
            v = _number(where, s)
            if v != round(v) or not RPM_RANGE[0] <= v <= RPM_RANGE[1]:
                raise UsageError(f"{where} = {s!r}: the board takes whole rev/min in "
                                 f"[{RPM_RANGE[0]}, {RPM_RANGE[1]}]")
            if v in speeds:
                raise UsageError(f"{where} = {s!r} is listed twice")
            speeds.append(v)
        speeds = tuple(speeds)
    disk = data.get("disk", {})
    harmonics = _integer("[disk] harmonics", disk.get("harmonics", 8), 1, MAX_HARMONICS)
    dists: list[Distribution | None] = []
    for p in PARAMETERS:
        table = data.get(p.table, {})
        if p.key not in table:
            if p.required:
                raise UsageError(f"{p.name} is missing ({p.doc}, {p.unit})")
            dists.append(None)
            continue
        dists.append(_distribution(p, table[p.key]))
    return Population(drives, seed, speeds, harmonics, tuple(dists), source, text)


def load_population(path: str | Path) -> Population:
    """Read and check a population file (:func:`parse_population`).

    Raises
    ------
    bench.errors.UsageError
        The file is missing or unreadable, or its content is bad: one line naming the file
        and the key (exit 2).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"population {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"population {path}: cannot read: {exc}") from None
    try:
        return parse_population(text, str(path))
    except UsageError as exc:
        raise UsageError(f"population {path}: {exc}") from None


@dataclass(frozen=True)
class DriveSpec:
    """One drawn drive (SI units).

    Attributes
    ----------
    index : int
    k : float
        Actuator gain, (m/s)/A.
    alpha : float
        1/s.
    beta : float
        1/s^2.
    eccentricity_m : float
        Radial runout of the disk, m.
    harmonic_decay : float
        Ratio of consecutive rotation harmonics.
    harmonics : int
        Rotation harmonics of the disk.
    noise_m_s, bias_m_s : float or None
        v_m noise (rms) and bias, m/s (None: the emulated drive's default).
    disk_seed : int
        Seed of the emulated disk's phases.
    """

    index: int
    k: float
    alpha: float
    beta: float
    eccentricity_m: float
    harmonic_decay: float
    harmonics: int
    noise_m_s: float | None
    bias_m_s: float | None
    disk_seed: int

    def harmonics_m_s(self, rpm: float) -> list[float]:
        """Amplitudes of the velocity disturbance at 1x, 2x, ... the rotation at ``rpm``
        (rev/min), m/s: ``2 pi f_rot e`` times the decay per harmonic."""
        fundamental = 2.0 * math.pi * rpm / 60.0 * self.eccentricity_m
        return [fundamental * self.harmonic_decay ** n for n in range(self.harmonics)]

    def scenario_toml(self, rpm: float) -> str:
        """The emulated drive of this drive, at ``rpm`` to begin with (a scenario file,
        docs/scenario.md; keys it leaves out keep the built-in drive's)."""
        amps = ", ".join(repr(a * MM_PER_M) for a in self.harmonics_m_s(rpm))
        lines = [f"# drive {self.index} of a fineseek campaign population",
                 "[actuator]", f"k = {self.k!r}", f"alpha = {self.alpha!r}",
                 f"beta = {self.beta!r}", "", "[disk]", f"rpm = {float(rpm)!r}",
                 f"reference_rpm = {float(rpm)!r}", f"harmonics_mm_s = [{amps}]",
                 "variation = 0.0", f"seed = {self.disk_seed}"]
        if self.noise_m_s is not None:
            lines.append(f"noise_mm_s = {self.noise_m_s * MM_PER_M!r}")
        if self.bias_m_s is not None:
            lines.append(f"bias_mm_s = {self.bias_m_s * MM_PER_M!r}")
        return "\n".join(lines) + "\n"

    def row(self) -> dict[str, Any]:
        """The drive's columns of the campaign table, in the file's units (None: not drawn,
        the emulated drive's default)."""
        return {"drive": self.index, "k": self.k, "alpha": self.alpha, "beta": self.beta,
                "eccentricity_um": self.eccentricity_m * UM_PER_M,
                "harmonic_decay": self.harmonic_decay,
                "noise_mm_s": None if self.noise_m_s is None else self.noise_m_s * MM_PER_M,
                "bias_mm_s": None if self.bias_m_s is None else self.bias_m_s * MM_PER_M,
                "disk_seed": self.disk_seed}


def draw_drive(population: Population, index: int) -> DriveSpec:
    """Drive ``index`` of ``population``, from ``(seed, index)`` alone.

    Raises
    ------
    ValueError
        ``index`` outside the population.
    """
    import numpy as np

    if not 0 <= index < population.drives:
        raise ValueError(f"drive {index} is outside a population of {population.drives}")
    rng = np.random.default_rng([population.seed, index])
    u = rng.random(len(PARAMETERS))
    disk_seed = int(rng.integers(0, 2**31 - 1))
    v: dict[str, float | None] = {}
    for p, d, ui in zip(PARAMETERS, population.distributions, u, strict=True):
        v[p.key] = None if d is None else d.value(float(ui)) * p.si
    return DriveSpec(index, v["k"], v["alpha"], v["beta"], v["eccentricity_um"],
                     v["harmonic_decay"], population.harmonics, v["noise_mm_s"],
                     v["bias_mm_s"], disk_seed)
