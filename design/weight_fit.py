"""Fit of the performance weight W(s) slightly above the minimum open-loop gain.

The weight is

    W(s) = g prod_{i<n} (s + z_i) / prod_{i<=n} (s + p_i),     z_i, p_i, g > 0

of order ``n <= max_order`` with real zeros and poles: stable and minimum phase by
construction, relative degree one (it rolls off as 1/s above its band, so the synthesis is not
asked for loop gain above the loop bandwidth). The fit solves

    minimize    mean over a log-frequency grid of ln sqrt(|W|^2 + eps^2) ("as small as possible";
                eps = 0.05: below that a weight asks nothing of the loop, so shrinking it further
                buys nothing and would only push roots to 0 or infinity)
    subject to  |W(j w_k)| >= (1 + margin) L_min(w_k)  at the points that matter
                |W(0)| <= dc_max                        (S(0) = 1 is forced by the plant's
                                                          zero at s = 0, so gamma >= |W(0)|)

in the logarithms of ``g, z_i, p_i`` with SLSQP, every root kept inside the objective band (a
decade below the lowest to a decade above the highest point that matters), from several
starting shapes for every order up to ``max_order``; the best feasible fit wins. The paper's
eq. (15) is one member of this family (order 3, real roots), so a fit to the same data can be
compared with it directly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import control
import numpy as np
from scipy.optimize import minimize

from design.errors import DesignError
from design.lmin import LoopGainRequirement

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WeightFit:
    """A fitted weight.

    Attributes
    ----------
    weight : control.TransferFunction
    zeros_rad_s, poles_rad_s : ndarray
        Positive numbers: W has zeros at -z_i, poles at -p_i (rad/s).
    gain : float
    objective : float
        :func:`weight_objective` over the objective band (lower is a smaller weight).
    min_ratio : float
        ``min |W(j w_k)| / L_min(w_k)`` over the points that matter.
    """

    weight: control.TransferFunction
    zeros_rad_s: np.ndarray
    poles_rad_s: np.ndarray
    gain: float
    objective: float
    min_ratio: float

    @property
    def order(self) -> int:
        return int(self.poles_rad_s.size)


EPS = 0.05


def weight_objective(weight: control.LTI, f_lo_hz: float, f_hi_hz: float,
                     n: int = 200) -> float:
    """Mean of ``ln sqrt(|W(j 2 pi f)|^2 + eps^2)`` over a log grid, ``f_lo_hz..f_hi_hz``."""
    f = np.geomspace(f_lo_hz, f_hi_hz, n)
    mag = np.abs(np.squeeze(weight(2j * np.pi * f)))
    return float(np.mean(0.5 * np.log(mag**2 + EPS**2)))


def _objective(theta: np.ndarray, n: int, w: np.ndarray) -> float:
    # 0.5 ln(|W|^2 + eps^2) without overflowing exp for the optimizer's wild trial points
    return float(np.mean(0.5 * np.logaddexp(2 * _log_mag(theta, n, w), 2 * np.log(EPS))))


def objective_band(req: LoopGainRequirement) -> tuple[float, float]:
    """Objective band: a decade below the lowest to a decade above the highest point."""
    return float(req.freq_hz.min()) / 10.0, float(req.freq_hz.max()) * 10.0


def real_root_log_mag(theta: np.ndarray, n_zeros: int, w: np.ndarray) -> np.ndarray:
    """``ln |G(j w)|`` of ``G(s) = g prod (s + z_i) / prod (s + p_i)`` with
    ``theta = [ln g, ln z_1..ln z_nz, ln p_1..]`` (real, positive roots) at ``w`` [rad/s]."""
    lg, lz, lp = theta[0], theta[1:1 + n_zeros], theta[1 + n_zeros:]
    s = 1j * w[:, None]
    return (lg + np.sum(np.log(np.abs(s + np.exp(lz)[None, :])), axis=1)
            - np.sum(np.log(np.abs(s + np.exp(lp)[None, :])), axis=1))


def real_root_log_mag_jac(theta: np.ndarray, n_zeros: int, w: np.ndarray) -> np.ndarray:
    """Jacobian of :func:`real_root_log_mag` with respect to ``theta``, shape (len(w), len(theta)).

    ``d ln|j w + a| / d ln a = a^2 / (w^2 + a^2)``."""
    a = np.exp(theta[1:])[None, :]
    d = a * a / (w[:, None] ** 2 + a * a)
    d[:, n_zeros:] *= -1.0
    return np.hstack([np.ones((w.size, 1)), d])


def real_root_tf(theta: np.ndarray, n_zeros: int) -> control.TransferFunction:
    """The transfer function of a :func:`real_root_log_mag` parameter vector."""
    z, p = np.exp(theta[1:1 + n_zeros]), np.exp(theta[1 + n_zeros:])
    g = float(np.exp(theta[0]))
    num = g * np.poly(-z) if z.size else np.array([g])
    return control.tf(np.real(num), np.real(np.poly(-p)))


def _log_mag(theta: np.ndarray, n: int, w: np.ndarray) -> np.ndarray:
    return real_root_log_mag(theta, n - 1, w)


def _log_dc(theta: np.ndarray, n: int) -> float:
    return float(theta[0] + np.sum(theta[1:n]) - np.sum(theta[n:2 * n]))


#: Smallest ratio between two poles (or two zeros) of the fitted weight. Roots that the fit
#: lets coincide (it is free to: a cluster of real poles is a steeper roll-off) reach the
#: controller, which carries W's poles, as a near-double pole near z = 1 at 500 kHz; no
#: second-order section of 32-bit coefficients holds that to a percent (a root of a double
#: pole moves by the square root of the coefficient's rounding). A factor of 1.5 costs the
#: fit nothing measurable and keeps every pole pair of the controller apart.
ROOT_SEPARATION = 1.5


def _separation(n: int) -> list[dict]:
    """``ln r_{i+1} - ln r_i >= ln ROOT_SEPARATION`` for the zeros and for the poles (which
    also orders them)."""
    gap = float(np.log(ROOT_SEPARATION))
    cons = []
    for lo, count in ((1, n - 1), (n, n)):
        if count > 1:
            cons.append({"type": "ineq",
                         "fun": lambda th, lo=lo, c=count: np.diff(th[lo:lo + c]) - gap})
    return cons


def _spread(roots: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Log-roots sorted and pushed apart to the separation (inside ``[lo, hi]`` if they fit)."""
    r = np.sort(np.asarray(roots, dtype=float))
    gap = float(np.log(ROOT_SEPARATION))
    for i in range(1, r.size):
        r[i] = max(r[i], r[i - 1] + gap)
    if r.size and r[-1] > hi:
        r = r - min(r[-1] - hi, r[0] - lo)
    return r



def fit_weight(req: LoopGainRequirement, margin: float = 0.05, max_order: int = 4,
               dc_max: float = 0.5, floor: float = 0.5) -> WeightFit:
    """Fit W(s) above ``(1 + margin) L_min`` where L_min matters.

    Parameters
    ----------
    req : LoopGainRequirement
        L_min (e.g. at the rotation harmonics).
    margin : float
        Relative margin over L_min.
    max_order : int
        Highest order tried (1..max_order).
    dc_max : float
        Bound on |W(0)| (< 1: the synthesis cannot reach gamma < |W(0)|).
    floor : float
        Points with L_min below this do not matter (:meth:`LoopGainRequirement.mattering`).

    Raises
    ------
    DesignError
        No point matters, bad parameters, or no order reaches the requirement.
    """
    if not 1 <= max_order <= 8:
        raise DesignError(f"max_order must be 1..8, got {max_order}")
    if not 0 < dc_max < 1:
        raise DesignError(f"dc_max must be in (0, 1), got {dc_max}")
    if margin < 0:
        raise DesignError(f"margin must be >= 0, got {margin}")
    pts = req.mattering(floor)
    if pts.freq_hz.size == 0:
        raise DesignError(f"L_min is below {floor} everywhere: no weight is needed")
    w_k = 2 * np.pi * pts.freq_hz
    target = np.log((1 + margin) * pts.l_min)
    f_lo, f_hi = objective_band(pts)
    w_obj = 2 * np.pi * np.geomspace(f_lo, f_hi, 200)
    w_first, w_last = w_k.min(), w_k.max()
    root_bounds = (float(np.log(2 * np.pi * f_lo)), float(np.log(2 * np.pi * f_hi)))
    best: tuple[float, np.ndarray, int] | None = None
    for n in range(1, max_order + 1):
        for z_lo, p_spread in ((0.1, 1.0), (0.3, 2.0), (0.03, 0.5), (0.2, 4.0)):
            zs = np.geomspace(w_first * z_lo, w_first * z_lo * 4, n - 1) if n > 1 else []
            ps = np.geomspace(w_first * p_spread, max(w_last, w_first) * p_spread, n)
            theta0 = np.concatenate([[0.0], np.log(zs), np.log(ps)])
            # the gain that lifts the shape onto the highest requirement
            theta0[0] = float(np.max(target - _log_mag(theta0, n, w_k)))
            theta0[1:] = np.clip(theta0[1:], *root_bounds)
            theta0[1:n] = _spread(theta0[1:n], *root_bounds)
            theta0[n:] = _spread(theta0[n:], *root_bounds)
            theta0[0] = float(np.max(target - _log_mag(theta0, n, w_k)))
            res = minimize(
                _objective, theta0, args=(n, w_obj), method="SLSQP",
                bounds=[(None, None)] + [root_bounds] * (2 * n - 1),
                constraints=[
                    {"type": "ineq", "fun": lambda th, n=n: _log_mag(th, n, w_k) - target},
                    {"type": "ineq", "fun": lambda th, n=n: np.log(dc_max) - _log_dc(th, n)},
                ] + _separation(n),
                options={"maxiter": 400, "ftol": 1e-10})
            th = res.x
            ok = (np.all(_log_mag(th, n, w_k) - target >= -1e-6)
                  and _log_dc(th, n) <= np.log(dc_max) + 1e-6 and np.all(np.isfinite(th))
                  and all(np.all(c["fun"](th) >= -1e-6) for c in _separation(n)))
            if ok and (best is None or res.fun < best[0] - 1e-9):
                best = (float(res.fun), th, n)
    if best is None:
        raise DesignError(
            f"no weight of order <= {max_order} reaches (1 + {margin}) L_min with "
            f"|W(0)| <= {dc_max}: L_min rises too steeply from DC (L_min max "
            f"{pts.l_min.max():.3g} at {pts.freq_hz[np.argmax(pts.l_min)]:.1f} Hz)")
    _, th, n = best
    z = np.exp(th[1:n])
    p = np.exp(th[n:2 * n])
    g = float(np.exp(th[0]))
    wtf = real_root_tf(th, n - 1)
    ratio = np.abs(np.squeeze(wtf(1j * w_k))) / pts.l_min
    fit = WeightFit(wtf, np.sort(z), np.sort(p), g, weight_objective(wtf, f_lo, f_hi),
                    float(ratio.min()))
    log.info("weight fit: order %d, |W(0)| %.3f, min |W|/L_min %.3f", n,
             float(np.abs(wtf(0))), fit.min_ratio)
    return fit


def with_harmonic_peaks(req: LoopGainRequirement, peak_above: float, margin: float = 0.05,
                        max_order: int = 3, dc_max: float = 0.5, floor: float = 0.5,
                        zeta_z: float = 1.0, max_peaks: int = 2
                        ) -> tuple[control.TransferFunction, list[dict]]:
    """A weight for a requirement with isolated tall harmonics: a low-order fit under a cap,
    times one second-order peak per harmonic above it.

    A disk with a large eccentricity asks for a loop gain at its rotation frequency an order of
    magnitude above what the other harmonics ask. A weight with real roots can only reach it
    by staying high over a wide band (it rolls off as 1/s), which pushes the crossover into
    the computation delay; the servo engineer's answer is a narrow gain peak at the rotation
    frequency. Here the base weight is fitted to ``min(L_min, peak_above)``, and each harmonic
    with ``L_min > peak_above`` gets the factor

        (s^2 + 2 zeta_z w_h s + w_h^2) / (s^2 + 2 (zeta_z / g_h) w_h s + w_h^2)

    (unity far from w_h, ``g_h`` at it), with ``g_h`` lifting the weight to
    ``(1 + margin) L_min`` there. Stable and minimum phase by construction.

    Parameters
    ----------
    req : LoopGainRequirement
    peak_above : float
        L_min level above which a harmonic gets its own peak (<= 0: never).
    margin, max_order, dc_max, floor :
        As for :func:`fit_weight` (the base fit).
    zeta_z : float
        Damping of the peak's zeros: its width (the peak's poles have ``zeta_z / g_h``).
    max_peaks : int
        At most this many peaks (the tallest points); the cap of the base fit rises to the
        next-tallest point instead. Each peak adds two states to W and so to the full-order
        controller, which must fit the board (a disk whose first harmonics all stand tall
        would otherwise give a weight of order 15).

    Returns
    -------
    weight : control.TransferFunction
    peaks : list of dict
        ``frequency_hz``, ``gain``, ``zeta_p`` of each peak added.
    """
    if peak_above <= 0 or not np.any(req.l_min > peak_above):
        return fit_weight(req, margin, max_order, dc_max, floor).weight, []
    if not zeta_z > 0:
        raise DesignError(f"peak zeta must be > 0, got {zeta_z}")
    if max_peaks < 0:
        raise DesignError(f"max_peaks must be >= 0, got {max_peaks}")
    tall = np.sort(req.l_min[req.l_min > peak_above])[::-1]
    if tall.size > max_peaks:
        peak_above = float(tall[max_peaks])  # the base fit covers the rest
        if max_peaks == 0:
            return fit_weight(req, margin, max_order, dc_max, floor).weight, []
    capped = LoopGainRequirement(req.freq_hz, np.minimum(req.l_min, peak_above), req.vd_m_s,
                                 req.vr_m_s, req.v_emx_m_s)
    weight = fit_weight(capped, margin, max_order, dc_max, floor).weight
    peaks = []
    for f_h, l_h in zip(req.freq_hz, req.l_min, strict=True):
        if l_h <= peak_above:
            continue
        w_h = 2 * np.pi * float(f_h)
        g = (1 + margin) * float(l_h) / float(np.abs(np.squeeze(weight(1j * w_h))))
        if g <= 1:
            continue
        weight = weight * control.tf([1.0, 2 * zeta_z * w_h, w_h**2],
                                     [1.0, 2 * zeta_z / g * w_h, w_h**2])
        peaks.append({"frequency_hz": float(f_h), "gain": g, "zeta_p": zeta_z / g})
        log.info("weight: peak x%.2f at %.1f Hz (zeta_p %.4f)", g, f_h, zeta_z / g)
    return weight, peaks
