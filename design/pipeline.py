"""The end-to-end design: configuration (+ disturbance) -> weight -> robust synthesis ->
discretization -> fixed point -> quantized check, as one plain-data result (design.json).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from design.config import DesignConfig
from design.discretize import tustin
from design.errors import VerificationError
from design.fixedpoint import DEFAULT_BOARD, BoardFormat, Realization, realize
from design.lmin import minimum_loop_gain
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
                "robust_gamma_worst": float(r.robust_gamma_worst),
                "gamma_w": float(r.gamma_w),
                "crossover_hz": [float(f) for f in r.crossover_hz],
                "phase_margin_deg": _finite_or_none(r.phase_margin_deg),
                "gain_margin_db": _finite_or_none(r.gain_margin_db),
                "peak_controller_gain": float(r.peak_controller_gain),
                "state_space": {"A": ss.A.tolist(), "B": ss.B.tolist(), "C": ss.C.tolist(),
                                "D": ss.D.tolist()},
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
                "margin_bits": self.realization.margin_bits,
                "signal_margin_bits": self.realization.signal_margin_bits,
                "coef_margin_bits": self.realization.coef_margin_bits,
                "gain_margin_bits": self.realization.gain_margin_bits,
            },
        }


def _finite_or_none(x: float) -> float | None:
    """JSON has no infinity: an infinite margin (no crossing) is written as null."""
    return float(x) if np.isfinite(x) else None


def weight_from_disturbance(cfg: DesignConfig, frequency_hz: np.ndarray,
                            amplitude_m_s: np.ndarray, reference_m_s: np.ndarray | None = None
                            ) -> control.TransferFunction:
    """Fit W(s) to L_min of the disturbance harmonics (and the reference, if given).

    ``[weight_fit]`` keys: ``margin``, ``max_order``, ``dc_max`` (the base fit) and
    ``peak_above``, ``peak_zeta`` (a gain peak for every harmonic whose L_min exceeds
    ``peak_above``: :func:`design.weight_fit.with_harmonic_peaks`).
    """
    opts = cfg.section("weight_fit")
    req = minimum_loop_gain(frequency_hz, amplitude_m_s, cfg.v_emx_m_s, reference_m_s)
    weight, _ = with_harmonic_peaks(req, peak_above=float(opts.get("peak_above", 6.0)),
                                    margin=float(opts.get("margin", 0.05)),
                                    max_order=int(opts.get("max_order", 3)),
                                    dc_max=float(opts.get("dc_max", 0.5)),
                                    zeta_z=float(opts.get("peak_zeta", 1.0)))
    return weight


def run_design(cfg: DesignConfig, weight: control.TransferFunction | None = None,
               k_c: float = 1.0, fmt: BoardFormat = DEFAULT_BOARD,
               max_quantized_change: float = 0.01) -> DesignResult:
    """Synthesize, discretize, realize and check.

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
        Largest relative change of ``||W S||inf`` the fixed point may cause.

    Raises
    ------
    VerificationError
        If the quantized loop is unstable or moves ``||W S||inf`` by more than allowed.
    """
    w = weight if weight is not None else cfg.weight_tf()
    if w is None:
        raise VerificationError("no weight: give [weight] in the configuration or a "
                                "disturbance estimate to fit one")
    plant = cfg.plant.scaled(k_c) if k_c != 1.0 else cfg.plant
    # the scaled plant's nominal is the gain-adjusted actuator: verified with the box
    syn = synthesize(plant, w, cfg.synthesis)
    prewarp = float(syn.crossover_hz[-1]) if syn.crossover_hz else None
    d = tustin(syn.controller, fmt.loop_rate_hz, prewarp_hz=prewarp)
    real = realize(d.zeros, d.poles, d.gain, fmt)
    true_like = plant.tf(driver=True)
    ws_f, _ = weighted_sensitivity_peak(DiscreteLoop(true_like, d, fmt), w)
    lq = DiscreteLoop(true_like, real.controller, fmt)
    ws_q, _ = weighted_sensitivity_peak(lq, w)
    rho = lq.spectral_radius()
    if rho >= 1.0:
        raise VerificationError(f"quantized closed loop unstable (spectral radius {rho:.9f})")
    if abs(ws_q / ws_f - 1) > max_quantized_change:
        raise VerificationError(f"quantization moves ||W S||inf from {ws_f:.4f} to {ws_q:.4f}")
    log.info("design: gamma %.4f, lambda %.4g, ||WS|| float %.4f, quantized %.4f",
             syn.gamma, syn.lam, ws_f, ws_q)
    return DesignResult(w, syn, real, ws_f, ws_q, rho, prewarp or 0.0, k_c)
