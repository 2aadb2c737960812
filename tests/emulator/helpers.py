"""Signal helpers shared by the emulator tests (independent of the code under test)."""

from __future__ import annotations

import numpy as np


def phasor(x: np.ndarray, freq_hz: float, rate_hz: float) -> complex:
    """Complex amplitude ``A e^{j phi}`` of ``A cos(2 pi f t + phi)`` in ``x`` (t = n / rate),
    by a single-bin DFT after removing a linear trend; exact for whole periods."""
    n = np.arange(x.size)
    x = np.asarray(x, dtype=float)
    x = x - np.polyval(np.polyfit(n, x, 1), n)
    return complex(2.0 * np.mean(x * np.exp(-2j * np.pi * freq_hz * n / rate_hz)))


def db(x: complex | np.ndarray) -> float | np.ndarray:
    return 20.0 * np.log10(np.abs(x))


def phase_deg_diff(a: complex, b: complex) -> float:
    """Signed phase difference angle(a / b) in degrees, wrapped to (-180, 180]."""
    return float(np.degrees(np.angle(a / b)))
