"""Minimum open-loop gain, the paper's eq. (7).

    L_min(w) = |V_r(jw) - V_d_hat(jw)| / v_emx

V_r (the seek reference) and V_d_hat (the disk's disturbance) come from unrelated signals: the
seek can start at any disk angle, so their relative phase at any frequency is arbitrary. The
worst case over that phase is ``|V_r| + |V_d_hat|`` (triangle inequality, reached when they are
in antiphase), and that is what is used here: a bound that holds for every seek start, where
the paper's difference holds for one.

Both magnitudes are in the same convention: the amplitude (m/s) of a sinusoid over the
analysis window of the disturbance estimate. The disturbance is periodic and that is its true
amplitude; the reference is a transient, and its "amplitude" ``2 |V_r(f)| / T_w`` over the
window ``T_w`` is a heuristic (it falls as the window grows). By default the pipeline evaluates
L_min at the rotation harmonics, where the disturbance dominates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.errors import DesignError


@dataclass(frozen=True)
class LoopGainRequirement:
    """L_min at a set of frequencies.

    Attributes
    ----------
    freq_hz : ndarray
    l_min : ndarray
        Required open-loop gain magnitude, dimensionless.
    vd_m_s, vr_m_s : ndarray
        The disturbance and reference amplitudes combined (m/s).
    v_emx_m_s : float
        The design limit of the velocity error.
    """

    freq_hz: np.ndarray
    l_min: np.ndarray
    vd_m_s: np.ndarray
    vr_m_s: np.ndarray
    v_emx_m_s: float

    def mattering(self, floor: float = 0.5) -> LoopGainRequirement:
        """The points where L_min >= ``floor``: below it any sane loop (|S| <= 1/floor) already
        meets the error limit, so a weight need not cover them."""
        keep = self.l_min >= floor
        return LoopGainRequirement(self.freq_hz[keep], self.l_min[keep], self.vd_m_s[keep],
                                   self.vr_m_s[keep], self.v_emx_m_s)


def reference_amplitude(vr_m_s: np.ndarray, rate_hz: float, freq_hz: np.ndarray,
                        window_s: float) -> np.ndarray:
    """Amplitude of the reference profile at ``freq_hz`` over a window of ``window_s``.

    ``2 |sum v_r[n] e^{-j 2 pi f n / rate}| / (rate * window_s)``, the rectangular-window
    amplitude of a transient that is zero outside the profile (m/s).
    """
    vr = np.asarray(vr_m_s, dtype=float)
    if not window_s > 0:
        raise DesignError(f"window must be > 0 s, got {window_s!r}")
    if vr.shape[0] / rate_hz > window_s * (1 + 1e-9):
        raise DesignError("the reference profile is longer than the analysis window")
    t = np.arange(vr.shape[0]) / rate_hz
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    ft = np.exp(-2j * np.pi * np.outer(f, t)) @ vr / rate_hz
    return 2.0 * np.abs(ft) / window_s


def minimum_loop_gain(freq_hz: np.ndarray, vd_amplitude_m_s: np.ndarray, v_emx_m_s: float,
                      vr_amplitude_m_s: np.ndarray | None = None) -> LoopGainRequirement:
    """L_min = (|V_r| + |V_d_hat|) / v_emx (see the module docstring for why the sum).

    Parameters
    ----------
    freq_hz : ndarray
        Frequencies, Hz.
    vd_amplitude_m_s : ndarray
        Disturbance amplitude at those frequencies, m/s.
    v_emx_m_s : float
        Tolerable velocity error (design fraction x tolerance), m/s.
    vr_amplitude_m_s : ndarray, optional
        Reference amplitude at the same frequencies (same convention), m/s.
    """
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    vd = np.abs(np.atleast_1d(np.asarray(vd_amplitude_m_s, dtype=float)))
    vr = np.zeros_like(vd) if vr_amplitude_m_s is None else np.abs(
        np.atleast_1d(np.asarray(vr_amplitude_m_s, dtype=float)))
    if not (f.shape == vd.shape == vr.shape):
        raise DesignError("frequencies, disturbance and reference amplitudes differ in length")
    if not v_emx_m_s > 0:
        raise DesignError(f"v_emx must be > 0 m/s, got {v_emx_m_s!r}")
    return LoopGainRequirement(f, (vd + vr) / v_emx_m_s, vd, vr, float(v_emx_m_s))
