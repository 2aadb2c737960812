"""Unmodelled high-frequency dynamics: what the design model leaves out, and its cover.

The synthesis model is eq. (1) with the driver as its DC gain. The loop on the board also has

* the computation delay and the zero-order hold (``tau = (delay_ticks + 0.5) / rate``, 3 us on
  the emulated board),
* the driver's first-order low-pass (50 kHz),
* secondary (lens, tilt, suspension) modes of the pick-up somewhere between 10 and 30 kHz with
  quality factors up to about 30, whose frequency the design cannot know.

A secondary mode adds a modal term to the actuator's velocity response,

    P_true(s) = P(s) + sign * g_m k s / (s^2 + (w_m / Q) s + w_m^2),

with ``g_m`` the mode's modal gain relative to the rigid body's ``k`` (``mode_gain``), a
resonance ``w_m`` anywhere in the band and ``Q`` anywhere in ``[q_min, q_max]``; ``sign = -1``
is an anti-phase (non-collocated) mode. At its resonance the mode's response is ``Q g_m`` times
the rigid body's (the default ``g_m = 1/15`` gives 2 at ``Q = 30``: a peak 9.5 dB above the
rigid-body line, or a notch where it cancels it).

Everything together is a multiplicative deviation ``P_true e^{-s tau} V(s) = P (1 + Delta(s))``.
:meth:`UnmodelledDynamics.envelope` is the largest ``|Delta(j w)|`` over the whole family (every
mode frequency in the band, every ``Q``, both signs; at a frequency inside the band the worst
member is the mode resonating exactly there), and :meth:`UnmodelledDynamics.cover` fits a
stable, minimum-phase ``W_T(s)`` above it. Robust stability for every member then follows from
``|W_T T| < 1`` on every vertex of the coefficient box (small gain), which the synthesis makes
part of its LMI; the verification sweeps the modes explicitly (:func:`design.verify.mode_sweep`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import control
import numpy as np
from scipy.optimize import minimize

from design.errors import ConfigError, DesignError
from design.plant import Actuator
from design.weight_fit import real_root_log_mag, real_root_log_mag_jac, real_root_tf

__all__ = ["UnmodelledDynamics", "Cover"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Cover:
    """A fitted cover ``W_T`` of the unmodelled dynamics.

    Attributes
    ----------
    weight : control.TransferFunction
        ``W_T(s)`` [-], stable, minimum phase, biproper.
    freq_hz, envelope : ndarray
        The grid [Hz] and ``max |Delta|`` on it.
    oversize : float
        ``min |W_T| / envelope`` over the grid (>= 1 + cover_margin): by how much the cover
        exceeds the largest deviation of the family anywhere.
    """

    weight: control.TransferFunction
    freq_hz: np.ndarray
    envelope: np.ndarray
    oversize: float

    def magnitude(self, f_hz: np.ndarray) -> np.ndarray:
        """``|W_T(j 2 pi f)|`` at ``f_hz`` [Hz]."""
        return np.abs(np.atleast_1d(np.squeeze(self.weight(2j * np.pi * np.asarray(f_hz)))))


@dataclass(frozen=True)
class UnmodelledDynamics:
    """The high-frequency dynamics the design must tolerate (``[unmodelled]``).

    Attributes
    ----------
    band_hz : (float, float)
        Where a secondary mode may sit [Hz].
    q_min, q_max : float
        Range of its quality factor [-].
    mode_gain : float
        Its modal gain relative to the rigid body's ``k`` [-].
    delay_s : float
        Pure delay of the loop the model leaves out (computation + half a tick of ZOH) [s].
    driver_cutoff_hz : float or None
        The driver's first-order low-pass [Hz].
    cover_margin : float
        ``|W_T| >= (1 + cover_margin) * envelope``.
    cover_order : int
        Order of ``W_T`` (1..3).
    sweep_modes, sweep_q : int
        Mode frequencies and quality factors of the verification sweep.
    min_phase_margin_deg : float
        Phase margin every crossover must keep with any member [deg].
    """

    band_hz: tuple[float, float] = (10e3, 30e3)
    q_min: float = 2.0
    q_max: float = 30.0
    mode_gain: float = 1.0 / 15.0
    delay_s: float = 3e-6
    driver_cutoff_hz: float | None = 50e3
    cover_margin: float = 0.1
    cover_order: int = 2
    sweep_modes: int = 25
    sweep_q: int = 3
    min_phase_margin_deg: float = 30.0

    def __post_init__(self) -> None:
        lo, hi = self.band_hz
        if not 0.0 < lo < hi:
            raise ConfigError(f"unmodelled band must be 0 < low < high, got {self.band_hz}")
        if not 0.0 < self.q_min <= self.q_max:
            raise ConfigError(f"unmodelled q_min/q_max must be 0 < q_min <= q_max, got "
                              f"{self.q_min}, {self.q_max}")
        if not self.mode_gain >= 0.0 or not self.delay_s >= 0.0 or not self.cover_margin >= 0.0:
            raise ConfigError("unmodelled mode_gain, delay and cover_margin must be >= 0")
        if not 1 <= self.cover_order <= 3:
            raise ConfigError(f"unmodelled cover_order must be 1..3, got {self.cover_order}")
        if self.sweep_modes < 2 or self.sweep_q < 1:
            raise ConfigError("unmodelled sweep_modes must be >= 2 and sweep_q >= 1")
        if not 0.0 <= self.min_phase_margin_deg < 90.0:
            raise ConfigError("unmodelled min_phase_margin_deg must be in [0, 90)")

    # -- the family -----------------------------------------------------------------------------

    def q_values(self, n: int) -> np.ndarray:
        """``n`` quality factors from ``q_max`` down to ``q_min`` (geometric)."""
        return np.geomspace(self.q_max, self.q_min, n) if n > 1 else np.array([self.q_max])

    def mode_frequencies_hz(self, n: int | None = None) -> np.ndarray:
        """``n`` mode frequencies across the band (geometric) [Hz]."""
        return np.geomspace(*self.band_hz, self.sweep_modes if n is None else n)

    def lag(self, f_hz: np.ndarray) -> np.ndarray:
        """Delay and driver low-pass, ``e^{-s tau} / (1 + s / w_c)``, at ``f_hz`` [Hz]."""
        s = 2j * np.pi * np.asarray(f_hz, dtype=float)
        out = np.exp(-s * self.delay_s)
        if self.driver_cutoff_hz is not None:
            out = out / (1.0 + s / (2.0 * np.pi * self.driver_cutoff_hz))
        return out

    def mode_ratio(self, f_hz: np.ndarray, actuator: Actuator, mode_hz: float, q: float,
                   sign: float) -> np.ndarray:
        """``P_mode / P`` of one secondary mode at ``f_hz`` [Hz] (complex, dimensionless)."""
        s = 2j * np.pi * np.asarray(f_hz, dtype=float)
        wm = 2.0 * np.pi * mode_hz
        return sign * self.mode_gain * (s * s + actuator.alpha * s + actuator.beta) / (
            s * s + (wm / q) * s + wm * wm)

    def envelope(self, f_hz: np.ndarray, actuator: Actuator) -> np.ndarray:
        """``max |Delta(j w)|`` over the family at ``f_hz`` [Hz] (see the module docstring)."""
        f = np.asarray(f_hz, dtype=float)
        lag = self.lag(f)
        env = np.abs(lag - 1.0)
        if self.mode_gain == 0.0:
            return env
        lo, hi = self.band_hz
        # modes on a band grid, plus the mode resonating exactly at each frequency in the band
        wm = 2.0 * np.pi * np.concatenate([np.geomspace(lo, hi, 64), f[(f >= lo) & (f <= hi)]])
        s = 2j * np.pi * f[None, :]
        rigid = s * s + actuator.alpha * s + actuator.beta
        for q in self.q_values(6):
            ratio = self.mode_gain * rigid / (s * s + (wm[:, None] / q) * s + wm[:, None] ** 2)
            for sign in (1.0, -1.0):
                env = np.maximum(env, np.max(np.abs((1.0 + sign * ratio) * lag - 1.0), axis=0))
        return env

    def grid_hz(self, loop_rate_hz: float) -> np.ndarray:
        """The frequency grid of the cover fit: two decades below the band to Nyquist [Hz]."""
        return np.geomspace(self.band_hz[0] / 100.0, 0.5 * loop_rate_hz, 300)

    def cover(self, actuator: Actuator, loop_rate_hz: float) -> Cover:
        """Fit ``W_T`` above ``(1 + cover_margin)`` times the envelope.

        ``W_T = g prod (s + z_i) / prod (s + p_i)`` of order ``cover_order`` with real roots,
        as small as possible on average (log magnitude over the grid), so that it costs the
        loop as little as possible where the loop still has gain.

        Raises
        ------
        DesignError
            No cover of that order was found.
        """
        f = self.grid_hz(loop_rate_hz)
        env = self.envelope(f, actuator)
        # the optimizer sees every third point; the result is lifted onto the whole grid
        w = 2.0 * np.pi * f[::3]
        target = np.log((1.0 + self.cover_margin) * np.maximum(env[::3], 1e-9))
        w_all = 2.0 * np.pi * f
        target_all = np.log((1.0 + self.cover_margin) * np.maximum(env, 1e-9))
        n = self.cover_order
        bounds = [(None, None)] + [(math.log(2 * np.pi * f[0] / 100.0),
                                    math.log(2 * np.pi * f[-1] * 10.0))] * (2 * n)
        best: tuple[float, np.ndarray] | None = None
        lo = self.band_hz[0]
        for z0, p0 in ((lo / 100, lo), (lo / 30, lo / 2)):
            theta0 = np.concatenate([[0.0], np.log(2 * np.pi * np.geomspace(z0, 3 * z0, n)),
                                     np.log(2 * np.pi * np.geomspace(p0, 3 * p0, n))])
            theta0[0] = float(np.max(target - real_root_log_mag(theta0, n, w)))
            res = minimize(
                lambda th: float(np.mean(real_root_log_mag(th, n, w))), theta0,
                jac=lambda th: np.mean(real_root_log_mag_jac(th, n, w), axis=0),
                method="SLSQP", bounds=bounds,
                constraints=[{"type": "ineq",
                              "fun": lambda th: real_root_log_mag(th, n, w) - target,
                              "jac": lambda th: real_root_log_mag_jac(th, n, w)}],
                options={"maxiter": 500, "ftol": 1e-10})
            th = res.x
            if not np.all(np.isfinite(th)):
                continue
            # lift onto the envelope where the optimizer stopped inside it (or between points)
            th = th.copy()
            th[0] += max(0.0, float(np.max(target_all - real_root_log_mag(th, n, w_all))))
            val = float(np.mean(real_root_log_mag(th, n, w)))
            if best is None or val < best[0]:
                best = (val, th)
        if best is None:
            raise DesignError(f"no order-{n} cover of the unmodelled dynamics was found")
        weight = real_root_tf(best[1], n)
        cover = Cover(weight, f, env, float(np.min(np.abs(np.squeeze(weight(1j * w_all))) /
                                                    np.maximum(env, 1e-12))))
        log.info("unmodelled dynamics: cover of order %d, |W_T| %.3g at %.0f Hz, %.3g at %.0f "
                 "Hz", n, cover.magnitude([lo / 10])[0], lo / 10, cover.magnitude([lo])[0], lo)
        return cover
