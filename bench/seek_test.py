"""The seek test: move N tracks on the board, then score the measured velocity.

A capture in ``seek`` mode starts the reference profile at its first recorded sample and keeps
the loop closed (v_r = 0) after it: the track-following that must catch the target track. The
velocity error is ``v_e = v_r - (v_m - bias)``, with the DC bias of the measured channel (which a
velocity loop cannot reject, S(0) = 1; the paper removes it) measured beforehand as the mean of
v_m over whole rotations in regulate mode (not from the seek capture itself, where the
actuator's slow return after the move would bias it). Three figures come out of it:

``residual_mm_s``
    the largest |v_e| in the arrival window (``arrival_ms`` after the profile ends): the
    remaining velocity at the target track, which must stay within the tolerance (1.0 mm/s)
    for the track-following to pull in;
``max_error_mm_s``
    the largest |v_e| while following the track after arrival (from the end of the arrival
    window to the end of the capture, at least ``hold_rotations`` whole rotations): the error
    the designed loop leaves against the disk's disturbance, which must stay within the design
    limit v_emx (1/3 of the tolerance);
``tracking_error_mm_s``
    the largest |v_e| during the profile itself: reported, not scored. A one-degree-of-freedom
    velocity loop follows the reference only within its loop gain, and the paper's criterion
    is the remaining velocity, not the transient.

The capture is decimated on the board (CIC anti-alias filter), which also limits the broadband
measurement noise to the band the track-following sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
        On-board decimation of the capture.
    arrival_s : float
        Arrival window after the profile, s.
    hold_rotations : int
        Whole disk rotations of track-following recorded after the arrival window.
    tolerance_m_s, design_limit_m_s : float
        Limits of the residual and of the track-following error, m/s.
    """

    tracks: int = 200
    peak_velocity_m_s: float | None = None
    decimation: int = 25
    arrival_s: float = 1e-3
    hold_rotations: int = 2
    tolerance_m_s: float = 1.0e-3
    design_limit_m_s: float = 1.0e-3 / 3

    def __post_init__(self) -> None:
        if self.tracks == 0:
            raise UsageError("a seek test must move at least one track")
        if self.decimation < 1:
            raise UsageError("seek decimation must be >= 1")
        if not self.arrival_s > 0 or self.hold_rotations < 1:
            raise UsageError("seek arrival window must be > 0 s and hold >= 1 rotation")


@dataclass(frozen=True)
class SeekScore:
    """A scored seek (SI units; see the module docstring for the definitions)."""

    tracks: int
    residual_m_s: float
    max_error_m_s: float
    tracking_error_m_s: float
    bias_m_s: float
    profile_end_s: float
    distance_m: float
    passed: bool
    time_s: np.ndarray
    velocity_m_s: np.ndarray
    reference_m_s: np.ndarray
    error_m_s: np.ndarray

    def section(self) -> dict:
        """The summary's ``seek`` section (docs/summary.md), mm/s."""
        return {"tracks": int(abs(self.tracks)), "max_error_mm_s": self.max_error_m_s * MM,
                "residual_mm_s": self.residual_m_s * MM, "pass": bool(self.passed),
                "tracking_error_mm_s": self.tracking_error_m_s * MM,
                "bias_mm_s": self.bias_m_s * MM, "distance_um": self.distance_m * 1e6}


def seek_samples(plan: SeekPlan, loop_rate_hz: float, rotation_hz: float, track_pitch_m: float,
                 peak_velocity_m_s: float) -> int:
    """Samples per channel a seek capture needs: profile + arrival + hold rotations."""
    profile_s = 2 * abs(plan.tracks) * track_pitch_m / peak_velocity_m_s
    total_s = profile_s + plan.arrival_s + plan.hold_rotations / rotation_hz
    return int(math.ceil(total_s * loop_rate_hz / plan.decimation)) + 2


def score_seek(vm_m_s: np.ndarray, vr_m_s: np.ndarray, rate_hz: float, rotation_hz: float,
               plan: SeekPlan, bias_m_s: float, group_delay_s: float = 0.0) -> SeekScore:
    """Score a seek capture.

    Parameters
    ----------
    vm_m_s, vr_m_s : ndarray
        Measured velocity and the board's reference, m/s, at ``rate_hz``.
    rate_hz : float
        Capture sample rate, Hz.
    rotation_hz : float
        Disk rotation frequency, Hz.
    plan : SeekPlan
    bias_m_s : float
        DC bias of the measured channel, m/s.
    group_delay_s : float
        Delay of the board's decimation filter (the same on both channels; it only shifts
        the time axis).

    Raises
    ------
    UsageError
        If the capture holds no reference profile or is too short for the windows.
    """
    vm = np.asarray(vm_m_s, dtype=float)
    vr = np.asarray(vr_m_s, dtype=float)
    if vm.shape != vr.shape or vm.ndim != 1:
        raise UsageError("seek capture: v_m and v_r differ in length")
    moving = np.flatnonzero(vr != 0)
    if moving.size == 0:
        raise UsageError("seek capture holds no reference profile (v_r is zero throughout)")
    end = int(moving[-1]) + 1
    n_arrival = max(1, int(round(plan.arrival_s * rate_hz)))
    hold_start = end + n_arrival
    n_rot = rate_hz / rotation_hz
    n_hold = int(math.floor((vm.shape[0] - hold_start) / n_rot)) * n_rot
    if n_hold < n_rot:
        raise UsageError(f"seek capture too short: needs a whole rotation ({n_rot:.0f} samples)"
                         " of track-following after the arrival window")
    hold = slice(hold_start, hold_start + int(round(n_hold)))
    bias = float(bias_m_s)
    err = vr - (vm - bias)
    residual = float(np.max(np.abs(err[end:hold_start])))
    max_error = float(np.max(np.abs(err[hold])))
    tracking = float(np.max(np.abs(err[:end])))
    passed = residual <= plan.tolerance_m_s and max_error <= plan.design_limit_m_s
    t = np.arange(vm.shape[0]) / rate_hz - group_delay_s
    return SeekScore(plan.tracks, residual, max_error, tracking, bias, end / rate_hz,
                     float(np.sum(vr) / rate_hz), bool(passed), t, vm - bias, vr, err)
