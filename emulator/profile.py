"""The fine seek reference velocity, generated as the board does: in integer units.

The board's reference ``r`` is an int32 per tick in v_m-ADC LSB with ``signal_frac`` (16)
fractional bits (docs/dsp_format.md). The profile is a raised cosine,

    v_r(t) = v_p (1 - cos(2 pi t / T_s)) / 2,   0 <= t < T_s,   integral = v_p T_s / 2,

with ``T_s`` a whole number of ticks chosen so that the peak does not exceed
``[seek] peak_velocity_mm_s`` while the integral is exactly ``tracks * track_pitch``. The
integer samples are the differences of the rounded ideal displacement,
``r[n] = round(X(n+1)) - round(X(n))`` in units of ``tick * LSB / 2^16``, so the rounding
residue is distributed over the profile and ``sum(r)`` equals the rounded distance exactly
(to 3e-15 m with the default converters).
"""

from __future__ import annotations

import math

import numpy as np

from emulator.errors import EmulatorError
from emulator.scenario import Scenario


def seek_profile(scenario: Scenario, tracks: int | None = None,
                 signal_frac: int = 16) -> np.ndarray:
    """Integer reference velocity of a seek of ``tracks`` tracks (negative: inwards).

    Parameters
    ----------
    scenario : Scenario
        Supplies the track pitch, peak velocity, v_m ADC LSB and loop rate.
    tracks : int, optional
        Tracks to move; default ``[seek] tracks``.
    signal_frac : int
        Fractional bits of the board's internal signals.

    Returns
    -------
    ndarray of int32
        ``r[n]``, v_m-ADC LSB * 2**signal_frac, one per tick; ``sum(r) * unit`` is the
        distance, ``unit = tick_s * vm_lsb_m_s / 2**signal_frac`` (m).

    Raises
    ------
    EmulatorError
        For a zero-track seek or a peak velocity that does not fit the int32 reference.
    """
    tracks = scenario.seek.tracks if tracks is None else int(tracks)
    if tracks == 0:
        raise EmulatorError("a seek must move at least one track")
    distance_m = abs(tracks) * scenario.track_pitch_m
    peak_m_s = scenario.seek.peak_velocity_mm_s * 1e-3
    n_ticks = math.ceil(2.0 * distance_m / peak_m_s / scenario.tick_s)
    n_ticks = max(n_ticks, 2)
    unit_m = scenario.tick_s * scenario.vm_lsb_m_s / 2 ** signal_frac
    total_units = distance_m / unit_m
    phase = np.arange(n_ticks + 1) / n_ticks
    displacement = total_units * (phase - np.sin(2.0 * np.pi * phase) / (2.0 * np.pi))
    rounded = np.round(displacement).astype(np.int64)
    rounded[-1] = round(total_units)
    steps = np.diff(rounded)
    if np.abs(steps).max() > 2**31 - 1:
        raise EmulatorError(
            f"[seek] peak_velocity_mm_s = {scenario.seek.peak_velocity_mm_s} overflows the "
            "board's int32 reference")
    return (np.sign(tracks) * steps).astype(np.int32)


def reference_unit_m(scenario: Scenario, signal_frac: int = 16) -> float:
    """Distance (m) one unit of the integer reference moves in one tick."""
    return scenario.tick_s * scenario.vm_lsb_m_s / 2 ** signal_frac
