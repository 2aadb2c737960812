"""Robust H-infinity synthesis of the fine seek controller (the paper's eq. 8-13).

The problem
-----------
With ``w = v_d - v_r`` and the paper's error ``v_e = v_m - v_r = K_v P u + w`` the controller
must keep ``|W S|`` below one for every actuator in the box. The uncertain plant is in the
norm-bounded form of eq. (8) (:meth:`design.plant.Plant.norm_bounded`), ``p = D q``,
``||D|| <= 1``. The S-procedure with one scalar ``lambda`` (the paper's Lemma) turns robust
performance into the dissipation inequality

    d/dt V + |z|^2 + lambda |q|^2 - gamma^2 |w|^2 - lambda |p|^2 < 0,

i.e. an H-infinity problem on the scaled channels ``p_hat = sqrt(lambda) p``,
``q_hat = sqrt(lambda) q``. For fixed lambda it is convex after the change of variables of
:mod:`design.lmi`; lambda is found by a one-dimensional search (log grid, then golden section
on log10 lambda). The guarantee is *quadratic* robust performance: every ``D`` with
``||D|| <= 1`` (hence every member of the coefficient box) has ``||T_zw|| < gamma``.

Implementable mode
------------------
``S(0) = 1`` because ``P`` has a zero at ``s = 0``, so ``gamma >= |W(0)|`` and the paper's
problem approaches that bound only with ever faster, higher-gain controllers. With
``options.implementable`` the performance output is stacked with three channels derived from
the board (:class:`design.config.Implementation`):

* ``K S / K_max``: one constant weight on the control signal that carries two board limits
  (see :func:`channels_for`): the v_m noise amplified into the current limit, and robust
  stability against the lag the model leaves out (computation delay, half a tick of ZOH, the
  driver pole), which above the actuator resonance is a bound on ``|K S|``;
* optionally (``max_sensitivity > 0``) ``S / M_s``. It is off by default: with the
  full-block S-procedure the k-uncertainty feeds ``v_e`` directly, so this channel costs far
  more gamma than it buys; the margins are verified and reported instead.

The LMI controller is strictly proper (``Dc = 0``); the optimum imitates a feedthrough with
poles far above any frequency of interest, which :func:`condition_controller` residualizes and
rolls off at ``loop_rate / 10`` so the controller can be discretized at the board's rate.

Numerics
--------
Time is rescaled to ``options.time_scale_rad_s`` and the plant states are balanced before the
LMI is built; the controller is recovered from a second solve backed off from the optimum
(well-conditioned ``X``, ``Y``), mapped back to seconds, conditioned, and **verified on the
unscaled plant** by :func:`design.verify.verify`; a controller whose verified norms
contradict the LMI's gamma raises :class:`~design.errors.VerificationError`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg as sla

from design.config import SynthesisOptions
from design.errors import DesignError, InfeasibleError, VerificationError
from design.lmi import (
    GeneralizedPlant,
    HinfLmi,
    LmiSolution,
    recover_controller,
    solve_hinf_lmi,
)
from design.plant import Plant
from design.verify import Verification, verify

__all__ = ["Channels", "LambdaPoint", "RiccatiCheck", "SynthesisResult", "synthesize",
           "channels_for", "generalized_plant", "riccati_cross_check", "solve_fixed_lambda"]

log = logging.getLogger(__name__)

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Channels:
    """Extra outputs stacked with ``W v_e`` (all optional).

    Attributes
    ----------
    max_sensitivity : float or None
        ``M_s``: adds ``v_e / M_s``.
    u_weight : float or None
        ``1 / K_max`` [(m/s)/V]: adds ``u_f / K_max``, i.e. bounds ``|K S| <= K_max gamma``.
    u_weight_noise, u_weight_delay : float
        The two bounds ``u_weight`` combines (see :func:`channels_for`), for the report.
    """

    max_sensitivity: float | None = None
    u_weight: float | None = None
    u_weight_noise: float = 0.0
    u_weight_delay: float = 0.0

    @property
    def k_max_v_per_m_s(self) -> float | None:
        """``K_max`` [V/(m/s)], the bound on ``|K S|``, if set."""
        return None if self.u_weight is None else 1.0 / self.u_weight


def channels_for(plant: Plant, options: SynthesisOptions) -> Channels:
    """The implementable-mode channels derived from the board (``Channels()`` otherwise).

    ``K S`` weight: the larger of two requirements, combined in quadrature,

    * noise: ``|K S| <= (I_max / K_v) / (crest * noise_rms)`` keeps the v_m noise that the
      controller amplifies from driving the current to its limit;
    * unmodelled lag ``tau`` (computation delay + half a tick of ZOH + driver pole), as a
      multiplicative uncertainty ``|e^{-j w tau} - 1| <= w tau`` with safety factor ``k_d``:
      robust stability needs ``|T| < 1/(k_d w tau)``. Above the actuator resonance
      ``|K_v P| ~ K_v k / w``, so ``w tau |T| ~ tau K_v k |K S|``: the same bound is the
      constant weight ``k_d tau K_v k_max`` on ``K S`` (conservative below resonance, where the
      loop gain is low anyway). This caps the crossover near ``1 / (k_d tau)``.
    """
    if not options.implementable:
        return Channels()
    imp = options.implementation
    tau = imp.effective_delay_s(plant.driver_cutoff_hz)
    k_max = (imp.current_limit_a / plant.kv) / (options.noise_crest * imp.vm_noise_rms_m_s)
    w_noise = 1.0 / k_max
    w_delay = options.delay_margin * tau * plant.kv * (plant.nominal.k + plant.bounds.k)
    ms = options.max_sensitivity if options.max_sensitivity > 0.0 else None
    return Channels(max_sensitivity=ms,
                    u_weight=math.hypot(w_noise, w_delay), u_weight_noise=w_noise,
                    u_weight_delay=w_delay)


def generalized_plant(plant: Plant, weight: control.TransferFunction, lam: float,
                      channels: Channels, *, rho: float | None = None,
                      ) -> tuple[GeneralizedPlant, np.ndarray, list[str]]:
    """The generalized plant of eq. (11) with the S-procedure scaling, in SI units.

    Inputs ``[w, p_hat(3)]``, control ``u_f`` [V]; outputs ``[z_W, (extra channels), q_hat(3)]``
    and the measurement ``y = v_e``; states ``[x_p(2), x_W]``.

    Parameters
    ----------
    plant, weight : the nominal plant and ``W(s)``.
    lam : float
        S-procedure multiplier lambda (> 0); ``lam = 0`` drops the uncertainty channels.
    channels : Channels
        Extra stacked outputs.
    rho : float, optional
        Adds ``rho u_f`` (the regularization of the Riccati cross-check).

    Returns
    -------
    (GeneralizedPlant, perf_inputs mask, output names)
    """
    nb = plant.norm_bounded()
    Wss = control.ss(weight)
    Aw, Bw, Cw, Dw = (np.atleast_2d(np.asarray(m, dtype=float))
                      for m in (Wss.A, Wss.B, Wss.C, Wss.D))
    nw = Aw.shape[0]
    robust = lam > 0.0
    npd = 3 if robust else 0
    s = math.sqrt(lam) if robust else 1.0
    H1 = nb.H1 / s if robust else np.zeros((2, 0))
    H2 = nb.H2 / s if robust else np.zeros((1, 0))
    n = 2 + nw
    ip, iw = slice(0, 2), slice(2, 2 + nw)

    # v_e = C2 x_p + [1, H2] [w; p_hat]
    ve_x = np.zeros((1, n))
    ve_x[:, ip] = nb.C2
    ve_w = np.hstack([np.ones((1, 1)), H2])

    A = np.zeros((n, n))
    A[ip, ip] = nb.A
    A[iw, iw] = Aw
    A[iw, :] += Bw @ ve_x
    B1 = np.zeros((n, 1 + npd))
    B1[ip, 1:] = H1
    B1[iw, :] = Bw @ ve_w
    B2 = np.zeros((n, 1))
    B2[ip, :] = nb.B2 * nb.kv

    rows_x, rows_w, rows_u, names = [], [], [], []

    def out(name: str, cx: np.ndarray, dw: np.ndarray, du: float) -> None:
        names.append(name)
        rows_x.append(cx)
        rows_w.append(dw)
        rows_u.append(np.array([[du]]))

    zx = np.zeros((1, n))
    zx[:, iw] = Cw
    out("W S", zx + Dw @ ve_x, Dw @ ve_w, 0.0)
    if channels.max_sensitivity is not None:
        ms = channels.max_sensitivity
        out("S/Ms", ve_x / ms, ve_w / ms, 0.0)
    if channels.u_weight is not None:
        out("K S/Kmax", np.zeros((1, n)), np.zeros((1, 1 + npd)), channels.u_weight)
    if rho is not None:
        out("rho u", np.zeros((1, n)), np.zeros((1, 1 + npd)), rho)
    if robust:
        for i, name in enumerate(("q_k", "q_alpha", "q_beta")):
            cx = np.zeros((1, n))
            cx[:, ip] = s * nb.E1[i:i + 1, :]
            out(name, cx, np.zeros((1, 1 + npd)), 0.0)
    gp = GeneralizedPlant(A, B1, B2, np.vstack(rows_x), ve_x, np.vstack(rows_w),
                          np.vstack(rows_u), ve_w)
    perf = np.zeros(1 + npd, dtype=bool)
    perf[0] = True
    return gp, perf, names


def _balance(gp: GeneralizedPlant, time_scale: float) -> tuple[GeneralizedPlant, np.ndarray]:
    """Time-scale, then balance the states with a diagonal similarity (powers of two)."""
    g1 = gp.transformed(np.eye(gp.n), time_scale)
    big = np.block([[g1.A, g1.B1, g1.B2], [g1.C1, g1.D11, g1.D12],
                    [g1.C2, g1.D21, np.zeros((g1.C2.shape[0], g1.B2.shape[1]))]])
    # balance the state rows/columns of the whole system matrix; inputs/outputs stay put
    n = gp.n
    d = np.ones(n)
    for _ in range(20):
        M = big.copy()
        M[:n, :] = M[:n, :] / d[:, None]
        M[:, :n] = M[:, :n] * d[None, :]
        col = np.linalg.norm(M[:, :n], axis=0) + 1e-300
        row = np.linalg.norm(M[:n, :], axis=1) + 1e-300
        f = np.sqrt(row / col)
        f = 2.0 ** np.round(np.log2(f))
        if np.all(f == 1.0):
            break
        d = d * f
    T = np.diag(d)
    return g1.transformed(T), T


@dataclass(frozen=True)
class LambdaPoint:
    """One evaluation of the lambda search."""

    lam: float
    gamma: float


def solve_fixed_lambda(plant: Plant, weight: control.TransferFunction, lam: float,
                       channels: Channels, options: SynthesisOptions, *,
                       gamma_max: float | None = None, rho: float | None = None,
                       strictly_proper: bool = True, robust_perf_only: bool = True,
                       lmi: HinfLmi | None = None) -> tuple[LmiSolution, GeneralizedPlant]:
    """Solve the scaled LMI for one lambda; returns the solution and the scaled plant.

    ``robust_perf_only=False`` puts gamma on every input (the plain H-infinity norm of the
    scaled channels, the problem ``hinfsyn`` solves). ``lmi`` reuses a compiled problem.
    """
    gp, perf, _ = generalized_plant(plant, weight, lam, channels, rho=rho)
    if not robust_perf_only:
        perf = np.ones_like(perf)
    gs, _ = _balance(gp, options.time_scale_rad_s)
    if lmi is not None and strictly_proper and robust_perf_only:
        return lmi.solve(gs, gamma_max), gs
    sol = solve_hinf_lmi(gs, perf, strictly_proper=strictly_proper, gamma_max=gamma_max)
    return sol, gs


def condition_controller(controller: control.StateSpace, f_max_hz: float
                         ) -> control.StateSpace:
    """Residualize controller modes faster than ``f_max_hz`` and roll off at ``f_max_hz``.

    The strictly proper LMI solution approaches a controller with a direct feedthrough by
    parking a few poles far above any frequency that matters (here typically 1e7..1e12 Hz);
    such poles cannot be discretized at the board's loop rate. They are removed by
    singular-perturbation (their DC contribution becomes a feedthrough, so the response below
    ``f_max_hz`` is kept), and the feedthrough is rolled off by a first-order low-pass at
    ``f_max_hz``. The result is verified like any other controller.
    """
    A, B, C, D = (np.asarray(m, dtype=float) for m in (controller.A, controller.B,
                                                         controller.C, controller.D))
    w_max = 2.0 * math.pi * f_max_hz
    # diagonal balancing first: the fast poles make A badly scaled
    Ab, (scale, perm) = sla.matrix_balance(A, permute=False, separate=True)
    Bb, Cb = B / scale[:, None], C * scale[None, :]
    T, Z, k = sla.schur(Ab, output="real", sort=lambda re, im: math.hypot(re, im) < w_max)
    if k == A.shape[0]:
        return controller
    Bz, Cz = Z.T @ Bb, Cb @ Z
    A11, A12, A22 = T[:k, :k], T[:k, k:], T[k:, k:]
    # decouple: x1 <- x1 + Q x2 with A11 Q - Q A22 = A12
    Q = sla.solve_sylvester(A11, -A22, A12)
    B1 = Bz[:k] + Q @ Bz[k:]
    C1, C2 = Cz[:, :k], Cz[:, k:] - Cz[:, :k] @ Q
    D2 = D - C2 @ np.linalg.solve(A22, Bz[k:])
    log.info("controller: %d mode(s) above %.3g Hz residualized, roll-off at %.3g Hz",
             A.shape[0] - k, f_max_hz, f_max_hz)
    slow = control.ss(A11, B1, C1, D2)
    return slow * control.ss([[-w_max]], [[w_max]], [[1.0]], [[0.0]])


def _controller_from(gs: GeneralizedPlant, sol: LmiSolution, time_scale: float
                     ) -> control.StateSpace:
    """Recover, map back to seconds, and flip to the board's sign ``u_f = C (v_r - v_m)``."""
    Ac, Bc, Cc, Dc = recover_controller(gs, sol)
    # y = v_e = v_m - v_r and u = K y, so C = -K
    return control.ss(time_scale * Ac, time_scale * Bc, -Cc, -Dc)


@dataclass
class SynthesisResult:
    """Outcome of :func:`synthesize`.

    Attributes
    ----------
    controller : control.StateSpace
        ``C(s)`` [V per m/s], ``u_f = C (v_r - v_m)``, strictly proper.
    gamma : float
        Guaranteed robust performance of the LMI (stacked channels, whole box).
    lam : float
        The S-procedure multiplier found.
    verification : Verification
        Independent checks on the unscaled plant (see :mod:`design.verify`).
    channels : Channels
        The stacked channels used.
    lambda_history : list of LambdaPoint
        Every lambda tried and its gamma (``inf`` where infeasible).
    """

    controller: control.StateSpace
    gamma: float
    lam: float
    verification: Verification
    channels: Channels
    lambda_history: list[LambdaPoint] = field(default_factory=list)

    @property
    def order(self) -> int:
        return self.controller.nstates

    @property
    def meets_specification(self) -> bool:
        """Verified ``||W S||inf < 1`` on every plant checked (the paper's eq. 12 holds)."""
        return self.verification.all_stable and self.verification.worst_ws < 1.0

    @property
    def robust_gamma_worst(self) -> float:
        """Worst verified ``||W S||inf`` over the nominal, vertex, sampled and gain plants."""
        return self.verification.worst_ws

    @property
    def gamma_w(self) -> float:
        """Verified nominal ``||W S||inf`` (the gamma of the W channel alone)."""
        return self.verification.nominal.ws_norm

    @property
    def crossover_hz(self) -> list[float]:
        """Gain crossovers of the nominal loop [Hz]."""
        return self.verification.nominal.crossover_hz

    @property
    def phase_margin_deg(self) -> float:
        return self.verification.nominal.phase_margin_deg

    @property
    def gain_margin_db(self) -> float:
        return self.verification.nominal.gain_margin_db

    @property
    def peak_controller_gain(self) -> float:
        """``max |C(j w)|`` [V per m/s]."""
        return self.verification.controller_peak_gain

    def tf(self) -> control.TransferFunction:
        """The controller as a transfer function (V per m/s)."""
        return control.ss2tf(self.controller)


def _log_golden(fun, lo: float, hi: float, tol: float, history: list[LambdaPoint]) -> float:
    """Minimize ``fun`` over ``log10(lambda)`` in ``[lo, hi]`` by golden section."""
    a, b = math.log10(lo), math.log10(hi)
    c = b - _GOLDEN * (b - a)
    d = a + _GOLDEN * (b - a)
    fc, fd = fun(10.0**c), fun(10.0**d)
    while b - a > tol:
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - _GOLDEN * (b - a)
            fc = fun(10.0**c)
        else:
            a, c, fc = c, d, fd
            d = a + _GOLDEN * (b - a)
            fd = fun(10.0**d)
    best = min(history, key=lambda p: p.gamma)
    return best.lam


def synthesize(plant: Plant, weight: control.TransferFunction,
               options: SynthesisOptions | None = None, *, k_c: float | None = None
               ) -> SynthesisResult:
    """Robust H-infinity synthesis of the fine seek controller, verified independently.

    Parameters
    ----------
    plant : Plant
        What the designer believes (nominal, box, K_v); after a gain adjustment pass
        ``plant.scaled(k_c)``.
    weight : control.TransferFunction
        ``W(s)``, stable and proper.
    options : SynthesisOptions, optional
        Defaults: the paper's drive on the emulated board, implementable mode.
    k_c : float, optional
        The gain the adjustment found; the controller is also verified on the plant scaled by
        it.

    Returns
    -------
    SynthesisResult

    Raises
    ------
    InfeasibleError
        No lambda in the search range gives a feasible LMI.
    VerificationError
        The recovered controller fails an independent check (unstable on the box, or a
        verified norm above the LMI's guarantee).
    """
    options = options or SynthesisOptions()
    _check_weight(weight)
    channels = channels_for(plant, options)
    history: list[LambdaPoint] = []
    _, perf, _ = generalized_plant(plant, weight, 1.0, channels)
    lmi = HinfLmi(perf)

    def gamma_of(lam: float) -> float:
        try:
            sol, _ = solve_fixed_lambda(plant, weight, lam, channels, options, lmi=lmi)
            g = sol.gamma
        except InfeasibleError as exc:
            log.debug("lambda %.3g: %s", lam, exc)
            g = math.inf
        history.append(LambdaPoint(lam, g))
        log.debug("lambda %.4g -> gamma %.5g", lam, g)
        return g

    # coarse log grid to bracket the minimum, then golden section inside the bracket
    grid = np.logspace(math.log10(options.lambda_min), math.log10(options.lambda_max), 5)
    vals = [gamma_of(float(x)) for x in grid]
    if not np.isfinite(vals).any():
        raise InfeasibleError("the robust LMI is infeasible for every lambda in "
                              f"[{options.lambda_min:g}, {options.lambda_max:g}]")
    i = int(np.argmin(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    lam = _log_golden(gamma_of, lo, hi, options.lambda_tolerance, history)
    gamma_opt = min(p.gamma for p in history)
    log.info("lambda search: lambda = %.4g, gamma = %.5g (%d LMIs)", lam, gamma_opt,
             len(history))

    controller, gamma_b = _conditioned_controller(plant, weight, lam, channels, options, lmi,
                                                  gamma_opt)
    ver = verify(controller, plant, weight, k_c=k_c, n_samples=options.samples,
                 seed=options.seed)
    result = SynthesisResult(controller, gamma_b, lam, ver, channels, history)
    _check_against_lmi(result)
    return result


def _conditioned_controller(plant: Plant, weight: control.TransferFunction, lam: float,
                            channels: Channels, options: SynthesisOptions, lmi: HinfLmi,
                            gamma_opt: float) -> tuple[control.StateSpace, float]:
    """The final solve at the chosen lambda: minimize tr X + tr Y at gamma slightly above the
    optimum, for a well-conditioned controller, and recover it.

    On badly conditioned data the interior-point solver can fail on that problem although it
    solved the gamma minimization, or return a controller with unstable poles (legal for
    H-infinity, but not what a board should run: it winds up under saturation and cannot be
    realized as a stable cascade). Then the back-off is widened; the first stable controller
    wins, and the last one recovered is returned otherwise. Whatever comes out is verified
    independently by the caller.
    """
    rolloff = options.implementation.loop_rate_hz / 10.0
    last: tuple[control.StateSpace, float] | None = None
    for backoff in (options.backoff, max(0.1, 3 * options.backoff), 0.3, None):
        try:
            if backoff is None:
                sol, gs = solve_fixed_lambda(plant, weight, lam, channels, options, lmi=lmi)
                gamma_b = sol.gamma
            else:
                gamma_b = gamma_opt * (1.0 + backoff)
                sol, gs = solve_fixed_lambda(plant, weight, lam, channels, options,
                                             gamma_max=gamma_b, lmi=lmi)
        except InfeasibleError as exc:
            log.warning("conditioned solve at back-off %s failed (%s)", backoff, exc)
            continue
        controller = condition_controller(_controller_from(gs, sol, options.time_scale_rad_s),
                                          rolloff)
        last = (controller, gamma_b)
        if np.all(controller.poles().real < 0):
            return last
        log.warning("back-off %s gives a controller with unstable poles; widening", backoff)
    if last is None:
        raise InfeasibleError(f"the synthesis LMI at lambda {lam:.4g} could not be solved again")
    return last


def _check_weight(weight: control.TransferFunction) -> None:
    if not isinstance(weight, control.TransferFunction) or weight.ninputs != 1 \
            or weight.noutputs != 1:
        raise DesignError("weight must be a SISO python-control TransferFunction")
    poles = weight.poles()
    if poles.size and np.max(poles.real) >= 0.0:
        raise DesignError(f"weight W(s) must be stable; it has poles {poles}")
    num, den = (np.atleast_1d(np.squeeze(x)) for x in (weight.num[0][0], weight.den[0][0]))
    if np.trim_zeros(num, "f").size > np.trim_zeros(den, "f").size:
        raise DesignError("weight W(s) must be proper")


def _check_against_lmi(result: SynthesisResult) -> None:
    """The verified norms must honour the LMI's guarantee (never trust the solver's word)."""
    v = result.verification
    if not v.all_stable:
        raise VerificationError(f"recovered controller destabilizes {v.first_unstable}")
    # the guarantee covers the stacked channels, so W S alone must be below gamma everywhere
    slack = 1.0 + 2e-3
    if v.worst_ws > result.gamma * slack:
        raise VerificationError(
            f"verified ||W S||inf = {v.worst_ws:.5g} exceeds the LMI's gamma = "
            f"{result.gamma:.5g}: the solver's answer is not to be trusted")
    log.info("synthesis verified: gamma = %.4g, worst ||W S|| = %.4g, order %d",
             result.gamma, v.worst_ws, result.order)


@dataclass(frozen=True)
class RiccatiCheck:
    """The LMI against slycot's Riccati solution on one regularized problem."""

    lam: float
    rho: float
    gamma_lmi: float
    gamma_riccati: float

    @property
    def relative_difference(self) -> float:
        return abs(self.gamma_lmi - self.gamma_riccati) / self.gamma_riccati


def riccati_cross_check(plant: Plant, weight: control.TransferFunction, lam: float,
                        options: SynthesisOptions | None = None, *, rho: float = 1e-2
                        ) -> RiccatiCheck:
    """Solve one regularized problem both ways: this LMI and python-control ``hinfsyn``.

    The problem is the robust one at a fixed ``lam`` with the implementable channels of
    ``options``, plus a control weight ``rho u_f`` (which gives ``D12`` full column rank, as
    the Riccati formulae need), gamma on every input and a proper controller (``hinfsyn``
    computes the central, generally proper, controller). ``hinfsyn`` works on the unscaled SI
    plant, so the LMI's scaling is checked too.
    """
    options = options or SynthesisOptions()
    channels = channels_for(plant, options)
    sol, _ = solve_fixed_lambda(plant, weight, lam, channels, options, rho=rho,
                                strictly_proper=False, robust_perf_only=False)
    gp, _, _ = generalized_plant(plant, weight, lam, channels, rho=rho)
    nz, nw = gp.D11.shape
    P = control.ss(gp.A, np.hstack([gp.B1, gp.B2]), np.vstack([gp.C1, gp.C2]),
                   np.block([[gp.D11, gp.D12], [gp.D21, np.zeros((1, 1))]]))
    try:
        _, _, gamma_ric, _ = control.hinfsyn(P, 1, 1)
    except Exception as exc:  # slycot raises its own error types
        raise InfeasibleError(f"hinfsyn failed on the regularized problem: {exc}") from exc
    return RiccatiCheck(lam, rho, sol.gamma, float(gamma_ric))
