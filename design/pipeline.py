"""The end-to-end design: configuration (+ disturbance) -> weight -> robust synthesis ->
discretization -> fixed point -> quantized check, as one plain-data result (design.json).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from design.config import DesignConfig
from design.discretize import tustin
from design.errors import ConfigError, VerificationError
from design.fixedpoint import (
    DEFAULT_BOARD,
    BoardFormat,
    Realization,
    arithmetic_fidelity,
    realize,
)
from design.lmin import minimum_loop_gain, reference_amplitude
from design.loop import DiscreteLoop, weighted_sensitivity_peak
from design.synthesis import SynthesisResult, synthesize
from design.weight_fit import with_harmonic_peaks

log = logging.getLogger(__name__)


@dataclass
class DesignResult:
    """Everything the design produced (see :meth:`to_dict` for design.json)."""

    weight: control.TransferFunction
    synthesis: SynthesisResult
    realization: Realization
    ws_float: float
    ws_quantized: float
    quantized_spectral_radius: float
    prewarp_hz: float
    k_c: float
    arithmetic_error: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """design.json (keys documented in docs/design_steps.md)."""
        r = self.synthesis
        c = control.tf(r.controller)
        ss = control.ss(r.controller)
        q = self.realization.controller
        return {
            "weight": {"num": np.ravel(self.weight.num[0][0]).tolist(),
                       "den": np.ravel(self.weight.den[0][0]).tolist()},
            "k_c": self.k_c,
            "controller": {
                "num": np.ravel(c.num[0][0]).tolist(), "den": np.ravel(c.den[0][0]).tolist(),
                "order": int(r.order), "gamma": float(r.gamma), "lambda": float(r.lam),
                "multipliers": [float(x) for x in r.scales],
                "floor": float(r.floor),
                "robust_gamma_worst": float(r.robust_gamma_worst),
                "gamma_w": float(r.gamma_w),
                "crossover_hz": [float(f) for f in r.crossover_hz],
                "phase_margin_deg": _finite_or_none(r.phase_margin_deg),
                "gain_margin_db": _finite_or_none(r.gain_margin_db),
                "peak_controller_gain": float(r.peak_controller_gain),
                "state_space": {"A": ss.A.tolist(), "B": ss.B.tolist(), "C": ss.C.tolist(),
                                "D": ss.D.tolist()},
            },
            "unmodelled": None if r.modes is None else {
                "loops": int(r.modes.cases), "stable": bool(r.modes.all_stable),
                "worst_phase_margin_deg": _finite_or_none(r.modes.worst_phase_margin_deg),
                "worst_gain_margin_db": _finite_or_none(r.modes.worst_gain_margin_db),
                "worst_case": r.modes.worst_case, "max_t_band": float(r.modes.max_t_band),
                "min_phase_margin_deg": float(r.modes.min_phase_margin_deg),
                "passed": bool(r.modes.passed),
            },
            "discrete": {
                "rate_hz": q.fmt.loop_rate_hz, "prewarp_hz": self.prewarp_hz,
                "method": "tustin-prewarped-zpk",
                "sections": q.sections.tolist(), "shifts": q.shifts.tolist(),
                "gain": q.gain, "format": q.fmt.to_dict(),
            },
            "quantized_check": {
                "ws_float": self.ws_float, "ws_quantized": self.ws_quantized,
                "relative_change": self.ws_quantized / self.ws_float - 1.0,
                "spectral_radius": self.quantized_spectral_radius,
                "arithmetic_error": self.arithmetic_error,
                "linear_range_lsb": self.realization.input_peak_lsb,
                "margin_bits": self.realization.margin_bits,
                "signal_margin_bits": self.realization.signal_margin_bits,
                "coef_margin_bits": self.realization.coef_margin_bits,
                "gain_margin_bits": self.realization.gain_margin_bits,
            },
        }


def _finite_or_none(x: float) -> float | None:
    """JSON has no infinity: an infinite margin (no crossing) is written as null."""
    return float(x) if np.isfinite(x) else None


def reference_lines(profile_m_s: np.ndarray, rate_hz: float, window_s: float,
                    harmonics_hz: np.ndarray, clearance: float = 0.2
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The seek reference's own spectral lines where the rotation harmonics say nothing.

    Eq. (7) is ``|V_r - V_d| / v_emx`` over frequency (the paper's Fig. 10 is a curve), but
    the disturbance lives at the rotation harmonics while a 200-track profile lives in its own
    band (its fundamental is ``1 / window``). The lines are the multiples of ``1 / window``
    (``window_s``: the scored window, profile plus arrival) below twice the first harmonic,
    except those within ``clearance`` (relative) of a harmonic, with their amplitude over that
    window (:func:`design.lmin.reference_amplitude`).

    Returns
    -------
    freq_hz, amplitude_m_s : ndarray
    """
    h = np.sort(np.asarray(harmonics_hz, dtype=float))
    if not window_s > 0 or h.size == 0:
        return np.zeros(0), np.zeros(0)
    f = np.arange(1, int(2.0 * h[0] * window_s) + 1) / window_s
    f = f[[np.min(np.abs(x - h) / h) > clearance for x in f]] if f.size else f
    return f, reference_amplitude(profile_m_s, rate_hz, f, window_s)


def weight_from_disturbance(cfg: DesignConfig, frequency_hz: np.ndarray,
                            amplitude_m_s: np.ndarray, reference_m_s: np.ndarray | None = None,
                            *, profile_m_s: np.ndarray | None = None,
                            rate_hz: float | None = None, window_s: float | None = None
                            ) -> control.TransferFunction:
    """Fit W(s) to L_min of the disturbance harmonics (and the reference, if given).

    ``reference_m_s`` is the reference's amplitude at the harmonics. With the reference
    ``profile_m_s`` itself (per tick at ``rate_hz``) and the seek's scored ``window_s``, L_min
    is also taken at the reference's own lines (:func:`reference_lines`): the requirement that
    keeps the velocity error within the tolerance *during* the seek, not only at the rotation
    harmonics while following the track.

    ``[weight_fit]`` keys: ``margin``, ``max_order``, ``dc_max`` (the base fit) and
    ``peak_above``, ``peak_zeta``, ``max_peaks`` (a gain peak for each of the at most
    ``max_peaks`` tallest harmonics whose L_min exceeds ``peak_above``:
    :func:`design.weight_fit.with_harmonic_peaks`).
    """
    opts = cfg.section("weight_fit")
    f = np.atleast_1d(np.asarray(frequency_hz, dtype=float))
    a = np.atleast_1d(np.asarray(amplitude_m_s, dtype=float))
    r = np.zeros_like(a) if reference_m_s is None else np.atleast_1d(
        np.asarray(reference_m_s, dtype=float))
    if profile_m_s is not None and rate_hz and window_s:
        fl, rl = reference_lines(profile_m_s, rate_hz, window_s, f)
        f, a, r = np.concatenate([f, fl]), np.concatenate([a, np.zeros_like(fl)]), \
            np.concatenate([r, rl])
        order = np.argsort(f)
        f, a, r = f[order], a[order], r[order]
    req = minimum_loop_gain(f, a, cfg.v_emx_m_s, r)
    weight, _ = with_harmonic_peaks(req, peak_above=float(opts.get("peak_above", 6.0)),
                                    margin=float(opts.get("margin", 0.05)),
                                    max_order=int(opts.get("max_order", 3)),
                                    dc_max=float(opts.get("dc_max", 0.5)),
                                    zeta_z=float(opts.get("peak_zeta", 1.0)),
                                    max_peaks=int(opts.get("max_peaks", 2)))
    return weight


def run_design(cfg: DesignConfig, weight: control.TransferFunction | None = None,
               k_c: float = 1.0, fmt: BoardFormat = DEFAULT_BOARD,
               max_quantized_change: float = 0.01) -> DesignResult:
    """Synthesize, discretize, realize and check.

    ``[discretization]`` keys: ``linear_range_mm_s`` (the largest velocity error the integer
    cascade carries without saturating, default 12.5 mm/s; the realization lifts its signals
    into the headroom that leaves, :func:`design.fixedpoint.realize`) and
    ``max_arithmetic_error`` (largest relative rms difference of the integer arithmetic from
    its coefficients on a half-LSB multi-tone error, default 0.05,
    :func:`design.fixedpoint.arithmetic_fidelity`).

    Parameters
    ----------
    cfg : DesignConfig
    weight : control.TransferFunction, optional
        Default: the configuration's ``[weight]``.
    k_c : float
        Compensated gain from the loop gain adjustment; the nominal plant is scaled by it.
    fmt : BoardFormat
        The board (its identification); the emulated board by default.
    max_quantized_change : float
        Largest relative change of ``||W S||inf`` the fixed point may cause, on the board's
        discrete loop with the nominal actuator and with every vertex of the box.

    Raises
    ------
    VerificationError
        If the quantized loop is unstable, moves ``||W S||inf`` by more than allowed, or its
        integer arithmetic strays from its coefficients by more than allowed.
    """
    w = weight if weight is not None else cfg.weight_tf()
    if w is None:
        raise VerificationError("no weight: give [weight] in the configuration or a "
                                "disturbance estimate to fit one")
    opts = cfg.section("discretization")
    linear_mm_s = _positive(opts, "linear_range_mm_s", 12.5)
    max_arith = _positive(opts, "max_arithmetic_error", 0.05)
    plant = cfg.plant.scaled(k_c) if k_c != 1.0 else cfg.plant
    # the scaled plant's nominal is the gain-adjusted actuator: verified with the box
    syn = synthesize(plant, w, cfg.synthesis)
    prewarp = float(syn.crossover_hz[-1]) if syn.crossover_hz else None
    d = tustin(syn.controller, fmt.loop_rate_hz, prewarp_hz=prewarp)
    # the board's loop (ZOH, delay, driver pole) on the nominal and every vertex of the box
    true_like = [plant.tf(driver=True)] + [plant.tf(a, driver=True) for a in plant.vertices()]
    ws_float = [weighted_sensitivity_peak(DiscreteLoop(g, d, fmt), w)[0] for g in true_like]
    ws_f = ws_float[0]

    def quantized(real: Realization) -> tuple[float, float] | None:
        """(nominal ||W S|| quantized, largest spectral radius) if every loop of the box is
        stable and within the limit of the float controller on the same plant."""
        rho_max, ws_nominal = 0.0, math.nan
        for g, ws_fl in zip(true_like, ws_float, strict=True):
            lq = DiscreteLoop(g, real.controller, fmt)
            rho = lq.spectral_radius()
            if rho >= 1.0:
                return None
            ws_q, _ = weighted_sensitivity_peak(lq, w)
            if abs(ws_q / ws_fl - 1) > max_quantized_change:
                return None
            rho_max = max(rho_max, rho)
            ws_nominal = ws_q if math.isnan(ws_nominal) else ws_nominal
        return ws_nominal, rho_max

    real, arith, (ws_q, rho) = _realize_within(d, fmt, linear_mm_s * 1e-3 / fmt.vm_lsb_m_s,
                                               max_arith, quantized)
    log.info("design: gamma %.4f, lambda %.4g, ||WS|| float %.4f, quantized %.4f, "
             "arithmetic %.2f %%", syn.gamma, syn.lam, ws_f, ws_q, 100 * arith)
    return DesignResult(w, syn, real, ws_f, ws_q, rho, prewarp or 0.0, k_c, arith)


def _realize_within(d, fmt: BoardFormat, linear_lsb: float, max_arith: float, check
                    ) -> tuple[Realization, float, tuple[float, float]]:
    """The first realization, best arithmetic first, whose integer arithmetic strays at most
    ``max_arith`` from its coefficients and that passes ``check`` (the quantized loop), at the
    configured linear range or, failing that, a smaller one (halving, down to an eighth: more
    headroom lifts the signals further above the deadbands, at the cost of saturating earlier
    on a large error; logged)."""
    arith = math.inf
    coefficient_failure = False
    for k in range(4):
        candidates = realize(d.zeros, d.poles, d.gain, fmt, input_peak_lsb=linear_lsb / 2**k,
                             all_orders=True)
        # the best six of the search's short measure for each pairing of the roots (the
        # separated one keeps near-1 roots apart, which the coefficients' rounding needs)
        ranked = list(enumerate(candidates))
        tries = ([ic for ic in ranked if ic[1].pairing == "nearest"][:6]
                 + [ic for ic in ranked if ic[1].pairing != "nearest"][:6])
        for _, real in sorted(tries, key=lambda ic: ic[0]):
            arith = arithmetic_fidelity(real.controller)
            if arith > max_arith:
                continue
            result = check(real)
            if result is None:
                coefficient_failure = True
                continue
            if k:
                log.warning("fixed point: linear range lowered to %.3g mm/s (1/%d of the "
                            "configured) to meet the integer-arithmetic (%.0f %%) and "
                            "quantized-loop checks",
                            linear_lsb / 2**k * fmt.vm_lsb_m_s * 1e3, 2**k, 100 * max_arith)
            return real, arith, result
    if coefficient_failure:
        raise VerificationError(
            "no order of the controller's sections keeps the quantized loop stable and "
            "||W S||inf within the limit of the float design")
    raise VerificationError(
        f"the board's integer arithmetic strays {arith:.1%} from the controller's "
        f"coefficients on a half-LSB error (limit {max_arith:.0%}) even with an eighth of "
        "[discretization] linear_range_mm_s: the controller needs a board with more signal bits")


def _positive(table: dict[str, Any], key: str, default: float) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ConfigError(f"discretization.{key} must be a number > 0, got {value!r}")
    return float(value)
