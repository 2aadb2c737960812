"""Velocity disturbance estimation, the paper's eq. (4) and Fig. 5, in the time domain.

    v_d_hat[n] = v_m[n] - K_c * (K_v P_fn * u_f)[n] ,   then the DC bias removed

``K_v P_fn`` is the nominal plant from the driver input (V) to the actuator velocity (m/s),
discretized at the capture rate:

* full-rate captures (one sample per loop tick): u_f is the DAC voltage held over each tick,
  sampled by its ADC; the ZOH discretization is then exact (``hold="zoh"``);
* decimated captures: u_f is only known every M ticks, in between it varies; a first-order
  (triangle) hold interpolates it (``hold="foh"``), exact for piecewise-linear inputs and
  accurate to O((f T)^2) for the loop's frequencies.

The driver: the paper approximates it by its DC gain K_v (its 50 kHz corner is far above the
disturbance band). Pass ``Plant.tf(driver=True)`` to include the corner (our default in the
pipeline; it costs nothing and removes a 0.14 deg error at 120 Hz) or ``driver=False`` for the
paper's approximation.

The plant's initial state at the capture's first sample is unknown; its response decays with
the actuator's time constant, so the first ``settle_s`` (default: 5 time constants of the
slowest plant pole) are discarded.

Spectrum: one-sided amplitude spectrum with a Hann window, scaled so that a sinusoid of
amplitude A (m/s) reads A at its bin (``|X_k| * 2 / sum(w)``). The analysis window is a whole
number of disk rotations, so every rotation harmonic falls on a bin. Harmonics are picked by
least squares at the exact rotation frequency (DC and all harmonics fitted jointly over the
same whole-rotation window: leakage-free) and returned as amplitude (m/s) and phase (rad) of
``A cos(2 pi f t + phase)``, ``t = 0`` at the first sample of the capture.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import control
import numpy as np
from scipy.signal import lfilter

from design.errors import DesignError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Harmonics:
    """Rotation harmonics of a signal.

    Attributes
    ----------
    order : ndarray of int
        1, 2, ... (multiples of the rotation frequency).
    frequency_hz : ndarray
    amplitude_m_s : ndarray
    phase_rad : ndarray
        Of ``A cos(2 pi f t + phase)``, t = 0 at the first sample of the capture.
    """

    order: np.ndarray
    frequency_hz: np.ndarray
    amplitude_m_s: np.ndarray
    phase_rad: np.ndarray


@dataclass(frozen=True)
class DisturbanceEstimate:
    """The estimated velocity disturbance of one capture.

    Attributes
    ----------
    rate_hz : float
        Sample rate of the capture.
    vd_hat_m_s : ndarray
        ``v_d_hat`` over the analysis window, DC removed, m/s.
    bias_m_s : float
        The DC value removed, m/s.
    freq_hz, amplitude_m_s : ndarray
        One-sided amplitude spectrum (Hann window, sinusoid amplitude scaling) of the window.
    harmonics : Harmonics
        The rotation harmonics.
    rotation_hz : float
    k_c : float
        The compensated gain used.
    window_start : int
        Index of the window's first sample in the capture.
    """

    rate_hz: float
    vd_hat_m_s: np.ndarray
    bias_m_s: float
    freq_hz: np.ndarray
    amplitude_m_s: np.ndarray
    harmonics: Harmonics
    rotation_hz: float
    k_c: float
    window_start: int


def fit_sinusoids(x: np.ndarray, rate_hz: float, freqs_hz: np.ndarray,
                  t0_index: int = 0) -> tuple[np.ndarray, float]:
    """Least-squares fit of DC plus ``A cos(2 pi f t + phi)`` at each frequency.

    Over a window holding a whole number of periods of every frequency this is exactly
    synchronous demodulation; otherwise it still separates the listed components.

    Parameters
    ----------
    x : ndarray
        Signal over the window.
    rate_hz : float
    freqs_hz : ndarray
        Frequencies to fit, Hz (distinct, > 0, below Nyquist).
    t0_index : int
        Sample index of ``x[0]`` in the capture (phases refer to the capture's first sample).

    Returns
    -------
    phasors : ndarray of complex
        ``A e^{j phi}`` per frequency.
    dc : float
    """
    freqs = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
    if np.any(freqs <= 0) or np.any(freqs >= rate_hz / 2):
        raise DesignError("fit frequencies must lie in (0, Nyquist)")
    n = x.shape[0]
    t = (t0_index + np.arange(n)) / rate_hz
    cols = [np.ones(n)]
    for f in freqs:
        cols += [np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)]
    a = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(a, x, rcond=None)
    c, s = coef[1::2], coef[2::2]
    # A cos(wt + phi) = A cos(phi) cos(wt) - A sin(phi) sin(wt)
    return c - 1j * s, float(coef[0])


def amplitude_spectrum(x: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Hann-windowed amplitude spectrum (a sinusoid of amplitude A reads A).

    Returns
    -------
    freq_hz, amplitude : ndarray
    """
    n = x.shape[0]
    w = np.hanning(n)
    spec = np.fft.rfft((x - np.mean(x)) * w)
    return np.fft.rfftfreq(n, 1.0 / rate_hz), 2.0 * np.abs(spec) / np.sum(w)


def whole_rotation_window(n_samples: int, start: int, rate_hz: float,
                          rotation_hz: float) -> tuple[int, int]:
    """The longest window ending at the last sample, starting at or after ``start``, that holds
    a whole number of rotations (to the nearest sample). Returns ``(first, length)``."""
    per_rot = rate_hz / rotation_hz
    n_rot = int(np.floor((n_samples - start) / per_rot))
    if n_rot < 1:
        raise DesignError(
            f"capture too short: {n_samples - start} samples after settling, one rotation "
            f"needs {per_rot:.0f}")
    length = int(round(n_rot * per_rot))
    return n_samples - length, length


def settle_time_s(plant: control.LTI, time_constants: float = 5.0) -> float:
    """``time_constants`` times the slowest time constant of the plant's poles, s."""
    p = np.asarray(control.poles(plant))
    slow = np.min(np.abs(p.real[p.real < 0])) if np.any(p.real < 0) else 0.0
    if slow == 0.0:
        raise DesignError("plant has no stable pole; cannot bound its transient")
    return time_constants / slow


def nominal_velocity(uf_v: np.ndarray, rate_hz: float, plant: control.LTI,
                     hold: str = "zoh") -> np.ndarray:
    """``(K_v P_fn * u_f)[n]``: the nominal actuator velocity driven by the captured u_f, m/s.

    ``hold="zoh"``: u_f[n] is the value held over [t_n, t_n+1) (full-rate capture, exact).
    ``hold="foh"``: u_f is interpolated linearly between samples (decimated capture).
    """
    if hold not in ("zoh", "foh"):
        raise DesignError(f"hold must be 'zoh' or 'foh', got {hold!r}")
    g = control.c2d(control.ss(plant), 1.0 / rate_hz, method=hold)
    return simulate_discrete(g, np.asarray(uf_v, dtype=float))


def simulate_discrete(g: control.StateSpace, u: np.ndarray) -> np.ndarray:
    """Response of a discrete SISO state space from zero state, mode by mode.

    ``x[n+1] = A x[n] + B u[n]``, ``y[n] = C x[n] + D u[n]``; A is diagonalized and each mode
    runs as a first-order recursion (``scipy.signal.lfilter``), which is exact and fast.
    """
    lam, vec = np.linalg.eig(g.A)
    b = np.linalg.solve(vec, g.B).ravel()
    c = (g.C @ vec).ravel()
    y = np.full(u.shape, float(g.D[0, 0])) * u
    for li, bi, ci in zip(lam, b, c, strict=True):
        y = y + np.real(ci * bi * lfilter([0.0, 1.0], [1.0, -li], u.astype(complex)))
    return y


def estimate_disturbance(vm_m_s: np.ndarray, uf_v: np.ndarray, rate_hz: float,
                         plant: control.LTI, rotation_hz: float, k_c: float = 1.0,
                         n_harmonics: int = 8, loop_rate_hz: float | None = None,
                         settle_s: float | None = None) -> DisturbanceEstimate:
    """Estimate the velocity disturbance of one capture (eq. 4).

    Parameters
    ----------
    vm_m_s : ndarray
        Measured velocity v_m, m/s (from the ADC codes and their LSB).
    uf_v : ndarray
        Controller output u_f as captured by its ADC, V.
    rate_hz : float
        Capture sample rate, Hz.
    plant : control.LTI
        Nominal ``K_v P_fn`` (V -> m/s), continuous.
    rotation_hz : float
        Disk rotation frequency, Hz (rpm / 60).
    k_c : float
        Compensated gain from the loop gain adjustment (1/K_delta); 1 is the uncompensated
        estimate.
    n_harmonics : int
        Rotation harmonics to pick.
    loop_rate_hz : float, optional
        The board's loop rate; a capture slower than it is treated as decimated (``foh``).
    settle_s : float, optional
        Initial samples to discard, s (default :func:`settle_time_s`).

    Returns
    -------
    DisturbanceEstimate
    """
    vm = np.asarray(vm_m_s, dtype=float)
    uf = np.asarray(uf_v, dtype=float)
    if vm.shape != uf.shape or vm.ndim != 1:
        raise DesignError(f"v_m and u_f must be 1-D of equal length, got {vm.shape} and "
                          f"{uf.shape}")
    if not k_c > 0:
        raise DesignError(f"compensated gain K_c must be > 0, got {k_c!r}")
    if not rotation_hz > 0:
        raise DesignError(f"rotation frequency must be > 0 Hz, got {rotation_hz!r}")
    n_h = int(min(n_harmonics, np.floor((rate_hz / 2 - 1e-9) / rotation_hz)))
    if n_h < 1:
        raise DesignError("no rotation harmonic below the capture's Nyquist frequency")
    decimated = loop_rate_hz is not None and rate_hz < 0.999 * loop_rate_hz
    hold = "foh" if decimated else "zoh"
    if settle_s is None:
        settle_s = settle_time_s(plant)
    start, length = whole_rotation_window(vm.shape[0], int(np.ceil(settle_s * rate_hz)),
                                          rate_hz, rotation_hz)
    vd_hat = vm - k_c * nominal_velocity(uf, rate_hz, plant, hold=hold)
    win = vd_hat[start:start + length]
    orders = np.arange(1, n_h + 1)
    ph, dc = fit_sinusoids(win, rate_hz, orders * rotation_hz, t0_index=start)
    freq, amp = amplitude_spectrum(win, rate_hz)
    log.debug("estimate: %d samples from %d (%s), K_c %.4f, bias %.3g m/s", length, start,
              hold, k_c, dc)
    return DisturbanceEstimate(
        rate_hz=float(rate_hz), vd_hat_m_s=win - dc, bias_m_s=dc, freq_hz=freq,
        amplitude_m_s=amp,
        harmonics=Harmonics(orders, orders * rotation_hz, np.abs(ph), np.angle(ph)),
        rotation_hz=float(rotation_hz), k_c=float(k_c), window_start=start)


@dataclass(frozen=True)
class DisturbanceAverage:
    """Estimates of several disks and captures at one speed, averaged.

    Attributes
    ----------
    rotation_hz : float
    frequency_hz : ndarray
        Harmonic frequencies.
    amplitude_m_s, amplitude_std_m_s, amplitude_max_m_s : ndarray
        Mean, sample standard deviation (0 for one estimate) and maximum of each harmonic's
        amplitude over the estimates. (Phases differ from disk to disk and are not averaged.)
    freq_hz, spectrum_m_s, spectrum_max_m_s : ndarray
        Mean and maximum amplitude spectrum on the first estimate's frequency grid.
    count : int
    """

    rotation_hz: float
    frequency_hz: np.ndarray
    amplitude_m_s: np.ndarray
    amplitude_std_m_s: np.ndarray
    amplitude_max_m_s: np.ndarray
    freq_hz: np.ndarray
    spectrum_m_s: np.ndarray
    spectrum_max_m_s: np.ndarray
    count: int
    extra: dict = field(default_factory=dict)

    @property
    def spread(self) -> np.ndarray:
        """Relative spread (std / mean) of each harmonic amplitude."""
        return self.amplitude_std_m_s / self.amplitude_m_s


def average_estimates(estimates: list[DisturbanceEstimate]) -> DisturbanceAverage:
    """Average estimates of several disks (and captures) of the same kind at one speed.

    Raises
    ------
    DesignError
        If the list is empty or the estimates are at different speeds or harmonic counts.
    """
    if not estimates:
        raise DesignError("no disturbance estimates to average")
    rot = estimates[0].rotation_hz
    n_h = len(estimates[0].harmonics.order)
    for e in estimates:
        if abs(e.rotation_hz - rot) > 1e-6 * rot:
            raise DesignError(f"estimates at different speeds: {e.rotation_hz:.3f} Hz and "
                              f"{rot:.3f} Hz rotation; average per speed")
        if len(e.harmonics.order) != n_h:
            raise DesignError("estimates have different numbers of harmonics")
    amps = np.array([e.harmonics.amplitude_m_s for e in estimates])
    f0 = estimates[0].freq_hz
    specs = np.array([np.interp(f0, e.freq_hz, e.amplitude_m_s) for e in estimates])
    std = amps.std(axis=0, ddof=1) if len(estimates) > 1 else np.zeros(n_h)
    return DisturbanceAverage(
        rotation_hz=rot, frequency_hz=estimates[0].harmonics.frequency_hz.copy(),
        amplitude_m_s=amps.mean(axis=0), amplitude_std_m_s=std, amplitude_max_m_s=amps.max(0),
        freq_hz=f0, spectrum_m_s=specs.mean(axis=0), spectrum_max_m_s=specs.max(axis=0),
        count=len(estimates))
