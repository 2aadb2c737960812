"""The disk's velocity disturbance: harmonics of the rotation frequency, per disk.

Disk ``d`` of a scenario's kind has, at harmonic ``h`` (1-based),

    amplitude_h = harmonics_mm_s[h-1] * 1e-3 * (rpm / reference_rpm) * g_h     (m/s)
    v_d(t)      = sum_h amplitude_h * cos(h * theta(t) + phase_h)
    theta(t)    = 2 pi * integral of rpm / 60 dt                               (rad)

with ``g_h ~ N(1, variation)`` floored at 0 and ``phase_h`` uniform in [0, 2 pi), both drawn
from a generator seeded by ``(seed, d)``: the same disk index always gives the same disk, and
"various disks of the same kind" are indices 0, 1, 2, ... The angle theta is continuous
across speed changes (the disk keeps turning), so only the amplitudes follow the rpm.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from emulator.scenario import Scenario


@dataclass(frozen=True)
class DiskHarmonics:
    """The harmonic content of one disk at one speed.

    Attributes
    ----------
    order : ndarray of int
        Harmonic numbers 1, 2, ...
    amplitude_m_s : ndarray of float
        Amplitude of each harmonic (m/s), already scaled to ``rpm``.
    phase_rad : ndarray of float
        Phase of each harmonic against the disk angle: ``cos(h theta + phase)``.
    rotation_hz : float
        Rotation frequency (Hz).
    """

    order: np.ndarray
    amplitude_m_s: np.ndarray
    phase_rad: np.ndarray
    rotation_hz: float

    @property
    def frequency_hz(self) -> np.ndarray:
        """Frequency of each harmonic (Hz)."""
        return self.order * self.rotation_hz


def disk_harmonics(scenario: Scenario, disk: int = 0, rpm: float | None = None) -> DiskHarmonics:
    """Harmonic amplitudes and phases of disk number ``disk`` of the scenario's kind.

    Parameters
    ----------
    scenario : Scenario
        Supplies ``[disk] harmonics_mm_s``, ``reference_rpm``, ``variation`` and ``seed``.
    disk : int
        Disk index (>= 0).
    rpm : float, optional
        Speed (rev/min); default ``[disk] rpm``.
    """
    if disk < 0:
        raise ValueError(f"disk index must be >= 0, got {disk}")
    d = scenario.disk
    rpm = d.rpm if rpm is None else float(rpm)
    nominal = np.asarray(d.harmonics_mm_s, dtype=float) * 1e-3
    n = nominal.size
    spread, phase = _disk_draw(int(d.seed), int(disk), n, float(d.variation))
    return DiskHarmonics(
        order=np.arange(1, n + 1),
        amplitude_m_s=nominal * spread * (rpm / d.reference_rpm),
        phase_rad=phase.copy(),
        rotation_hz=rpm / 60.0,
    )


@functools.lru_cache(maxsize=256)
def _disk_draw(seed: int, disk: int, n: int, variation: float) -> tuple[np.ndarray, np.ndarray]:
    """The seeded spread and phases of a disk's ``n`` harmonics (memoized: the generator's
    set-up costs more than a short run; read-only, as they are shared)."""
    rng = np.random.default_rng([seed, disk])
    spread = np.maximum(1.0 + variation * rng.standard_normal(n), 0.0)
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    spread.flags.writeable = False
    phase.flags.writeable = False
    return spread, phase


#: Fewest table points per period of the highest harmonic in :func:`revolution_table`.
POINTS_PER_PERIOD = 512


def revolution_table(harmonics: DiskHarmonics) -> np.ndarray:
    """v_d (m/s) over one revolution at ``N`` equally spaced disk angles, plus ``table[N] =
    table[0]`` for wrap-around interpolation.

    ``N`` is a power of two >= 4096 with at least :data:`POINTS_PER_PERIOD` points per period
    of the highest harmonic, so linear interpolation is off by at most
    ``(2 pi / 512)^2 / 8 = 1.9e-5`` of each harmonic's amplitude (0.02 um/s at 1 mm/s).

    Memoized per harmonic content (it costs as much as a millisecond of a run); the array is
    read-only, as it is shared.
    """
    return _revolution_table(np.asarray(harmonics.order, np.int64).tobytes(),
                             np.asarray(harmonics.amplitude_m_s, float).tobytes(),
                             np.asarray(harmonics.phase_rad, float).tobytes())


@functools.lru_cache(maxsize=64)
def _revolution_table(order: bytes, amplitude: bytes, phase: bytes) -> np.ndarray:
    orders = np.frombuffer(order, dtype=np.int64)
    n_h = orders.size
    n = max(4096, 1 << int(np.ceil(np.log2(max(POINTS_PER_PERIOD * n_h, 1)))))
    angle = 2.0 * np.pi * np.arange(n + 1) / n
    table = np.zeros(n + 1)
    for h, amp, ph in zip(orders, np.frombuffer(amplitude), np.frombuffer(phase), strict=True):
        table += amp * np.cos(h * angle + ph)
    table[n] = table[0]
    table.flags.writeable = False
    return table
