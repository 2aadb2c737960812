"""Seek simulation: the board's loop in the time domain, to predict the seek test before
anything is flashed.

Per tick, exactly as the board (docs/dsp_format.md): v_m = v_f + v_d is quantized by the
ADC, the integer controller (:class:`design.fixedpoint.CascadeState`) computes the DAC code
from ``r - (c_vm << 16)``, the code is applied ``delay_ticks`` later and held over a tick; the
plant (driver low-pass and actuator, exact ZOH of the continuous model) is driven by the held
voltage with the driver current clipped at its limit. Measurement noise and bias are left out:
the prediction is of the disturbance and reference response.

Figures: ``max_error_m_s`` over the whole run; ``residual_m_s``, the largest |v_e| from the
end of the reference profile over ``arrival_s`` (the remaining velocity the track-following
must catch, the paper's criterion); ``peak_current_a``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import control
import numpy as np

from design.errors import DesignError
from design.estimation import Harmonics
from design.fixedpoint import CascadeState, QuantizedController

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SeekResult:
    """A simulated seek.

    Attributes
    ----------
    time_s, error_m_s, current_a, reference_m_s : ndarray
        Per tick: velocity error v_r - v_m, driver current, reference.
    max_error_m_s : float
    residual_m_s : float
    peak_current_a : float
    saturated_ticks : int
        Ticks with the driver current at its limit.
    """

    time_s: np.ndarray
    error_m_s: np.ndarray
    current_a: np.ndarray
    reference_m_s: np.ndarray
    max_error_m_s: float
    residual_m_s: float
    peak_current_a: float
    saturated_ticks: int


def raised_cosine_profile(tracks: int, track_pitch_m: float, peak_velocity_m_s: float,
                          rate_hz: float) -> np.ndarray:
    """Raised-cosine reference moving exactly ``tracks * track_pitch_m`` (m/s per tick).

    ``v(t) = v_p (1 - cos(2 pi t / T)) / 2`` with ``T = 2 D / v_p``; sampled and rescaled so
    that the sum times the tick equals the distance.
    """
    dist = abs(tracks) * track_pitch_m
    if not dist > 0 or not peak_velocity_m_s > 0:
        raise DesignError("seek distance and peak velocity must be > 0")
    dur = 2 * dist / peak_velocity_m_s
    n = max(2, int(math.ceil(dur * rate_hz)))
    t = np.arange(n) / rate_hz
    v = 0.5 * peak_velocity_m_s * (1 - np.cos(2 * np.pi * t / (n / rate_hz)))
    v *= dist / (v.sum() / rate_hz)
    return math.copysign(1.0, tracks) * v


def harmonic_disturbance(h: Harmonics, n: int, rate_hz: float,
                         phase_offset_rad: float = 0.0) -> np.ndarray:
    """``sum A cos(2 pi f t + phase + order * offset)`` over n ticks, m/s."""
    t = np.arange(n) / rate_hz
    out = np.zeros(n)
    for o, f, a, p in zip(h.order, h.frequency_hz, h.amplitude_m_s, h.phase_rad, strict=True):
        out += a * np.cos(2 * np.pi * f * t + p + o * phase_offset_rad)
    return out


def simulate_seek(plant: control.LTI, controller: QuantizedController, reference_m_s: np.ndarray,
                  disturbance_m_s: np.ndarray | None = None, current_limit_a: float = 0.5,
                  kv: float = 2.5, arrival_s: float = 1e-3, lead_s: float = 0.0
                  ) -> SeekResult:
    """Run the seek on the integer controller.

    Parameters
    ----------
    plant : control.LTI
        Continuous ``K_v V_f P_f`` from the DAC voltage to the actuator velocity (true or
        nominal), state space of order >= 1; its first state, if the driver is modelled, is not
        assumed: the current is recovered as ``plant output``-independent ``K_v``-scaled input
        when the driver pole is absent.
    controller : QuantizedController
    reference_m_s : ndarray
        Reference velocity per tick (the profile; zero after it).
    disturbance_m_s : ndarray, optional
        v_d per tick, same length as the run (default zero).
    current_limit_a, kv : float
        Driver current limit (A) and DC gain (A/V): the driver input is clipped at
        ``current_limit_a / kv`` volts (a static model of the current limit).
    arrival_s : float
        Window after the end of the profile for the residual, s.
    lead_s : float
        Regulation before the seek starts (lets the disturbance response settle), s.

    Returns
    -------
    SeekResult
    """
    fmt = controller.fmt
    rate = fmt.loop_rate_hz
    n_prof = len(reference_m_s)
    n_lead = int(round(lead_s * rate))
    n_arr = int(round(arrival_s * rate))
    n = n_lead + n_prof + n_arr
    ref = np.zeros(n)
    ref[n_lead:n_lead + n_prof] = reference_m_s
    vd = np.zeros(n) if disturbance_m_s is None else np.asarray(disturbance_m_s, dtype=float)
    if vd.shape[0] < n:
        raise DesignError(f"disturbance has {vd.shape[0]} ticks, the run needs {n}")
    g = control.c2d(control.ss(plant), 1.0 / rate, method="zoh")
    A, B, C = g.A, g.B.ravel(), g.C.ravel()
    x = np.zeros(A.shape[0])
    cas = CascadeState(controller)
    sf = 1 << fmt.signal_frac
    lsb = fmt.vm_lsb_m_s
    lo, hi = -(1 << (fmt.adc_bits - 1)), (1 << (fmt.adc_bits - 1)) - 1
    u_max = current_limit_a / kv
    pipe = [0] * fmt.delay_ticks  # the code computed delay_ticks ago is applied
    err = np.empty(n)
    cur = np.empty(n)
    sat = 0
    dac_lsb = fmt.dac_lsb_v
    ref_int = np.round(ref / lsb * sf).astype(np.int64).tolist()
    for k in range(n):
        vm = float(C @ x) + vd[k]
        code = min(max(math.floor(vm / lsb + 0.5), lo), hi)
        err[k] = ref[k] - vm
        e = ref_int[k] - (code << fmt.signal_frac)
        pipe.append(cas.step(CascadeState.sat32(e)))
        u = pipe.pop(0) * dac_lsb
        if abs(u) > u_max:
            u = math.copysign(u_max, u)
            sat += 1
        cur[k] = u * kv
        x = A @ x + B * u
    t = np.arange(n) / rate
    end = n_lead + n_prof
    res = SeekResult(t, err, cur, ref, float(np.max(np.abs(err[n_lead:]))),
                     float(np.max(np.abs(err[end:]))) if n_arr else float(abs(err[-1])),
                     float(np.max(np.abs(cur))), sat)
    log.info("seek: max error %.3f mm/s, residual %.3f mm/s, peak current %.3f A",
             res.max_error_m_s * 1e3, res.residual_m_s * 1e3, res.peak_current_a)
    return res


def seek_plant(plant, k_c: float = 1.0, sled_time_constant_s: float = 0.0) -> control.LTI:
    """``K_v V_f P_f`` during a fine seek, with the sled's lens-shift compensation.

    The coarse motor follows the lens shift ``q_r`` with rate ``r = 1/tau``; spring and damper
    act on the shift, so the actuator's velocity response becomes
    ``k (s + r) / (s^2 + (alpha + r) s + beta)`` (``r = 0``: eq. (1)). This is the plant a seek
    sees on a drive whose stepping motor takes the lens shift (the paper's Fig. 2; the
    emulator's ``[seek] sled_time_constant_ms``).

    Parameters
    ----------
    plant : design.plant.Plant
        The designer's plant (nominal actuator, K_v, driver cut-off).
    k_c : float
        Compensated gain from the gain adjustment (scales the nominal k).
    sled_time_constant_s : float
        The sled's following time constant, s (0: no compensation).
    """
    if sled_time_constant_s < 0:
        raise DesignError("sled time constant must be >= 0 s")
    a = plant.scaled(k_c).nominal if k_c != 1.0 else plant.nominal
    r = 1.0 / sled_time_constant_s if sled_time_constant_s > 0 else 0.0
    act = control.tf([a.k, a.k * r], [1.0, a.alpha + r, a.beta])
    g = plant.kv * act
    if plant.driver_cutoff_hz:
        wc = 2 * np.pi * plant.driver_cutoff_hz
        g = g * control.tf([wc], [1.0, wc])
    return g
