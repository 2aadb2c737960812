"""The seek test, in one place: its plan and defaults (the ``[seek]`` table), the run on the
board, the scoring, the limits, the verdict and the declared measurements.

A seek test is two captures on the board at the same speed and disk:

1. **track-following** (``regulate``, v_r = 0) over whole disk rotations: the velocity error
   the loop leaves against the disk's disturbance. The DC bias of the measured channel (which
   a velocity loop cannot reject, S(0) = 1; the paper removes it) is the mean over those
   rotations;
2. **the seek** (``seek``): the board's reference profile from the first recorded sample, the
   loop closed throughout, then v_r = 0 again.

The velocity error is ``v_e = v_r - (v_m - bias)``. Three figures are scored, each against its
own limit (the paper's Fig. 11 and eq. 12); the seek passes only when all three do:

``tracking_error_mm_s``
    the largest |v_e| from the first sample of the seek to the end of the arrival window
    (through the profile and the arrival window); must stay within the tolerance (1.0 mm/s):
    the paper's Fig. 11 holds the error within the tolerable limit over the whole seek;
``max_error_mm_s``
    the largest amplitude of the track-following velocity error at a rotation harmonic
    (least-squares fit over whole rotations, leakage-free); must stay within the design limit
    v_emx (1/3 of the tolerance): the paper's guarantee eq. (12) is per frequency,
    ``|V_e(j w)| < v_emx``;
``residual_mm_s``
    the largest |v_e| in the arrival window (``arrival_ms`` after the profile ends): the
    remaining velocity at the target track, which must stay within the tolerance for the
    track-following to pull in. The arrival window is part of the tracking window, so a
    residual beyond the tolerance always fails the tracking check as well.

``peak_error_mm_s`` (the time-domain peak while track-following; up to the sum of the
harmonics) is reported, not scored: eq. (12) bounds each harmonic, not their sum.

Every limit is a declared measurement (:func:`measurements`, mm/s) and the verdict of each
check *is* that measurement's check, so the figure, the verdict, summary.json and the report
cannot disagree. SI units throughout; mm/s only in the summary section and the measurements.

Both captures are decimated on the board (CIC anti-alias filter), which also limits the
broadband measurement noise to the band the track-following sees.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.errors import UsageError
from bench.steps import Measurement
from bench.units import MM_PER_M, MS_PER_S, S_PER_MS

if TYPE_CHECKING:
    from bench.board_client import BoardCapture, BoardClient
    from bench.flashing import SeekVerdict
    from bench.interlocks import SeekSpec
    from bench.steps import RunContext

__all__ = [
    "BOARD_DEFAULT_PEAK_M_S",
    "CHECKS",
    "DEFAULT_PEAK_VELOCITY_M_S",
    "CheckSpec",
    "SeekCheck",
    "SeekPlan",
    "SeekScore",
    "flash_verdict",
    "follow_samples",
    "harmonic_error",
    "interlock_spec",
    "measurements",
    "plan_from_config",
    "profile_duration_s",
    "profile_peak_m_s",
    "record_measurements",
    "run_seek",
    "score_seek",
    "seek_samples",
]

log = logging.getLogger(__name__)


#: Peak velocity of the seek's reference profile unless ``[seek] peak_velocity_mm_s`` says
#: otherwise, m/s: a 200-track move in 19.7 ms, which a one-degree-of-freedom velocity loop at
#: the paper's bandwidth can follow within the tolerance (docs/run.md).
DEFAULT_PEAK_VELOCITY_M_S = 15e-3

#: The profile peak the board runs when its ``seek_peak_velocity`` register holds 0 (the
#: scenario's own; the default scenario's is 60 mm/s), m/s. Only sizes the capture and the
#: current interlock's simulated seek; the scoring uses the v_r the board recorded.
BOARD_DEFAULT_PEAK_M_S = 0.06

_TABLE_KEYS: dict[str, type] = {
    "tracks": int, "peak_velocity_mm_s": float, "decimation": int, "arrival_ms": float,
    "follow_rotations": int, "hold_rotations": int, "harmonics": int,
}


@dataclass(frozen=True)
class SeekPlan:
    """How a seek test is run and scored.

    Attributes
    ----------
    tracks : int
        Tracks to move (sign: direction).
    peak_velocity_m_s : float or None
        Peak of the reference profile, m/s (None: the board's default).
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
    tolerance_m_s : float
        Limit of the tracking error and of the residual at arrival, m/s
        (``requirements.tolerance_mm_s``).
    design_limit_m_s : float
        Limit v_emx of the track-following error at each rotation harmonic, m/s
        (``design_fraction x tolerance``).
    """

    tracks: int = 200
    peak_velocity_m_s: float | None = DEFAULT_PEAK_VELOCITY_M_S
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
        if self.peak_velocity_m_s is not None and not self.peak_velocity_m_s > 0:
            raise UsageError("seek peak velocity must be > 0 (or 0 in [seek] for the board's)")
        for name in ("tolerance_m_s", "design_limit_m_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise UsageError(f"seek {name} must be a positive number of m/s, got {value!r}")

    def limit_m_s(self, limit: str) -> float:
        """The limit named ``"tolerance"`` or ``"v_emx"``, m/s."""
        return {"tolerance": self.tolerance_m_s, "v_emx": self.design_limit_m_s}[limit]

    @classmethod
    def from_table(cls, table: Mapping[str, Any], tolerance_m_s: float,
                   design_limit_m_s: float) -> SeekPlan:
        """The plan from a design configuration's ``[seek]`` table (docs/run.md).

        Parameters
        ----------
        table : mapping
            The raw table: ``tracks``, ``peak_velocity_mm_s`` (0: the board's),
            ``decimation``, ``arrival_ms``, ``follow_rotations``, ``hold_rotations``,
            ``harmonics``; any may be omitted.
        tolerance_m_s, design_limit_m_s : float
            The requirements' tolerance and v_emx, m/s.

        Raises
        ------
        bench.errors.UsageError
            An unknown key or a wrong type, one line naming the key.
        """
        raw: dict[str, Any] = {}
        for key, value in table.items():
            kind = _TABLE_KEYS.get(key)
            if kind is None:
                raise UsageError(f"[seek] unknown key {key!r}; known: {', '.join(_TABLE_KEYS)}")
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not number or (kind is int and not isinstance(value, int)):
                raise UsageError(f"[seek] {key} = {value!r}: expected {kind.__name__}")
            raw[key] = kind(value)
        d = cls.__dataclass_fields__
        peak_mm_s = raw.get("peak_velocity_mm_s", DEFAULT_PEAK_VELOCITY_M_S * MM_PER_M)
        return cls(tracks=raw.get("tracks", d["tracks"].default),
                   peak_velocity_m_s=peak_mm_s / MM_PER_M if peak_mm_s else None,
                   decimation=raw.get("decimation", d["decimation"].default),
                   arrival_s=raw.get("arrival_ms", d["arrival_s"].default * MS_PER_S) * S_PER_MS,
                   follow_rotations=raw.get("follow_rotations",
                                            d["follow_rotations"].default),
                   hold_rotations=raw.get("hold_rotations", d["hold_rotations"].default),
                   harmonics=raw.get("harmonics", d["harmonics"].default),
                   tolerance_m_s=tolerance_m_s, design_limit_m_s=design_limit_m_s)


def plan_from_config(cfg: Any) -> SeekPlan:
    """The seek plan of a :class:`design.config.DesignConfig`: its ``[seek]`` table, limited
    by its requirements (tolerance, and v_emx = design_fraction x tolerance)."""
    return SeekPlan.from_table(cfg.section("seek"), cfg.tolerance_m_s, cfg.v_emx_m_s)


# ---------------------------------------------------------------------------------------------
# the profile and the captures


def profile_peak_m_s(plan: SeekPlan, master: Any) -> float:
    """The peak velocity the board's profile will have, m/s: the plan's, else the board's
    ``seek_peak_velocity`` register, else :data:`BOARD_DEFAULT_PEAK_M_S`."""
    if plan.peak_velocity_m_s:
        return float(plan.peak_velocity_m_s)
    return float(master.read("seek_peak_velocity")) or BOARD_DEFAULT_PEAK_M_S


def profile_duration_s(tracks: int, track_pitch_m: float, peak_velocity_m_s: float) -> float:
    """Duration of the raised-cosine profile over ``tracks`` tracks, s (its mean velocity is
    half its peak)."""
    return 2 * abs(tracks) * track_pitch_m / peak_velocity_m_s


def seek_samples(plan: SeekPlan, loop_rate_hz: float, rotation_hz: float, track_pitch_m: float,
                 peak_velocity_m_s: float) -> int:
    """Samples per channel the seek capture needs: profile + arrival + hold rotations."""
    total_s = (profile_duration_s(plan.tracks, track_pitch_m, peak_velocity_m_s)
               + plan.arrival_s + plan.hold_rotations / rotation_hz)
    return int(math.ceil(total_s * loop_rate_hz / plan.decimation)) + 2


def follow_samples(plan: SeekPlan, loop_rate_hz: float, rotation_hz: float) -> int:
    """Samples of the track-following capture: ``follow_rotations`` whole rotations."""
    return int(round(plan.follow_rotations * loop_rate_hz / rotation_hz / plan.decimation))


def interlock_spec(plan: SeekPlan, master: Any, current_limit_a: float,
                   tracks: int | None = None) -> SeekSpec:
    """The seek the current interlock simulates: this plan's, on this board (its track pitch
    and profile peak), against the driver's current limit in A."""
    from bench.interlocks import SeekSpec

    return SeekSpec(tracks=plan.tracks if tracks is None else tracks,
                    track_pitch_m=float(master.read("id_track_pitch")),
                    peak_velocity_m_s=profile_peak_m_s(plan, master),
                    current_limit_a=float(current_limit_a))


def _cic_group_delay_s(decimation: int, loop_rate_hz: float) -> float:
    """Group delay of the board's third-order CIC decimator (docs/board.md), s."""
    return 3 * (decimation - 1) / 2 / loop_rate_hz


def run_seek(board: BoardClient, plan: SeekPlan, rpm: float | None = None, rec: Any = None,
             name: str = "seek") -> tuple[SeekScore, BoardCapture]:
    """Run a seek test on the board (track-following capture, then the seek) and score it.

    Parameters
    ----------
    board : bench.board_client.BoardClient
    plan : SeekPlan
    rpm : float, optional
        Disk speed to set first, rev/min (default: as the board is).
    rec : bench.recording.Recording, optional
        Receives both captures (``<name>_follow`` and ``<name>``).
    name : str
        Capture name in the recording.

    Returns
    -------
    (SeekScore, BoardCapture)
        The score and the seek capture.
    """
    from bench import progress

    ident = board.identify()
    if rpm is not None:
        board.master.write("rpm", int(round(rpm)))
    rotation_hz = float(board.master.read("rpm")) / 60.0
    settle = int(0.01 * ident.loop_rate_hz)
    follow = board.capture("regulate", follow_samples(plan, ident.loop_rate_hz, rotation_hz),
                           decimation=plan.decimation, channels=("vm",), delay_ticks=settle)
    if rec is not None:
        rec.add_capture(follow, name=f"{name}_follow")
    peak = profile_peak_m_s(plan, board.master)
    samples = seek_samples(plan, ident.loop_rate_hz, rotation_hz, ident.track_pitch_m, peak)
    with progress.bar(f"seek {plan.tracks} tracks") as bar:
        cap = board.capture("seek", samples, decimation=plan.decimation,
                            channels=("vm", "uf", "vr"), seek_tracks=plan.tracks,
                            seek_peak_m_s=plan.peak_velocity_m_s or 0.0, progress=bar)
    if rec is not None:
        rec.add_capture(cap, name=name)
    score = score_seek(follow.si("vm"), follow.rate_hz, cap.si("vm"), cap.si("vr"), cap.rate_hz,
                       rotation_hz, plan, _cic_group_delay_s(plan.decimation, ident.loop_rate_hz))
    log.info("%s: %s", name, score.describe())
    return score, cap


# ---------------------------------------------------------------------------------------------
# the checks, their limits and the declared measurements


@dataclass(frozen=True)
class CheckSpec:
    """One scored figure of the seek test.

    Attributes
    ----------
    key : str
        Its key in the summary's ``seek`` section and in the measurement names (mm/s).
    label : str
        What it is, as the operator reads it.
    limit : {"tolerance", "v_emx"}
        The limit it must stay within.
    doc : str
        One sentence for the report: what is measured and why the limit is what it is.
    """

    key: str
    label: str
    limit: str
    doc: str


#: The three checks of a seek test, in the order the verdict names them.
CHECKS: tuple[CheckSpec, ...] = (
    CheckSpec("tracking_error_mm_s", "tracking error during the move", "tolerance",
              "largest |v_r - v_m| (bias removed) from the start of the seek to the end of "
              "the arrival window; the paper's Fig. 11 holds it within the tolerance"),
    CheckSpec("max_error_mm_s", "track-following error at a rotation harmonic", "v_emx",
              "largest amplitude of the track-following velocity error at a rotation "
              "harmonic; the paper's eq. (12) bounds every frequency by v_emx"),
    CheckSpec("residual_mm_s", "residual at arrival", "tolerance",
              "largest |v_r - v_m| in the arrival window after the profile: the remaining "
              "velocity at the target track, within the tolerance for the pull-in"),
)


def measurements(plan: SeekPlan, prefix: str = "seek",
                 which: str = "") -> tuple[Measurement, ...]:
    """The declared measurements of a seek test: one per check, mm/s, with the plan's limits.

    Parameters
    ----------
    plan : SeekPlan
        Gives the limits (tolerance, v_emx).
    prefix : str
        Area of the names (``"seek"`` -> ``seek.tracking_error_mm_s``, ...).
    which : str
        Which seek test this is, for the report (prefixed to each ``doc``).
    """
    lead = f"{which}: " if which else ""
    return tuple(Measurement(f"{prefix}.{c.key}", "mm/s", high=plan.limit_m_s(c.limit) * MM_PER_M,
                             doc=lead + c.doc) for c in CHECKS)


@dataclass(frozen=True)
class SeekCheck:
    """One check of a scored seek test.

    Attributes
    ----------
    spec : CheckSpec
    value_m_s : float
        The figure, m/s.
    limit_m_s : float
        Its limit, m/s.
    passed : bool
        The declared measurement's verdict on the figure (``value <= limit``, NaN fails).
    """

    spec: CheckSpec
    value_m_s: float
    limit_m_s: float
    passed: bool

    @property
    def key(self) -> str:
        return self.spec.key

    @property
    def label(self) -> str:
        return self.spec.label

    def describe(self) -> str:
        """``"tracking error during the move 2.47 mm/s > tolerance 1 mm/s"``."""
        sign = "<=" if self.passed else ">"
        return (f"{self.label} {self.value_m_s * MM_PER_M:.3g} mm/s {sign} {self.spec.limit} "
                f"{self.limit_m_s * MM_PER_M:.3g} mm/s")

    def as_dict(self) -> dict[str, Any]:
        """The check's entry in the summary's ``seek.checks`` (docs/summary.md)."""
        return {"label": self.label, "limit": self.spec.limit,
                "limit_mm_s": self.limit_m_s * MM_PER_M, "pass": bool(self.passed)}


def _checks(plan: SeekPlan, values_m_s: Mapping[str, float]) -> tuple[SeekCheck, ...]:
    """The checks of figures given in m/s by check key; each verdict is the declared
    measurement's (the same limits, the same comparison, in the same unit)."""
    declared = measurements(plan)
    return tuple(SeekCheck(c, float(values_m_s[c.key]), plan.limit_m_s(c.limit),
                           m.check(float(values_m_s[c.key]) * MM_PER_M))
                 for c, m in zip(CHECKS, declared, strict=True))


# ---------------------------------------------------------------------------------------------
# the score


@dataclass(frozen=True)
class SeekScore:
    """A scored seek test (SI units; the module docstring defines the figures).

    Attributes
    ----------
    tracks : int
    tracking_error_m_s, max_error_m_s, residual_m_s : float
        The scored figures, m/s.
    peak_error_m_s : float
        Time-domain peak of the track-following error, m/s (not scored).
    bias_m_s : float
        Mean of v_m while track-following, m/s (removed from the seek's v_m).
    distance_m : float
        Integral of the recorded reference, m.
    checks : tuple of SeekCheck
        One per :data:`CHECKS`, in that order.
    time_s, velocity_m_s, reference_m_s, error_m_s : ndarray
        The seek capture: time (s, the decimator's delay removed), v_m - bias, v_r and
        v_e = v_r - (v_m - bias), m/s.
    profile_end : int
        Index of the first sample after the profile (the arrival window starts there).
    arrival_end : int
        Index one past the arrival window's last sample (the tracking window ends there).
    harmonic_hz, harmonic_error_m_s : ndarray
        The rotation harmonics scored and the track-following error amplitude at each, m/s.
    """

    tracks: int
    tracking_error_m_s: float
    max_error_m_s: float
    residual_m_s: float
    peak_error_m_s: float
    bias_m_s: float
    distance_m: float
    checks: tuple[SeekCheck, ...]
    time_s: np.ndarray
    velocity_m_s: np.ndarray
    reference_m_s: np.ndarray
    error_m_s: np.ndarray
    profile_end: int
    arrival_end: int
    harmonic_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))
    harmonic_error_m_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def passed(self) -> bool:
        """All three checks passed."""
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> tuple[SeekCheck, ...]:
        """The checks that failed, in :data:`CHECKS` order."""
        return tuple(c for c in self.checks if not c.passed)

    def check(self, key: str) -> SeekCheck:
        """The check of the figure ``key`` (``"tracking_error_mm_s"``, ...)."""
        return next(c for c in self.checks if c.key == key)

    @property
    def tracking_window_s(self) -> tuple[float, float]:
        """First and last time of the tracking window, s (``time_s`` axis)."""
        return float(self.time_s[0]), float(self.time_s[self.arrival_end - 1])

    @property
    def arrival_window_s(self) -> tuple[float, float]:
        """First and last time of the arrival window, s (``time_s`` axis)."""
        return float(self.time_s[self.profile_end]), float(self.time_s[self.arrival_end - 1])

    def failures(self) -> str:
        """Every failed check with its figure and limit, ``"; "``-separated (empty: none)."""
        return "; ".join(c.describe() for c in self.failed)

    def verdict(self) -> str:
        """``"pass"``, or ``"FAIL: "`` and every failed check with its figure and limit."""
        return "pass" if self.passed else "FAIL: " + self.failures()

    def describe(self) -> str:
        """One line: every figure against its limit, then the verdict."""
        return ", ".join(c.describe() for c in self.checks) + " -> " + (
            "pass" if self.passed else "FAIL (" + ", ".join(c.label for c in self.failed) + ")")

    def section(self) -> dict[str, Any]:
        """The summary's ``seek`` section (docs/summary.md), mm/s."""
        return {"tracks": int(abs(self.tracks)),
                "tracking_error_mm_s": self.tracking_error_m_s * MM_PER_M,
                "max_error_mm_s": self.max_error_m_s * MM_PER_M,
                "residual_mm_s": self.residual_m_s * MM_PER_M,
                "pass": bool(self.passed),
                "checks": {c.key: c.as_dict() for c in self.checks},
                "verdict": self.verdict(),
                "peak_error_mm_s": self.peak_error_m_s * MM_PER_M,
                "bias_mm_s": self.bias_m_s * MM_PER_M, "distance_um": self.distance_m * 1e6,
                "harmonic_hz": [float(f) for f in self.harmonic_hz],
                "harmonic_error_mm_s": [float(a * MM_PER_M) for a in self.harmonic_error_m_s]}


def flash_verdict(score: SeekScore) -> SeekVerdict:
    """A score as the flash procedure's :class:`bench.flashing.SeekVerdict`: passed or not,
    one line (every figure when it passed, the failed checks when not) and the section."""
    from bench.flashing import SeekVerdict

    return SeekVerdict(score.passed, score.describe() if score.passed else score.failures(),
                       score.section())


def record_measurements(ctx: RunContext, score: SeekScore, prefix: str = "seek") -> bool:
    """Record a score's figures as the running step's declared measurements (declared with
    :func:`measurements` and the same ``prefix``); returns whether all passed."""
    results = [ctx.measure(f"{prefix}.{c.key}", c.value_m_s * MM_PER_M) for c in score.checks]
    return all(results)


def harmonic_error(vm_m_s: np.ndarray, rate_hz: float, rotation_hz: float,
                   n_harmonics: int) -> tuple[float, np.ndarray, np.ndarray]:
    """Bias and velocity error amplitudes at the rotation harmonics of a track-following
    capture (DC and the sinusoids fitted jointly, :func:`design.estimation.fit_sinusoids`;
    exact over whole rotations).

    Parameters
    ----------
    vm_m_s : ndarray
        Track-following capture of v_m, m/s.
    rate_hz, rotation_hz : float
        Its sample rate and the disk's rotation frequency, Hz.
    n_harmonics : int
        Harmonics wanted (those at or above Nyquist are left out).

    Returns
    -------
    (bias_m_s, frequency_hz, amplitude_m_s)

    Raises
    ------
    bench.errors.UsageError
        The capture holds less than one rotation, or its rate is too low for the fundamental.
    """
    from design.estimation import fit_sinusoids

    vm = np.asarray(vm_m_s, dtype=float)
    n_h = int(min(n_harmonics, math.floor((rate_hz / 2 - 1e-9) / rotation_hz)))
    if n_h < 1 or vm.shape[0] < rate_hz / rotation_hz * 0.999:
        raise UsageError("track-following capture too short or too slow for one rotation "
                         "and its fundamental")
    f = rotation_hz * np.arange(1, n_h + 1)
    phasors, dc = fit_sinusoids(vm, rate_hz, f)
    return dc, f, np.abs(phasors)


def score_seek(follow_vm_m_s: np.ndarray, follow_rate_hz: float, vm_m_s: np.ndarray,
               vr_m_s: np.ndarray, rate_hz: float, rotation_hz: float, plan: SeekPlan,
               group_delay_s: float = 0.0) -> SeekScore:
    """Score a seek test from its two captures.

    Parameters
    ----------
    follow_vm_m_s : ndarray
        Track-following capture of v_m (whole rotations), m/s, at ``follow_rate_hz`` (Hz).
    vm_m_s, vr_m_s : ndarray
        The seek capture: measured velocity and the board's reference, m/s, at ``rate_hz``
        (Hz); the profile starts at the first sample.
    rotation_hz : float
        Disk rotation frequency, Hz.
    plan : SeekPlan
        The arrival window, the harmonics scored and the limits.
    group_delay_s : float
        Delay of the board's decimation filter, s (the same on both channels; it only shifts
        the time axis of the figures).

    Raises
    ------
    bench.errors.UsageError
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
    tracking = float(np.max(np.abs(err[:end + n_arrival])))
    max_error = float(np.max(amp_h))
    residual = float(np.max(np.abs(err[end:end + n_arrival])))
    checks = _checks(plan, {"tracking_error_mm_s": tracking, "max_error_mm_s": max_error,
                            "residual_mm_s": residual})
    peak = float(np.max(np.abs(np.asarray(follow_vm_m_s, dtype=float) - bias)))
    t = np.arange(vm.shape[0]) / rate_hz - group_delay_s
    return SeekScore(plan.tracks, tracking, max_error, residual, peak, bias,
                     float(np.sum(vr) / rate_hz), checks, t, vm - bias, vr, err, end,
                     end + n_arrival, f_h, amp_h)
