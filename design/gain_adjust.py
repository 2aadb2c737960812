"""Loop gain adjustment, the paper's eq. (5) and Fig. 6.

With the reference at 0 and a sine I at f0 added to the velocity error, the measured velocity
follows ``x / I = T = L / (1 + L)`` at f0. The phase of T is compared with the nominal phase
``phi_n``, computed from the nominal loop **with the controller that is on the board** (its
integers, at the loop rate, with ZOH, driver pole and computation delay: :mod:`design.loop`).
The controller gain is scaled by K until ``|phi - phi_n| <= tolerance``; then the actuator's
gain is ``1/K_delta`` times what the nominal model says: ``K_c = 1 / K_delta``.

Why it converges: at a fixed frequency, ``1 + K L`` runs along a ray from 1 in the direction of
L as K grows, so ``arg T = arg L - arg(1 + K L)`` is monotonic in K (from ``arg L`` at K = 0 to
0 as K grows). Each step

1. first measurement: solves the nominal model for the actuator gain ratio rho that explains
   the measured phase (``arg T_n(rho K) = phi``, bracketed, monotonic) and proposes
   ``K = 1 / rho`` -- exact in one step when only the actuator gain is off;
2. later: a secant step on (ln K, phase error) through the two latest points, kept inside the
   bracket of opposite-sign errors when there is one (bisection in ln K if the secant leaves it
   or the slope has the wrong sign, e.g. when noise makes the curve locally non-monotonic).

Choice of f0 (:func:`choose_injection`): the injection is placed at a half-integer multiple of
the rotation frequency, ``f0 = (h + 1/2) f_rot``, nearest the nominal crossover (where the
phase of T is most sensitive to the loop gain); over a window of an even number of rotations
both f0 and every rotation harmonic complete whole periods, so the demodulation (a joint
least-squares fit of DC, f0 and the harmonics around it) is leakage-free against the disk.

The step (:func:`propose_gain`) is pure: measurement history in, next gain out. The bench
drives a real board with it; :func:`adjust_gain` runs the loop with any ``measure`` callable.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from design.errors import DesignError
from design.estimation import fit_sinusoids
from design.loop import DiscreteLoop

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InjectionPlan:
    """How to measure T at one frequency.

    Attributes
    ----------
    freq_hz : float
        Injection frequency f0, Hz.
    settle_ticks : int
        Ticks to run after a gain change before capturing.
    window_ticks : int
        Capture length: an even number of rotations (to the nearest tick).
    amplitude_m_s : float
        Injection amplitude, m/s.
    rotation_hz : float
    """

    freq_hz: float
    settle_ticks: int
    window_ticks: int
    amplitude_m_s: float
    rotation_hz: float


def choose_injection(nominal: DiscreteLoop, rotation_hz: float, amplitude_m_s: float = 4e-3,
                     min_window_s: float = 0.03) -> InjectionPlan:
    """Choose f0 and the capture window (rule in the module docstring).

    Parameters
    ----------
    nominal : DiscreteLoop
        The nominal loop with the board's controller.
    rotation_hz : float
        Disk rotation frequency, Hz.
    amplitude_m_s : float
        Injection amplitude, m/s.
    min_window_s : float
        Shortest capture; rounded up to an even number of rotations.
    """
    if not rotation_hz > 0:
        raise DesignError(f"rotation frequency must be > 0 Hz, got {rotation_hz!r}")
    m = nominal.margins()
    if not m.crossover_hz:
        raise DesignError("the nominal loop has no gain crossover: cannot place the injection")
    fc = m.crossover_hz[-1]
    h = max(0, round(fc / rotation_hz - 0.5))
    f0 = (h + 0.5) * rotation_hz
    rate = nominal.fmt.loop_rate_hz
    n_rot = 2 * math.ceil(min_window_s * rotation_hz / 2)
    window = int(round(n_rot * rate / rotation_hz))
    # settling: 5 time constants of the slowest closed-loop pole, at least 5 ms, at most 0.2 s
    r = min(nominal.spectral_radius(), 1 - 1e-12)
    tau_ticks = -1.0 / math.log(r)
    settle = int(min(0.2 * rate, max(0.005 * rate, 5 * tau_ticks)))
    return InjectionPlan(float(f0), settle, window, float(amplitude_m_s), float(rotation_hz))


def measure_response(vm_m_s: np.ndarray, inj_m_s: np.ndarray, rate_hz: float, freq_hz: float,
                     rotation_hz: float | None = None, n_harmonics: int = 3) -> complex:
    """T(j 2 pi f0) from a capture: the v_m phasor over the injection phasor.

    Both are fitted jointly with DC and the rotation harmonics nearest f0 (``n_harmonics``
    below and above it) over the whole capture (:func:`design.estimation.fit_sinusoids`).
    """
    vm = np.asarray(vm_m_s, dtype=float)
    inj = np.asarray(inj_m_s, dtype=float)
    if vm.shape != inj.shape:
        raise DesignError("v_m and injection captures differ in length")
    freqs = [freq_hz]
    if rotation_hz:
        h0 = int(freq_hz // rotation_hz)
        freqs += [h * rotation_hz for h in range(max(1, h0 - n_harmonics + 1),
                                                 h0 + n_harmonics + 1)
                  if abs(h * rotation_hz - freq_hz) > 1e-9 and h * rotation_hz < rate_hz / 2]
    pv, _ = fit_sinusoids(vm, rate_hz, np.array(freqs))
    pi, _ = fit_sinusoids(inj, rate_hz, np.array([freq_hz]))
    if abs(pi[0]) == 0:
        raise DesignError("no injection found in the capture at the injection frequency")
    return complex(pv[0] / pi[0])


@dataclass(frozen=True)
class GainStep:
    """One measurement of the adjustment.

    Attributes
    ----------
    gain : float
        Gain factor K applied (relative to the board's gain register at the start).
    response : complex
        Measured T(j w0).
    phase_error_deg : float
        ``phi - phi_n``, degrees, wrapped to (-180, 180].
    """

    gain: float
    response: complex
    phase_error_deg: float


@dataclass
class GainAdjustment:
    """State of an adjustment: the nominal target and the measurements so far.

    Attributes
    ----------
    nominal_loop_response : complex
        L_n(e^{j w0 T}) of the nominal loop with the board's controller at K = 1.
    freq_hz : float
    tolerance_deg : float
    history : list of GainStep
    """

    nominal_loop_response: complex
    freq_hz: float
    tolerance_deg: float = 0.2
    history: list[GainStep] = field(default_factory=list)

    @classmethod
    def from_loop(cls, nominal: DiscreteLoop, freq_hz: float,
                  tolerance_deg: float = 0.2) -> GainAdjustment:
        if not tolerance_deg > 0:
            raise DesignError(f"phase tolerance must be > 0 deg, got {tolerance_deg!r}")
        return cls(complex(nominal.loop(np.array([freq_hz]))[0]), float(freq_hz),
                   float(tolerance_deg))

    def nominal_phase_deg(self, gain: float = 1.0) -> float:
        """Phase of the nominal T at f0 with the controller gain scaled by ``gain``."""
        L = gain * self.nominal_loop_response
        return math.degrees(np.angle(L / (1 + L)))

    def record(self, gain: float, response: complex) -> GainStep:
        """Add a measurement taken with gain factor ``gain``."""
        if not gain > 0 or not np.isfinite(gain):
            raise DesignError(f"gain factor must be > 0, got {gain!r}")
        err = math.degrees(np.angle(response)) - self.nominal_phase_deg()
        err = (err + 180.0) % 360.0 - 180.0
        step = GainStep(float(gain), complex(response), float(err))
        self.history.append(step)
        return step

    @property
    def converged(self) -> bool:
        return bool(self.history) and abs(self.history[-1].phase_error_deg) <= self.tolerance_deg

    def _model_ratio(self, step: GainStep) -> float | None:
        """The actuator gain ratio rho with arg T_n(rho K) = measured phase, or None."""
        target = math.degrees(np.angle(step.response))

        def f(log_x: float) -> float:
            d = self.nominal_phase_deg(math.exp(log_x)) - target
            return (d + 180.0) % 360.0 - 180.0

        lo, hi = math.log(1e-3), math.log(1e3)
        if f(lo) * f(hi) > 0:
            return None
        return math.exp(brentq(f, lo, hi, xtol=1e-10)) / step.gain


def propose_gain(adj: GainAdjustment, max_factor: float = 4.0) -> float:
    """The next gain factor K to apply (pure: depends only on ``adj``).

    Raises
    ------
    DesignError
        Before any measurement.
    """
    h = adj.history
    if not h:
        raise DesignError("propose_gain needs at least one measurement")
    last = h[-1]
    lk = math.log(last.gain)
    # bracket of opposite-sign errors, tightest around the root
    pos = [s for s in h if s.phase_error_deg > 0]
    neg = [s for s in h if s.phase_error_deg < 0]
    bracket = None
    if pos and neg:
        a = min(pos, key=lambda s: s.phase_error_deg)
        b = max(neg, key=lambda s: s.phase_error_deg)
        bracket = sorted((math.log(a.gain), math.log(b.gain)))
    proposal = None
    if len(h) == 1:
        rho = adj._model_ratio(last)
        if rho is not None:
            proposal = -math.log(rho)
    else:
        prev = h[-2]
        dk = lk - math.log(prev.gain)
        de = last.phase_error_deg - prev.phase_error_deg
        if dk != 0 and de != 0:
            proposal = lk - last.phase_error_deg * dk / de
    if proposal is None:
        # no model solution and no usable slope: step by the nominal sensitivity
        eps = 1e-3
        slope = (adj.nominal_phase_deg(math.exp(eps)) - adj.nominal_phase_deg(1.0)) / eps
        proposal = lk - last.phase_error_deg / slope
    if bracket is not None and not bracket[0] < proposal < bracket[1]:
        proposal = 0.5 * (bracket[0] + bracket[1])
    limit = math.log(max_factor)
    proposal = min(max(proposal, lk - limit), lk + limit)
    return math.exp(proposal)


@dataclass(frozen=True)
class GainAdjustResult:
    """Outcome of :func:`adjust_gain`.

    Attributes
    ----------
    k_delta : float
        Controller gain factor found (the paper's K_delta).
    k_c : float
        Compensated actuator gain, ``1 / K_delta``.
    converged : bool
    history : list of GainStep
    freq_hz : float
    nominal_phase_deg : float
    """

    k_delta: float
    k_c: float
    converged: bool
    history: list[GainStep]
    freq_hz: float
    nominal_phase_deg: float


def adjust_gain(measure: Callable[[float], complex], adj: GainAdjustment,
                max_iterations: int = 12) -> GainAdjustResult:
    """Iterate measure -> propose until the phase matches.

    Parameters
    ----------
    measure : callable
        ``measure(K) -> T(j w0)``: apply gain factor K on the board, settle, capture,
        demodulate (e.g. with :func:`measure_response`).
    adj : GainAdjustment
        Target and tolerance (its history is extended).
    max_iterations : int
    """
    gain = 1.0 if not adj.history else propose_gain(adj)
    for _ in range(max_iterations):
        step = adj.record(gain, measure(gain))
        log.info("gain adjustment: K = %.5f, phase error %+.3f deg", step.gain,
                 step.phase_error_deg)
        if adj.converged:
            break
        gain = propose_gain(adj)
    last = adj.history[-1]
    if not adj.converged:
        log.warning("gain adjustment did not converge in %d steps (last error %.3f deg)",
                    max_iterations, last.phase_error_deg)
    return GainAdjustResult(last.gain, 1.0 / last.gain, adj.converged, list(adj.history),
                            adj.freq_hz, adj.nominal_phase_deg())
