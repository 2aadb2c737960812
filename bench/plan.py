"""What a bench run measures and how: read from the design configuration's ``[gain_adjustment]``,
``[estimation]`` and ``[seek]`` tables (docs/run.md lists every key; the seek test's table is
read by :mod:`bench.seek_test`, which owns it), with command-line overrides. Unknown keys and
wrong types are a one-line error naming the key."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from bench.errors import UsageError
from bench.seek_test import SeekPlan, plan_from_config


def load_config(path: Path | None) -> Any:
    """The design configuration every command reads: ``path``, or the built-in default.

    Parameters
    ----------
    path : pathlib.Path or None
        A design configuration TOML (docs/design.md); None for the paper's DVD 12X design.

    Returns
    -------
    design.config.DesignConfig

    Raises
    ------
    UsageError
        One line naming the file and the key (exit 2).
    """
    from design.config import DesignConfig
    from design.errors import ConfigError

    try:
        return DesignConfig.default() if path is None else DesignConfig.load(path)
    except (ConfigError, OSError) as exc:
        raise UsageError(f"configuration {path}: {exc}") from None


@dataclass(frozen=True)
class AdjustPlan:
    """Loop gain adjustment (paper eq. 5, Fig. 6).

    Attributes
    ----------
    tolerance_deg : float
        Stop when |phi - phi_n| is within this, degrees.
    amplitude_mm_s : float
        Injection amplitude, mm/s.
    max_iterations : int
    decimation : int
        On-board decimation of the injection captures.
    min_window_s : float
        Shortest capture (rounded up to an even number of rotations), s.
    """

    tolerance_deg: float = 0.2
    amplitude_mm_s: float = 4.0
    max_iterations: int = 8
    decimation: int = 10
    min_window_s: float = 0.03


@dataclass(frozen=True)
class EstimatePlan:
    """Disturbance captures and estimation (paper eq. 4).

    Attributes
    ----------
    speeds_rpm : tuple of float
        Disk speeds to measure (3600 = DVD 6X, 7200 = DVD 12X).
    design_rpm : float or None
        The speed the controller is designed for (default: the fastest).
    disks : int
        Disks of the same kind measured at each speed (averaged).
    seconds : float
        Recorded time per capture, s.
    settle_s : float
        Loop time run on the board before recording, after a speed or disk change, s.
    decimation : int
        On-board decimation of the captures.
    harmonics : int
        Rotation harmonics picked.
    """

    speeds_rpm: tuple[float, ...] = (3600.0, 7200.0)
    design_rpm: float | None = None
    disks: int = 3
    seconds: float = 0.15
    settle_s: float = 0.02
    decimation: int = 10
    harmonics: int = 8

    @property
    def target_rpm(self) -> float:
        return float(self.design_rpm if self.design_rpm is not None else max(self.speeds_rpm))


@dataclass(frozen=True)
class RunPlan:
    adjust: AdjustPlan = field(default_factory=AdjustPlan)
    estimate: EstimatePlan = field(default_factory=EstimatePlan)
    seek: SeekPlan = field(default_factory=SeekPlan)


def _convert(table: str, key: str, value: Any, kind: type) -> Any:
    if kind is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind is tuple and isinstance(value, list) and value and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        return tuple(float(v) for v in value)
    raise UsageError(f"[{table}] {key} = {value!r}: expected "
                     f"{'a list of numbers' if kind is tuple else kind.__name__}")


def _dataclass_from(table: str, cls: type, values: dict[str, Any]) -> Any:
    kinds = {f.name: f.type for f in fields(cls)}
    out = {}
    for key, value in values.items():
        if key not in kinds:
            raise UsageError(f"[{table}] unknown key {key!r}; known: {', '.join(kinds)}")
        spec = kinds[key]
        kind = tuple if "tuple" in str(spec) else int if spec in ("int", int) else float
        if key == "design_rpm" and value is None:
            out[key] = None
            continue
        out[key] = _convert(table, key, value, kind)
    return cls(**out)


def run_plan(cfg) -> RunPlan:
    """The plan from a :class:`design.config.DesignConfig` (its delegated tables; the seek
    test's plan and limits from :func:`bench.seek_test.plan_from_config`)."""
    adjust = _dataclass_from("gain_adjustment", AdjustPlan, cfg.section("gain_adjustment"))
    estimate = _dataclass_from("estimation", EstimatePlan, cfg.section("estimation"))
    seek = plan_from_config(cfg)
    for name, value in (("[estimation] disks", estimate.disks),
                        ("[estimation] decimation", estimate.decimation),
                        ("[gain_adjustment] decimation", adjust.decimation),
                        ("[gain_adjustment] max_iterations", adjust.max_iterations)):
        if value < 1:
            raise UsageError(f"{name} must be >= 1, got {value}")
    if not estimate.speeds_rpm or min(estimate.speeds_rpm) <= 0:
        raise UsageError("[estimation] speeds_rpm must list positive speeds")
    if estimate.seconds <= 0 or estimate.settle_s < 0:
        raise UsageError("[estimation] seconds must be > 0 and settle_s >= 0")
    return RunPlan(adjust, estimate, seek)
