"""The fine actuator, its driver, and the uncertainty set the design must cover.

The paper's model (eq. 1) of the fine actuator, from coil current to actuator velocity, is

    P_f(s) = k s / (s^2 + alpha s + beta)            [(m/s)/A]

with each coefficient known only to an interval around its nominal value (eq. 14 gives the
nominal DVD actuator). The driver is a voltage-to-current amplifier of DC gain K_v [A/V] with a
first-order low-pass far above the loop bandwidth. The loop the design closes is
``L = C K_v P_f`` with ``e = v_r - v_m`` and ``u_f = C e`` (docs/dsp_format.md).

Three views of the uncertain plant are provided:

* :meth:`Plant.vertices` -- the 8 corners of the coefficient box, for checks;
* :meth:`Plant.samples` -- uniform random members of the box, for checks;
* :meth:`Plant.norm_bounded` -- the form of eq. (8) in velocity coordinates, each coefficient's
  perturbation split evenly between its input and output map (:class:`NormBounded`), with
  ``D = diag(dk, dalpha, dbeta)``, ``|d_i| <= 1``, which the LMI synthesis uses.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import control
import numpy as np

from design.errors import DesignError

__all__ = ["Actuator", "Bounds", "Plant", "NormBounded"]


def _check_finite(name: str, value: float, positive: bool) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise DesignError(f"{name} must be finite, got {value!r}")
    if positive and value <= 0.0:
        raise DesignError(f"{name} must be > 0, got {value!r}")
    if not positive and value < 0.0:
        raise DesignError(f"{name} must be >= 0, got {value!r}")
    return value


@dataclass(frozen=True)
class Actuator:
    """Second-order fine actuator ``P(s) = k s / (s^2 + alpha s + beta)`` in (m/s)/A.

    Parameters
    ----------
    k : float
        Gain coefficient [m/(s^2 A)]; the DC sensitivity of position is ``k / beta`` m/A.
    alpha : float
        Damping coefficient [1/s] (``2 zeta omega_n``).
    beta : float
        Stiffness coefficient [1/s^2] (``omega_n^2``).
    """

    k: float
    alpha: float
    beta: float

    def __post_init__(self) -> None:
        for name in ("k", "alpha", "beta"):
            object.__setattr__(self, name, _check_finite(f"actuator {name}", getattr(self, name),
                                                         positive=True))

    @property
    def resonance_hz(self) -> float:
        """Undamped natural frequency ``sqrt(beta) / (2 pi)`` [Hz]."""
        return math.sqrt(self.beta) / (2.0 * math.pi)

    @property
    def damping(self) -> float:
        """Damping ratio ``alpha / (2 sqrt(beta))`` [-]."""
        return self.alpha / (2.0 * math.sqrt(self.beta))

    def tf(self) -> control.TransferFunction:
        """The actuator as a python-control transfer function, current [A] to velocity [m/s]."""
        return control.tf([self.k, 0.0], [1.0, self.alpha, self.beta])

    def freqresp(self, f_hz: np.ndarray) -> np.ndarray:
        """Complex frequency response ``P(j 2 pi f)`` [(m/s)/A] at frequencies ``f_hz`` [Hz]."""
        s = 2j * np.pi * np.asarray(f_hz, dtype=float)
        return self.k * s / (s * s + self.alpha * s + self.beta)

    def scaled(self, gain: float) -> Actuator:
        """The same actuator with its gain coefficient ``k`` multiplied by ``gain``."""
        return Actuator(self.k * gain, self.alpha, self.beta)


@dataclass(frozen=True)
class NormBounded:
    """Norm-bounded uncertain realization of the actuator (the paper's eq. 8), velocity form.

    States ``x = [v, w0 * integral(v)]`` with ``w0 = sqrt(beta_n)`` [rad/s], input the coil
    current ``i = K_v u`` [A], output the velocity ``v`` [m/s]:

        v'  = -alpha v - (beta / w0) x2 + k i
        x2' = w0 v

    The velocity is a state, so each coefficient enters in one place of ``[A, B]``: ``k``
    multiplies the input, ``alpha`` the velocity, ``beta`` (through the integral of the
    velocity) the second state. The deviation ``delta_c`` in ``[-1, 1]`` of coefficient ``c``
    adds the rank-one term ``delta_c * m_c * col_c row_c`` to ``[A, B]``, with

    =====  ==============  ======================  =================
    c      m_c             col_c (state eq.)       row_c (on [x, i])
    =====  ==============  ======================  =================
    k      bound k         +[1, 0]                 [0, 0, 1]
    alpha  bound alpha     -[1, 0]                 [1, 0, 0]
    beta   bound beta / w0 -[1, 0]                 [0, 1, 0]
    =====  ==============  ======================  =================

    With ``w0 = sqrt(beta_n)`` the three products are of one size (57.4, 42 and 42.3 for the
    paper's drive). In eq. (8)'s notation ``p = D q``, ``q = E x + F i`` and the state equation
    gains ``H p``; each product is split *evenly* between its ``H`` column and its ``E, F`` row
    (:meth:`split`): ``|H_c| = |[E_c, F_c]| = sqrt(m_c)`` in the coordinates the split is made
    in. The synthesis makes the split again in its own scaled coordinates, so that every
    uncertainty channel it hands the solver has comparable input and output magnitudes.

    Attributes
    ----------
    A : ndarray (2, 2)   nominal state matrix [1/s].
    B : ndarray (2, 1)   input map of the current [per A].
    C : ndarray (1, 2)   output map to the velocity.
    magnitudes : ndarray (3,)      ``m_c``.
    columns : ndarray (2, 3)       ``col_c``.
    rows : ndarray (3, 3)          ``row_c`` over ``[x1, x2, i]``.
    kv : float           driver DC gain [A/V]; the controller output enters as ``i = kv u_f``.
    names : tuple of str ``("k", "alpha", "beta")``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    magnitudes: np.ndarray
    columns: np.ndarray
    rows: np.ndarray
    kv: float
    names: tuple[str, ...] = ("k", "alpha", "beta")

    def split(self, state_scale: np.ndarray | None = None, time_scale: float = 1.0,
              input_gain: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(H, E, F)`` with each product split evenly in scaled coordinates.

        Parameters
        ----------
        state_scale : ndarray (2,), optional
            ``x = diag(state_scale) x_s``.
        time_scale : float
            Time unit ``1 / time_scale`` [s]; the state derivative is divided by it.
        input_gain : float
            The input the split is made for is ``u = i / input_gain`` (``kv`` for the driver
            voltage); 1 for the current.

        Returns
        -------
        H : ndarray (2, 3), E : ndarray (3, 2), F : ndarray (3, 1)
            In the scaled coordinates: ``x_s' = ... + H p``, ``q = E x_s + F u``.
        """
        d = np.ones(2) if state_scale is None else np.asarray(state_scale, dtype=float)
        col = self.columns / d[:, None] / time_scale
        row = np.hstack([self.rows[:, :2] * d[None, :], self.rows[:, 2:] * input_gain])
        H = np.zeros((2, 3))
        EF = np.zeros((3, 3))
        for c in range(3):
            m = float(self.magnitudes[c])
            if m == 0.0:
                continue
            nc, nr = np.linalg.norm(col[:, c]), np.linalg.norm(row[c])
            s = np.sqrt(nr / nc)  # |s col| = |row / s|
            H[:, c] = np.sqrt(m) * s * col[:, c]
            EF[c] = np.sqrt(m) * row[c] / s
        return H, EF[:, :2], EF[:, 2:]

    def system(self, delta: np.ndarray | None = None) -> control.StateSpace:
        """``K_v P`` (V to m/s) at the normalized deviation ``delta`` (3-vector or 3x3 matrix).

        ``delta=None`` is the nominal plant. A 3-vector means ``D = diag(delta)``; a full
        matrix (``||D|| <= 1``) is allowed too, as eq. (8) is.
        """
        if delta is None:
            D = np.zeros((3, 3))
        else:
            D = np.asarray(delta, dtype=float)
            if D.shape == (3,):
                D = np.diag(D)
            if D.shape != (3, 3):
                raise DesignError(f"delta must be a 3-vector or 3x3 matrix, got shape {D.shape}")
        H, E, F = self.split()
        A = self.A + H @ D @ E
        B = self.B + H @ D @ F
        return control.ss(A, B * self.kv, self.C, np.zeros((1, 1)))


@dataclass(frozen=True)
class Plant:
    """What the designer believes about the loop's plant: nominal actuator, box, driver.

    Parameters
    ----------
    nominal : Actuator
        The nominal actuator (the paper's eq. 14 by default).
    bounds : Actuator-like
        Absolute bounds ``|dk| <= bounds.k``, ``|dalpha| <= bounds.alpha``,
        ``|dbeta| <= bounds.beta`` (same units as the coefficients). Zero bounds are allowed
        (no uncertainty in that coefficient); every corner of the box must stay a positive
        (stable) actuator.
    kv : float
        Driver DC gain [A/V].
    driver_cutoff_hz : float or None
        First-order low-pass corner of the driver [Hz]; ``None`` ignores it.
    """

    nominal: Actuator
    bounds: Bounds
    kv: float
    driver_cutoff_hz: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.nominal, Actuator):
            raise DesignError("plant nominal must be an Actuator")
        if isinstance(self.bounds, Actuator):
            object.__setattr__(self, "bounds",
                               Bounds(self.bounds.k, self.bounds.alpha, self.bounds.beta))
        if not isinstance(self.bounds, Bounds):
            raise DesignError("plant bounds must be Bounds (or an Actuator holding the bounds)")
        object.__setattr__(self, "kv", _check_finite("kv", self.kv, positive=True))
        if self.driver_cutoff_hz is not None:
            object.__setattr__(self, "driver_cutoff_hz",
                               _check_finite("driver_cutoff_hz", self.driver_cutoff_hz, True))
        for name in ("k", "alpha", "beta"):
            low = getattr(self.nominal, name) - getattr(self.bounds, name)
            if low <= 0.0:
                raise DesignError(
                    f"uncertainty bound on {name} ({getattr(self.bounds, name)}) reaches or "
                    f"exceeds the nominal value ({getattr(self.nominal, name)}): the box must "
                    "hold only positive coefficients")

    # -- members of the uncertainty set ---------------------------------------------------------

    def actuator(self, delta: np.ndarray | tuple[float, float, float]) -> Actuator:
        """The actuator at normalized deviation ``delta = (dk, dalpha, dbeta)``, each in [-1, 1]."""
        d = np.asarray(delta, dtype=float)
        if d.shape != (3,) or np.any(np.abs(d) > 1.0 + 1e-12):
            raise DesignError(f"delta must be 3 values in [-1, 1], got {delta!r}")
        n, b = self.nominal, self.bounds
        return Actuator(n.k + b.k * d[0], n.alpha + b.alpha * d[1], n.beta + b.beta * d[2])

    def vertices(self) -> list[Actuator]:
        """The 8 corners of the coefficient box (order: dk, dalpha, dbeta each -1 then +1)."""
        return [self.actuator(d) for d in itertools.product((-1.0, 1.0), repeat=3)]

    def samples(self, n: int, seed: int = 0) -> list[Actuator]:
        """``n`` actuators drawn uniformly from the coefficient box (reproducible by ``seed``)."""
        if n < 0:
            raise DesignError(f"number of samples must be >= 0, got {n}")
        rng = np.random.default_rng(seed)
        return [self.actuator(d) for d in rng.uniform(-1.0, 1.0, size=(n, 3))]

    def scaled(self, k_c: float) -> Plant:
        """The plant after gain adjustment: nominal ``k`` (and its bound) multiplied by ``k_c``.

        The relative uncertainty of ``k`` is kept; ``alpha`` and ``beta`` are unchanged.
        """
        k_c = _check_finite("k_c", k_c, positive=True)
        return Plant(self.nominal.scaled(k_c), Bounds(self.bounds.k * k_c, self.bounds.alpha,
                                                      self.bounds.beta),
                     self.kv, self.driver_cutoff_hz)

    # -- transfer functions ---------------------------------------------------------------------

    def driver_tf(self) -> control.TransferFunction:
        """The driver, voltage [V] to current [A]: ``K_v`` times its low-pass if one is set."""
        if self.driver_cutoff_hz is None:
            return control.tf([self.kv], [1.0])
        wc = 2.0 * math.pi * self.driver_cutoff_hz
        return control.tf([self.kv * wc], [1.0, wc])

    def tf(self, actuator: Actuator | None = None, driver: bool = False
           ) -> control.TransferFunction:
        """``K_v P`` from driver input voltage [V] to actuator velocity [m/s].

        Parameters
        ----------
        actuator : Actuator, optional
            A member of the uncertainty set; the nominal actuator by default.
        driver : bool
            Include the driver's low-pass (if ``driver_cutoff_hz`` is set); otherwise the
            driver is its DC gain ``K_v`` as in the paper.
        """
        act = self.nominal if actuator is None else actuator
        drv = self.driver_tf() if driver else control.tf([self.kv], [1.0])
        return drv * act.tf()

    def freqresp(self, f_hz: np.ndarray, actuator: Actuator | None = None,
                 driver: bool = False) -> np.ndarray:
        """Complex response of :meth:`tf` at ``f_hz`` [Hz] (V to m/s), evaluated directly."""
        f = np.asarray(f_hz, dtype=float)
        act = self.nominal if actuator is None else actuator
        resp = self.kv * act.freqresp(f)
        if driver and self.driver_cutoff_hz is not None:
            resp = resp / (1.0 + 1j * f / self.driver_cutoff_hz)
        return resp

    def norm_bounded(self) -> NormBounded:
        """The velocity-form norm-bounded realization (see :class:`NormBounded`); driver K_v."""
        n, b = self.nominal, self.bounds
        w0 = math.sqrt(n.beta)
        A = np.array([[-n.alpha, -n.beta / w0], [w0, 0.0]])
        B = np.array([[n.k], [0.0]])
        C = np.array([[1.0, 0.0]])
        magnitudes = np.array([b.k, b.alpha, b.beta / w0])
        columns = np.array([[1.0, -1.0, -1.0], [0.0, 0.0, 0.0]])
        rows = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return NormBounded(A, B, C, magnitudes, columns, rows, self.kv)


@dataclass(frozen=True)
class Bounds:
    """Absolute bounds on the actuator coefficients (same units as :class:`Actuator`'s)."""

    k: float
    alpha: float
    beta: float

    def __post_init__(self) -> None:
        for name in ("k", "alpha", "beta"):
            object.__setattr__(self, name, _check_finite(f"uncertainty bound {name}",
                                                         getattr(self, name), positive=False))

    @classmethod
    def relative(cls, nominal: Actuator, fraction: float) -> Bounds:
        """Bounds of ``fraction`` (e.g. 0.1 for 10 %) of each nominal coefficient."""
        return cls(nominal.k * fraction, nominal.alpha * fraction, nominal.beta * fraction)
