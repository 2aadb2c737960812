"""Signal helpers shared by the emulator tests (independent of the code under test)."""

from __future__ import annotations

import control
import numpy as np


def phasor(x: np.ndarray, freq_hz: float, rate_hz: float) -> complex:
    """Complex amplitude ``A e^{j phi}`` of ``A cos(2 pi f t + phi)`` in ``x`` (t = n / rate),
    by a single-bin DFT of the mean-free signal; exact for whole periods."""
    n = np.arange(x.size)
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    return complex(2.0 * np.mean(x * np.exp(-2j * np.pi * freq_hz * n / rate_hz)))


def db(x: complex | np.ndarray) -> float | np.ndarray:
    return 20.0 * np.log10(np.abs(x))


def phase_deg_diff(a: complex, b: complex) -> float:
    """Signed phase difference angle(a / b) in degrees, wrapped to (-180, 180]."""
    return float(np.degrees(np.angle(a / b)))


def true_loop(sc, controller_tf, sled: bool = False):
    """L(z) = C(z) z^-d G(z): G the ZOH discretization (python-control) of K_v V_f P_f with
    the scenario's TRUE actuator, z^-d the computation delay.

    ``sled=True``: the seek-mode actuator with lens-shift compensation, the sled following the
    lens shift q_r with rate r = 1/tau (dq_r/dt = w - r q_r, dw/dt = i - alpha (w - r q_r)
    - beta q_r), whose velocity response is k (s + r) / (s^2 + (alpha + r) s + beta)."""
    a = sc.actuator
    wc = 2 * np.pi * sc.driver.cutoff_hz
    tau_ms = sc.seek.sled_time_constant_ms
    r = 1e3 / tau_ms if sled and tau_ms > 0 else 0.0
    act = control.tf([a.k, a.k * r], [1, a.alpha + r, a.beta])
    plant = act * control.tf([sc.driver.kv * wc], [1, wc])
    g = control.c2d(plant, sc.tick_s, "zoh")
    delay = control.tf([1], [1] + [0] * sc.dsp.delay_ticks, sc.tick_s)
    return controller_tf * g * delay
