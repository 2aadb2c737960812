"""The stepped-sine measurement of the closed loop on a board, and what follows from it: T, S, L,
the plant as the controller sees it, and the actuator's k, alpha, beta (docs/sweep.md).

The numerics are :mod:`design.sweep` and :mod:`design.identify`; this module runs them against
a board through its :class:`~bench.board_client.BoardClient` (any link): per point of the
plan, ``mode`` = inject, the injection's frequency and amplitude, ``capture_channels`` =
vm | uf | inj, the point's decimation, samples and settling (``capture_delay``); START, upload,
codes to SI, :func:`design.sweep.demodulate`. After the last point
:func:`design.sweep.analyze_sweep` with the controller read back from the board, then
:func:`design.identify.identify` against the configuration's nominal plant.

``fineseek sweep`` and ``fineseek run --identify`` call :func:`run_sweep` from their step
(:func:`bench.run_steps.sweep`); :func:`sweep_record` is ``sweep.json``,
:func:`identification_section` the ``identification`` section of summary.json (and the
``--json`` output of ``fineseek sweep``), :func:`identified_config` the design configuration
``run --identify`` designs with. SI units throughout; mm/s only in the settings' names and at
the edges.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from bench import progress
from bench.board_client import BoardCapture, BoardClient, restoring
from bench.errors import UsageError
from bench.units import M_PER_MM, MM_PER_M

if TYPE_CHECKING:
    from design.config import DesignConfig
    from design.identify import Identification
    from design.sweep import PointMeasurement, SweepPlan, SweepResult

log = logging.getLogger(__name__)

__all__ = ["SweepOutcome", "SweepSettings", "identification_section", "identified_config",
           "identify_record", "run_sweep", "sweep_record", "sweep_result_from_record"]

#: the capture channels of every sweep point (the board's mask vm | uf | inj = 11)
CHANNELS = ("vm", "uf", "inj")
#: the default largest capture per point, int16 words (:class:`SweepSettings`)
DEFAULT_UPLOAD_WORDS = 98_304


@dataclass(frozen=True)
class SweepSettings:
    """What a sweep measures (the defaults are the design module's plan).

    Attributes
    ----------
    f_min_hz, f_max_hz : float
        Band of the log-spaced targets, Hz.
    points_per_decade : float
        Density of the targets.
    amplitude_mm_s : float
        Injection amplitude, mm/s.
    rpm : float or None
        Disk speed, rev/min (None: as the board is); the plan keeps off its harmonics.
    budget_s : float
        Board time the whole sweep may take, s.
    upload_words : int or None
        Largest capture per point, int16 words (None: the board's whole capture buffer). The
        plan decimates a point's capture on the board (its CIC filter) until it fits, keeping
        the frequency, the segments and the whole periods. The default, 98 304 words (3/8 of
        the emulated board's buffer), uploads 4.4 MB for the default 12X sweep instead of
        12.2 MB with the whole buffer, with the same board time and 8 segments per point; the
        coefficients' intervals come out about 10 % wider (docs/sweep.md).
    secondary_mode : {"auto", True, False}
        Whether the identification may add a secondary mode (``"auto"``: if its test says so).
    """

    f_min_hz: float = 20.0
    f_max_hz: float = 20_000.0
    points_per_decade: float = 10.0
    amplitude_mm_s: float = 4.0
    rpm: float | None = None
    budget_s: float = 10.0
    upload_words: int | None = DEFAULT_UPLOAD_WORDS
    secondary_mode: bool | str = "auto"

    def check(self) -> None:
        """Raise :class:`~bench.errors.UsageError` naming the first bad setting."""
        if not (0 < self.f_min_hz < self.f_max_hz and math.isfinite(self.f_max_hz)):
            raise UsageError(f"sweep band {self.f_min_hz:g} .. {self.f_max_hz:g} Hz: need "
                             "0 < f_min < f_max")
        if not self.points_per_decade > 0:
            raise UsageError(f"points per decade must be > 0, got {self.points_per_decade:g}")
        if not (0 < self.amplitude_mm_s and math.isfinite(self.amplitude_mm_s)):
            raise UsageError(f"injection amplitude must be > 0 mm/s, got "
                             f"{self.amplitude_mm_s:g}")
        if self.rpm is not None and not (0 <= self.rpm < 100_000):
            raise UsageError(f"--rpm {self.rpm:g}: expected 0 .. 100000 rev/min")
        if not self.budget_s > 0:
            raise UsageError(f"sweep budget must be > 0 s, got {self.budget_s:g}")
        if self.upload_words is not None and self.upload_words < 1024:
            raise UsageError(f"upload of {self.upload_words} words per point is too small "
                             "(at least 1024)")


@dataclass
class SweepOutcome:
    """A sweep as measured, analysed and identified.

    Attributes
    ----------
    settings : SweepSettings
    plan : design.sweep.SweepPlan
    rpm : float
        Disk speed during the sweep, rev/min.
    controller : object
        The controller read back from the board (its integers and format).
    controller_source : str
        Where the board had it from (``FACTORY``, ``RAM``, ``BANK_A``, ``BANK_B``).
    controller_crc32 : int
    captures : list of BoardCapture
        One per point, in plan order (named ``sweep_01`` ... in recordings).
    measurements : list of design.sweep.PointMeasurement
    result : design.sweep.SweepResult
        T, S, L, G with their uncertainties.
    identification : design.identify.Identification
    nominal : design.plant.Plant
        The plant the identification started from (the configuration's, unscaled).
    datasheet_margins : design.loop.Margins
        The margins the configuration's nominal plant (k scaled by the identified K_c) gives
        with the board's controller: what a design from the datasheet assumes.
    wall_s : dict of str to float
        Wall time of the board work (``captures``: set-up, capture, upload) and of the
        analysis (``analysis``: demodulation, responses, identification), s.
    """

    settings: SweepSettings
    plan: SweepPlan
    rpm: float
    controller: Any
    controller_source: str
    controller_crc32: int
    captures: list[BoardCapture]
    measurements: list[PointMeasurement]
    result: SweepResult
    identification: Identification
    nominal: Any
    datasheet_margins: Any
    wall_s: dict[str, float] = field(default_factory=dict)

    @property
    def board_time_s(self) -> float:
        """Board time of the sweep (settling, filter history and records), s."""
        return float(self.plan.board_time_s)

    @property
    def upload_bytes(self) -> int:
        """Capture bytes uploaded."""
        return int(sum(2 * c.n_samples * len(c.codes) for c in self.captures))


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with one BLAS thread. The demodulation's and the fit's matrices are small
    (10^5 x 50 at most, 7 x 7 in the fit's matrix exponentials): on the shared 2-core machine
    the BLAS library's threads made them 4 to 10 times slower (2.7 s against 22 s for the
    default sweep's demodulation), and on an idle one they gain nothing measurable."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def capture_name(index: int) -> str:
    """The recording name of a sweep point's capture (``sweep_01`` ...)."""
    return f"sweep_{index + 1:02d}"


def run_sweep(board: BoardClient, cfg: DesignConfig, settings: SweepSettings, *,
              rec: Any = None, k_c: float = 1.0,
              on_point: Callable[[int, int, float], None] | None = None) -> SweepOutcome:
    """Measure the closed loop with a stepped sine and identify the plant.

    Parameters
    ----------
    board : BoardClient
        The connected board (its identification and controller are read back).
    cfg : design.config.DesignConfig
        The configuration: its nominal plant sets the settling times (with ``k_c``) and is
        where the identification starts (K_c is relative to its k).
    settings : SweepSettings
    rec : bench.recording.Recording, optional
        Every point's capture is added to it (``sweep_01`` ...).
    k_c : float
        A compensated gain already known (the gain adjustment's), for the settling times.
    on_point : callable, optional
        ``on_point(index, count, frequency_hz)`` before each point.

    Returns
    -------
    SweepOutcome

    Raises
    ------
    bench.errors.UsageError
        Bad settings, or a plan the board's buffer or the budget cannot hold.
    bench.errors.LinkError, protocol.XcpError
        The board or the link failed.
    design.errors.DesignError
        The measurement cannot be analysed or fitted (exit 1: a check failed).
    """
    from bench.workflow import nominal_plant_tf, record_capture
    from design.identify import identify
    from design.loop import DiscreteLoop
    from design.sweep import SweepError, analyze_sweep, demodulate, plan_sweep

    settings.check()
    ident = board.identify()
    fmt = ident.format
    running = board.running_controller()
    loop = DiscreteLoop(nominal_plant_tf(cfg, k_c), running.controller, fmt)
    m = board.master
    if settings.rpm is not None:
        m.write("rpm", int(round(settings.rpm)))
    rpm = float(m.read("rpm"))
    rotation_hz = rpm / 60.0 if rpm > 0 else None
    words = ident.capture_words if settings.upload_words is None else \
        min(ident.capture_words, int(settings.upload_words))
    try:
        plan = plan_sweep(loop, rotation_hz, f_min_hz=settings.f_min_hz,
                          f_max_hz=settings.f_max_hz,
                          points_per_decade=settings.points_per_decade,
                          amplitude_m_s=settings.amplitude_mm_s * M_PER_MM, channels=CHANNELS,
                          capture_words=words, budget_s=settings.budget_s)
    except SweepError as exc:     # the plan is what the operator asked for: a usage error
        raise UsageError(f"sweep plan: {exc}") from None
    log.info("sweep: %d points %.1f .. %.1f Hz at %g rpm, %.2f s of board time",
             len(plan.points), plan.points[0].freq_hz, plan.points[-1].freq_hz, rpm,
             plan.board_time_s)
    mode0 = int(m.read("mode"))
    captures: list[BoardCapture] = []
    measurements = []
    t_analysis = 0.0
    t0 = time.perf_counter()
    with restoring(lambda: m.write("mode", mode0), "restore the loop's mode"), \
            one_blas_thread():
        for i, point in enumerate(plan.points):
            if on_point is not None:
                on_point(i, len(plan.points), point.freq_hz)
            with progress.bar(f"sweep {i + 1}/{len(plan.points)} {point.freq_hz:.0f} Hz") \
                    as bar:
                cap = board.capture("inject", point.samples, decimation=point.decimation,
                                    channels=CHANNELS, delay_ticks=point.settle_ticks,
                                    injection_hz=point.freq_hz,
                                    injection_m_s=plan.amplitude_m_s, progress=bar)
            cap.extra["sweep_point"] = i
            captures.append(cap)
            record_capture(rec, cap, capture_name(i))
            ta = time.perf_counter()
            measurements.append(demodulate(point, {c: cap.si(c) for c in CHANNELS},
                                           rotation_hz,
                                           injection_amplitude_m_s=plan.amplitude_m_s))
            t_analysis += time.perf_counter() - ta
    t_board = time.perf_counter() - t0 - t_analysis
    ta = time.perf_counter()
    with one_blas_thread():
        result = analyze_sweep(measurements, running.controller, fmt)
        identification = identify(result, cfg.plant, fmt, running.controller,
                                  secondary_mode=settings.secondary_mode)
        k_c_fit = identification.k_c.value
        datasheet = DiscreteLoop(nominal_plant_tf(cfg, k_c_fit), running.controller,
                                 fmt).margins()
    t_analysis += time.perf_counter() - ta
    return SweepOutcome(settings, plan, rpm, running.controller, running.source,
                        running.crc32, captures, measurements, result, identification,
                        cfg.plant, datasheet, {"captures": t_board, "analysis": t_analysis})


# -- records -----------------------------------------------------------------------------------


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _pair(z: complex) -> list[float]:
    z = complex(z)
    return [z.real, z.imag]


def identification_section(out: SweepOutcome) -> dict[str, Any]:
    """The ``identification`` section of summary.json, and ``fineseek sweep --json``
    (docs/summary.md): SI units, intervals at the fit's confidence level.

    Returns
    -------
    dict
        ``points``, ``rpm``, ``band_hz``, ``board_time_s``, ``identified`` (``k``, ``alpha``,
        ``beta`` and their ``*_std``, ``*_ci``; ``k_c``, ``k_c_ci``, ``confidence``, ``chi2``,
        ``dof``, ``secondary_mode``), ``margins`` (``measured``, ``model``, ``datasheet``),
        ``coherence_min``, ``nominal`` (the configuration's k, alpha, beta), ``design`` (None
        here: ``run --identify`` fills it with the plant it designs for).
    """
    import numpy as np

    idn = out.identification
    fit = idn.fit
    p = fit.parameters
    identified: dict[str, Any] = {}
    for name in ("k", "alpha", "beta"):
        identified[name] = p[name].value
        identified[f"{name}_std"] = p[name].std
        identified[f"{name}_ci"] = list(p[name].ci)
    mode = fit.mode
    identified.update({
        "units": {"k": "m/(s^2 A)", "alpha": "1/s", "beta": "1/s^2"},
        "k_c": idn.k_c.value, "k_c_ci": list(idn.k_c.ci), "confidence": fit.confidence,
        "chi2": fit.chi2, "dof": fit.dof,
        "secondary_mode": {"accepted": idn.mode_test.accepted,
                           "p_value": _finite(idn.mode_test.p_value),
                           "reason": idn.mode_test.reason,
                           "frequency_hz": None if mode is None else mode.freq_hz,
                           "q": None if mode is None else mode.q,
                           "g": None if mode is None else mode.g}})
    mm = idn.margins
    measured = {"phase_margin_deg": _finite(mm.phase_margin_deg),
                "gain_margin_db": _finite(mm.gain_margin_db),
                "crossover_hz": [float(x) for x in mm.crossover_hz],
                "stability_margin": float(mm.stability_margin)}

    def model(mg) -> dict[str, Any] | None:
        if mg is None:
            return None
        return {"phase_margin_deg": _finite(mg.phase_margin_deg),
                "gain_margin_db": _finite(mg.gain_margin_db),
                "crossover_hz": [float(x) for x in mg.crossover_hz],
                "stability_margin": 1.0 / float(mg.peak_sensitivity)}

    r = out.result
    n = out.nominal.nominal
    return {"points": int(r.freq_hz.size), "rpm": out.rpm,
            "nominal": {"k": n.k, "alpha": n.alpha, "beta": n.beta, "k_c": 1.0},
            "band_hz": [float(r.freq_hz[0]), float(r.freq_hz[-1])],
            "board_time_s": out.board_time_s,
            "amplitude_mm_s": out.plan.amplitude_m_s * MM_PER_M,
            "coherence_min": float(np.min(r.coherence)),
            "identified": identified,
            "margins": {"measured": measured, "model": model(idn.model_margins),
                        "datasheet": model(out.datasheet_margins)},
            "design": None}


def sweep_record(out: SweepOutcome) -> dict[str, Any]:
    """``sweep.json``: the plan, every point's responses with their uncertainties, the
    controller read back, the nominal plant and the identification (docs/sweep.md).

    Complex values are ``[re, im]``; T, S, L are dimensionless, G in m/s per V, C in V per m/s;
    every ``*_std`` is the standard uncertainty of both quadratures together.
    """
    import numpy as np

    r = out.result
    c = out.controller
    nominal = out.nominal
    points = []
    # the plan's points are in increasing frequency, as the analysis sorts them
    for i, point in enumerate(out.plan.points):
        entry = {"frequency_hz": float(r.freq_hz[i]), "decimation": point.decimation,
                 "samples": point.samples, "segments": point.segments,
                 "periods": point.periods, "rotations": point.rotations,
                 "settle_ticks": point.settle_ticks, "capture": capture_name(i),
                 "coherence": float(r.coherence[i]),
                 "dof": None if r.dof is None else float(r.dof[i]),
                 "C": _pair(r.C[i])}
        for q in ("T", "S", "L", "G"):
            entry[q] = _pair(getattr(r, q)[i])
            entry[f"{q}_std"] = float(getattr(r, f"{q}_std")[i])
        if r.T_inj is not None:
            entry["T_inj"] = _pair(r.T_inj[i])
            entry["T_inj_std"] = float(r.T_inj_std[i])
        points.append(entry)
    return {
        "rpm": out.rpm, "rotation_hz": out.rpm / 60.0,
        "amplitude_mm_s": out.plan.amplitude_m_s * MM_PER_M,
        "channels": list(CHANNELS), "reference": r.reference,
        "loop_rate_hz": r.loop_rate_hz, "board_time_s": out.board_time_s,
        "upload_bytes": out.upload_bytes,
        "wall_s": dict(out.wall_s),
        "settings": {"f_min_hz": out.settings.f_min_hz, "f_max_hz": out.settings.f_max_hz,
                     "points_per_decade": out.settings.points_per_decade,
                     "budget_s": out.settings.budget_s,
                     "upload_words": out.settings.upload_words,
                     "secondary_mode": out.settings.secondary_mode},
        "controller": {"source": out.controller_source, "crc32": out.controller_crc32,
                       "sections": np.asarray(c.sections).tolist(),
                       "shifts": np.asarray(c.shifts).tolist(), "gain": int(c.gain)},
        "format": _format_dict(c.fmt),
        "nominal": {"k": nominal.nominal.k, "alpha": nominal.nominal.alpha,
                    "beta": nominal.nominal.beta, "kv": nominal.kv,
                    "driver_cutoff_hz": nominal.driver_cutoff_hz,
                    "bounds": {"k": nominal.bounds.k, "alpha": nominal.bounds.alpha,
                               "beta": nominal.bounds.beta}},
        "points": points,
        "identification": identification_section(out),
        "fit": out.identification.to_dict(),
    }


def _format_dict(fmt: Any) -> dict[str, Any]:
    from dataclasses import fields

    return {f.name: getattr(fmt, f.name) for f in fields(fmt)}


def identify_record(data: dict[str, Any]) -> tuple[SweepResult, Identification]:
    """The measured loop of a ``sweep.json`` and its identification, computed again from the
    recorded responses (the same numbers the sweep reported: the fit is deterministic)."""
    from design.identify import identify

    result, controller, fmt, plant = sweep_result_from_record(data)
    mode = (data.get("settings") or {}).get("secondary_mode", "auto")
    return result, identify(result, plant, fmt, controller, secondary_mode=mode)


def sweep_result_from_record(data: dict[str, Any]) -> tuple[SweepResult, Any, Any, Any]:
    """The measured loop back from ``sweep.json``: ``(SweepResult, controller, fmt, nominal
    plant)``, to identify it again or write it to other files.

    Raises
    ------
    bench.errors.UsageError
        A key is missing or of the wrong kind (one line naming it).
    """
    import numpy as np

    from design.fixedpoint import BoardFormat, QuantizedController
    from design.plant import Actuator, Bounds, Plant
    from design.sweep import SweepResult

    try:
        pts = data["points"]
        f = np.array([p["frequency_hz"] for p in pts], dtype=float)

        def cplx(key: str) -> np.ndarray:
            return np.array([complex(*p[key]) for p in pts])

        def real(key: str) -> np.ndarray:
            return np.array([p[key] for p in pts], dtype=float)

        has_inj = all("T_inj" in p for p in pts)
        dof = None if any(p.get("dof") is None for p in pts) else real("dof")
        result = SweepResult(f, cplx("T"), real("T_std"), cplx("S"), real("S_std"),
                             cplx("L"), real("L_std"), cplx("G"), real("G_std"), cplx("C"),
                             real("coherence"), str(data["reference"]),
                             float(data["loop_rate_hz"]),
                             cplx("T_inj") if has_inj else None,
                             real("T_inj_std") if has_inj else None, dof)
        fmt = BoardFormat(**data["format"])
        c = data["controller"]
        controller = QuantizedController(np.asarray(c["sections"], dtype=np.int64),
                                         np.asarray(c["shifts"], dtype=np.int64),
                                         int(c["gain"]), fmt)
        n = data["nominal"]
        plant = Plant(Actuator(n["k"], n["alpha"], n["beta"]),
                      Bounds(**n["bounds"]), n["kv"], n["driver_cutoff_hz"])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise UsageError(f"sweep.json: missing or bad key ({type(exc).__name__}: {exc})"
                         ) from None
    except Exception as exc:  # the design package's own checks (a format, a plant)
        raise UsageError(f"sweep.json: {exc}") from None
    return result, controller, fmt, plant


# -- the design from the identified plant ------------------------------------------------------


def identified_config(cfg: DesignConfig, identification: Identification) -> tuple[Any, float]:
    """The design configuration ``run --identify`` designs with, and its K_c.

    The nominal actuator is the fit (``alpha``, ``beta`` as identified; ``k`` as the
    configuration's nominal times K_c = k_fit / k_nominal, so that the design's
    ``plant.scaled(K_c)`` is the fitted k). Each bound is the larger of the configuration's
    relative width carried to the fitted value (``bound / nominal`` of ``[uncertainty]``) and
    the half-width of the fit's confidence interval.

    Parameters
    ----------
    cfg : design.config.DesignConfig
    identification : design.identify.Identification

    Returns
    -------
    (design.config.DesignConfig, float)
        The configuration with the identified plant, and K_c.
    """
    from design.plant import Actuator, Bounds, Plant

    fit = identification.fit
    p = fit.parameters
    nom, bnd = cfg.plant.nominal, cfg.plant.bounds
    k_c = float(identification.k_c.value)
    widths = {}
    for name in ("k", "alpha", "beta"):
        value = p[name].value
        rel = getattr(bnd, name) / getattr(nom, name)
        half = 0.5 * (p[name].ci[1] - p[name].ci[0])
        widths[name] = max(rel * value, half)
    # in the unscaled plant k and its bound are divided by K_c (scaled() multiplies them back)
    plant = Plant(Actuator(nom.k, p["alpha"].value, p["beta"].value),
                  Bounds(widths["k"] / k_c, widths["alpha"], widths["beta"]), cfg.plant.kv,
                  cfg.plant.driver_cutoff_hz)
    return replace(cfg, plant=plant), k_c
