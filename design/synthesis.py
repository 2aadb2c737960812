"""Robust H-infinity synthesis of the fine seek controller (the paper's eq. 8-13).

The problem
-----------
With ``w = v_d - v_r`` and the paper's error ``v_e = v_m - v_r = K_v P u + w`` the controller
must keep ``|W S|`` below one for every actuator in the box. The uncertain plant is the
norm-bounded velocity-form realization :meth:`design.plant.Plant.norm_bounded`: three channels
``p_c = delta_c q_c``, ``|delta_c| <= 1``, one per coefficient. With one multiplier ``l_c > 0`` per
channel (the S-procedure; the paper's Lemma with one lambda is the case ``l_k = l_alpha =
l_beta``) robust performance is the dissipation inequality

    d/dt V + |z|^2 + sum_c l_c |q_c|^2 - gamma^2 |w|^2 - sum_c l_c |p_c|^2 < 0,

an H-infinity problem on the scaled channels ``sqrt(l_c) p_c``, ``sqrt(l_c) q_c``: convex in the
controller for fixed multipliers (:class:`design.lmi.HinfLmi`) and convex in the multipliers for
a fixed controller (:class:`design.lmi.AnalysisLmi`). The guarantee is *quadratic* robust
performance: ``||W S||inf < gamma`` for every member of the box (and every time-varying one).

The floor
---------
``P(0) = 0`` forces ``S(0) = 1`` for every stabilizing controller, so ``gamma >= |W(0)|`` on every
plant: :func:`weight_floor`. A gamma below it (guaranteed or verified) is a solver failure and is
refused, never reported.

The search
----------
1. **Balanced channels.** The generalized plant is time-scaled (``options.time_scale_rad_s``)
   and its states balanced on the nominal problem first; the three uncertainty channels are
   then split evenly in *those* coordinates (``|H_c| = |[E_c F_c]|``), so a common multiplier
   weighs them alike.
2. **Scalar lambda** over ``options.lambda_decades`` decades centred on the problem's own
   scale (:meth:`_Search.centre`: what each channel feeds into the performance output against
   what the disturbance feeds into it, for the nominal H-infinity controller): a grid two
   decades apart, then parabolic refinement in log10 lambda around the best point.
3. **Per-channel multipliers** (the D-scales of mu-synthesis, constant because the uncertainty
   is real and parametric): from the best scalar point, alternate the synthesis LMI at fixed
   scales and the analysis LMI at the fixed (recovered, conditioned) controller, which returns
   new scales (ratios bounded by ``options.dscale_max_ratio``), until the certified gamma
   improves by less than ``options.dscale_tolerance``.
4. **Certified gamma.** Each controller's analysis result is checked by the bounded-real lemma
   in the frequency domain (:func:`design.lmi.scaled_norm`); the gamma reported as guaranteed
   is the smallest one that check accepts, for the controller actually returned.

Recovery keeps away from the LMI's boundary (a bound on the condition number of
``[[X, I], [I, Y]]``, :mod:`design.lmi`), so the controller has finite poles; any mode above
``loop_rate / 10`` that remains is residualized and rolled off (:func:`condition_controller`)
before the analysis, so the certificate is about the controller that is returned.

Implementable mode
------------------
With ``options.implementable`` the performance output is stacked with

* ``t W_T T / oversize``: the unmodelled dynamics (secondary modes anywhere in a band, delay,
  driver pole; :mod:`design.unmodelled`) as a multiplicative uncertainty covered by ``W_T``.
  The certificate then gives ``|Delta T| <= gamma / t`` on the whole box, so ``t >= gamma``
  means robust stability for every member of the family (small gain). ``t`` is the scalar
  search's gamma (the search itself runs with ``t = 1``, which is safe), raised to the
  certified gamma if that ends above it; the mode sweep of the verification weighs it harder
  if a phase margin with some member falls below ``min_phase_margin_deg``;
* ``u_f / K_max``: the v_m noise amplified into the current limit (``|K S| <= K_max gamma``);
* optionally (``max_sensitivity > 0``) ``v_e / M_s``.

The verification sweeps the modes explicitly (:func:`design.verify.mode_sweep`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg as sla

from design.config import SynthesisOptions
from design.errors import DesignError, InfeasibleError, SynthesisFailure, VerificationError
from design.lmi import (
    AnalysisLmi,
    ClosedLoop,
    GeneralizedPlant,
    HinfLmi,
    LmiSolution,
    closed_loop,
    recover_controller,
    scaled_norm,
    solve_hinf_lmi,
    state_balancing,
)
from design.plant import Bounds, Plant
from design.unmodelled import Cover
from design.verify import ModeSweep, Verification, mode_sweep, verify

__all__ = ["Channels", "LambdaPoint", "ScalePoint", "RiccatiCheck", "SynthesisResult",
           "synthesize", "channels_for", "weight_floor", "riccati_cross_check",
           "condition_controller", "reduce_order", "SynthesisProblem"]

log = logging.getLogger(__name__)



def weight_floor(weight: control.TransferFunction) -> float:
    """``|W(0)|``: no stabilizing controller reaches ``||W S||inf`` below it (``S(0) = 1``)."""
    return float(abs(complex(np.squeeze(weight(0.0)))))


@dataclass(frozen=True)
class Channels:
    """Outputs stacked with ``W v_e`` (all optional).

    Attributes
    ----------
    max_sensitivity : float or None
        ``M_s``: adds ``v_e / M_s``.
    u_weight : float or None
        ``1 / K_max`` [(m/s)/V]: adds ``u_f / K_max``, i.e. bounds ``|K S| <= K_max gamma``.
    cover : Cover or None
        ``W_T`` of the unmodelled dynamics: adds ``t_weight W_T T / oversize``.
    t_weight : float
        Weight on that channel: the certificate gives ``|Delta T| <= gamma / t_weight``, so
        ``t_weight >= gamma`` certifies robust stability (the synthesis sets it to the scalar
        search's gamma and raises it if the certified gamma ends above; more buys phase margin
        with the family).
    """

    max_sensitivity: float | None = None
    u_weight: float | None = None
    cover: Cover | None = None
    t_weight: float = 1.0

    @property
    def k_max_v_per_m_s(self) -> float | None:
        """``K_max`` [V/(m/s)], the bound on ``|K S|``, if set."""
        return None if self.u_weight is None else 1.0 / self.u_weight


def channels_for(plant: Plant, options: SynthesisOptions) -> Channels:
    """The implementable-mode channels derived from the board (``Channels()`` otherwise).

    ``K S`` weight: ``|K S| <= (I_max / K_v) / (crest * noise_rms)`` keeps the v_m noise that
    the controller amplifies from driving the current to its limit. ``W_T``: the cover of the
    unmodelled dynamics of ``options.unmodelled`` for the nominal actuator, with
    ``kappa = floor``.
    """
    if not options.implementable:
        return Channels()
    imp = options.implementation
    k_max = (imp.current_limit_a / plant.kv) / (options.noise_crest * imp.vm_noise_rms_m_s)
    ms = options.max_sensitivity if options.max_sensitivity > 0.0 else None
    cover = options.unmodelled.cover(plant.nominal, imp.loop_rate_hz)
    return Channels(max_sensitivity=ms, u_weight=1.0 / k_max, cover=cover)


def _ss(tf: control.TransferFunction) -> tuple[np.ndarray, ...]:
    s = control.ss(tf)
    return tuple(np.atleast_2d(np.asarray(m, dtype=float)) for m in (s.A, s.B, s.C, s.D))


class SynthesisProblem:
    """The generalized plant of eq. (11) in scaled coordinates, channels split evenly.

    States ``[x_p (2), x_W, x_T]``, inputs ``[w, p_k, p_alpha, p_beta, (p_T)]``, control ``u_f``
    [V], outputs ``[z_W, (extra channels), q_k, q_alpha, q_beta, (q_T)]``, measurement
    ``y = v_e``. The nominal part is built in SI, time-scaled and balanced; the uncertainty
    channels are added in the balanced coordinates, each split evenly between its input column
    and output row (:meth:`design.plant.NormBounded.split` for the coefficients).

    The unmodelled dynamics (``channels.cover``) are a fourth channel: an input-multiplicative
    perturbation ``u_f -> u_f + Delta_T W_T u_f`` ahead of the actuator, so the coefficient
    perturbations act on it too (the ``k`` channel sees ``u_f + p_T``).

    Parameters
    ----------
    plant, weight, channels : the plant, ``W(s)`` and the stacked channels.
    time_scale : float
        Time unit of the scaled problem ``1/time_scale`` [s].
    rho : float, optional
        Adds ``rho u_f`` (the regularization of the Riccati cross-check).
    """

    def __init__(self, plant: Plant, weight: control.TransferFunction, channels: Channels,
                 time_scale: float, rho: float | None = None):
        self.time_scale = time_scale
        nb = plant.norm_bounded()
        Aw, Bw, Cw, Dw = _ss(weight)
        nw = Aw.shape[0]
        if channels.cover is not None:
            At, Bt, Ct, Dt = _ss(channels.cover.weight)
        else:
            At, Bt, Ct, Dt = (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                              np.zeros((1, 1)))
        nt = At.shape[0]
        n = 2 + nw + nt
        ip, iw, it = slice(0, 2), slice(2, 2 + nw), slice(2 + nw, n)
        v_x = np.zeros((1, n))
        v_x[:, ip] = nb.C
        A = np.zeros((n, n))
        A[ip, ip] = nb.A
        A[iw, iw] = Aw
        A[iw, :] += Bw @ v_x
        A[it, it] = At
        A[it, :] += Bt @ v_x  # W_T filters the velocity: T v_e -> v
        B1 = np.zeros((n, 1))
        B1[iw, :] = Bw
        B2 = np.zeros((n, 1))
        B2[ip, :] = nb.B * nb.kv
        rows: list[tuple[np.ndarray, float, float]] = []  # (C row, D11 on w, D12 on u)
        names = []
        zx = np.zeros((1, n))
        zx[:, iw] = Cw
        rows.append((zx + Dw @ v_x, float(Dw[0, 0]), 0.0))
        names.append("W S")
        if channels.max_sensitivity is not None:
            rows.append((v_x / channels.max_sensitivity, 1.0 / channels.max_sensitivity, 0.0))
            names.append("S/Ms")
        if channels.cover is not None:
            # W_T T, scaled so that gamma < 1 certifies |Delta T| < 1 for the whole family
            tx = np.zeros((1, n))
            tx[:, it] = Ct
            rows.append((channels.t_weight * (tx + Dt @ v_x) / channels.cover.oversize,
                         0.0, 0.0))
            names.append("W_T T")
        if channels.u_weight is not None:
            rows.append((np.zeros((1, n)), 0.0, channels.u_weight))
            names.append("K S/Kmax")
        if rho is not None:
            rows.append((np.zeros((1, n)), 0.0, rho))
            names.append("rho u")
        nominal = GeneralizedPlant(A, B1, B2, np.vstack([r[0] for r in rows]), v_x,
                                   np.array([[r[1]] for r in rows]),
                                   np.array([[r[2]] for r in rows]), np.ones((1, 1)))
        # time scale and balance the nominal problem; the channels are split afterwards
        g1 = nominal.transformed(np.eye(n), time_scale)
        big = np.block([[g1.A, g1.B1, g1.B2], [g1.C1, g1.D11, g1.D12],
                        [g1.C2, g1.D21, np.zeros((1, 1))]])
        d = state_balancing(big, n)
        self.state_scale = d
        self.nominal = g1.transformed(np.diag(d))
        m = 3
        self.H = np.zeros((n, m))
        self.E = np.zeros((m, n))
        H, E, F = nb.split(d[ip], time_scale, input_gain=nb.kv)
        self.H[ip, :] = H
        self.E[:, ip] = E
        self.F = F  # q = E x + F u_f
        names_ch = list(nb.names)
        self.perf_names = names
        self.channel_names = tuple(names_ch)
        self.n_perf = len(names)
        self.m = m

    def plant(self, scales: np.ndarray) -> GeneralizedPlant:
        """The scaled generalized plant with channel ``c`` weighted by ``sqrt(scales[c])``."""
        sq = np.sqrt(np.asarray(scales, dtype=float))
        g = self.nominal
        B1 = np.hstack([g.B1, self.H / sq[None, :]])
        C1 = np.vstack([g.C1, self.E * sq[:, None]])
        D11 = np.zeros((C1.shape[0], B1.shape[1]))
        D11[:self.n_perf, :1] = g.D11
        D12 = np.vstack([g.D12, self.F * sq[:, None]])
        D21 = np.hstack([g.D21, np.zeros((1, self.m))])
        return GeneralizedPlant(g.A, B1, g.B2, C1, g.C2, D11, D12, D21)

    def perf_inputs(self) -> np.ndarray:
        perf = np.zeros(1 + self.m, dtype=bool)
        perf[0] = True
        return perf

    def to_si(self, K: tuple) -> control.StateSpace:
        """Scaled controller ``u = K y`` -> ``C(s)`` in seconds, board sign
        ``u_f = C (v_r - v_m)``."""
        Ac, Bc, Cc, Dc = K
        ts = self.time_scale
        return control.ss(ts * Ac, ts * Bc, -Cc, -Dc)

    def from_si(self, C: control.StateSpace) -> tuple:
        """``C(s)`` (board sign, seconds) -> ``u = K y`` in the scaled time unit."""
        ts = self.time_scale
        return (np.asarray(C.A) / ts, np.asarray(C.B) / ts, -np.asarray(C.C), -np.asarray(C.D))

    def si_plant(self, scales: np.ndarray) -> GeneralizedPlant:
        """:meth:`plant` mapped back to SI units (seconds, unscaled states)."""
        return self.plant(scales).transformed(np.diag(1.0 / self.state_scale),
                                              1.0 / self.time_scale)


def condition_controller(controller: control.StateSpace, f_max_hz: float
                         ) -> control.StateSpace:
    """Residualize controller modes faster than ``f_max_hz`` and roll off at ``f_max_hz``.

    A controller pole far above the loop rate cannot be discretized. Such modes are removed by
    singular perturbation (their DC contribution becomes a feedthrough, so the response below
    ``f_max_hz`` is kept) and the feedthrough is rolled off by a first-order low-pass at
    ``f_max_hz``. The result is analysed and verified like any other controller. Controllers
    without such modes are returned unchanged.
    """
    A, B, C, D = (np.asarray(m, dtype=float) for m in (controller.A, controller.B,
                                                         controller.C, controller.D))
    w_max = 2.0 * math.pi * f_max_hz
    if A.shape[0] == 0 or np.max(np.abs(np.linalg.eigvals(A))) < w_max:
        return controller
    Ab, (scale, _) = sla.matrix_balance(A, permute=False, separate=True)
    Bb, Cb = B / scale[:, None], C * scale[None, :]
    T, Z, k = sla.schur(Ab, output="real", sort=lambda re, im: math.hypot(re, im) < w_max)
    Bz, Cz = Z.T @ Bb, Cb @ Z
    A11, A12, A22 = T[:k, :k], T[:k, k:], T[k:, k:]
    Q = sla.solve_sylvester(A11, -A22, A12)
    B1 = Bz[:k] + Q @ Bz[k:]
    C1, C2 = Cz[:, :k], Cz[:, k:] - Cz[:, :k] @ Q
    D2 = D - C2 @ np.linalg.solve(A22, Bz[k:])
    log.info("controller: %d mode(s) above %.3g Hz residualized, roll-off at %.3g Hz",
             A.shape[0] - k, f_max_hz, f_max_hz)
    slow = control.ss(A11, B1, C1, D2)
    return slow * control.ss([[-w_max]], [[w_max]], [[1.0]], [[0.0]])


#: A controller pole or zero pair damped more than this is made a real pair: see
#: :func:`realify_pairs`.
NEAR_REAL_ZETA = 0.9
#: The real pair's roots are ``w * r`` and ``w / r``: distinct (a double root is a defective
#: matrix whose computed eigenvalues split by sqrt(eps) into a complex pair again), with the
#: natural frequency and DC value kept and a damping of ``(r + 1/r) / 2`` = 1.005.
REAL_PAIR_SPREAD = 1.1


def realify_pairs(controller: control.StateSpace, zeta_min: float = NEAR_REAL_ZETA
                  ) -> control.StateSpace:
    """Complex pole and zero pairs damped more than ``zeta_min`` made real.

    ``s^2 + 2 zeta w s + w^2`` becomes ``(s + w r)(s + w / r)`` (``r`` =
    :data:`REAL_PAIR_SPREAD`): the same natural frequency and DC value, at most
    ``(1.005 - zeta) / zeta`` (12 % at zeta = 0.9) off at ``w`` and less elsewhere. A
    near-real complex pair near z = 1 at 500 kHz cannot be held by 32-bit second-order
    sections: its section's value at z = 1 is a few tens of coefficient LSBs, so rounding
    moves the controller's low-frequency gain by percent. Two real roots can each go into
    their own section beside a distant partner (:func:`design.fixedpoint.realize`), where
    rounding moves them by parts per million. The result is analysed, certified and verified
    like any other controller, so what the change costs shows in its gamma. Controllers
    without such pairs are returned unchanged.
    """
    A = np.asarray(controller.A, dtype=float)
    if A.shape[0] == 0:
        return controller
    poles = np.linalg.eigvals(A)
    zeros = np.asarray(control.zeros(controller), dtype=complex)
    zeros = zeros[np.isfinite(zeros)]

    def near_real(r: np.ndarray) -> np.ndarray:
        return (r.imag > 0) & (-r.real >= zeta_min * np.abs(r))

    if not (near_real(poles).any() or near_real(zeros).any()):
        return controller

    def realify(r: np.ndarray) -> np.ndarray:
        x = r[near_real(r)]                    # one member of each pair
        w = np.hypot(x.real, x.imag)           # its natural frequency (np.abs of a complex
        #                                        array can be 2 ulp off; hypot is not)
        keep = r[~(near_real(r) | near_real(np.conj(r)))]
        split = np.column_stack([-w * REAL_PAIR_SPREAD, -w / REAL_PAIR_SPREAD]).ravel()
        return np.concatenate([keep, split]).astype(complex)   # each pair's two side by side

    new_p, new_z = realify(poles), realify(zeros)
    # the zpk gain, read at a frequency away from every root (the geometric mean of their
    # magnitudes); kept, it keeps the DC value, as (s + w r)(s + w / r) has the constant w^2
    s0 = 1j * float(np.exp(np.mean(np.log(np.abs(np.concatenate([poles, zeros]))
                                          + 1e-300))))
    h0 = complex(np.squeeze(controller(s0)))
    k = (h0 * np.prod(s0 - poles) / np.prod(s0 - zeros)).real
    log.info("controller: %d near-real pole pair(s) and %d zero pair(s) (zeta >= %.2f) made "
             "real", int(near_real(poles).sum()), int(near_real(zeros).sum()), zeta_min)
    return _cascade(new_z, new_p, k)


def _cascade(zeros: np.ndarray, poles: np.ndarray, k: float) -> control.StateSpace:
    """A well-conditioned state space of ``k prod(s - z) / prod(s - p)``: a series of first-
    and second-order real sections, each in balanced form, instead of the ill-conditioned
    polynomial coefficients of the whole (``len(zeros) <= len(poles)``)."""

    def split(r: np.ndarray) -> tuple[list[np.ndarray], list[complex]]:
        pairs = [np.array([x, np.conj(x)]) for x in r if x.imag > 1e-12 * abs(x)]
        reals = [complex(x.real) for x in r if abs(x.imag) <= 1e-12 * abs(x)]
        return pairs, reals

    p_pairs, p_reals = split(np.asarray(poles, dtype=complex))
    while len(p_reals) >= 2:
        p_pairs.append(np.array([p_reals.pop(), p_reals.pop()]))
    groups = [[g, np.zeros(0, dtype=complex)] for g in p_pairs]
    groups += [[np.array(p_reals), np.zeros(0, dtype=complex)]] if p_reals else []
    z_pairs, z_reals = split(np.asarray(zeros, dtype=complex))
    for g in groups:                       # complex zero pairs into second-order sections
        if z_pairs and g[0].size == 2:
            g[1] = z_pairs.pop()
    for g in groups:                       # then the real zeros wherever there is room
        while z_reals and g[1].size < g[0].size:
            g[1] = np.append(g[1], z_reals.pop())
    if z_pairs or z_reals:
        raise DesignError("controller with more zeros than poles")
    sys = control.ss([], [], [], [[float(k)]])
    for den_roots, num_roots in groups:
        num = np.real(np.poly(num_roots)) if num_roots.size else np.array([1.0])
        sys = control.series(sys, control.ss(control.tf(num, np.real(np.poly(den_roots)))))
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    Ab, (scale, _) = sla.matrix_balance(A, permute=False, separate=True)
    return control.ss(Ab, B / scale[:, None], C * scale[None, :], D)


def reduce_order(controller: control.StateSpace, order: int) -> control.StateSpace:
    """The controller reduced to ``order`` states if it has more (balanced truncation with the
    DC gain kept, slycot ``ab09ad`` through python-control); unchanged otherwise.

    The full-order synthesis gives the plant's order plus the weights' (``W``, ``W_T``); a
    weight with a harmonic peak can take that past what the board runs. The reduced controller
    is analysed, certified and verified like any other, so what it loses shows in its gamma.
    """
    if controller.nstates <= order:
        return controller
    reduced = control.balred(controller, order, method="matchdc")
    log.info("controller reduced from order %d to %d (balanced truncation)",
             controller.nstates, order)
    return control.ss(reduced)


@dataclass(frozen=True)
class LambdaPoint:
    """One evaluation of the scalar lambda search (``gamma`` is the synthesis LMI's)."""

    lam: float
    gamma: float


@dataclass(frozen=True)
class ScalePoint:
    """One step of the multiplier alternation.

    Attributes
    ----------
    scales : ndarray
        The multipliers the synthesis LMI used (k, alpha, beta).
    gamma_synthesis : float
        The synthesis LMI's gamma at those scales.
    gamma_certified : float
        The certified gamma of the controller it gave, with the analysis's multipliers.
    controller_stable : bool
        All controller poles in the open left half-plane.
    """

    scales: np.ndarray
    gamma_synthesis: float
    gamma_certified: float
    controller_stable: bool


@dataclass
class SynthesisResult:
    """Outcome of :func:`synthesize`.

    Attributes
    ----------
    controller : control.StateSpace
        ``C(s)`` [V per m/s], ``u_f = C (v_r - v_m)``, strictly proper.
    gamma : float
        Guaranteed (certified) robust performance of the returned controller: ``||W S||inf``
        and every stacked channel below it on the whole box.
    lam : float
        The best scalar S-procedure multiplier of the search.
    scales : ndarray
        The per-channel multipliers of the certificate (k, alpha, beta).
    floor : float
        ``|W(0)|``, the proven lower bound of every plant (tight for the paper's weight; for a
        weight whose harmonic peak binds it says little).
    verification : Verification
        Independent checks on the unscaled plant (see :mod:`design.verify`).
    channels : Channels
        The stacked channels used.
    lambda_history : list of LambdaPoint
    scale_history : list of ScalePoint
    modes : ModeSweep or None
        The unmodelled-dynamics sweep (implementable mode).
    """

    controller: control.StateSpace
    gamma: float
    lam: float
    scales: np.ndarray
    floor: float
    verification: Verification
    channels: Channels
    lambda_history: list[LambdaPoint] = field(default_factory=list)
    scale_history: list[ScalePoint] = field(default_factory=list)
    modes: ModeSweep | None = None

    @property
    def order(self) -> int:
        return self.controller.nstates

    @property
    def meets_specification(self) -> bool:
        """Verified ``||W S||inf < 1`` on every plant checked (the paper's eq. 12 holds), and
        every member of the unmodelled dynamics stable with its phase margin (if swept)."""
        ok = self.verification.all_stable and self.verification.worst_ws < 1.0
        return ok and (self.modes is None or self.modes.passed)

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

    @property
    def gamma_over_floor(self) -> float:
        """Guaranteed gamma relative to the floor ``|W(0)|`` [-] (inf for a weight that
        vanishes at DC, where the floor says nothing)."""
        return self.gamma / self.floor if self.floor > 0.0 else math.inf

    def tf(self) -> control.TransferFunction:
        """The controller as a transfer function (V per m/s)."""
        return control.ss2tf(self.controller)


# -- the search ---------------------------------------------------------------------------------


@dataclass
class _Candidate:
    controller: control.StateSpace
    gamma: float
    scales: np.ndarray


class _Search:
    """Scalar search and multiplier alternation on one :class:`SynthesisProblem`."""

    def __init__(self, problem: SynthesisProblem, options: SynthesisOptions, floor: float,
                 history: _Search | None = None):
        self.problem = problem
        self.options = options
        self.floor = floor
        self.lmi = HinfLmi(problem.perf_inputs(), margin=options.coupling_margin,
                           bound=options.lyapunov_bound)
        self.analysis = AnalysisLmi(max_ratio=options.dscale_max_ratio)
        # a search on a re-weighted problem carries on the record of the one before it
        self.lambda_history: list[LambdaPoint] = [] if history is None else \
            history.lambda_history
        self.scale_history: list[ScalePoint] = [] if history is None else history.scale_history
        self.rolloff_hz = options.implementation.loop_rate_hz / 10.0
        self.max_order = 2 * options.implementation.max_sections
        self._solutions: dict[float, LmiSolution] = {}

    def gamma_of(self, lam: float) -> float:
        try:
            sol = self.lmi.solve(self.problem.plant(np.full(self.problem.m, lam)))
            self._solutions[lam] = sol
            g = sol.gamma
        except InfeasibleError as exc:
            log.debug("lambda %.3g: %s", lam, exc)
            g = math.inf
        self.lambda_history.append(LambdaPoint(lam, g))
        log.debug("lambda %.4g -> gamma %.5g", lam, g)
        return g

    def centre(self) -> float:
        """The problem's own scale for lambda: the nominal H-infinity controller's ratio
        ``||T_z p_c|| / ||T_q_c w||`` (geometric mean over the channels) times its gamma, the
        multiplier that would balance what each channel feeds into the performance output
        against what the disturbance feeds into it."""
        nominal = self.problem.nominal
        try:
            sol = HinfLmi(np.ones(1, dtype=bool), margin=self.options.coupling_margin,
                          bound=self.options.lyapunov_bound).solve(nominal)
            K = recover_controller(nominal, sol)
        except InfeasibleError as exc:
            log.debug("nominal problem: %s; lambda centred on |W(0)|^2", exc)
            return self.floor**2
        loop = closed_loop(self.problem.plant(np.ones(self.problem.m)), K, self.problem.n_perf,
                           self.problem.m)
        M = loop.balanced().response(self.analysis.grid)
        zp = np.max(np.linalg.norm(M[:, :loop.n_perf, 1:], axis=1), axis=0)
        qw = np.max(np.abs(M[:, loop.n_perf:, 0]), axis=0)
        ok = (zp > 0) & (qw > 0)
        if not ok.any():
            return self.floor**2
        return float(sol.gamma * np.exp(np.mean(np.log(zp[ok] / qw[ok]))))

    def scalar(self) -> float:
        """Best scalar lambda over ``lambda_decades`` decades centred on :meth:`centre`: a grid
        two decades apart, then a parabola in log10 lambda through the best point and its two
        neighbours, evaluated at its vertex (and repeated while it improves, down to
        ``lambda_tolerance``). The multiplier alternation that follows refines the channels
        one by one, so the scalar point need not be polished further."""
        o = self.options
        mid = math.log10(self.centre())
        half = o.lambda_decades / 2
        xs = list(mid + np.linspace(-half, half, int(round(o.lambda_decades / 2)) + 1))
        ys = [self.gamma_of(10.0**x) for x in xs]
        if not np.isfinite(ys).any():
            raise InfeasibleError(f"the robust LMI is infeasible for every lambda in "
                                  f"[1e{xs[0]:.1f}, 1e{xs[-1]:.1f}]")
        for _ in range(3):
            order = np.argsort(xs)
            x, y = np.asarray(xs)[order], np.asarray(ys)[order]
            i = int(np.argmin(y))
            if i in (0, x.size - 1) or not np.all(np.isfinite(y[i - 1:i + 2])):
                break  # the best sits at an edge of what is finite: the grid has said it
            (a, b, c), (fa, fb, fc) = x[i - 1:i + 2], y[i - 1:i + 2]
            den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
            if den == 0.0:
                break
            v = b - 0.5 * ((b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)) / den
            v = float(np.clip(v, a, c))
            if min(abs(v - xx) for xx in xs) < o.lambda_tolerance:
                break
            xs.append(v)
            ys.append(self.gamma_of(10.0**v))
            if not ys[-1] < fb:
                break
        best = min(self.lambda_history, key=lambda p: p.gamma)
        log.info("lambda search around %.3g: lambda = %.4g, gamma = %.5g (%d LMIs)",
                 10.0**mid, best.lam, best.gamma, len(self.lambda_history))
        return best.lam

    def certify(self, loop: ClosedLoop, gamma: float, multipliers: np.ndarray) -> float:
        """Smallest gamma (from ``gamma`` up) that the bounded-real check accepts."""
        lo = hi = gamma * (1.0 + 1e-6)
        if scaled_norm(loop, hi, multipliers) <= 1.0:
            return hi
        for _ in range(40):
            lo, hi = hi, hi * 1.05
            if scaled_norm(loop, hi, multipliers) <= 1.0:
                break
        else:
            return math.inf
        while hi / lo > 1.0 + 1e-5:
            mid = math.sqrt(lo * hi)
            if scaled_norm(loop, mid, multipliers) <= 1.0:
                hi = mid
            else:
                lo = mid
        return hi

    def step(self, scales: np.ndarray, sol: LmiSolution | None = None
             ) -> tuple[_Candidate | None, np.ndarray | None]:
        """Synthesis at ``scales`` (or its known solution), then analysis of the controller.

        Returns the certified candidate (None if it is unstable or uncertified) and the
        scales the analysis proposes (None if it failed).
        """
        plant = self.problem.plant(scales)
        if sol is None:
            sol = self.lmi.solve(plant)
        K = recover_controller(plant, sol)
        C = condition_controller(self.problem.to_si(K), self.rolloff_hz)
        C = reduce_order(C, self.max_order)
        C = realify_pairs(C)
        loop = closed_loop(plant, self.problem.from_si(C), self.problem.n_perf,
                           self.problem.m)
        try:
            ana = self.analysis.solve(loop)
        except InfeasibleError as exc:
            log.info("analysis of the controller at scales %s failed: %s", scales, exc)
            self.scale_history.append(ScalePoint(scales, sol.gamma, math.inf, False))
            return None, None
        gamma = self.certify(loop, ana.gamma, ana.multipliers)
        multipliers = ana.multipliers
        if gamma > sol.gamma:
            # the synthesis LMI's own certificate (multipliers 1) may be the better one
            g1 = self.certify(loop, sol.gamma, np.ones(self.problem.m))
            if g1 < gamma:
                gamma, multipliers = g1, np.ones(self.problem.m)
        stable = bool(C.nstates == 0 or np.all(np.linalg.eigvals(np.asarray(C.A)).real < 0))
        self.scale_history.append(ScalePoint(np.array(scales), sol.gamma, gamma, stable))
        log.info("scales %s: synthesis gamma %.5g, certified %.5g%s", np.array2string(
            np.asarray(scales), precision=3), sol.gamma, gamma, "" if stable else
            " (controller unstable)")
        new = scales * multipliers
        return (_Candidate(C, gamma, new) if math.isfinite(gamma) and stable else None), new

    def refine(self, scales: np.ndarray) -> _Candidate:
        """Alternate synthesis and analysis from ``scales`` (the D-scale iteration), until the
        certified gamma improves by less than ``dscale_tolerance``.

        If no step from ``scales`` gives a stable, certified controller (the recovery can fail
        on a badly conditioned point), the next best scalar points of the search are tried.

        Raises
        ------
        SynthesisFailure
            No starting point gave one.
        """
        starts = [np.asarray(scales, dtype=float)]
        finite = sorted((p for p in self.lambda_history if math.isfinite(p.gamma)),
                        key=lambda p: p.gamma)
        starts += [np.full(self.problem.m, p.lam) for p in finite[:4]
                   if not np.allclose(np.full(self.problem.m, p.lam), scales)]
        for start in starts[:3]:
            best = self._refine_from(start)
            if best is not None:
                return best
            log.info("no certified controller from scales %s; trying the next point", start)
        gammas = ", ".join(f"{p.gamma:.4g}" for p in finite[:3]) or "none finite"
        raise SynthesisFailure(
            "the synthesis LMI was solved (best gammas " + gammas + ") but no stable, "
            "certified controller could be recovered from it: a numerical failure, not an "
            "infeasible requirement (try [synthesis] coupling_margin 1e-2)")

    def _refine_from(self, scales: np.ndarray) -> _Candidate | None:
        o = self.options
        best: _Candidate | None = None
        lam = float(scales[0]) if np.all(scales == scales[0]) else None
        sol = self._solutions.get(lam) if lam is not None else None
        for _ in range(o.dscale_iterations):
            try:
                cand, new = self.step(scales, sol)
            except InfeasibleError as exc:  # the best so far stands
                log.info("synthesis at scales %s failed: %s", scales, exc)
                break
            sol = None
            if cand is not None and best is None:
                best = cand
            elif cand is not None and cand.gamma < best.gamma:
                gain = (best.gamma - cand.gamma) / best.gamma
                best = cand
                if gain < o.dscale_tolerance:
                    break
            elif best is not None:  # no improvement: converged
                break
            if new is None:
                break
            scales = new
        return best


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
        No multiplier gives a feasible LMI; the message names the requirement that binds.
    VerificationError
        The controller fails an independent check (unstable on the box, a verified norm above
        its guarantee, or a gamma below the proven floor).
    """
    options = options or SynthesisOptions()
    _check_weight(weight)
    floor = weight_floor(weight)
    if floor >= 1.0:  # no controller meets ||W S|| < 1: say so instead of designing
        raise InfeasibleError(diagnose(plant, weight, options, floor))
    channels = channels_for(plant, options)
    problem = SynthesisProblem(plant, weight, channels, options.time_scale_rad_s)
    search = _Search(problem, options, floor)
    try:
        lam = search.scalar()
        start = np.full(problem.m, lam)
        if channels.cover is not None:
            # the W_T T channel certifies |Delta T| <= gamma / t_weight: weighted by the
            # scalar point's gamma it asks no more than robust stability needs (t_weight = 1,
            # the search's own, is safe but makes the loop pay twice for the same margin)
            t = max(floor, min(pt.gamma for pt in search.lambda_history))
            if t < 1.0:
                channels = dataclasses.replace(channels, t_weight=t)
                search = _Search(SynthesisProblem(plant, weight, channels,
                                                  options.time_scale_rad_s), options, floor,
                                 history=search)
        best = search.refine(start)
        if channels.cover is not None and best.gamma > channels.t_weight * (1.0 + 1e-3):
            log.info("W_T T weighted %.4g below the certified gamma %.4g: raising it",
                     channels.t_weight, best.gamma)
            channels = dataclasses.replace(channels, t_weight=best.gamma * 1.01)
            search = _Search(SynthesisProblem(plant, weight, channels, options.time_scale_rad_s),
                             options, floor, history=search)
            best = search.refine(best.scales)
    except SynthesisFailure:
        raise
    except InfeasibleError as exc:
        raise InfeasibleError(f"{exc}; {diagnose(plant, weight, options, floor)}") from exc
    lambda_history, scale_history = search.lambda_history, search.scale_history
    modes = None
    for attempt in range(3 if channels.cover is not None else 0):
        modes = mode_sweep(best.controller, plant, options.unmodelled)
        if modes.passed or attempt == 2:
            break
        # the cover certifies stability, not the phase margin: weigh W_T T harder and refine
        # from the scales reached (the certified gamma is that of the returned controller)
        log.info("mode sweep: %s (phase margin %.1f deg < %.0f): W_T T weighed x%.1f",
                 modes.worst_case, modes.worst_phase_margin_deg, modes.min_phase_margin_deg,
                 1.5 ** (attempt + 1))
        channels = dataclasses.replace(channels, t_weight=channels.t_weight * 1.5)
        search = _Search(SynthesisProblem(plant, weight, channels, options.time_scale_rad_s),
                         options, floor, history=search)
        best = search.refine(best.scales)
    ver = verify(best.controller, plant, weight, k_c=k_c, n_samples=options.samples,
                 seed=options.seed)
    result = SynthesisResult(best.controller, best.gamma, lam, best.scales, floor, ver,
                             channels, lambda_history, scale_history, modes)
    _check_against_lmi(result)
    return result


def diagnose(plant: Plant, weight: control.TransferFunction, options: SynthesisOptions,
             floor: float | None = None) -> str:
    """Which requirement binds, and by how much. A sentence for an error message.

    Cheapest first: the floor ``|W(0)|``; the nominal plant alone (no uncertainty, no board
    channels); the coefficient box (scalar lambda); then the unmodelled dynamics. For the
    first one that fails ``gamma < 1``, the factor ``c`` by which ``W`` must shrink so that it
    passes is found by bisection on ``W / c`` (a tolerance ``c`` times looser does that for a
    weight fitted to L_min, which scales as ``1 / v_emx``).
    """
    floor = weight_floor(weight) if floor is None else floor
    if floor >= 1.0:
        return (f"the weight binds at DC: |W(0)| = {floor:.3g} >= 1 and S(0) = 1, so no "
                f"controller meets it; lower W by a factor of at least {floor:.3g} (a looser "
                "tolerance or a smaller disturbance estimate)")
    nominal_plant = Plant(plant.nominal, Bounds(0.0, 0.0, 0.0), plant.kv,
                          plant.driver_cutoff_hz)
    steps = [("the nominal plant", nominal_plant, Channels()),
             ("the coefficient box", plant, Channels())]
    if options.implementable:
        steps.append(("the unmodelled dynamics", plant, channels_for(plant, options)))

    def gamma(p: Plant, w: control.TransferFunction, ch: Channels) -> float:
        search = _Search(SynthesisProblem(p, w, ch, options.time_scale_rad_s), options,
                         weight_floor(w))
        if p.bounds == Bounds(0.0, 0.0, 0.0):
            return search.gamma_of(1.0)  # the channels are empty: lambda is immaterial
        try:
            search.scalar()
        except InfeasibleError:
            return math.inf
        return min(pt.gamma for pt in search.lambda_history)

    for name, p, ch in steps:
        g = gamma(p, weight, ch)
        if g < 1.0:
            continue
        lo, hi = 1.0, 2.0
        while hi < 1e4 and not gamma(p, weight * (1.0 / hi), ch) < 1.0:
            lo, hi = hi, hi * 4.0
        for _ in range(6):
            mid = math.sqrt(lo * hi)
            if gamma(p, weight * (1.0 / mid), ch) < 1.0:
                hi = mid
            else:
                lo = mid
        what = {"the nominal plant": "the weight itself (the disturbance estimate and "
                                     "[requirements])",
                "the coefficient box": "the weight or the [uncertainty] bounds",
                "the unmodelled dynamics": "the weight or [unmodelled] (band, q_max, "
                                           "mode_gain)"}[name]
        got = f"gamma {g:.3g}" if math.isfinite(g) else "no controller at all"
        return (f"{name} binds ({got}): W must shrink by a factor of about {hi:.2g} to be met "
                f"(a tolerance {hi:.2g} times looser); relax {what}")
    return "every requirement is met on its own; the combination binds: relax the weight"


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
    """The verified norms must honour the guarantee and the floor (never trust a solver)."""
    v = result.verification
    if not v.all_stable:
        raise VerificationError(f"recovered controller destabilizes {v.first_unstable}")
    tol = 1e-4
    if result.gamma < result.floor * (1.0 - tol):
        raise VerificationError(
            f"certified gamma {result.gamma:.5g} is below the proven floor |W(0)| = "
            f"{result.floor:.5g}: a solver failure, not a result")
    if v.worst_ws < result.floor * (1.0 - tol):
        raise VerificationError(
            f"verified ||W S||inf = {v.worst_ws:.5g} is below the proven floor |W(0)| = "
            f"{result.floor:.5g}: the verification is wrong")
    if v.worst_ws > result.gamma * (1.0 + 2e-3):
        raise VerificationError(
            f"verified ||W S||inf = {v.worst_ws:.5g} exceeds the certified gamma = "
            f"{result.gamma:.5g}: the certificate is not to be trusted")
    log.info("synthesis verified: gamma = %.4g (%.4f x floor), worst ||W S|| = %.4g, order %d",
             result.gamma, result.gamma_over_floor, v.worst_ws, result.order)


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

    The problem is the robust one at a fixed scalar ``lam`` with the stacked channels of
    ``options``, plus a control weight ``rho u_f`` (which gives ``D12`` full column rank, as
    the Riccati formulae need), gamma on every input and a proper controller (``hinfsyn``
    computes the central, generally proper, controller), without the coupling margin.
    ``hinfsyn`` works on the unscaled SI plant, so the LMI's scaling is checked too.
    """
    options = options or SynthesisOptions()
    channels = channels_for(plant, options)
    problem = SynthesisProblem(plant, weight, channels, options.time_scale_rad_s, rho=rho)
    scales = np.full(problem.m, lam)
    gs = problem.plant(scales)
    sol = solve_hinf_lmi(gs, np.ones(gs.B1.shape[1], dtype=bool), strictly_proper=False,
                         margin=0.0, bound=1e6)
    gp = problem.si_plant(scales)
    P = control.ss(gp.A, np.hstack([gp.B1, gp.B2]), np.vstack([gp.C1, gp.C2]),
                   np.block([[gp.D11, gp.D12], [gp.D21, np.zeros((1, 1))]]))
    try:
        _, _, gamma_ric, _ = control.hinfsyn(P, 1, 1)
    except Exception as exc:  # slycot raises its own error types
        raise InfeasibleError(f"hinfsyn failed on the regularized problem: {exc}") from exc
    return RiccatiCheck(lam, rho, sol.gamma, float(gamma_ric))
