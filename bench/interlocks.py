"""What the bench refuses to send to a board.

Before a coefficient image goes anywhere near a board (even its RAM page), the bench checks it
against what the board says about itself and what the designer believes about the plant:

1. **values** — every coefficient, shift and the gain are finite integers;
2. **format** — they fit the board's fixed-point format (word lengths, shift range, section
   count), and the image declares the board's format and loop rate (header, CRC);
3. **stability** — the discrete loop at the board rate, with the driver pole and the
   computation delay (:class:`design.loop.DiscreteLoop`), is stable with the nominal plant and
   with every vertex of the uncertainty box;
4. **current** — a seek simulated on the integer controller (:func:`design.seek_sim.simulate_seek`)
   never asks the driver for more than its current limit, on the nominal plant or any vertex.

Each refusal is an :class:`InterlockError` (a :class:`~bench.errors.CheckFailed`, exit 1) with
one line naming the check and the number that failed it. The board validates images on its own
as well (header, CRC, ranges): the interlocks are the bench's half of a two-sided check.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.errors import CheckFailed
from bench.seek_test import BOARD_DEFAULT_PEAK_M_S
from bench.units import MM_PER_M

log = logging.getLogger(__name__)

__all__ = [
    "InterlockError",
    "InterlockReport",
    "SeekSpec",
    "check_image",
    "check_seek_current",
    "check_stability",
    "check_values",
    "run_interlocks",
]


class InterlockError(CheckFailed):
    """The bench refuses a controller; ``check`` names the interlock that refused it."""

    def __init__(self, check: str, message: str) -> None:
        super().__init__(f"interlock {check}: {message}")
        self.check = check


@dataclass(frozen=True)
class SeekSpec:
    """The seek the current interlock simulates (:func:`bench.seek_test.interlock_spec` builds
    the one of a seek test on a board; the defaults are the board's own profile).

    Attributes
    ----------
    tracks : int
        Tracks to move (sign: direction).
    track_pitch_m : float
        Track pitch, m.
    peak_velocity_m_s : float
        Peak of the raised-cosine reference, m/s.
    current_limit_a : float
        Driver current limit, A.
    """

    tracks: int = 200
    track_pitch_m: float = 0.74e-6
    peak_velocity_m_s: float = BOARD_DEFAULT_PEAK_M_S
    current_limit_a: float = 0.5


@dataclass
class InterlockReport:
    """What the interlocks measured on a controller they let through.

    Attributes
    ----------
    spectral_radius : dict of str to float
        Largest closed-loop pole magnitude per plant (``nominal``, ``vertex k- alpha+ beta-``).
    peak_current_a : dict of str to float
        Peak driver current of the simulated seek per plant, A.
    current_limit_a : float
        The limit it was checked against, A.
    """

    spectral_radius: dict[str, float] = field(default_factory=dict)
    peak_current_a: dict[str, float] = field(default_factory=dict)
    current_limit_a: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        return {"spectral_radius": dict(self.spectral_radius),
                "peak_current_a": dict(self.peak_current_a),
                "current_limit_a": self.current_limit_a}


def _integers(name: str, values: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InterlockError("values", f"{name} are not numbers") from None
    if shape is not None and arr.ndim != len(shape):
        raise InterlockError("values", f"{name} have shape {arr.shape}, expected {shape}")
    if arr.size == 0:
        raise InterlockError("values", f"{name} are empty")
    bad = ~np.isfinite(arr)
    if bad.any():
        raise InterlockError("values", f"{name} hold a non-finite value ({arr[bad][0]!r})")
    if np.any(arr != np.round(arr)):
        raise InterlockError("values", f"{name} must be integers (fixed-point codes)")
    return arr


def check_values(sections: Any, shifts: Any, gain: Any, fmt):
    """Check raw coefficient codes (e.g. from design.json) and build the controller.

    Parameters
    ----------
    sections : array_like, shape (n, 5)
        ``b0 b1 b2 a1 a2`` per section, integer codes with ``fmt.coef_frac`` fractional bits.
    shifts : array_like, shape (n,)
        Numerator shift per section.
    gain : number
        Gain register code, ``fmt.gain_frac`` fractional bits.
    fmt : boardspec.BoardFormat
        The board's format.

    Returns
    -------
    design.fixedpoint.QuantizedController

    Raises
    ------
    InterlockError
        ``values`` for non-finite or non-integer codes, ``format`` for codes that overflow.
    """
    from design.fixedpoint import FixedPointError, QuantizedController

    sec = _integers("coefficients", sections)
    sh = _integers("shifts", shifts)
    g = _integers("gain", np.atleast_1d(gain))
    if sec.ndim != 2 or sec.shape[1] != 5:
        raise InterlockError("format", f"coefficients have shape {sec.shape}, expected (n, 5)")
    lo, hi = -(2.0 ** (fmt.coef_bits - 1)), 2.0 ** (fmt.coef_bits - 1) - 1
    if sec.min() < lo or sec.max() > hi:
        worst = sec.flat[np.argmax(np.abs(sec))]
        raise InterlockError("format", f"coefficient {worst:.0f} overflows the board's "
                                       f"{fmt.coef_bits}-bit word")
    if g.size != 1 or not -(2.0**31) <= g[0] < 2.0**31:
        raise InterlockError("format", f"gain {g[0]:.0f} overflows the 32-bit gain register")
    if g[0] <= 0:
        raise InterlockError("format", f"gain register {g[0]:.0f} is not positive")
    try:
        return QuantizedController(sec.astype(np.int64), sh.astype(np.int64), int(g[0]), fmt)
    except FixedPointError as exc:
        raise InterlockError("format", str(exc)) from None


def check_image(data: bytes, fmt):
    """Decode an image as the board would, for this board's format and loop rate.

    Returns
    -------
    design.fixedpoint.QuantizedController

    Raises
    ------
    InterlockError
        ``image`` naming the problem (magic, version, format, loop rate, CRC, ranges).
    """
    from protocol import image

    try:
        img = image.unpack(bytes(data), fmt, fmt.loop_rate_hz)
    except image.ImageError as exc:
        raise InterlockError("image", str(exc)) from None
    c = img.controller
    return check_values(c.sections, c.shifts, c.gain, fmt)


def _plants(plant) -> list[tuple[str, Any]]:
    """(name, actuator) for the nominal plant and the 8 vertices of the box."""
    out = [("nominal", plant.nominal)]
    for i, act in enumerate(plant.vertices()):
        signs = [(i >> (2 - b)) & 1 for b in range(3)]  # itertools.product order
        label = " ".join(f"{n}{'+' if s else '-'}" for n, s in zip(("k", "alpha", "beta"),
                                                                   signs, strict=True))
        out.append((f"vertex {label}", act))
    return out


def check_stability(controller, plant, fmt, report: InterlockReport | None = None
                    ) -> InterlockReport:
    """Refuse a controller that does not stabilize the nominal plant and every vertex.

    Parameters
    ----------
    controller : design.fixedpoint.QuantizedController
    plant : design.plant.Plant
        The designer's plant (already scaled by K_c if the design was); the driver pole is
        included when the plant has one.
    fmt : boardspec.BoardFormat
        Loop rate and computation delay.

    Raises
    ------
    InterlockError
        ``stability`` naming the first plant whose closed loop has a pole on or outside the
        unit circle.
    """
    from design.loop import DiscreteLoop

    report = report or InterlockReport()
    for name, act in _plants(plant):
        rho = DiscreteLoop(plant.tf(act, driver=True), controller, fmt).spectral_radius()
        report.spectral_radius[name] = rho
        if not rho < 1.0:
            raise InterlockError("stability", f"the loop is unstable with the {name} plant "
                                              f"(closed-loop spectral radius {rho:.6f})")
    log.info("interlock stability: worst spectral radius %.6f",
             max(report.spectral_radius.values()))
    return report


def check_seek_current(controller, plant, fmt, seek: SeekSpec,
                       report: InterlockReport | None = None) -> InterlockReport:
    """Refuse a controller whose simulated seek asks for more than the driver's limit.

    The seek runs tick by tick on the integer controller (no disturbance), on the nominal
    plant and every vertex; the driver saturates at ``seek.current_limit_a``, and a single
    saturated tick refuses the controller.

    Raises
    ------
    InterlockError
        ``current`` naming the plant and the number of saturated ticks.
    """
    from design.errors import DesignError
    from design.seek_sim import raised_cosine_profile, simulate_seek

    report = report or InterlockReport()
    report.current_limit_a = seek.current_limit_a
    try:
        ref = raised_cosine_profile(seek.tracks, seek.track_pitch_m, seek.peak_velocity_m_s,
                                    fmt.loop_rate_hz)
    except DesignError as exc:
        raise InterlockError("current", f"seek profile: {exc}") from None
    for name, act in _plants(plant):
        res = simulate_seek(plant.tf(act, driver=True), controller, ref,
                            current_limit_a=seek.current_limit_a, kv=plant.kv)
        report.peak_current_a[name] = res.peak_current_a
        if res.saturated_ticks:
            raise InterlockError(
                "current", f"a {seek.tracks}-track seek at "
                f"{seek.peak_velocity_m_s * MM_PER_M:g} mm/s drives the {name} plant into its "
                f"{seek.current_limit_a:g} A current limit "
                f"for {res.saturated_ticks} ticks")
    log.info("interlock current: peak %.3f A of %.3f A",
             max(report.peak_current_a.values()), seek.current_limit_a)
    return report


def run_interlocks(data: bytes, fmt, plant, seek: SeekSpec | None = None,
                   checks: Sequence[str] = ("image", "stability", "current")
                   ) -> tuple[Any, InterlockReport]:
    """Every interlock on an image, in order; returns the controller and what was measured.

    Parameters
    ----------
    data : bytes
        The coefficient image.
    fmt : boardspec.BoardFormat
        The board's format (``BoardClient.identify().format``).
    plant : design.plant.Plant
        The designer's plant, scaled by K_c as the design was.
    seek : SeekSpec, optional
        The seek for the current check (default :class:`SeekSpec`).
    checks : sequence of str
        Which of ``image`` (always run), ``stability``, ``current``.
    """
    unknown = set(checks) - {"image", "stability", "current"}
    if unknown:
        raise ValueError(f"unknown interlock(s): {', '.join(sorted(unknown))}")
    controller = check_image(data, fmt)
    report = InterlockReport()
    if "stability" in checks:
        check_stability(controller, plant, fmt, report)
    if "current" in checks:
        check_seek_current(controller, plant, fmt, seek or SeekSpec(), report)
    return controller, report
