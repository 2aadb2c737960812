"""A population of drives through the whole design and the predicted seek.

The paper's point is a controller design that holds for every drive of a model line, not just
the one on the bench. :func:`draw_drives` draws reproducible random drives (actuator gain far
off nominal, as the gain adjustment must handle, alpha and beta anywhere in the coefficient box,
disks from gentle to harsh at 6X and 12X: the eccentricity's fundamental up to 12 mm/s above the
track geometry's decaying harmonics), and :func:`predict` takes one drive through what a
bench run does with it:

1. the gain adjustment's K_c (the drive's true gain ratio, optionally with a relative error);
2. L_min (eq. 7) from the drive's disturbance harmonics and the seek reference, and W fitted
   above it (:func:`design.pipeline.weight_from_disturbance`);
3. the robust synthesis, discretization and fixed point (:func:`design.pipeline.run_design`);
4. the seek predicted on the integer controller against the drive's *true* actuator, with the
   sled's lens-shift compensation and the disturbance in a random phase
   (:func:`design.seek_sim.simulate_seek`), scored as the bench scores the seek test: the
   velocity error through the move and the arrival window within the tolerance, the remaining
   velocity at arrival within the tolerance, and the track-following error at every rotation
   harmonic within v_emx (eq. 12; from the true discrete loop, ``|S(e^{j w T})| |V_d|``).

Everything is deterministic by seed.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import control
import numpy as np

from design.config import DesignConfig
from design.errors import DesignError
from design.estimation import Harmonics
from design.fixedpoint import DEFAULT_BOARD, BoardFormat
from design.lmin import reference_amplitude
from design.loop import DiscreteLoop
from design.pipeline import run_design, weight_from_disturbance
from design.plant import Actuator, Plant
from design.seek_sim import harmonic_disturbance, raised_cosine_profile, seek_plant, simulate_seek

__all__ = ["Drive", "SeekSpec", "Prediction", "draw_drives", "weight_for", "predict"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Drive:
    """One drive of the population.

    Attributes
    ----------
    index : int
    gain : float
        True actuator gain ``k / k_nominal`` [-].
    actuator : Actuator
        The true actuator.
    rpm : float
        Disk speed [rev/min].
    harmonics_m_s : ndarray
        Disturbance amplitude at 1x, 2x, ... the rotation frequency [m/s].
    phases_rad : ndarray
        Their phases [rad].
    """

    index: int
    gain: float
    actuator: Actuator
    rpm: float
    harmonics_m_s: np.ndarray
    phases_rad: np.ndarray

    @property
    def rotation_hz(self) -> float:
        return self.rpm / 60.0

    @property
    def harmonics(self) -> Harmonics:
        order = np.arange(1, self.harmonics_m_s.size + 1)
        return Harmonics(order, order * self.rotation_hz, self.harmonics_m_s, self.phases_rad)


@dataclass(frozen=True)
class SeekSpec:
    """The seek the prediction runs (the bench's defaults).

    Attributes
    ----------
    tracks : int
    track_pitch_m : float
    peak_velocity_m_s : float
    sled_time_constant_s : float
        Lens-shift compensation of the sled during the seek (0: none).
    arrival_s : float
        Window after the profile that the residual is taken over [s].
    lead_s : float
        Track-following before the seek, so the disturbance response has settled (the
        controller's slowest poles are at tens of Hz) [s].
    window_s : float
        Analysis window of the disturbance estimate, for the reference's amplitude [s].
    """

    tracks: int = 200
    track_pitch_m: float = 0.74e-6
    peak_velocity_m_s: float = 15e-3
    sled_time_constant_s: float = 1e-3
    arrival_s: float = 1e-3
    lead_s: float = 40e-3
    window_s: float = 0.15


@dataclass
class Prediction:
    """What :func:`predict` found for one drive (SI units; ``error`` set if the design failed).

    Attributes
    ----------
    drive : Drive
    k_c : float
    gamma, worst_ws, floor : float
        Certified gamma, verified worst ``||W S||inf`` on the box, ``|W(0)|``.
    crossover_hz : float
    tracking_error_m_s : float
        Largest ``|v_r - v_m|`` from the start of the seek to the end of the arrival window.
    residual_m_s : float
        Largest ``|v_r - v_m|`` in the arrival window.
    harmonic_error_m_s : ndarray
        Track-following error amplitude at each rotation harmonic.
    passed : bool
    error : str or None
    """

    drive: Drive
    k_c: float
    gamma: float = math.nan
    worst_ws: float = math.nan
    floor: float = math.nan
    crossover_hz: float = math.nan
    tracking_error_m_s: float = math.nan
    residual_m_s: float = math.nan
    harmonic_error_m_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    passed: bool = False
    error: str | None = None

    @property
    def gamma_over_floor(self) -> float:
        return self.gamma / self.floor if self.floor > 0 else math.inf

    @property
    def verified_over_floor(self) -> float:
        return self.worst_ws / self.floor if self.floor > 0 else math.inf


def draw_drives(n: int, seed: int, cfg: DesignConfig | None = None, *,
                gain_range: tuple[float, float] = (0.5, 2.0),
                fundamental_range_m_s: tuple[float, float] = (0.5e-3, 12e-3),
                second_range_m_s: tuple[float, float] = (0.3e-3, 1.0e-3),
                decay_range: tuple[float, float] = (0.6, 0.85), harmonics: int = 8,
                speeds_rpm: tuple[float, ...] = (3600.0, 7200.0),
                reference_rpm: float = 7200.0) -> list[Drive]:
    """``n`` random drives, reproducible by ``seed``.

    Actuator gain log-uniform in ``gain_range``; alpha and beta uniform in the configuration's
    coefficient box; the speed drawn from ``speeds_rpm``; phases uniform. The disk follows the
    physics of the emulated one: the fundamental is the eccentricity's (log-uniform in
    ``fundamental_range_m_s``), the higher harmonics come from the track geometry, whatever
    the eccentricity: the second uniform in ``second_range_m_s`` at ``reference_rpm`` (scaled
    with the speed, like the disturbance) but at most 0.8 of the fundamental, each further one
    the previous times a decay uniform in ``decay_range``.
    """
    if n < 1:
        raise DesignError(f"a population needs at least one drive, got {n}")
    cfg = cfg or DesignConfig.default()
    nom, box = cfg.plant.nominal, cfg.plant.bounds
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        gain = float(np.exp(rng.uniform(*np.log(gain_range))))
        alpha = nom.alpha + box.alpha * rng.uniform(-1.0, 1.0)
        beta = nom.beta + box.beta * rng.uniform(-1.0, 1.0)
        rpm = float(rng.choice(speeds_rpm))
        fund = float(np.exp(rng.uniform(*np.log(fundamental_range_m_s))))
        second = min(rng.uniform(*second_range_m_s) * rpm / reference_rpm, 0.8 * fund)
        decay = rng.uniform(*decay_range)
        amps = np.concatenate([[fund], second * decay ** np.arange(harmonics - 1)])
        out.append(Drive(i, gain, Actuator(nom.k * gain, alpha, beta), rpm, amps,
                         rng.uniform(0.0, 2 * np.pi, harmonics)))
    return out


def weight_for(drive: Drive, cfg: DesignConfig | None = None, *, seek: SeekSpec | None = None,
               fmt: BoardFormat = DEFAULT_BOARD) -> control.TransferFunction:
    """W(s) as the bench fits it for this drive: L_min from its harmonics (the exact
    disturbance, as a perfect estimate) and the seek reference, then the weight fit.

    Raises
    ------
    DesignError
        The fit fails (see :func:`design.pipeline.weight_from_disturbance`).
    """
    cfg = cfg or DesignConfig.default()
    seek = seek or SeekSpec()
    rate = fmt.loop_rate_hz
    h = drive.harmonics
    profile = raised_cosine_profile(seek.tracks, seek.track_pitch_m, seek.peak_velocity_m_s,
                                    rate)
    ref_amp = reference_amplitude(profile, rate, h.frequency_hz,
                                  max(seek.window_s, profile.size / rate))
    return weight_from_disturbance(cfg, h.frequency_hz, h.amplitude_m_s, ref_amp,
                                   profile_m_s=profile, rate_hz=rate,
                                   window_s=profile.size / rate + seek.arrival_s)


def predict(drive: Drive, cfg: DesignConfig | None = None, *, seek: SeekSpec | None = None,
            fmt: BoardFormat = DEFAULT_BOARD, k_c_error: float = 0.0) -> Prediction:
    """Design for one drive and predict its seek test (see the module docstring).

    Parameters
    ----------
    drive : Drive
    cfg : DesignConfig, optional
        The design configuration (the paper's drive by default).
    seek : SeekSpec, optional
    fmt : BoardFormat
        The board.
    k_c_error : float
        Relative error of the gain adjustment (0: it finds the true gain ratio).
    """
    cfg = cfg or DesignConfig.default()
    seek = seek or SeekSpec()
    k_c = drive.gain * (1.0 + k_c_error)
    out = Prediction(drive, k_c)
    rate = fmt.loop_rate_hz
    h = drive.harmonics
    profile = raised_cosine_profile(seek.tracks, seek.track_pitch_m, seek.peak_velocity_m_s,
                                    rate)
    try:
        weight = weight_for(drive, cfg, seek=seek, fmt=fmt)
        design = run_design(cfg, weight=weight, k_c=k_c, fmt=fmt)
    except DesignError as exc:
        out.error = str(exc)
        log.warning("drive %d: %s", drive.index, exc)
        return out
    syn = design.synthesis
    out.gamma, out.worst_ws, out.floor = syn.gamma, syn.robust_gamma_worst, syn.floor
    out.crossover_hz = max(syn.crossover_hz) if syn.crossover_hz else math.nan
    controller = design.realization.controller
    true = Plant(drive.actuator, cfg.plant.bounds, cfg.plant.kv, cfg.plant.driver_cutoff_hz)
    n = int(round((seek.lead_s + seek.arrival_s) * rate)) + profile.size
    vd = harmonic_disturbance(h, n, rate)
    res = simulate_seek(seek_plant(true, 1.0, seek.sled_time_constant_s), controller, profile,
                        vd, current_limit_a=cfg.implementation.current_limit_a,
                        kv=cfg.plant.kv, arrival_s=seek.arrival_s, lead_s=seek.lead_s)
    start = int(round(seek.lead_s * rate))
    out.tracking_error_m_s = float(np.max(np.abs(res.error_m_s[start:])))
    out.residual_m_s = res.residual_m_s
    loop = DiscreteLoop(true.tf(driver=True), controller, fmt)
    out.harmonic_error_m_s = np.abs(loop.sensitivity(h.frequency_hz)) * h.amplitude_m_s
    tol, v_emx = cfg.tolerance_m_s, cfg.v_emx_m_s
    out.passed = bool(syn.meets_specification and out.tracking_error_m_s <= tol
                      and out.residual_m_s <= tol
                      and np.all(out.harmonic_error_m_s <= v_emx))
    log.info("drive %d: gain %.3f, gamma %.4f (%.4f x floor), tracking %.3f mm/s, residual "
             "%.3f mm/s, %s", drive.index, drive.gain, out.gamma, out.gamma_over_floor,
             out.tracking_error_m_s * 1e3, out.residual_m_s * 1e3,
             "pass" if out.passed else "FAIL")
    return out
