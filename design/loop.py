"""The fine seek loop as the board closes it: discrete, at the loop rate.

Per tick (docs/dsp_format.md) the ADC samples v_m, the controller computes u_f, and the DAC
applies it ``delay_ticks`` ticks later, held constant for one tick (ZOH). The plant seen by the
controller is therefore

    G(z) = z^-d * ZOH{ K_v V_f(s) P_f(s) }          (V -> m/s, sampled)

with the driver low-pass ``V_f`` included when the plant model has it. Everything here is
exact for that timing: ``control.c2d(..., 'zoh')`` of the continuous plant, a pure delay of
``d`` samples, and the controller's own zeros and poles. Loop transfer ``L = C G``,
``S = 1/(1+L)``, ``T = L/(1+L)`` (the paper's eq. 5: v_m / injection = T).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import control
import numpy as np
import scipy.signal as sig

from design.discretize import DiscreteController, zpk_response
from design.errors import DesignError
from design.fixedpoint import BoardFormat, QuantizedController

log = logging.getLogger(__name__)

ControllerLike = DiscreteController | QuantizedController | tuple


def controller_zpk(controller: ControllerLike) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles, gain (z plane, V per m/s) of a discrete or quantized controller, of any
    integer controller in the board's format (``sections``, ``shifts``, ``gain`` and ``fmt``,
    e.g. one read back from a board), or of a ``(zeros, poles, gain)`` tuple."""
    if isinstance(controller, DiscreteController):
        return controller.zeros, controller.poles, controller.gain
    if isinstance(controller, QuantizedController):
        return controller.zpk_phys()
    if all(hasattr(controller, a) for a in ("sections", "shifts", "gain", "fmt")):
        return QuantizedController(controller.sections, controller.shifts, controller.gain,
                                   controller.fmt).zpk_phys()
    if isinstance(controller, tuple) and len(controller) == 3:
        z, p, k = controller
        return np.atleast_1d(np.asarray(z, complex)), np.atleast_1d(np.asarray(p, complex)), \
            float(k)
    raise DesignError(f"not a discrete controller: {type(controller).__name__}")


def controller_ss(controller: ControllerLike, dt: float) -> control.StateSpace:
    """State-space realization of the controller as a cascade of its second-order sections
    (each section realized on its own, so poles near z = 1 stay accurate)."""
    z, p, k = controller_zpk(controller)
    sos = sig.zpk2sos(z, p, k, pairing="nearest")
    sys = None
    for row in sos:
        sec = control.ss(control.tf(row[0:3], row[3:6], dt))
        sys = sec if sys is None else sec * sys
    return sys


def discrete_plant(plant: control.LTI, fmt: BoardFormat) -> control.StateSpace:
    """The plant as the controller sees it: ZOH, continuous plant, sampling, delay.

    Parameters
    ----------
    plant : control.LTI
        Continuous plant from the driver input (V) to the actuator velocity (m/s), e.g.
        ``Plant.tf(actuator, driver=True)``.
    fmt : BoardFormat
        Supplies ``loop_rate_hz`` and ``delay_ticks``.

    Returns
    -------
    control.StateSpace
        Discrete, ``dt = 1 / loop_rate_hz``: DAC code value (V) to sampled v_m (m/s).
    """
    if not plant.isctime():
        raise DesignError("discrete_plant expects the continuous plant")
    dt = fmt.sample_time_s
    g = control.c2d(control.ss(plant), dt, method="zoh")
    if fmt.delay_ticks < 0:
        raise DesignError(f"delay_ticks must be >= 0, got {fmt.delay_ticks}")
    if fmt.delay_ticks:
        delay = control.ss(control.tf([1.0], [1.0] + [0.0] * fmt.delay_ticks, dt))
        g = delay * g
    return g


@dataclass(frozen=True)
class Margins:
    """Stability margins of a loop transfer.

    Attributes
    ----------
    crossover_hz : list of float
        Frequencies where |L| crosses 1 (ascending), Hz.
    phase_margin_deg : float
        Smallest phase margin over the crossovers, degrees.
    gain_margin_db : float
        Smallest gain margin over the phase crossovers (-180 deg), dB; inf if none.
    peak_sensitivity : float
        max |S| over the sweep (the inverse of the modulus margin).
    """

    crossover_hz: list[float]
    phase_margin_deg: float
    gain_margin_db: float
    peak_sensitivity: float


def margins_from_response(f_hz: np.ndarray, loop: np.ndarray) -> Margins:
    """Margins from a densely sampled loop response ``L(j 2 pi f)``.

    Crossings are located by linear interpolation in log-magnitude between grid points.
    """
    f = np.asarray(f_hz, dtype=float)
    mag = np.log(np.abs(loop))
    ph = np.unwrap(np.angle(loop))
    cross, pms = [], []
    for i in np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]:
        t = mag[i] / (mag[i] - mag[i + 1])
        fc = f[i] + t * (f[i + 1] - f[i])
        phc = ph[i] + t * (ph[i + 1] - ph[i])
        cross.append(float(fc))
        pms.append(float(np.degrees(np.mod(phc + np.pi, 2 * np.pi) - np.pi) + 180.0))
    gms = []
    # phase crossovers: the unwrapped phase passes an odd multiple of -180 deg
    k = np.floor((ph + np.pi) / (2 * np.pi))
    for i in np.nonzero(k[:-1] != k[1:])[0]:
        edge = 2 * np.pi * max(k[i], k[i + 1]) - np.pi
        t = (edge - ph[i]) / (ph[i + 1] - ph[i])
        gms.append(float(-20 * np.log10(np.e) * (mag[i] + t * (mag[i + 1] - mag[i]))))
    return Margins(
        crossover_hz=cross,
        phase_margin_deg=min(pms) if pms else float("inf"),
        gain_margin_db=min(gms) if gms else float("inf"),
        peak_sensitivity=float(np.max(np.abs(1.0 / (1.0 + loop)))),
    )


class DiscreteLoop:
    """The board's loop: a plant (as :func:`discrete_plant`) closed by a discrete controller.

    Parameters
    ----------
    plant : control.LTI
        Continuous plant, V -> m/s (driver included if modelled).
    controller : DiscreteController, QuantizedController, a board controller or (z, p, k)
        The controller at the loop rate, V per m/s (see :func:`controller_zpk`).
    fmt : BoardFormat
        Loop rate and computation delay.
    """

    def __init__(self, plant: control.LTI, controller: ControllerLike, fmt: BoardFormat):
        self.fmt = fmt
        self.plant_c = plant
        self.plant_d = discrete_plant(plant, fmt)
        self.zpk = controller_zpk(controller)
        self._controller = controller
        g = self.plant_d
        lam, vec = np.linalg.eig(g.A)
        self._modal = (lam, (g.C @ vec).ravel(), np.linalg.solve(vec, g.B).ravel(),
                       complex(g.D[0, 0]))

    # frequency responses ----------------------------------------------------------------------
    def _z(self, f_hz: np.ndarray) -> np.ndarray:
        return np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) / self.fmt.loop_rate_hz)

    def controller_response(self, f_hz: np.ndarray) -> np.ndarray:
        """C(e^{j w T}) at ``f_hz``, V per m/s."""
        z, p, k = self.zpk
        return zpk_response(z, p, k, self._z(f_hz))

    def plant_response(self, f_hz: np.ndarray) -> np.ndarray:
        """G(e^{j w T}) at ``f_hz``, m/s per V (ZOH, delay included)."""
        zs = self._z(f_hz)
        lam, cv, bv, d = self._modal
        return np.squeeze((cv[None, :] * bv[None, :] / (zs.reshape(-1, 1) - lam[None, :])
                           ).sum(axis=1) + d).reshape(zs.shape)

    def loop(self, f_hz: np.ndarray) -> np.ndarray:
        """L = C G at ``f_hz``."""
        return self.controller_response(f_hz) * self.plant_response(f_hz)

    def sensitivity(self, f_hz: np.ndarray) -> np.ndarray:
        """S = 1 / (1 + L): velocity error per (v_r - v_d)."""
        return 1.0 / (1.0 + self.loop(f_hz))

    def complementary(self, f_hz: np.ndarray) -> np.ndarray:
        """T = L / (1 + L): v_m per injection (eq. 5)."""
        L = self.loop(f_hz)
        return L / (1.0 + L)

    # stability ----------------------------------------------------------------------------------
    def closed_loop(self) -> control.StateSpace:
        """Closed loop from the reference (m/s) to v_m (m/s), state space."""
        c = controller_ss(self._controller, self.fmt.sample_time_s)
        return control.feedback(self.plant_d * c, 1)

    def poles(self) -> np.ndarray:
        """Closed-loop poles in the z plane."""
        return np.linalg.eigvals(self.closed_loop().A)

    def spectral_radius(self) -> float:
        """Largest closed-loop pole magnitude (< 1 is stable)."""
        return float(np.max(np.abs(self.poles())))

    def is_stable(self) -> bool:
        return self.spectral_radius() < 1.0

    def margins(self, f_hz: np.ndarray | None = None) -> Margins:
        """Crossovers and margins on a dense log grid (default 1 Hz .. 0.45 x rate)."""
        if f_hz is None:
            f_hz = sweep_grid(self.fmt.loop_rate_hz)
        return margins_from_response(f_hz, self.loop(f_hz))


def sweep_grid(rate_hz: float, f_min_hz: float = 0.1, n: int = 6000) -> np.ndarray:
    """Dense log-spaced frequency grid up to 0.45 x the sample rate, Hz."""
    return np.geomspace(f_min_hz, 0.45 * rate_hz, n)


def weighted_sensitivity_peak(loop: DiscreteLoop, weight: control.LTI,
                              f_hz: np.ndarray | None = None) -> tuple[float, float]:
    """``max |W(j w) S(e^{j w T})|`` over a dense sweep, and the frequency of the peak (Hz).

    The weight is continuous (the specification is on the physical frequency axis); it is
    evaluated at ``s = j 2 pi f`` below Nyquist.
    """
    if f_hz is None:
        # DC too: there S = 1 (the plant's zero), and the supremum may sit there
        f_hz = np.concatenate([[0.0], sweep_grid(loop.fmt.loop_rate_hz)])
    w = np.squeeze(weight(2j * np.pi * f_hz))
    ws = np.abs(w * loop.sensitivity(f_hz))
    i = int(np.argmax(ws))
    return float(ws[i]), float(f_hz[i])
