"""Identification of the fine actuator from a measured loop (docs/sweep.md).

Model. The measured plant ``G`` (DAC value in V to v_m in m/s, :class:`design.sweep.SweepResult`)
is the exact discrete plant of :func:`design.loop.discrete_plant` around the paper's eq. (1):

    G(z) = z^-d ZOH{ K_v V_f(s) P(s) },   P(s) = k s / (s^2 + alpha s + beta)
                                                [+ g s / (s^2 + (w2/Q) s + w2^2)]

with the known parts -- the driver gain ``K_v`` and low-pass ``V_f``, the ZOH at the loop rate,
the computation delay of ``d`` ticks -- fixed, and k, alpha, beta (and optionally one
secondary mode g, w2, Q) fitted.

Fit. Weighted nonlinear least squares (``scipy.optimize.least_squares``) of the real and
imaginary parts of ``(G_measured - G_model) / (sigma / sqrt 2)``, with ``sigma`` the per-point
uncertainty of the sweep (both quadratures together), over log-parameters (k, alpha, beta,
w2 and Q are positive; g is signed). The model is evaluated exactly (matrix exponential of the
continuous state space, then the resolvent at ``z = e^{j w T}``), agreeing with
:func:`design.loop.discrete_plant` to rounding.

Confidence intervals. From the Jacobian at the solution: ``cov = s^2 (J^T J)^-1`` with ``J``
the Jacobian of the whitened residuals, two-sided Student-t intervals on the log-parameters,
mapped back. The per-point variances are themselves estimates with ``nu = 2 (segments - 1)``
degrees of freedom (14 for 8 segments), and weighting by estimated variances does two things
a known-variance formula misses: the expected chi^2 grows to ``dof nu / (nu - 2)``, and the
estimate scatters more than ``(J^T J)^-1`` says, by ``nu / (nu - 4)`` in variance (the
weights ``w = nu / chi^2_nu`` make ``J^T J`` too large by ``E[w] = nu / (nu - 2)`` and the
scatter larger than with exact weights by ``E[w^2] / E[w]^2 = (nu - 2) / (nu - 4)``). Hence
``s^2 = nu / (nu - 4) * max(1, chi^2 / (dof nu / (nu - 2)))``: a fit worse than its
uncertainties say widens the intervals further rather than being trusted.
``bootstrap=B`` adds a parametric bootstrap (B refits of the fitted model plus fresh noise
of the measured size, each with its weights redrawn from the same chi^2 distribution) and
reports its percentile intervals alongside.

Secondary mode. Fitted from a set of starting frequencies across the band; it is kept when
the F-test of the nested fits rejects "no mode" at ``mode_alpha`` (default 1e-3), the fitted
frequency lies inside the measured band and its gain is at least 3 standard deviations from
zero. The test statistic is the chi^2 improvement per added parameter,
``F = (chi2_0 - chi2_1) / 3``, divided by any excess of ``chi2_1`` over what its weights
predict; against estimated weights it is an ``F(3, nu)`` variable (``chi^2_3 / 3`` for known
weights). Its p-value is Sidak-corrected for the search over the mode's frequency, since a
narrow mode can sit on any one of the n points: ``p = 1 - (1 - p_F)^n``. (The textbook
nested-model F-test, ``F(3, 2n - 6)`` without the correction, passes 3 % of sweeps that have
no mode at 1e-3.)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.stats

from design.errors import DesignError
from design.fixedpoint import BoardFormat
from design.loop import ControllerLike, DiscreteLoop, Margins
from design.plant import Actuator, Plant
from design.sweep import SweepResult

log = logging.getLogger(__name__)

__all__ = [
    "FitParameter",
    "Identification",
    "IdentificationError",
    "MeasuredMargins",
    "ModeTest",
    "ModelFit",
    "SecondaryMode",
    "fit_plant",
    "identify",
    "measured_margins",
    "plant_model_response",
]


class IdentificationError(DesignError):
    """The measured response cannot be fitted (too few points, a fit that fails)."""


@dataclass(frozen=True)
class SecondaryMode:
    """An additive mode ``g s / (s^2 + (w2/Q) s + w2^2)`` of the actuator, (m/s)/A.

    Attributes
    ----------
    g : float
        Gain, m/(s^2 A) (same unit as the actuator's k; signed).
    freq_hz : float
        Natural frequency ``w2 / (2 pi)``, Hz.
    q : float
        Quality factor (dimensionless).
    """

    g: float
    freq_hz: float
    q: float

    def tf(self) -> control.TransferFunction:
        """The mode as a python-control transfer function, current [A] to velocity [m/s]."""
        w = 2 * math.pi * self.freq_hz
        return control.tf([self.g, 0.0], [1.0, w / self.q, w * w])


def _continuous_ss(k: float, alpha: float, beta: float, kv: float, cutoff_hz: float | None,
                   mode: SecondaryMode | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State space of ``K_v V_f (P + mode)``: states [i (driver), q, w (, q2, w2)],
    ``P = k w / i`` with ``q' = w, w' = i - alpha w - beta q``."""
    n_drv = 1 if cutoff_hz is not None else 0
    n = n_drv + 2 + (2 if mode is not None else 0)
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((1, n))
    if n_drv:
        wc = 2 * math.pi * cutoff_hz
        a[0, 0] = -wc
        b[0, 0] = wc * kv
        cur_col, cur_gain = 0, 1.0            # the current is state 0
    blocks = [(k, alpha, beta, n_drv)]
    if mode is not None:
        w2 = 2 * math.pi * mode.freq_hz
        blocks.append((mode.g, w2 / mode.q, w2 * w2, n_drv + 2))
    for gain, damp, stiff, i in blocks:
        a[i, i + 1] = 1.0
        a[i + 1, i] = -stiff
        a[i + 1, i + 1] = -damp
        if n_drv:
            a[i + 1, cur_col] = cur_gain
        else:
            b[i + 1, 0] = kv
        c[0, i + 1] = gain
    return a, b, c


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * dt
    m[:n, n:] = b * dt
    e = scipy.linalg.expm(m)
    return e[:n, :n], e[:n, n:]


def plant_model_response(f_hz: np.ndarray, actuator: Actuator, kv: float,
                         driver_cutoff_hz: float | None, fmt: BoardFormat,
                         mode: SecondaryMode | None = None) -> np.ndarray:
    """The exact discrete plant ``z^-d ZOH{K_v V_f (P + mode)}`` at ``f_hz``, m/s per V.

    Parameters
    ----------
    f_hz : ndarray
        Frequencies, Hz (below the loop's Nyquist frequency).
    actuator : Actuator
        k, alpha, beta of eq. (1).
    kv : float
        Driver DC gain, A/V.
    driver_cutoff_hz : float or None
        Driver low-pass corner, Hz; None for none.
    fmt : BoardFormat
        Loop rate and computation delay.
    mode : SecondaryMode, optional
    """
    return _response(np.asarray(f_hz, dtype=float), actuator.k, actuator.alpha, actuator.beta,
                     kv, driver_cutoff_hz, fmt, mode)


def _response(f: np.ndarray, k: float, alpha: float, beta: float, kv: float,
              cutoff_hz: float | None, fmt: BoardFormat,
              mode: SecondaryMode | None) -> np.ndarray:
    a, b, c = _continuous_ss(k, alpha, beta, kv, cutoff_hz, mode)
    dt = fmt.sample_time_s
    z = np.exp(2j * np.pi * f * dt)
    # modal form: with A = V diag(lam) V^-1 the ZOH plant is the partial-fraction sum
    # sum_i r_i (e^{lam_i dt} - 1) / lam_i / (z - e^{lam_i dt}), r_i = (c V)_i (V^-1 b)_i;
    # a 4-6 state eigendecomposition costs a twentieth of expm, which the fit calls thousands
    # of times. A (nearly) defective A falls back to the matrix exponential.
    lam, vec = np.linalg.eig(a)
    if np.all(np.abs(lam) * dt > 1e-12) and np.linalg.cond(vec) < 1e8:
        resid = (c @ vec)[0] * np.linalg.solve(vec, b.astype(complex))[:, 0]
        pole = np.exp(lam * dt)
        hold = resid * np.expm1(lam * dt) / lam
        resp = (hold[None, :] / (z[:, None] - pole[None, :])).sum(axis=1)
    else:
        ad, bd = _zoh(a, b, dt)
        n = a.shape[0]
        lhs = z[:, None, None] * np.eye(n)[None] - ad[None]
        x = np.linalg.solve(lhs, np.broadcast_to(bd.astype(complex), (f.size, n, 1)))
        resp = (c @ x)[:, 0, 0]
    return resp * z ** (-fmt.delay_ticks)


@dataclass(frozen=True)
class FitParameter:
    """One fitted parameter.

    Attributes
    ----------
    name : str
    value : float
    std : float
        Standard uncertainty (delta method from the log-parameter covariance).
    ci : tuple of float
        Confidence interval (the :class:`ModelFit`'s level).
    ci_bootstrap : tuple of float or None
        Percentile interval of the parametric bootstrap, if one was run.
    unit : str
    """

    name: str
    value: float
    std: float
    ci: tuple[float, float]
    unit: str
    ci_bootstrap: tuple[float, float] | None = None

    def contains(self, x: float) -> bool:
        """True when ``x`` lies inside the confidence interval."""
        return self.ci[0] <= x <= self.ci[1]


@dataclass(frozen=True)
class ModelFit:
    """A weighted least-squares fit of the plant model.

    Attributes
    ----------
    actuator : Actuator
        Fitted k, alpha, beta.
    mode : SecondaryMode or None
    parameters : dict of str to FitParameter
        ``k``, ``alpha``, ``beta`` (and ``g``, ``mode_hz``, ``mode_q``).
    chi2 : float
        Sum of squared whitened residuals.
    dof : int
        ``2 n_points - n_parameters``.
    scale : float
        ``s^2``, the factor the covariance was widened by (module docstring).
    weight_dof : float
        Degrees of freedom of the per-point variances (inf: known variances).
    confidence : float
    covariance : ndarray
        Of the internal parameters (log k, log alpha, log beta, g / k_start, log w2, log Q),
        scaled.
    residuals : ndarray of complex
        ``(G_measured - G_model) / G_std`` per point.
    """

    actuator: Actuator
    mode: SecondaryMode | None
    parameters: dict[str, FitParameter]
    chi2: float
    dof: int
    scale: float
    weight_dof: float
    confidence: float
    covariance: np.ndarray
    residuals: np.ndarray

    @property
    def reduced_chi2(self) -> float:
        """``chi2 / dof`` (about ``nu / (nu - 2)`` when the model fits, weights estimated)."""
        return self.chi2 / self.dof

    @property
    def n_parameters(self) -> int:
        """Fitted parameters (3, or 6 with a mode)."""
        return len(self.parameters)


@dataclass(frozen=True)
class ModeTest:
    """The secondary-mode decision.

    Attributes
    ----------
    f_statistic : float
        F statistic of the nested fits (module docstring; NaN when no mode fit was made).
    p_value : float
        Its p-value, corrected for the search over the mode's frequency:
        ``1 - (1 - p_F)^n_points`` (Sidak).
    accepted : bool
    reason : str
        One line: why the mode was kept or not.
    """

    f_statistic: float
    p_value: float
    accepted: bool
    reason: str


@dataclass(frozen=True)
class MeasuredMargins:
    """Stability margins of the measured loop FRD (``control.stability_margins``).

    Only what the sweep's band shows: a crossing outside ``band_hz`` is not seen (the
    loop's low-frequency crossover, below the actuator's zero at DC, usually is).

    Attributes
    ----------
    gain_margin_db : float
        inf when the phase does not cross -180 deg in the band.
    phase_margin_deg : float
    stability_margin : float
        ``min |1 + L|`` (the inverse of the peak sensitivity).
    crossover_hz : list of float
        Gain crossovers (|L| = 1) in the band.
    phase_crossover_hz : list of float
    band_hz : tuple of float
    """

    gain_margin_db: float
    phase_margin_deg: float
    stability_margin: float
    crossover_hz: list[float]
    phase_crossover_hz: list[float]
    band_hz: tuple[float, float]


@dataclass(frozen=True)
class Identification:
    """Outcome of :func:`identify`.

    Attributes
    ----------
    fit : ModelFit
        The chosen model (with the secondary mode when the test kept it).
    base : ModelFit
        k, alpha, beta only.
    with_mode : ModelFit or None
        The best fit with a secondary mode, if one was tried.
    mode_test : ModeTest
    k_c : FitParameter
        ``k / k_nominal`` (the compensated gain of the gain adjustment).
    margins : MeasuredMargins
        On the measured loop FRD.
    model_margins : Margins or None
        On the identified model's discrete loop with the board's controller (whole axis), if
        the controller was given.
    nominal : Plant
    """

    fit: ModelFit
    base: ModelFit
    with_mode: ModelFit | None
    mode_test: ModeTest
    k_c: FitParameter
    margins: MeasuredMargins
    model_margins: Margins | None
    nominal: Plant

    @property
    def actuator(self) -> Actuator:
        """The identified k, alpha, beta."""
        return self.fit.actuator

    def plant_tf(self) -> control.TransferFunction:
        """The identified continuous plant ``K_v V_f (P + mode)``, V -> m/s."""
        p = self.fit.actuator.tf()
        if self.fit.mode is not None:
            p = p + self.fit.mode.tf()
        return self.nominal.driver_tf() * p

    def to_dict(self) -> dict:
        """Plain data (JSON-ready) of the identification."""
        def par(p: FitParameter) -> dict:
            d = {"value": p.value, "std": p.std, "ci": list(p.ci), "unit": p.unit}
            if p.ci_bootstrap is not None:
                d["ci_bootstrap"] = list(p.ci_bootstrap)
            return d

        def inf_none(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        m = self.margins
        out = {
            "parameters": {n: par(p) for n, p in self.fit.parameters.items()},
            "k_c": par(self.k_c),
            "confidence": self.fit.confidence,
            "chi2": self.fit.chi2, "dof": self.fit.dof,
            "secondary_mode": {"accepted": self.mode_test.accepted,
                               "f_statistic": inf_none(self.mode_test.f_statistic),
                               "p_value": inf_none(self.mode_test.p_value),
                               "reason": self.mode_test.reason},
            "margins": {"gain_margin_db": inf_none(m.gain_margin_db),
                        "phase_margin_deg": inf_none(m.phase_margin_deg),
                        "stability_margin": m.stability_margin,
                        "crossover_hz": m.crossover_hz,
                        "phase_crossover_hz": m.phase_crossover_hz,
                        "band_hz": list(m.band_hz)},
        }
        if self.model_margins is not None:
            mm = self.model_margins
            out["model_margins"] = {"crossover_hz": mm.crossover_hz,
                                    "phase_margin_deg": inf_none(mm.phase_margin_deg),
                                    "gain_margin_db": inf_none(mm.gain_margin_db),
                                    "peak_sensitivity": mm.peak_sensitivity}
        return out


# -- fitting -----------------------------------------------------------------------------------


@dataclass
class _Problem:
    f: np.ndarray
    g: np.ndarray
    w: np.ndarray          # 1 / (sigma / sqrt 2)
    kv: float
    cutoff_hz: float | None
    fmt: BoardFormat
    k_ref: float
    evals: int = field(default=0)

    def unpack(self, x: np.ndarray) -> tuple[float, float, float, SecondaryMode | None]:
        k, alpha, beta = np.exp(x[:3])
        mode = None
        if x.size > 3:
            mode = SecondaryMode(float(x[3] * self.k_ref), float(np.exp(x[4])),
                                 float(np.exp(x[5])))
        return float(k), float(alpha), float(beta), mode

    def residual(self, x: np.ndarray) -> np.ndarray:
        self.evals += 1
        k, alpha, beta, mode = self.unpack(x)
        r = (self.g - _response(self.f, k, alpha, beta, self.kv, self.cutoff_hz, self.fmt,
                                mode)) * self.w
        return np.concatenate([r.real, r.imag])


def _solve(prob: _Problem, x0: np.ndarray, bounds=(-np.inf, np.inf)
           ) -> scipy.optimize.OptimizeResult:
    return scipy.optimize.least_squares(prob.residual, x0, bounds=bounds, x_scale="jac",
                                        method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                                        max_nfev=2000)


_NAMES = ("k", "alpha", "beta", "g", "mode_hz", "mode_q")
_UNITS = ("m/(s^2 A)", "1/s", "1/s^2", "m/(s^2 A)", "Hz", "1")


def _scale(chi2: float, dof: int, nu: float) -> float:
    """``s^2`` of the module docstring for variances estimated with ``nu`` degrees of freedom."""
    if not math.isfinite(nu):
        return max(1.0, chi2 / dof)
    return nu / (nu - 4.0) * max(1.0, chi2 / (dof * nu / (nu - 2.0)))


def _to_fit(prob: _Problem, res: scipy.optimize.OptimizeResult, confidence: float, nu: float,
            boot: np.ndarray | None = None) -> ModelFit:
    x = res.x
    n_par = x.size
    dof = 2 * prob.f.size - n_par
    chi2 = float(np.sum(res.fun ** 2))
    scale = _scale(chi2, dof, nu)
    jac = res.jac
    try:
        cov = np.linalg.inv(jac.T @ jac) * scale
    except np.linalg.LinAlgError:
        raise IdentificationError("the fit's Jacobian is singular: the data do not determine "
                                  "the parameters") from None
    t = float(scipy.stats.t.ppf(0.5 + confidence / 2, dof))
    k, alpha, beta, mode = prob.unpack(x)
    params = {}
    for i in range(n_par):
        sd = math.sqrt(max(cov[i, i], 0.0))
        if i == 3:      # g: linear in x
            val = x[3] * prob.k_ref
            ci = (val - t * sd * prob.k_ref, val + t * sd * prob.k_ref)
            std = sd * prob.k_ref
        else:
            val = float(np.exp(x[i]))
            ci = (float(np.exp(x[i] - t * sd)), float(np.exp(x[i] + t * sd)))
            std = val * sd
            if i == 4:
                val, ci, std = val / (2 * math.pi), (ci[0] / (2 * math.pi),
                                                     ci[1] / (2 * math.pi)), std / (2 * math.pi)
        cib = None
        if boot is not None:
            col = boot[:, i] * prob.k_ref if i == 3 else np.exp(boot[:, i])
            if i == 4:
                col = col / (2 * math.pi)
            lo, hi = np.percentile(col, [50 * (1 - confidence), 50 * (1 + confidence)])
            cib = (float(lo), float(hi))
        params[_NAMES[i]] = FitParameter(_NAMES[i], float(val), float(std),
                                         (float(ci[0]), float(ci[1])), _UNITS[i], cib)
    model = _response(prob.f, k, alpha, beta, prob.kv, prob.cutoff_hz, prob.fmt, mode)
    resid = (prob.g - model) * prob.w / math.sqrt(2)
    return ModelFit(Actuator(k, alpha, beta), mode, params, chi2, dof, scale, float(nu),
                    confidence, cov, resid)


def _mode_x(mode_hz: float, q: float, g: float, k_ref: float) -> np.ndarray:
    return np.array([g / k_ref, math.log(2 * math.pi * mode_hz), math.log(q)])


def fit_plant(f_hz: np.ndarray, g: np.ndarray, g_std: np.ndarray, nominal: Plant,
              fmt: BoardFormat, *, g_dof: float | np.ndarray | None = None,
              mode: bool = False, start: Actuator | None = None, confidence: float = 0.95,
              bootstrap: int = 0, seed: int = 0) -> ModelFit:
    """Fit eq. (1) (and, with ``mode=True``, one secondary mode) to a measured plant.

    Parameters
    ----------
    f_hz : ndarray
        Frequencies, Hz.
    g : ndarray of complex
        Measured plant (V -> m/s, as :class:`design.sweep.SweepResult.G`).
    g_std : ndarray
        Its uncertainty (both quadratures together).
    g_dof : float or ndarray, optional
        Degrees of freedom of the uncertainties (``SweepResult.dof``; their median is used);
        None: known exactly.
    nominal : Plant
        The known parts (``kv``, ``driver_cutoff_hz``) and the nominal actuator (start).
    fmt : BoardFormat
        Loop rate and computation delay.
    mode : bool
        Fit a secondary mode too (best of several starts over the band).
    start : Actuator, optional
        Starting actuator (default: nominal alpha, beta with k scaled to the data).
    confidence : float
        Level of the intervals (0.95).
    bootstrap : int
        Parametric bootstrap refits (0: none).
    seed : int
        Of the bootstrap's noise.

    Returns
    -------
    ModelFit
    """
    f = np.asarray(f_hz, dtype=float)
    gm = np.asarray(g, dtype=complex)
    sd = np.asarray(g_std, dtype=float)
    if not (f.shape == gm.shape == sd.shape) or f.ndim != 1:
        raise IdentificationError("frequencies, responses and uncertainties differ in shape")
    n_par = 6 if mode else 3
    if 2 * f.size <= n_par + 1:
        raise IdentificationError(f"{f.size} points cannot determine {n_par} parameters")
    if not np.all(np.isfinite(gm)) or not np.all(sd > 0):
        raise IdentificationError("responses must be finite with uncertainties > 0")
    if not 0 < confidence < 1:
        raise IdentificationError(f"confidence must lie in (0, 1), got {confidence!r}")
    nu = math.inf if g_dof is None else float(np.median(np.asarray(g_dof, dtype=float)))
    if not nu > 4:
        raise IdentificationError(f"uncertainties with {nu:g} degrees of freedom are too rough "
                                  "to weight a fit (need more than 4: at least 4 segments)")
    act0 = start or nominal.nominal
    base0 = _response(f, act0.k, act0.alpha, act0.beta, nominal.kv, nominal.driver_cutoff_hz,
                      fmt, None)
    if start is None:
        # scale k to the data above the resonance (where |G| is proportional to k)
        hi = f > 3 * act0.resonance_hz
        sel = hi if np.count_nonzero(hi) >= 2 else np.ones_like(hi)
        act0 = act0.scaled(float(np.median(np.abs(gm[sel] / base0[sel]))))
    prob = _Problem(f, gm, math.sqrt(2) / sd, nominal.kv, nominal.driver_cutoff_hz, fmt,
                    act0.k)
    x_base = np.log([act0.k, act0.alpha, act0.beta])
    best = None
    if not mode:
        # a few starts in alpha, beta guard against a local minimum far off nominal
        for da, db in ((0, 0), (-0.5, 0), (0.5, 0), (0, -0.5), (0, 0.5)):
            r = _solve(prob, x_base + np.array([0.0, da, db]))
            if best is None or r.cost < best.cost * (1 - 1e-9):
                best = r
            if best.success and 2 * best.cost / (2 * f.size - 3) < 4.0:
                break
    else:
        base = _solve(prob, x_base)
        x_base = base.x
        k_b, a_b, b_b, _ = prob.unpack(x_base)
        model = _response(f, k_b, a_b, b_b, prob.kv, prob.cutoff_hz, fmt, None)
        rel = (gm - model) / model
        z = np.abs(gm - model) / sd
        f_lo, f_hi = f.min(), f.max()
        starts = set(np.geomspace(f_lo * 1.05, f_hi / 1.05, 10).round(6))
        starts |= {float(f[i]) for i in np.argsort(z)[-3:]}
        lo = np.array([-np.inf] * 3 + [-np.inf, math.log(2 * math.pi * f_lo),
                                       math.log(0.5)])
        hi = np.array([np.inf] * 3 + [np.inf, math.log(2 * math.pi * f_hi), math.log(1000.0)])
        for f2 in sorted(starts):
            i = int(np.argmin(np.abs(f - f2)))
            q0 = 10.0
            g_mag = max(abs(rel[i]), 1e-4) * k_b / q0
            for sign in (1.0, -1.0):
                x0 = np.concatenate([x_base, _mode_x(f2, q0, sign * g_mag, prob.k_ref)])
                x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
                r = _solve(prob, x0, (lo, hi))
                if best is None or r.cost < best.cost:
                    best = r
    assert best is not None
    if not best.success:
        raise IdentificationError(f"the plant fit did not converge: {best.message}")
    boot = None
    if bootstrap:
        rng = np.random.default_rng(seed)
        k, alpha, beta, md = prob.unpack(best.x)
        model = _response(f, k, alpha, beta, prob.kv, prob.cutoff_hz, fmt, md)
        xs = []
        for _ in range(int(bootstrap)):
            noise = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) * sd
            # the weights are estimates too: redraw them as the sweep would have
            sd_b = sd if not math.isfinite(nu) else sd * np.sqrt(rng.chisquare(nu, f.size) / nu)
            bp = _Problem(f, model + noise / math.sqrt(2), math.sqrt(2) / sd_b, prob.kv,
                          prob.cutoff_hz, fmt, prob.k_ref)
            bounds = (-np.inf, np.inf)
            if mode:
                bounds = (lo, hi)
            xs.append(_solve(bp, best.x, bounds).x)
        boot = np.array(xs)
    fit = _to_fit(prob, best, confidence, nu, boot)
    log.info("plant fit (%s): k %.5g, alpha %.5g, beta %.6g, chi2/dof %.3f, %d evaluations",
             "with mode" if mode else "eq. 1", fit.actuator.k, fit.actuator.alpha,
             fit.actuator.beta, fit.reduced_chi2, prob.evals)
    return fit


def _mode_test(base: ModelFit, with_mode: ModelFit, band: tuple[float, float], alpha: float
               ) -> ModeTest:
    """The secondary-mode decision (module docstring)."""
    n_pts = base.residuals.size
    dp = with_mode.n_parameters - base.n_parameters
    c0, c1 = base.chi2, with_mode.chi2
    if c1 >= c0:
        return ModeTest(0.0, 1.0, False, "a secondary mode does not improve the fit")
    nu = with_mode.weight_dof
    expected = with_mode.dof * (nu / (nu - 2.0) if math.isfinite(nu) else 1.0)
    excess = max(1.0, c1 / expected)
    fstat = (c0 - c1) / dp / excess
    # the weights are estimates with nu degrees of freedom: the improvement is a chi^2_dp over
    # an inverse-chi^2_nu weight, an F(dp, nu) (a chi^2_dp / dp for known weights)
    p_one = float(scipy.stats.f.sf(fstat, dp, nu) if math.isfinite(nu)
                  else scipy.stats.chi2.sf(fstat * dp, dp))
    # the mode's frequency was searched over the band: a narrow mode can sit on any one of the
    # points, so the chance that the best of them passes is Sidak-corrected by their number
    p = float(-np.expm1(n_pts * np.log1p(-min(p_one, 1.0 - 1e-16))))
    md = with_mode.mode
    g = with_mode.parameters["g"]
    if p >= alpha:
        return ModeTest(fstat, p, False, f"F-test p = {p:.3g} >= {alpha:g} (search-corrected): "
                        "the data do not ask for a secondary mode")
    if not band[0] * 1.02 < md.freq_hz < band[1] / 1.02:
        return ModeTest(fstat, p, False, f"fitted mode at {md.freq_hz:.1f} Hz lies at the edge "
                        "of the measured band: not resolved")
    if abs(g.value) < 3 * g.std:
        return ModeTest(fstat, p, False, f"mode gain {g.value:.3g} is within 3 sigma of zero")
    return ModeTest(fstat, p, True, f"F-test p = {p:.3g} < {alpha:g} (search-corrected): "
                    f"secondary mode at {md.freq_hz:.1f} Hz, Q {md.q:.1f}")


def measured_margins(loop: control.FrequencyResponseData) -> MeasuredMargins:
    """Margins of a measured loop FRD with ``control.stability_margins`` (its interpolating
    FRD between the points), over the FRD's band."""
    if not isinstance(loop, control.FrequencyResponseData):
        raise IdentificationError("measured margins need the loop as an FRD")
    gm, pm, sm, w180, wc, _ = control.stability_margins(loop, returnall=True)
    gm = np.atleast_1d(gm)
    pm = np.atleast_1d(pm)
    sm = np.atleast_1d(sm)
    gm_db = float(np.min(20 * np.log10(gm))) if gm.size else math.inf
    w = loop.omega
    s_min = float(np.min(np.abs(1 + loop.frdata[0, 0])))
    return MeasuredMargins(
        gain_margin_db=gm_db,
        phase_margin_deg=float(np.min(pm)) if pm.size else math.inf,
        stability_margin=float(min([s_min] + list(sm))),
        crossover_hz=[float(x / (2 * math.pi)) for x in np.sort(np.atleast_1d(wc))],
        phase_crossover_hz=[float(x / (2 * math.pi)) for x in np.sort(np.atleast_1d(w180))],
        band_hz=(float(w[0] / (2 * math.pi)), float(w[-1] / (2 * math.pi))))


def identify(sweep: SweepResult, nominal: Plant, fmt: BoardFormat,
             controller: ControllerLike | None = None, *, secondary_mode: bool | str = "auto",
             confidence: float = 0.95, mode_alpha: float = 1e-3, bootstrap: int = 0,
             seed: int = 0, band_hz: Sequence[float] | None = None) -> Identification:
    """Identify k, alpha, beta (and a secondary mode if the data ask for one) from a sweep.

    Parameters
    ----------
    sweep : SweepResult
        The measured loop (:func:`design.sweep.analyze_sweep`).
    nominal : Plant
        Nominal actuator (start, and ``K_c = k / k_nominal``), driver gain and low-pass.
    fmt : BoardFormat
        Loop rate and computation delay (must be the board's).
    controller : DiscreteController, QuantizedController or (z, p, k), optional
        The board's controller, for the identified model's margins.
    secondary_mode : {"auto", True, False}
        "auto": fit one and keep it if the test says so; True: always keep the mode fit;
        False: eq. (1) only.
    confidence : float
        Level of the intervals.
    mode_alpha : float
        Level of the mode's F-test.
    bootstrap : int
        Parametric bootstrap refits for a second set of intervals (0: none).
    seed : int
    band_hz : (f_lo, f_hi), optional
        Fit only the points inside this band, Hz.

    Returns
    -------
    Identification
    """
    if secondary_mode not in ("auto", True, False):
        raise IdentificationError(f"secondary_mode must be 'auto', True or False, got "
                                  f"{secondary_mode!r}")
    f = sweep.freq_hz
    sel = np.ones(f.size, bool)
    if band_hz is not None:
        lo, hi = band_hz
        sel = (f >= lo) & (f <= hi)
    f, g, sd = f[sel], sweep.G[sel], sweep.G_std[sel]
    dof = None if sweep.dof is None else sweep.dof[sel]
    if f.size == 0:
        raise IdentificationError(f"no sweep point inside the band {band_hz}")
    base = fit_plant(f, g, sd, nominal, fmt, g_dof=dof, confidence=confidence,
                     bootstrap=bootstrap if secondary_mode is False else 0, seed=seed)
    with_mode = None
    if secondary_mode is False:
        test = ModeTest(math.nan, math.nan, False, "secondary mode not tried")
        chosen = base
    else:
        with_mode = fit_plant(f, g, sd, nominal, fmt, g_dof=dof, mode=True,
                              start=base.actuator, confidence=confidence, seed=seed)
        test = _mode_test(base, with_mode, (float(f.min()), float(f.max())), mode_alpha)
        keep = test.accepted or secondary_mode is True
        chosen = with_mode if keep else base
        if bootstrap:
            chosen = fit_plant(f, g, sd, nominal, fmt, g_dof=dof, mode=keep,
                               start=chosen.actuator, confidence=confidence,
                               bootstrap=bootstrap, seed=seed)
    log.info("secondary mode: %s", test.reason)
    kp = chosen.parameters["k"]
    k_n = nominal.nominal.k
    k_c = FitParameter("k_c", kp.value / k_n, kp.std / k_n, (kp.ci[0] / k_n, kp.ci[1] / k_n),
                       "1", None if kp.ci_bootstrap is None else
                       (kp.ci_bootstrap[0] / k_n, kp.ci_bootstrap[1] / k_n))
    margins = measured_margins(sweep.loop)
    model_margins = None
    if controller is not None:
        p = chosen.actuator.tf()
        if chosen.mode is not None:
            p = p + chosen.mode.tf()
        model_margins = DiscreteLoop(nominal.driver_tf() * p, controller, fmt).margins()
    ident = Identification(chosen, base, with_mode, test, k_c, margins, model_margins, nominal)
    log.info("identified: k %.5g (K_c %.4f), alpha %.5g, beta %.6g; measured PM %.1f deg at "
             "%s Hz", chosen.actuator.k, k_c.value, chosen.actuator.alpha, chosen.actuator.beta,
             margins.phase_margin_deg, ", ".join(f"{x:.0f}" for x in margins.crossover_hz))
    return ident
