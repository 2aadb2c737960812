"""The seek test: follow the track, move N tracks, arrive; score what the paper promises.

A seek test is two captures on the board at the same speed and disk:

1. **track-following** (``regulate``, v_r = 0) over whole disk rotations: the velocity error
   the loop leaves against the disk's disturbance. The DC bias of the measured channel (which a
   velocity loop cannot reject, S(0) = 1; the paper removes it) is the mean over those
   rotations. The paper's guarantee, eq. (12), is per frequency: ``|V_e(j w)| < v_emx`` at all
   frequencies, so the scored figure is the largest amplitude of the velocity error at the
   rotation harmonics (least-squares fit over whole rotations, leakage-free);
2. **the seek** (``seek``): the board's reference profile from the first recorded sample, the
   loop closed throughout, then v_r = 0 again.

Figures (summary.json ``seek``, mm/s at the edges):

``max_error_mm_s``
    max over the rotation harmonics of the track-following velocity error amplitude; must stay
    within the design limit v_emx (1/3 of the tolerance) -- eq. (12);
``residual_mm_s``
    the largest |v_e| = |v_r - (v_m - bias)| in the arrival window (``arrival_ms`` after the
    profile ends): the remaining velocity at the target track, which must stay within the
    tolerance (1.0 mm/s) for the track-following to pull in;
``peak_error_mm_s``
    the largest |v_e| while track-following, in the time domain (all harmonics in phase at
    worst: up to their sum); reported, not scored;
``tracking_error_mm_s``
    the largest |v_e| during the profile itself; reported, not scored (a one-degree-of-freedom
    velocity loop follows a reference only within its loop gain).

Both captures are decimated on the board (CIC anti-alias filter), which also limits the
broadband measurement noise to the band the track-following sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench.errors import UsageError

MM = 1e3


@dataclass(frozen=True)
class SeekPlan:
    """How a seek test is run and scored.

    Attributes
    ----------
    tracks : int
        Tracks to move (sign: direction).
    peak_velocity_m_s : float or None
        Peak of the reference profile (None: the board's default).
    decimation : int
        On-board decimation of both captures.
    arrival_s : float
        Arrival window after the profile, s.
    follow_rotations : int
        Whole disk rotations of track-following captured before the seek.
    hold_rotations : int
        Rotations recorded after the arrival window (for the figures).
    harmonics : int
        Rotation harmonics scored (those below the capture's Nyquist frequency).
    tolerance_m_s, design_limit_m_s : float
        Limits of the residual and of the track-following error, m/s.
    """

    tracks: int = 200
    peak_velocity_m_s: float | None = None
    decimation: int = 25
    arrival_s: float = 1e-3
    follow_rotations: int = 4
    hold_rotations: int = 1
    harmonics: int = 16
    tolerance_m_s: float = 1.0e-3
    design_limit_m_s: float = 1.0e-3 / 3

    def __post_init__(self) -> None:
        if self.tracks == 0:
            raise UsageError("a seek test must move at least one track")
        if self.decimation < 1 or self.harmonics < 1:
            raise UsageError("seek decimation and harmonics must be >= 1")
        if not self.arrival_s > 0 or self.hold_rotations < 0 or self.follow_rotations < 1:
            raise UsageError("seek arrival window must be > 0 s, follow >= 1 rotation and "
                             "hold >= 0 rotations")


@dataclass(frozen=True)
class SeekScore:
    """A scored seek test (SI units; the module docstring defines the figures).

    ``time_s``, ``velocity_m_s`` (bias removed), ``reference_m_s``, ``error_m_s`` are the seek
    capture; ``harmonic_hz`` and ``harmonic_error_m_s`` the track-following error at the
    rotation harmonics.
    """

    tracks: int
    residual_m_s: float
    max_error_m_s: float
    peak_error_m_s: float
    tracking_error_m_s: float
    bias_m_s: float
    profile_end_s: float
    distance_m: float
    passed: bool
    time_s: np.ndarray
    velocity_m_s: np.ndarray
    reference_m_s: np.ndarray
    error_m_s: np.ndarray
    harmonic_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))
    harmonic_error_m_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def section(self) -> dict:
        """The summary's ``seek`` section (docs/summary.md), mm/s."""
        return {"tracks": int(abs(self.tracks)), "max_error_mm_s": self.max_error_m_s * MM,
                "residual_mm_s": self.residual_m_s * MM, "pass": bool(self.passed),
                "peak_error_mm_s": self.peak_error_m_s * MM,
                "tracking_error_mm_s": self.tracking_error_m_s * MM,
                "bias_mm_s": self.bias_m_s * MM, "distance_um": self.distance_m * 1e6,
                "harmonic_error_mm_s": [float(a * MM) for a in self.harmonic_error_m_s]}


def seek_samples(plan: SeekPlan, loop_rate_hz: float, rotation_hz: float, track_pitch_m: float,
                 peak_velocity_m_s: float) -> int:
    """Samples per channel the seek capture needs: profile + arrival + hold rotations."""
    profile_s = 2 * abs(plan.tracks) * track_pitch_m / peak_velocity_m_s
    total_s = profile_s + plan.arrival_s + plan.hold_rotations / rotation_hz
    return int(math.ceil(total_s * loop_rate_hz / plan.decimation)) + 2


def follow_samples(plan: SeekPlan, loop_rate_hz: float, rotation_hz: float) -> int:
    """Samples of the track-following capture: ``follow_rotations`` whole rotations."""
    return int(round(plan.follow_rotations * loop_rate_hz / rotation_hz / plan.decimation))


def harmonic_error(vm_m_s: np.ndarray, rate_hz: float, rotation_hz: float,
                   n_harmonics: int) -> tuple[float, np.ndarray, np.ndarray]:
    """Bias and velocity error amplitudes at the rotation harmonics of a track-following
    capture (DC plus sinusoids fitted jointly by least squares; exact over whole rotations).

    Returns ``(bias_m_s, frequency_hz, amplitude_m_s)``.
    """
    vm = np.asarray(vm_m_s, dtype=float)
    n_h = int(min(n_harmonics, math.floor((rate_hz / 2 - 1e-9) / rotation_hz)))
    if n_h < 1 or vm.shape[0] < rate_hz / rotation_hz * 0.999:
        raise UsageError("track-following capture too short or too slow for one rotation "
                         "and its fundamental")
    f = rotation_hz * np.arange(1, n_h + 1)
    t = np.arange(vm.shape[0]) / rate_hz
    cols = [np.ones_like(t)]
    for fk in f:
        cols += [np.cos(2 * np.pi * fk * t), np.sin(2 * np.pi * fk * t)]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), vm, rcond=None)
    amp = np.hypot(coef[1::2], coef[2::2])
    return float(coef[0]), f, amp


def score_seek(follow_vm_m_s: np.ndarray, follow_rate_hz: float, vm_m_s: np.ndarray,
               vr_m_s: np.ndarray, rate_hz: float, rotation_hz: float, plan: SeekPlan,
               group_delay_s: float = 0.0) -> SeekScore:
    """Score a seek test from its two captures.

    Parameters
    ----------
    follow_vm_m_s : ndarray
        Track-following capture of v_m (whole rotations), m/s, at ``follow_rate_hz``.
    vm_m_s, vr_m_s : ndarray
        The seek capture: measured velocity and the board's reference, m/s, at ``rate_hz``.
    rotation_hz : float
        Disk rotation frequency, Hz.
    plan : SeekPlan
    group_delay_s : float
        Delay of the board's decimation filter (the same on both channels; it only shifts
        the time axis of the figures).

    Raises
    ------
    UsageError
        If the seek capture holds no reference profile or misses the arrival window.
    """
    bias, f_h, amp_h = harmonic_error(follow_vm_m_s, follow_rate_hz, rotation_hz,
                                      plan.harmonics)
    vm = np.asarray(vm_m_s, dtype=float)
    vr = np.asarray(vr_m_s, dtype=float)
    if vm.shape != vr.shape or vm.ndim != 1:
        raise UsageError("seek capture: v_m and v_r differ in length")
    moving = np.flatnonzero(vr != 0)
    if moving.size == 0:
        raise UsageError("seek capture holds no reference profile (v_r is zero throughout)")
    end = int(moving[-1]) + 1
    n_arrival = max(1, int(round(plan.arrival_s * rate_hz)))
    if end + n_arrival > vm.shape[0]:
        raise UsageError("seek capture ends before the arrival window does")
    err = vr - (vm - bias)
    residual = float(np.max(np.abs(err[end:end + n_arrival])))
    tracking = float(np.max(np.abs(err[:end])))
    max_error = float(np.max(amp_h))
    peak = float(np.max(np.abs(np.asarray(follow_vm_m_s, dtype=float) - bias)))
    passed = residual <= plan.tolerance_m_s and max_error <= plan.design_limit_m_s
    t = np.arange(vm.shape[0]) / rate_hz - group_delay_s
    return SeekScore(plan.tracks, residual, max_error, peak, tracking, bias, end / rate_hz,
                     float(np.sum(vr) / rate_hz), bool(passed), t, vm - bias, vr, err,
                     f_h, amp_h)
