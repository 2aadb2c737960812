"""Discretization of a continuous controller at the board's loop rate.

Method: Tustin (bilinear) with prewarping, applied pole by pole and zero by zero
(``scipy.signal.bilinear_zpk``), so that nothing passes through polynomial coefficients.

Why Tustin and not a direct discrete design: at 500 kHz the loop's crossover (hundreds of Hz
to a few kHz) sits 100-1000 times below the sample rate, so the bilinear frequency warping is
below 1e-4 in relative frequency there, and prewarping at the crossover removes it exactly where
the margins are decided. Tustin maps the stable left half plane onto the unit disk, so a stable
minimum-phase design stays so. What Tustin does not model -- the ZOH, the driver pole and the
computation delay -- is not hidden: the discrete loop of :mod:`design.loop` includes all three,
and every check of a discrete or quantized controller runs on that loop.

Why zpk: the controller's poles lie within about 1e-3 of z = 1 at this rate; a transfer-function
(polynomial) route would have to resolve coefficients of ``(z - 1)^n`` to 1e-12 and loses the
poles; the roots are mapped individually instead.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import control
import numpy as np
import scipy.signal as sig

from design.errors import DesignError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DiscreteController:
    """A controller ``C_phys(z)`` (V per m/s) at the board's loop rate, as zeros, poles, gain.

    Attributes
    ----------
    zeros, poles : ndarray of complex
        In the z plane.
    gain : float
        zpk gain (scipy's convention).
    rate_hz : float
        Sample rate, Hz.
    prewarp_hz : float or None
        Frequency where the continuous and discrete responses agree exactly.
    """

    zeros: np.ndarray
    poles: np.ndarray
    gain: float
    rate_hz: float
    prewarp_hz: float | None = None

    def sos(self) -> np.ndarray:
        """Float second-order sections (scipy layout)."""
        return sig.zpk2sos(self.zeros, self.poles, self.gain, pairing="nearest")

    def tf(self) -> control.TransferFunction:
        """As a python-control discrete transfer function (for small checks only: the
        polynomial form loses accuracy for poles near z = 1)."""
        num, den = sig.zpk2tf(self.zeros, self.poles, self.gain)
        return control.tf(np.real(num), np.real(den), 1.0 / self.rate_hz)

    def freqresp(self, f_hz: np.ndarray) -> np.ndarray:
        """Complex response at ``f_hz`` (Hz), evaluated from the roots."""
        z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) / self.rate_hz)
        return zpk_response(self.zeros, self.poles, self.gain, z)


def zpk_response(zeros: np.ndarray, poles: np.ndarray, gain: float,
                 x: np.ndarray) -> np.ndarray:
    """Evaluate ``gain * prod(x - z_i) / prod(x - p_i)`` at the points ``x``."""
    x = np.asarray(x, dtype=complex)
    num = np.ones_like(x)
    for zi in np.atleast_1d(zeros):
        num = num * (x - zi)
    den = np.ones_like(x)
    for pi in np.atleast_1d(poles):
        den = den * (x - pi)
    return gain * num / den


def _conjugate_symmetric(roots: np.ndarray, tol: float = 1e-8) -> np.ndarray:
    """The roots of a real polynomial, made exactly conjugate-symmetric.

    Numerical eigenvalue and zero solvers return pairs that are conjugate only to rounding
    (and, for a nearly defective matrix, not even to 1e-10); each root with a visible imaginary
    part is matched with the nearest conjugate of another one and both are replaced by their
    mean, the near-real ones are made real."""
    r = np.asarray(roots, dtype=complex).copy()
    scale = np.maximum(np.abs(r), 1.0)
    real = np.abs(r.imag) <= tol * scale
    out = list(r[real].real.astype(complex))
    rest = list(r[~real])
    while rest:
        a = rest.pop(0)
        if not rest:
            out.append(complex(a.real, 0.0))
            break
        j = int(np.argmin([abs(b - np.conj(a)) for b in rest]))
        b = rest.pop(j)
        m = 0.5 * (a + np.conj(b))
        out.extend([m, np.conj(m)])
    return np.asarray(out, dtype=complex)


def continuous_zpk(system: control.LTI) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles and zpk gain of a continuous SISO system, via its state space (better
    conditioned than polynomial roots for high-gain, wide-band controllers)."""
    if not system.isctime():
        raise DesignError("expected a continuous-time controller")
    if system.ninputs != 1 or system.noutputs != 1:
        raise DesignError("expected a SISO controller")
    ss = control.ss(system)
    ss = control.minreal(ss, verbose=False) if ss.nstates else ss
    p = np.linalg.eigvals(ss.A) if ss.nstates else np.zeros(0)
    z = control.zeros(ss) if ss.nstates else np.zeros(0)
    z = np.asarray(z, dtype=complex)
    z = z[np.isfinite(z)]
    # a zero a million times beyond every pole is the numerical image of a vanishing leading
    # coefficient (relative degree one more), not a dynamic of the controller
    far = 1e6 * max(1.0, float(np.max(np.abs(p)))) if p.size else np.inf
    z = _conjugate_symmetric(z[np.abs(z) < far])
    p = _conjugate_symmetric(np.asarray(p, dtype=complex))
    # gain: match the response at a frequency away from all roots
    s0 = 1j * (1.0 + float(np.max(np.abs(np.concatenate([p, z, [1.0]])))))
    h = complex(np.squeeze(ss(s0)))
    k = h / zpk_response(z, p, 1.0, np.array([s0]))[0]
    if abs(k.imag) > 1e-6 * abs(k):
        raise DesignError("controller gain is not real: roots are not in conjugate pairs")
    return z, p, float(k.real)


def tustin(controller: control.LTI, rate_hz: float,
           prewarp_hz: float | None = None) -> DiscreteController:
    """Discretize a continuous controller with the bilinear transform, root by root.

    Parameters
    ----------
    controller : control.LTI
        Continuous SISO controller, V per m/s.
    rate_hz : float
        The board's loop rate, Hz.
    prewarp_hz : float, optional
        Match the continuous response exactly at this frequency (use the crossover);
        ``None`` is plain Tustin.

    Returns
    -------
    DiscreteController
    """
    if not rate_hz > 0:
        raise DesignError(f"loop rate must be > 0 Hz, got {rate_hz!r}")
    z, p, k = continuous_zpk(controller)
    if np.any(p.real >= 0):
        log.warning("controller has poles with Re >= 0; Tustin keeps them unstable")
    fs = rate_hz
    if prewarp_hz is not None:
        if not 0 < prewarp_hz < rate_hz / 2:
            raise DesignError(f"prewarp frequency {prewarp_hz} Hz is not inside (0, Nyquist)")
        w0 = 2 * math.pi * prewarp_hz
        fs = w0 / (2.0 * math.tan(w0 / (2.0 * rate_hz)))
    zd, pd, kd = sig.bilinear_zpk(z, p, k, fs)
    return DiscreteController(np.asarray(zd, dtype=complex), np.asarray(pd, dtype=complex),
                              float(np.real(kd)), float(rate_hz), prewarp_hz)
