"""Independent verification of a fine seek controller on the unscaled plant.

Nothing here trusts the synthesis: every number is recomputed from the controller's state
space and the actuator coefficients in SI units.

For each plant checked (nominal, the 8 vertices of the box, random samples, and optionally the
nominal scaled by the adjusted gain K_c):

* closed-loop poles (eigenvalues of the loop's state matrix; a delay, if given, by a
  second-order Pade approximation);
* ``||W S||inf`` by a dense logarithmic frequency sweep refined around its peak, and for the
  nominal and the vertices also by python-control's ``linfnorm`` (slycot ``ab13dd``);
* ``||S||inf`` (the modulus margin is its inverse), gain crossovers of ``L = C K_v P`` with the
  phase margin at each, and the gain margin at the phase crossovers.

Sign convention: ``e = v_r - v_m``, ``u_f = C e``, ``L = C K_v P``, ``S = 1 / (1 + L)``.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.signal

from design.errors import DesignError
from design.plant import Actuator, Plant
from design.unmodelled import UnmodelledDynamics

__all__ = ["LoopCheck", "Verification", "ModeSweep", "verify", "loop_check", "mode_sweep",
           "sweep_hz"]

log = logging.getLogger(__name__)


def sweep_hz(f_min_hz: float = 0.01, f_max_hz: float = 1e6, points: int = 4000) -> np.ndarray:
    """The default dense logarithmic sweep [Hz]."""
    return np.logspace(math.log10(f_min_hz), math.log10(f_max_hz), points)


@dataclass(frozen=True)
class LoopCheck:
    """Checks of one closed loop.

    Attributes
    ----------
    name : str
        ``"nominal"``, ``"vertex 3"``, ``"sample 12"``, ``"k_c = 1.6"``.
    actuator : Actuator
        The actuator of this loop.
    stable : bool
        All closed-loop poles in the open left half-plane.
    max_pole_real : float
        Largest real part of the closed-loop poles [1/s].
    ws_norm : float
        ``||W S||inf`` by the refined dense sweep.
    ws_peak_hz : float
        Where that peak sits [Hz].
    ws_norm_linf : float or None
        ``||W S||inf`` by python-control ``linfnorm`` (None where not computed).
    s_norm : float
        ``||S||inf`` [-].
    crossover_hz : list of float
        Frequencies where ``|L| = 1`` [Hz], ascending.
    phase_margins_deg : list of float
        Phase margin at each crossover [deg] (distance of ``arg L`` from -180 deg).
    phase_margin_deg : float
        The smallest of them [deg].
    gain_margin_db : float
        Smallest gain margin over the phase crossovers [dB] (``inf`` if none).
    """

    name: str
    actuator: Actuator
    stable: bool
    max_pole_real: float
    ws_norm: float
    ws_peak_hz: float
    ws_norm_linf: float | None
    s_norm: float
    crossover_hz: list[float]
    phase_margins_deg: list[float]
    phase_margin_deg: float
    gain_margin_db: float


@dataclass
class Verification:
    """All checks of one controller; see :func:`verify`."""

    nominal: LoopCheck
    vertices: list[LoopCheck]
    samples: list[LoopCheck]
    gain_adjusted: LoopCheck | None
    controller_peak_gain: float
    controller_peak_hz: float
    controller_poles: np.ndarray
    extra: list[LoopCheck] = field(default_factory=list)

    @property
    def box_cases(self) -> list[LoopCheck]:
        """The members of the coefficient box checked: nominal, vertices, samples."""
        return [self.nominal, *self.vertices, *self.samples]

    @property
    def cases(self) -> list[LoopCheck]:
        """Every loop checked: the box members and the gain-adjusted nominal, if any."""
        out = self.box_cases
        if self.gain_adjusted is not None:
            out.append(self.gain_adjusted)
        return out

    @property
    def all_stable(self) -> bool:
        return all(c.stable for c in self.cases)

    @property
    def first_unstable(self) -> str | None:
        return next((c.name for c in self.cases if not c.stable), None)

    @property
    def worst_ws(self) -> float:
        """Worst ``||W S||inf`` over the box members checked (sweep or linfnorm, the larger).

        The gain-adjusted nominal is not included: it may lie outside the box, where the
        synthesis promises nothing (its figures are in :attr:`gain_adjusted`)."""
        return max(max(c.ws_norm, c.ws_norm_linf or 0.0) for c in self.box_cases)

    @property
    def worst_case(self) -> LoopCheck:
        return max(self.box_cases, key=lambda c: max(c.ws_norm, c.ws_norm_linf or 0.0))

    @property
    def controller_stable(self) -> bool:
        return bool(np.all(self.controller_poles.real < 0.0))


def _as_ss(controller: control.StateSpace | control.TransferFunction) -> control.StateSpace:
    if isinstance(controller, control.TransferFunction):
        controller = control.ss(controller)
    if not isinstance(controller, control.StateSpace) or controller.ninputs != 1 \
            or controller.noutputs != 1:
        raise DesignError("controller must be a SISO python-control StateSpace or "
                          "TransferFunction")
    if not controller.isctime():
        raise DesignError("verify() checks continuous-time controllers; discretized ones are "
                          "checked by the fixed-point tools")
    return controller


def _freqresp_ss(sys: control.StateSpace, w: np.ndarray) -> np.ndarray:
    """``G(j w)`` of a SISO state space, by an eigen-decomposition-free solve per point."""
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        return np.full(w.shape, D[0, 0], dtype=complex)
    # Hessenberg-free but vectorized: solve (jwI - A) x = B for all w at once
    eye = np.eye(n)
    M = 1j * w[:, None, None] * eye[None] - A[None]
    x = np.linalg.solve(M, np.broadcast_to(B, (w.size, n, 1)))
    return (C @ x)[:, 0, 0] + D[0, 0]


def _tf_resp(tf: control.TransferFunction, w: np.ndarray) -> np.ndarray:
    num = np.atleast_1d(np.squeeze(tf.num[0][0]))
    den = np.atleast_1d(np.squeeze(tf.den[0][0]))
    s = 1j * w
    return np.polyval(num, s) / np.polyval(den, s)


def _refine_peak(fun, f: np.ndarray, mag: np.ndarray) -> tuple[float, float]:
    """Refine a sampled maximum of ``|fun(f)|`` on a fine local grid around it."""
    i = int(np.argmax(mag))
    lo, hi = f[max(i - 2, 0)], f[min(i + 2, f.size - 1)]
    fine = np.geomspace(lo, hi, 400)
    m = np.abs(fun(fine))
    j = int(np.argmax(m))
    if m[j] >= mag[i]:
        return float(m[j]), float(fine[j])
    return float(mag[i]), float(f[i])


def _crossovers(fun, f: np.ndarray, lmag: np.ndarray) -> list[float]:
    """Frequencies where ``|L| = 1``: bracketed on the sweep, refined on a fine local grid."""
    out = []
    lg = np.log(lmag)
    for i in np.nonzero(np.sign(lg[:-1]) * np.sign(lg[1:]) < 0)[0]:
        fine = np.geomspace(f[i], f[i + 1], 256)
        lf = np.log(np.abs(fun(fine)))
        j = int(np.nonzero(np.sign(lf[:-1]) * np.sign(lf[1:]) <= 0)[0][0])
        # linear interpolation of log|L| in log f inside the last bracket
        t = lf[j] / (lf[j] - lf[j + 1])
        out.append(float(np.exp(np.log(fine[j]) + t * (np.log(fine[j + 1]) - np.log(fine[j])))))
    return out


def _loop_plant(plant: Plant, act: Actuator, driver: bool, delay_s: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State space (A, B, C) of ``K_v P`` (driver pole, Pade(2) delay optional), V to m/s."""
    A = np.array([[0.0, 1.0], [-act.beta, -act.alpha]])
    B = np.array([[0.0], [plant.kv]])
    C = np.array([[0.0, act.k]])
    if driver and plant.driver_cutoff_hz is not None:
        wc = 2.0 * math.pi * plant.driver_cutoff_hz
        # i' = wc (K_v u - i): the actuator is driven by the driver state
        A = np.block([[A, np.array([[0.0], [1.0]])], [np.zeros((1, 2)), -wc * np.ones((1, 1))]])
        B = np.array([[0.0], [0.0], [wc * plant.kv]])
        C = np.hstack([C, np.zeros((1, 1))])
    if delay_s:
        num, den = control.pade(delay_s, 2)
        Ad, Bd, Cd, Dd = scipy.signal.tf2ss(num, den)
        # delay at the plant input: u -> delay -> plant
        A = np.block([[A, B @ Cd], [np.zeros((Ad.shape[0], A.shape[0])), Ad]])
        B = np.vstack([B @ Dd, Bd])
        C = np.hstack([C, np.zeros((1, Ad.shape[0]))])
    return A, B, C


def loop_check(controller: control.StateSpace, plant: Plant, weight: control.TransferFunction,
               actuator: Actuator, name: str = "loop", *, driver: bool = False,
               delay_s: float = 0.0, f_hz: np.ndarray | None = None,
               c_resp: np.ndarray | None = None, w_resp: np.ndarray | None = None,
               with_linfnorm: bool = False) -> LoopCheck:
    """Check one closed loop ``C``, ``K_v P(actuator)`` (optionally driver pole and delay).

    Parameters
    ----------
    controller : control.StateSpace
        ``C(s)`` [V per m/s], ``u_f = C (v_r - v_m)``.
    plant : Plant
        Supplies ``K_v`` and the driver's cut-off.
    weight : control.TransferFunction
        ``W(s)``.
    actuator : Actuator
        The actuator closing this loop.
    driver : bool
        Include the driver's low-pass.
    delay_s : float
        A pure delay in the loop [s] (exact in the sweep, Pade(2) for the poles).
    f_hz, c_resp, w_resp : optional precomputed sweep and responses (speed).
    with_linfnorm : bool
        Also compute ``||W S||inf`` with python-control ``linfnorm`` (no delay only).
    """
    C = _as_ss(controller)
    f = sweep_hz() if f_hz is None else f_hz
    w = 2.0 * np.pi * f
    cr = _freqresp_ss(C, w) if c_resp is None else c_resp
    wr = _tf_resp(weight, w) if w_resp is None else w_resp

    def L_of(fx: np.ndarray, cx: np.ndarray | None = None) -> np.ndarray:
        wx = 2.0 * np.pi * fx
        cc = _freqresp_ss(C, wx) if cx is None else cx
        Lx = cc * plant.freqresp(fx, actuator, driver=driver)
        if delay_s:
            Lx = Lx * np.exp(-1j * wx * delay_s)
        return Lx

    def ws_of(fx: np.ndarray) -> np.ndarray:
        return _tf_resp(weight, 2.0 * np.pi * fx) / (1.0 + L_of(fx))

    L = L_of(f, cr)
    S = 1.0 / (1.0 + L)
    ws = np.abs(wr * S)
    ws_norm, ws_peak = _refine_peak(ws_of, f, ws)
    # the sweep starts above DC, where the supremum may sit (S(0) = 1 since P(0) = 0)
    ws_dc = float(np.abs(ws_of(np.zeros(1)))[0])
    if ws_dc > ws_norm:
        ws_norm, ws_peak = ws_dc, 0.0
    s_norm, _ = _refine_peak(lambda fx: 1.0 / (1.0 + L_of(fx)), f, np.abs(S))

    # closed-loop poles of the state-space loop (u = C e, e = -v)
    Ag, Bg, Cg = _loop_plant(plant, actuator, driver, delay_s)
    Ac, Bc, Cc, Dc = (np.asarray(m, dtype=float) for m in (C.A, C.B, C.C, C.D))
    Acl = np.block([[Ag - Bg @ Dc @ Cg, Bg @ Cc], [-Bc @ Cg, Ac]])
    poles = np.linalg.eigvals(Acl)
    max_re = float(np.max(poles.real))

    xs = _crossovers(L_of, f, np.abs(L))
    pms = [180.0 - abs(math.degrees(a)) for a in np.angle(L_of(np.array(xs)))] if xs else []
    pm = min(pms) if pms else math.inf
    # phase crossovers: Im L changes sign with Re L < 0
    im = L.imag
    gms = []
    for i in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        Lx = 0.5 * (L[i] + L[i + 1])
        if Lx.real < 0:
            gms.append(-20.0 * math.log10(abs(Lx)))
    gm = min(gms) if gms else math.inf

    linf = None
    if with_linfnorm and not delay_s and max_re < 0:
        # S = 1/(1+L) from the closed-loop matrices: d adds to v_m, v_m = S d
        Bs = np.vstack([-Bg @ Dc, -Bc])
        Cs = np.hstack([Cg, np.zeros((1, Ac.shape[0]))])
        S_sys = control.ss(Acl, Bs, Cs, [[1.0]])
        linf = float(control.linfnorm(control.ss(weight) * S_sys)[0])
    return LoopCheck(name, actuator, max_re < 0.0, max_re, ws_norm, ws_peak, linf, s_norm, xs,
                     pms, pm, gm)


def verify(controller: control.StateSpace | control.TransferFunction, plant: Plant,
           weight: control.TransferFunction, *, k_c: float | None = None, n_samples: int = 64,
           seed: int = 0, driver: bool = False, delay_s: float = 0.0,
           f_hz: np.ndarray | None = None) -> Verification:
    """Verify a controller on the whole uncertainty set.

    Parameters
    ----------
    controller : control.StateSpace or TransferFunction
        ``C(s)`` [V per m/s], ``u_f = C (v_r - v_m)``.
    plant : Plant
        The plant and its coefficient box.
    weight : control.TransferFunction
        ``W(s)``.
    k_c : float, optional
        Also check the nominal actuator with its gain multiplied by ``k_c`` (the gain the
        adjustment found).
    n_samples, seed : int
        Random members of the box.
    driver : bool
        Close the loops with the driver's low-pass.
    delay_s : float
        A pure delay in every loop [s] (e.g. the board's computation delay).
    f_hz : array, optional
        The sweep [Hz]; :func:`sweep_hz` by default.

    Returns
    -------
    Verification
    """
    C = _as_ss(controller)
    f = sweep_hz() if f_hz is None else np.asarray(f_hz, dtype=float)
    w = 2.0 * np.pi * f
    cr = _freqresp_ss(C, w)
    wr = _tf_resp(weight, w)
    kw = dict(driver=driver, delay_s=delay_s, f_hz=f, c_resp=cr, w_resp=wr)
    nominal = loop_check(C, plant, weight, plant.nominal, "nominal", with_linfnorm=True, **kw)
    vertices = [loop_check(C, plant, weight, a, f"vertex {i}", with_linfnorm=True, **kw)
                for i, a in enumerate(plant.vertices())]
    samples = [loop_check(C, plant, weight, a, f"sample {i}", **kw)
               for i, a in enumerate(plant.samples(n_samples, seed))]
    adjusted = None
    if k_c is not None:
        adjusted = loop_check(C, plant, weight, plant.nominal.scaled(k_c), f"k_c = {k_c:g}",
                              with_linfnorm=True, **kw)
    mag = np.abs(cr)
    i = int(np.argmax(mag))
    ver = Verification(nominal, vertices, samples, adjusted, float(mag[i]), float(f[i]),
                       np.linalg.eigvals(np.asarray(C.A)) if C.nstates else np.array([]))
    log.info("verified on %d plants: worst ||W S|| = %.4g (%s), all stable: %s",
             len(ver.cases), ver.worst_ws, ver.worst_case.name, ver.all_stable)
    return ver


@dataclass(frozen=True)
class ModeSweep:
    """The controller against the unmodelled dynamics, member by member.

    Every actuator checked (nominal, the 8 vertices, and any extra ones such as the
    gain-adjusted nominal) is closed with every secondary mode of the sweep (frequencies across
    the band, quality factors from ``q_max`` down, in phase and in anti-phase), the delay and
    the driver pole.

    Attributes
    ----------
    cases : int
        Loops checked.
    all_stable : bool
        Every one of them stable (closed-loop poles, the delay by a Pade(3) approximation).
    worst_phase_margin_deg : float
        Smallest phase margin over every crossover of every loop [deg].
    worst_gain_margin_db : float
        Smallest gain margin over every phase crossover of every loop [dB] (``inf`` if none).
    worst_case : str
        The loop with the smallest phase margin (or the first unstable one).
    max_t_band : float
        Largest ``|T|`` from half the band's lower edge up, over every loop [-].
    min_phase_margin_deg : float
        The requirement [deg].
    """

    cases: int
    all_stable: bool
    worst_phase_margin_deg: float
    worst_gain_margin_db: float
    worst_case: str
    max_t_band: float
    min_phase_margin_deg: float

    @property
    def passed(self) -> bool:
        """Stable everywhere, and the phase margin kept at every crossover."""
        return self.all_stable and self.worst_phase_margin_deg >= self.min_phase_margin_deg


def _margins(f: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Phase margins [deg] at every gain crossover and gain margins [dB] at every phase
    crossover of each row of ``L`` (sorted grid ``f``); NaN-padded arrays per row."""
    lm = np.log(np.abs(L))
    pms = np.full(L.shape[0], np.inf)
    gms = np.full(L.shape[0], np.inf)
    r, c = np.nonzero(np.signbit(lm[:, :-1]) != np.signbit(lm[:, 1:]))
    if r.size:
        t = lm[r, c] / (lm[r, c] - lm[r, c + 1])
        Lx = L[r, c] + t * (L[r, c + 1] - L[r, c])
        pm = 180.0 - np.abs(np.degrees(np.angle(Lx)))
        np.minimum.at(pms, r, pm)
    im = L.imag
    r, c = np.nonzero(np.signbit(im[:, :-1]) != np.signbit(im[:, 1:]))
    if r.size:
        t = im[r, c] / (im[r, c] - im[r, c + 1])
        Lx = L[r, c] + t * (L[r, c + 1] - L[r, c])
        neg = Lx.real < 0
        np.minimum.at(gms, r[neg], -20.0 * np.log10(np.abs(Lx[neg])))
    return pms, gms


def mode_sweep(controller: control.StateSpace | control.TransferFunction, plant: Plant,
               unmodelled: UnmodelledDynamics, *, extra_actuators: list[Actuator] | tuple = (),
               f_max_hz: float = 250e3) -> ModeSweep:
    """Close the controller with every member of the unmodelled dynamics (see :class:`ModeSweep`).

    Parameters
    ----------
    controller : control.StateSpace or TransferFunction
        ``C(s)`` [V per m/s], ``u_f = C (v_r - v_m)``.
    plant : Plant
        K_v and the coefficient box (its vertices and nominal are checked).
    unmodelled : UnmodelledDynamics
        The band, quality factors, modal gain, delay and driver pole.
    extra_actuators : list of Actuator
        Further actuators to check (e.g. the gain-adjusted nominal).
    f_max_hz : float
        Upper end of the frequency grid [Hz].
    """
    C = _as_ss(controller)
    acts = [("nominal", plant.nominal)] + [(f"vertex {i}", a)
                                           for i, a in enumerate(plant.vertices())]
    acts += [(f"actuator k = {a.k:.4g}", a) for a in extra_actuators]
    base = np.geomspace(1.0, f_max_hz, 700)
    Ac, Bc, Cc, Dc = (np.asarray(m, dtype=float) for m in (C.A, C.B, C.C, C.D))
    pade_num, pade_den = control.pade(unmodelled.delay_s, 3) if unmodelled.delay_s else ([1.], [1.])
    Ad, Bd, Cd, Dd = (np.atleast_2d(x) for x in scipy.signal.tf2ss(pade_num, pade_den))
    wc = (2.0 * math.pi * unmodelled.driver_cutoff_hz
          if unmodelled.driver_cutoff_hz is not None else None)
    band_lo = unmodelled.band_hz[0]
    cr_base = _freqresp_ss(C, 2.0 * np.pi * base)
    k = np.array([a.k for _, a in acts])
    alpha = np.array([a.alpha for _, a in acts])
    beta = np.array([a.beta for _, a in acts])
    # the closed-loop state matrix is affine in (beta, alpha, k, the mode's gain, wm^2, wm/q):
    # built once per parameter, then summed for every loop of the sweep
    raw = functools.partial(_mode_loop_matrix, plant.kv, wc, (Ad, Bd, Cd, Dd), (Ac, Bc, Cc, Dc))
    m0 = raw(np.zeros(6))
    basis = [raw(e) - m0 for e in np.eye(6)]
    worst_pm, worst_gm, worst_case, max_t = math.inf, math.inf, "", 0.0
    stable_all, first_unstable, cases = True, "", 0
    for q in unmodelled.q_values(unmodelled.sweep_q):
        for fm in unmodelled.mode_frequencies_hz():
            local = fm * (1.0 + np.linspace(-6.0, 6.0, 61) / q)
            local = local[local > 0]
            f = np.concatenate([base, local])
            order = np.argsort(f)
            f = f[order]
            cr = np.concatenate([cr_base, _freqresp_ss(C, 2.0 * np.pi * local)])[order]
            lag = unmodelled.lag(f)
            sp = 2j * np.pi * f[None, :]
            rigid = sp * sp + alpha[:, None] * sp + beta[:, None]
            P = plant.kv * k[:, None] * sp / rigid
            wm = 2.0 * math.pi * fm
            ratio = unmodelled.mode_gain * rigid / (sp * sp + (wm / q) * sp + wm * wm)
            for sign in (1.0, -1.0):
                L = cr[None, :] * P * (1.0 + sign * ratio) * lag[None, :]
                pms, gms = _margins(f, L)
                gm = sign * unmodelled.mode_gain * k
                mats = (m0[None] + beta[:, None, None] * basis[0] + alpha[:, None, None]
                        * basis[1] + k[:, None, None] * basis[2] + gm[:, None, None] * basis[3]
                        + (wm * wm) * basis[4] + (wm / q) * basis[5])
                poles_re = np.max(np.linalg.eigvals(mats).real, axis=1)
                max_t = max(max_t, float(np.abs(L / (1.0 + L))[:, f >= band_lo / 2.0].max()))
                cases += len(acts)
                for j in np.nonzero((poles_re >= 0.0) | (pms < worst_pm))[0]:
                    label = (f"{acts[j][0]}, mode {fm / 1e3:.2f} kHz Q {q:.3g} "
                             f"{'in phase' if sign > 0 else 'anti-phase'}")
                    if poles_re[j] >= 0.0 and stable_all:
                        stable_all, first_unstable = False, label
                    if pms[j] < worst_pm:
                        worst_pm, worst_case = float(pms[j]), label
                worst_gm = min(worst_gm, float(np.min(gms)))
    sweep = ModeSweep(cases, stable_all, worst_pm, worst_gm,
                      worst_case if stable_all else first_unstable, max_t,
                      unmodelled.min_phase_margin_deg)
    log.info("mode sweep: %d loops, stable %s, worst phase margin %.1f deg (%s)", cases,
             stable_all, worst_pm, sweep.worst_case)
    return sweep


def _mode_loop_matrix(kv: float, wc: float | None, delay: tuple, ctrl: tuple,
                      params: np.ndarray) -> np.ndarray:
    """Closed-loop state matrix: controller -> delay -> driver -> (actuator + mode) -> -v.

    ``params`` = (beta [1/s^2], alpha [1/s], k [m/(s^2 A)], the mode's modal gain
    [m/(s^2 A)], wm^2 [rad^2/s^2], wm / q [rad/s]); the matrix is affine in them.
    """
    Ad, Bd, Cd, Dd = delay
    Ac, Bc, Cc, Dc = ctrl
    beta, alpha, k, gm, w2, wq = params
    # plant from the current i to v: rigid body [xi, xi'] and mode [eta, eta']
    Ap = np.array([[0.0, 1.0, 0.0, 0.0], [-beta, -alpha, 0.0, 0.0],
                   [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, -w2, -wq]])
    Bp = np.array([[0.0], [1.0], [0.0], [1.0]])
    Cp = np.array([[0.0, k, 0.0, gm]])
    if wc is not None:  # driver state i: i' = wc (kv u_d - i)
        Ap = np.block([[Ap, Bp], [np.zeros((1, 4)), -wc * np.ones((1, 1))]])
        Bp = np.vstack([np.zeros((4, 1)), [[wc * kv]]])
        Cp = np.hstack([Cp, np.zeros((1, 1))])
    else:
        Bp = Bp * kv
    # delay in front of the plant: u -> delay -> plant
    nd = Ad.shape[0]
    Ag = np.block([[Ap, Bp @ Cd], [np.zeros((nd, Ap.shape[0])), Ad]])
    Bg = np.vstack([Bp @ Dd, Bd])
    Cg = np.hstack([Cp, np.zeros((1, nd))])
    # u = C e, e = -v
    return np.block([[Ag - Bg @ Dc @ Cg, Bg @ Cc], [-Bc @ Cg, Ac]])
