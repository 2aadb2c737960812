"""Stepped-sine measurement of the closed fine seek loop: frequency plan, demodulation, FRDs.

The board closes the loop ``u_f = C (v_r - v_m)``; a sine ``i`` added to the velocity error
shows at the measured velocity as ``v_m / i = T = L / (1 + L)`` (the paper's eq. 5). A sweep
steps that sine over a frequency plan, captures the channels at each point and demodulates
them into complex responses with an uncertainty. docs/sweep.md describes the method; in
short:

Plan (:func:`plan_sweep`)
    Targets log-spaced over ``[f_min_hz, f_max_hz]``. Each point's capture is ``segments``
    equal segments; every segment holds a whole number of periods of the injection (the
    frequency is put exactly on the segment's DFT grid) and a whole number of disk rotations
    (to the nearest sample: exact when a rotation is a whole number of samples, as cheap as
    the sample grid allows otherwise) with the injection strictly between two rotation
    harmonics, so the tone, the DC and every harmonic are orthogonal over each segment
    (leakage-free). The capture starts after a settling time computed from the closed-loop
    modes of the nominal loop; modes too slow to wait for are removed as a polynomial drift.
    Per point: settle, then ``segments`` x the shortest such segment (>= 2 rotations,
    >= ``min_segment_s``); ``segments`` drops (to ``min_segments``) until the sweep fits its
    board-time budget (10 s).

Demodulation (:func:`demodulate`)
    A joint least-squares fit over the whole capture of a polynomial drift, the injection tone
    and the rotation harmonics, for every channel. The uncertainty comes from splitting the
    record into its segments: the residual's projection on the tone over each segment is one
    independent look at the noise *at the injection frequency* (whatever its spectrum, and
    including anything non-stationary such as a transient tail); their scatter gives the
    variance of the estimate with ``2 (segments - 1)`` degrees of freedom.

Responses (:func:`analyze_sweep`)
    ``T`` from the v_m phasor over a reference, then ``S = 1 - T``, ``L = T / (1 - T)`` and the
    plant as the controller sees it, ``G = L / C`` (DAC value to v_m: ZOH, driver, computation
    delay included). The reference is the injection channel or -- preferred, and the default
    when the capture has it -- the injection reconstructed from the dithered channels,
    ``i = v_m + e`` with ``e = z^d u_f / C`` (see :func:`analyze_sweep` for why).

Units: SI; frequencies in Hz unless a name says rad/s; python-control FRDs take rad/s.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import control
import numpy as np
import scipy.linalg
from numpy.polynomial import legendre

from design.discretize import zpk_response
from design.errors import DesignError
from design.fixedpoint import BoardFormat
from design.loop import ControllerLike, DiscreteLoop, controller_zpk

log = logging.getLogger(__name__)

__all__ = [
    "CHANNELS",
    "ChannelPhasor",
    "PointMeasurement",
    "SweepBudgetError",
    "SweepError",
    "SweepPlan",
    "SweepPoint",
    "SweepResult",
    "analyze_sweep",
    "cic_gain",
    "controller_response",
    "demodulate",
    "plan_sweep",
    "settle_ticks",
]

#: Capture channels a sweep may record, in the board's buffer order.
CHANNELS = ("vm", "uf", "vr", "inj")


class SweepError(DesignError):
    """A sweep cannot be planned or its captures cannot be demodulated."""


class SweepBudgetError(SweepError):
    """A sweep plan needs more board time than its budget."""


# -- plan --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepPoint:
    """One frequency of a stepped-sine sweep: what to inject and what to capture.

    Attributes
    ----------
    freq_hz : float
        Injection frequency, Hz. A float32 value (what the board's ``injection_frequency``
        register holds), exactly ``periods * rate_hz / segment_samples`` to float32 rounding.
    decimation : int
        Capture decimation ``D`` (1: every loop tick).
    segment_samples : int
        Capture samples per segment.
    segments : int
        Segments per capture.
    periods : int
        Whole injection periods per segment.
    rotations : int
        Whole disk rotations per segment (to the nearest capture sample), 0 when the segment is
        not locked to the rotation.
    settle_ticks : int
        Loop ticks to run after the injection starts before the first captured sample (the
        board's ``capture_delay``).
    loop_rate_hz : float
        Board loop rate, Hz.
    """

    freq_hz: float
    decimation: int
    segment_samples: int
    segments: int
    periods: int
    rotations: int
    settle_ticks: int
    loop_rate_hz: float

    @property
    def rate_hz(self) -> float:
        """Capture sample rate, Hz."""
        return self.loop_rate_hz / self.decimation

    @property
    def samples(self) -> int:
        """Capture samples per channel (``segments * segment_samples``)."""
        return self.segments * self.segment_samples

    @property
    def record_s(self) -> float:
        """Duration of the recorded part, s."""
        return self.samples / self.rate_hz

    @property
    def board_ticks(self) -> int:
        """Loop ticks the point occupies: settling, the decimation filter's history, record."""
        return self.settle_ticks + 3 * (self.decimation - 1) + self.samples * self.decimation

    @property
    def board_time_s(self) -> float:
        """Board time the point occupies, s."""
        return self.board_ticks / self.loop_rate_hz


@dataclass(frozen=True)
class SweepPlan:
    """A stepped-sine sweep.

    Attributes
    ----------
    points : tuple of SweepPoint
        In increasing frequency.
    rotation_hz : float or None
        Disk rotation frequency the plan avoids, Hz.
    amplitude_m_s : float
        Injection amplitude, m/s.
    channels : tuple of str
        Channels each capture records (of :data:`CHANNELS`).
    """

    points: tuple[SweepPoint, ...]
    rotation_hz: float | None
    amplitude_m_s: float
    channels: tuple[str, ...]

    @property
    def freq_hz(self) -> np.ndarray:
        """Injection frequencies, Hz."""
        return np.array([p.freq_hz for p in self.points])

    @property
    def board_time_s(self) -> float:
        """Total board time of the sweep (settling, filter history and records), s."""
        return float(sum(p.board_time_s for p in self.points))


def settle_ticks(loop: DiscreteLoop, freq_hz: float, tolerance: float = 1e-4,
                 drift_time_constant_s: float = 0.02, min_settle_s: float = 2e-3,
                 max_settle_s: float = 0.05) -> int:
    """Ticks to wait after the injection changes until its transient has decayed.

    For an input ``e^{j w n}`` switched on at ``n = 0`` the closed loop ``T(z)`` answers
    ``T e^{j w n}`` plus, per mode ``lambda_i`` with residue ``r_i``, a transient
    ``r_i / (e^{jw} - lambda_i) lambda_i^n``. A change of frequency excites each mode at most
    about twice that (once for the sine that stops, once for the one that starts), so the wait
    for mode i is the ``n`` at which ``2 |r_i / (e^{jw} - lambda_i)| |lambda_i|^n`` falls to
    ``tolerance * |T|``. Modes slower than ``drift_time_constant_s`` are not waited for: over a
    capture they are a slow drift, which :func:`demodulate` fits as a polynomial.

    Parameters
    ----------
    loop : DiscreteLoop
        The nominal loop with the board's controller.
    freq_hz : float
        Injection frequency, Hz.
    tolerance : float
        Transient left at the capture start, relative to the steady response.
    drift_time_constant_s : float
        Modes with a longer time constant (s) are left to the drift fit.
    min_settle_s, max_settle_s : float
        Bounds of the wait, s.

    Returns
    -------
    int
        Loop ticks.
    """
    rate = loop.fmt.loop_rate_hz
    cl = loop.closed_loop()
    lam, vec = np.linalg.eig(cl.A)
    res = (cl.C @ vec).ravel() * np.linalg.solve(vec, cl.B).ravel()
    z = np.exp(2j * np.pi * freq_hz / rate)
    t_mag = abs(complex(loop.complementary(np.array([freq_hz]))[0]))
    wait = min_settle_s * rate
    for li, ri in zip(lam, res, strict=True):
        r = abs(li)
        if r == 0.0:
            continue
        if r >= 1.0:
            raise SweepError(f"the nominal loop is unstable (closed-loop pole |z| = {r:.9f})")
        tau_ticks = -1.0 / math.log(r)
        if tau_ticks > drift_time_constant_s * rate:
            continue
        a = 2.0 * abs(ri / (z - li)) / max(t_mag, 1e-12)
        if a > tolerance:
            wait = max(wait, tau_ticks * math.log(a / tolerance))
    return int(math.ceil(min(wait, max_settle_s * rate)))


@dataclass(frozen=True)
class _Segment:
    samples: int
    periods: int
    rotations: int
    freq_hz: float


def _segment(f_t: float, rate: float, rotation_hz: float | None, min_samples: int,
             window: float, max_rotations: int) -> _Segment | None:
    """The shortest segment for a target frequency ``f_t`` (the closest frequency breaks ties).

    With a rotation: ``q >= 2`` whole rotations (to the nearest sample) and ``p`` whole
    periods with ``p mod q != 0``, i.e. the tone strictly between two harmonics, at least one
    segment bin from each; ``|ln(f / f_t)| <= window``. (A tone one segment bin clear of every
    harmonic needs a segment of at least two rotations, so locking it to whole rotations costs
    nothing.) Without a rotation: at least ``min_samples`` holding ``p`` whole periods.
    """
    if not rotation_hz:
        p = max(1, math.ceil(f_t * min_samples / rate))
        n = round(p * rate / f_t)
        if n < min_samples:
            p += 1
            n = round(p * rate / f_t)
        return _Segment(n, p, 0, p * rate / n)
    for q in range(2, max_rotations + 1):
        n = round(q * rate / rotation_hz)
        if n < min_samples:
            continue
        pc = f_t * n / rate
        best = None
        for p in range(max(1, math.floor(pc) - q), math.ceil(pc) + q + 1):
            if p % q == 0:
                continue
            f = p * rate / n
            err = abs(math.log(f / f_t))
            if err <= window and (best is None or err < best[0]):
                best = (err, p, f)
        if best is not None:
            return _Segment(n, best[1], q, best[2])
    return None


def plan_sweep(loop: DiscreteLoop, rotation_hz: float | None, *, f_min_hz: float = 20.0,
               f_max_hz: float = 20_000.0, points_per_decade: float = 10.0,
               amplitude_m_s: float = 4e-3, segments: int = 8, min_segments: int = 4,
               min_segment_s: float = 0.01,
               window: float = 0.5, max_rotations: int = 16,
               channels: Sequence[str] = ("vm", "uf", "inj"), capture_words: int = 262_144,
               max_decimation: int = 64, settle_tolerance: float = 1e-4,
               drift_time_constant_s: float = 0.02, budget_s: float = 10.0) -> SweepPlan:
    """The default stepped-sine plan (rules in the module docstring and docs/sweep.md).

    Parameters
    ----------
    loop : DiscreteLoop
        Nominal loop with the controller on the board (sets the loop rate and the settling).
    rotation_hz : float or None
        Disk rotation frequency, Hz (rpm / 60); ``None`` when the disk does not turn.
    f_min_hz, f_max_hz : float
        Band of the targets, Hz.
    points_per_decade : float
        Density of the log-spaced targets.
    amplitude_m_s : float
        Injection amplitude, m/s.
    segments, min_segments : int
        Segments per capture (the uncertainty has ``2 (segments - 1)`` degrees of freedom):
        ``segments``, or the largest number down to ``min_segments`` that keeps the sweep
        within ``budget_s``.
    min_segment_s : float
        Shortest segment, s (sets the record length at high frequencies).
    window : float
        A point may move from its log-spaced target by up to this fraction of the log step
        (0.5: anywhere between the midpoints to its neighbours) to a cheaper segment.
    max_rotations : int
        Longest rotation-locked segment tried, rotations.
    channels : sequence of str
        Channels to capture (``vm`` is required; ``uf`` and/or ``inj`` give the reference).
    capture_words : int
        The board's capture buffer, int16 words (``channels x samples`` must fit).
    max_decimation : int
        Largest decimation tried when a record does not fit the buffer.
    settle_tolerance, drift_time_constant_s : float
        See :func:`settle_ticks`.
    budget_s : float
        Board time the whole sweep may take, s.

    Returns
    -------
    SweepPlan

    Raises
    ------
    SweepBudgetError
        The plan needs more than ``budget_s`` of board time.
    SweepError
        Bad arguments, or a point that cannot be placed.
    """
    chans = tuple(channels)
    unknown = [c for c in chans if c not in CHANNELS]
    if unknown or "vm" not in chans or not ({"uf", "inj"} & set(chans)):
        raise SweepError(f"capture channels {chans!r}: need vm and uf and/or inj, of "
                         f"{', '.join(CHANNELS)}")
    if not 0 < f_min_hz < f_max_hz:
        raise SweepError(f"sweep band must satisfy 0 < f_min < f_max, got {f_min_hz}, {f_max_hz}")
    if rotation_hz is not None and not rotation_hz > 0:
        raise SweepError(f"rotation frequency must be > 0 Hz, got {rotation_hz!r}")
    if not 2 <= min_segments <= segments:
        raise SweepError(f"segments must satisfy 2 <= min_segments <= segments, got "
                         f"{min_segments}, {segments}")
    fs = loop.fmt.loop_rate_hz
    if f_max_hz > 0.2 * fs:
        raise SweepError(f"f_max {f_max_hz:g} Hz is above 0.2 x the loop rate ({0.2 * fs:g} Hz)")
    n_targets = max(2, round(points_per_decade * math.log10(f_max_hz / f_min_hz)) + 1)
    targets = np.geomspace(f_min_hz, f_max_hz, n_targets)
    win = window * math.log(f_max_hz / f_min_hz) / (n_targets - 1)
    settle: dict[float, int] = {}
    best: SweepPlan | None = None
    for k in range(segments, min_segments - 1, -1):
        try:
            points = _place(targets, k, fs, rotation_hz, min_segment_s, win, max_rotations,
                            len(chans), capture_words, max_decimation)
        except SweepError:
            if k == min_segments and best is None:
                raise
            continue
        for p in points:
            if p.freq_hz not in settle:
                settle[p.freq_hz] = settle_ticks(loop, p.freq_hz, settle_tolerance,
                                                 drift_time_constant_s)
        pts = tuple(replace(p, settle_ticks=settle[p.freq_hz]) for p in points)
        plan = SweepPlan(pts, rotation_hz, float(amplitude_m_s), chans)
        if best is None or plan.board_time_s < best.board_time_s:
            best = plan
        if plan.board_time_s <= budget_s:
            log.info("sweep plan: %d points %.1f Hz .. %.1f Hz, %d segments each, %.2f s of "
                     "board time", len(pts), pts[0].freq_hz, pts[-1].freq_hz, k,
                     plan.board_time_s)
            return plan
    assert best is not None
    raise SweepBudgetError(f"sweep needs {best.board_time_s:.2f} s of board time with "
                           f"{best.points[0].segments} segments per point, more than the "
                           f"{budget_s:g} s budget: use fewer points per decade, a narrower "
                           "band or a larger budget")


def _place(targets: np.ndarray, segments: int, fs: float, rotation_hz: float | None,
           min_segment_s: float, window: float, max_rotations: int, n_channels: int,
           capture_words: int, max_decimation: int) -> list[SweepPoint]:
    """The points of a plan with ``segments`` segments each (settling left at 0)."""
    points: list[SweepPoint] = []
    for f_t in targets:
        chosen = None
        for d in range(1, max_decimation + 1):
            rate = fs / d
            if f_t > rate / 8:
                break
            seg = _segment(f_t, rate, rotation_hz, math.ceil(min_segment_s * rate), window,
                           max_rotations)
            if seg is None:
                break
            if segments * seg.samples * n_channels <= capture_words:
                chosen = (d, seg)
                break
        if chosen is None:
            raise SweepError(f"no capture near {f_t:.1f} Hz: no segment of <= {max_rotations} "
                             f"rotations within the window, or none fits the "
                             f"{capture_words}-word buffer with decimation <= {max_decimation}")
        d, seg = chosen
        f = float(np.float32(seg.freq_hz))
        if points and f <= points[-1].freq_hz * (1 + 1e-9):
            continue
        points.append(SweepPoint(f, d, seg.samples, segments, seg.periods, seg.rotations, 0, fs))
    return points


# -- demodulation ------------------------------------------------------------------------------


def cic_gain(freq_hz: float | np.ndarray, decimation: int, loop_rate_hz: float,
             order: int = 3) -> np.ndarray:
    """Magnitude of the board's decimation filter, ``|sin(pi f D/fs) / (D sin(pi f/fs))|^3``.

    (``order`` 3: the board's CIC, docs/board.md.) Only needed when a phasor is compared with
    an absolute amplitude (the injection register); ratios of channels are unaffected, as
    every channel passes the same filter.
    """
    x = np.pi * np.asarray(freq_hz, dtype=float) / loop_rate_hz
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(np.abs(np.sin(x)) < 1e-300, 1.0,
                     np.sin(decimation * x) / (decimation * np.sin(x)))
    return np.abs(g) ** order


@dataclass(frozen=True)
class ChannelPhasor:
    """A channel's component at the injection frequency.

    Attributes
    ----------
    value : complex
        Phasor ``A e^{j phi}`` of ``A cos(w t + phi)``, ``t = 0`` at the record's first sample,
        in the channel's unit (m/s or V).
    deviations : ndarray of complex, shape (segments,)
        Per segment, the projection of the fit residual on the tone, minus their mean: each
        segment's estimate is ``value + deviations[k]``.
    """

    value: complex
    deviations: np.ndarray

    @property
    def segments(self) -> np.ndarray:
        """Per-segment estimates."""
        return self.value + self.deviations

    @property
    def variance(self) -> float:
        """Variance ``E |value - true|^2`` of the estimate (both quadratures together)."""
        k = self.deviations.size
        return float(np.sum(np.abs(self.deviations) ** 2) / (k * (k - 1)))


@dataclass(frozen=True)
class PointMeasurement:
    """The demodulated channels of one sweep point.

    Attributes
    ----------
    point : SweepPoint
    phasors : dict of str to ChannelPhasor
        ``vm`` and whichever of ``uf``, ``inj``, ``vr`` the capture had.
    injection_amplitude_m_s : float or None
        The injection register's amplitude, if given to :func:`demodulate`.
    residual_rms : dict of str to float
        Rms of each channel's fit residual (noise, unfitted disturbance), channel units.
    harmonics_hz : ndarray
        Rotation harmonics fitted jointly with the tone, Hz.
    """

    point: SweepPoint
    phasors: dict[str, ChannelPhasor]
    injection_amplitude_m_s: float | None
    residual_rms: dict[str, float]
    harmonics_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def freq_hz(self) -> float:
        """Injection frequency, Hz."""
        return self.point.freq_hz

    def coherence(self, x: str = "inj", y: str = "vm") -> float:
        """Magnitude-squared coherence of two channels at the injection frequency.

        Welch's estimate from the segment phasors, ``|sum Y_k X_k*|^2 / (sum |X_k|^2 sum
        |Y_k|^2)``: 1 for a noise-free linear response, ``SNR / (1 + SNR)`` per segment with
        noise (``SNR = |Y|^2 / E|dY_k|^2``).
        """
        a, b = self.phasors[x].segments, self.phasors[y].segments
        num = abs(np.sum(b * np.conj(a))) ** 2
        den = float(np.sum(np.abs(a) ** 2) * np.sum(np.abs(b) ** 2))
        return float(num / den) if den > 0 else 0.0


def _fit_harmonics(freq_hz: float, rotation_hz: float | None, rate_hz: float,
                   low_harmonics: int, harmonics_around: int) -> np.ndarray:
    if not rotation_hz:
        return np.zeros(0)
    h_top = int(math.floor(0.45 * rate_hz / rotation_hz))
    near = round(freq_hz / rotation_hz)
    orders = set(range(1, min(low_harmonics, h_top) + 1))
    orders |= {h for h in range(near - harmonics_around, near + harmonics_around + 1)
               if 1 <= h <= h_top}
    f = np.array(sorted(orders), dtype=float) * rotation_hz
    return f[np.abs(f - freq_hz) > 1e-9 * freq_hz]


def _least_squares(a: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``argmin |a x - y|`` by the normal equations, columns scaled to unit norm.

    The columns (Legendre polynomials, tones on whole or nearly whole periods) are nearly
    orthogonal, so the scaled Gram matrix is well conditioned (checked) and this is as
    accurate as an SVD solve and several times faster on a capture of 10^5 samples."""
    gram = a.T @ a
    d = np.sqrt(np.diag(gram))
    if np.any(d == 0):
        raise SweepError("demodulation basis has an empty column (a frequency at DC?)")
    g = gram / np.outer(d, d)
    cond = np.linalg.cond(g)
    if not cond < 1e8:
        raise SweepError(f"demodulation basis is ill-conditioned (cond {cond:.2g}): a fitted "
                         "harmonic too close to the injection")
    x = scipy.linalg.solve(g, (a.T @ y) / d[:, None], assume_a="pos")
    return x / d[:, None]


def demodulate(point: SweepPoint, capture: Mapping[str, np.ndarray],
               rotation_hz: float | None = None, *,
               injection_amplitude_m_s: float | None = None, low_harmonics: int = 8,
               harmonics_around: int = 3, drift_degree: int = 6) -> PointMeasurement:
    """Demodulate one point's capture at its injection frequency.

    Every channel is fitted by least squares over the last ``point.samples`` samples with
    Legendre polynomials of degree ``drift_degree`` (DC and the tails of closed-loop modes
    too slow to wait for), ``cos``/``sin`` at the injection frequency and at the rotation
    harmonics (the first ``low_harmonics`` -- the largest -- and ``harmonics_around`` on each
    side of the injection). The residual is then projected on the tone over each segment
    (:class:`ChannelPhasor`), which gives the uncertainty.

    Parameters
    ----------
    point : SweepPoint
        The plan's point (frequency, capture rate, segments).
    capture : mapping of str to ndarray
        Channel name (``vm``, ``uf``, ``inj``, ``vr``) to samples in SI units (m/s, V), all of
        one length >= ``point.samples``; the last ``point.samples`` are used.
    rotation_hz : float, optional
        Disk rotation frequency, Hz; ``None`` fits no harmonics.
    injection_amplitude_m_s : float, optional
        The amplitude the board was told to inject (its register), m/s. When given, the
        injection reference of :func:`analyze_sweep` takes its amplitude from it (times the
        decimation filter's gain) and only its phase from the ``inj`` channel.
    low_harmonics, harmonics_around : int
        Rotation harmonics fitted (see above).
    drift_degree : int
        Degree of the drift polynomial.

    Returns
    -------
    PointMeasurement
    """
    if "vm" not in capture:
        raise SweepError("capture has no vm channel")
    names = [c for c in CHANNELS if c in capture]
    extra = sorted(set(capture) - set(CHANNELS))
    if extra:
        raise SweepError(f"unknown capture channel(s): {', '.join(extra)}")
    data = [np.asarray(capture[c], dtype=float).ravel() for c in names]
    lengths = {d.size for d in data}
    if len(lengths) != 1:
        raise SweepError(f"capture channels differ in length: {sorted(lengths)}")
    n, have = point.samples, lengths.pop()
    if have < n:
        raise SweepError(f"capture at {point.freq_hz:.1f} Hz has {have} samples, the plan needs "
                         f"{n}")
    y = np.column_stack([d[have - n:] for d in data])
    if not np.all(np.isfinite(y)):
        raise SweepError(f"capture at {point.freq_hz:.1f} Hz holds non-finite samples")
    rate = point.rate_hz
    harm = _fit_harmonics(point.freq_hz, rotation_hz, rate, low_harmonics, harmonics_around)
    freqs = np.concatenate([[point.freq_hz], harm])
    t = np.arange(n) / rate
    cols = [legendre.legvander(np.linspace(-1.0, 1.0, n), drift_degree)]
    wt = 2 * np.pi * np.outer(t, freqs)
    cols += [np.cos(wt), np.sin(wt)]
    a = np.hstack(cols)
    coef = _least_squares(a, y)
    resid = y - a @ coef
    m = drift_degree + 1
    nf = freqs.size
    # A cos(wt + phi) = A cos(phi) cos(wt) - A sin(phi) sin(wt)
    tone = coef[m] - 1j * coef[m + nf]
    k, ns = point.segments, point.segment_samples
    rot = np.exp(-2j * np.pi * point.freq_hz * t).reshape(k, ns)
    proj = 2.0 / ns * np.einsum("ksc,ks->kc", resid.reshape(k, ns, -1), rot)
    dev = proj - proj.mean(axis=0)
    phasors = {c: ChannelPhasor(complex(tone[i]), dev[:, i].copy())
               for i, c in enumerate(names)}
    rms = {c: float(np.sqrt(np.mean(resid[:, i] ** 2))) for i, c in enumerate(names)}
    if injection_amplitude_m_s is not None:
        if not injection_amplitude_m_s > 0:
            raise SweepError(f"injection amplitude must be > 0, got {injection_amplitude_m_s!r}")
        if "inj" in phasors:
            seen = abs(phasors["inj"].value)
            want = injection_amplitude_m_s * float(cic_gain(point.freq_hz, point.decimation,
                                                            point.loop_rate_hz))
            if abs(seen / want - 1.0) > 0.05:
                raise SweepError(f"inj channel shows {seen * 1e3:.3f} mm/s at "
                                 f"{point.freq_hz:.1f} Hz, the register says "
                                 f"{want * 1e3:.3f} mm/s: check the LSB or the register")
    log.debug("demodulated %.2f Hz: |vm| %.3g, residual rms %s", point.freq_hz,
              abs(phasors["vm"].value), rms)
    return PointMeasurement(point, phasors, injection_amplitude_m_s, rms, harm)


# -- responses ---------------------------------------------------------------------------------


def controller_response(controller: ControllerLike | control.LTI, f_hz: np.ndarray,
                        rate_hz: float) -> np.ndarray:
    """``C(e^{j 2 pi f / rate})`` of the board's controller, V per m/s.

    ``controller`` is a :class:`design.discretize.DiscreteController`, a
    :class:`design.fixedpoint.QuantizedController`, a ``(zeros, poles, gain)`` tuple in the z
    plane, or a discrete python-control system at the loop rate.
    """
    f = np.asarray(f_hz, dtype=float)
    z = np.exp(2j * np.pi * f / rate_hz)
    if isinstance(controller, control.LTI):
        if controller.isctime():
            raise SweepError("the board's controller must be discrete (at the loop rate)")
        if controller.dt not in (True, None) and abs(controller.dt * rate_hz - 1) > 1e-9:
            raise SweepError(f"controller sample time {controller.dt} s is not 1/{rate_hz:g} Hz")
        return np.asarray(controller(z), dtype=complex).reshape(f.shape)
    try:
        zeros, poles, gain = controller_zpk(controller)
    except DesignError as exc:
        raise SweepError(str(exc)) from None
    return zpk_response(zeros, poles, gain, z)


@dataclass(frozen=True)
class SweepResult:
    """The measured loop at the sweep's frequencies.

    Every response comes with its standard uncertainty ``*_std``, the square root of
    ``E |estimate - true|^2`` (both quadratures together: each of the real and imaginary
    parts has ``std / sqrt 2``).

    Attributes
    ----------
    freq_hz : ndarray
        Injection frequencies, Hz.
    T, S, L, G : ndarray of complex
        Complementary sensitivity (v_m / injection, eq. 5), sensitivity ``1 - T``, loop
        ``T / (1 - T)`` and plant ``L / C`` (DAC value in V to v_m in m/s, as the controller
        sees it: ZOH, driver, computation delay).
    T_std, S_std, L_std, G_std : ndarray
        Their uncertainties.
    C : ndarray of complex
        The board's controller at ``freq_hz``, V per m/s.
    coherence : ndarray
        Welch coherence between the injection and v_m (or between u_f and v_m when the
        capture has no inj channel) at each point.
    reference : str
        ``"uf"`` (injection reconstructed as ``v_m + z^d u_f / C``) or ``"inj"``.
    T_inj, T_inj_std : ndarray or None
        T against the inj channel, when the capture had it (a cross-check of the reference).
    loop_rate_hz : float
    dof : ndarray or None
        Degrees of freedom of each point's variance, ``2 (segments - 1)``.
    """

    freq_hz: np.ndarray
    T: np.ndarray
    T_std: np.ndarray
    S: np.ndarray
    S_std: np.ndarray
    L: np.ndarray
    L_std: np.ndarray
    G: np.ndarray
    G_std: np.ndarray
    C: np.ndarray
    coherence: np.ndarray
    reference: str
    loop_rate_hz: float
    T_inj: np.ndarray | None = None
    T_inj_std: np.ndarray | None = None
    dof: np.ndarray | None = None

    @property
    def omega_rad_s(self) -> np.ndarray:
        """Frequencies in rad/s (the FRDs' axis)."""
        return 2 * np.pi * self.freq_hz

    def _frd(self, data: np.ndarray, name: str) -> control.FrequencyResponseData:
        return control.frd(data, self.omega_rad_s, 1.0 / self.loop_rate_hz, name=name)

    @property
    def complementary(self) -> control.FrequencyResponseData:
        """T as a python-control FRD (rad/s, discrete timebase)."""
        return self._frd(self.T, "T")

    @property
    def sensitivity(self) -> control.FrequencyResponseData:
        """S as a python-control FRD."""
        return self._frd(self.S, "S")

    @property
    def loop(self) -> control.FrequencyResponseData:
        """L as a python-control FRD."""
        return self._frd(self.L, "L")

    @property
    def plant(self) -> control.FrequencyResponseData:
        """G as a python-control FRD (V to m/s)."""
        return self._frd(self.G, "G")

    def frds(self) -> dict[str, control.FrequencyResponseData]:
        """``{"T": ..., "S": ..., "L": ..., "G": ...}``."""
        return {"T": self.complementary, "S": self.sensitivity, "L": self.loop,
                "G": self.plant}

    def consistency(self) -> np.ndarray | None:
        """``|T - T_inj| / sqrt(T_std^2 + T_inj_std^2)`` per point, or None without inj.

        A few sigma everywhere: the two references agree. Much more, growing where ``|S|``
        is small, points at the reference (a controller that is not the board's, the delay,
        the inj channel's quantization).
        """
        if self.T_inj is None or self.reference == "inj":
            return None
        return np.abs(self.T - self.T_inj) / np.hypot(self.T_std, self.T_inj_std)


def _ratio(num: ChannelPhasor, den: ChannelPhasor) -> tuple[complex, np.ndarray]:
    """``num / den`` and its per-segment first-order deviations."""
    r = num.value / den.value
    return r, (num.deviations - r * den.deviations) / den.value


def _std(dev: np.ndarray) -> float:
    k = dev.size
    d = dev - dev.mean()
    return float(np.sqrt(np.sum(np.abs(d) ** 2) / (k * (k - 1))))


def analyze_sweep(measurements: Sequence[PointMeasurement], controller: ControllerLike |
                  control.LTI, fmt: BoardFormat, reference: str = "auto") -> SweepResult:
    """T, S, L and the plant from a sweep's demodulated points.

    Reference. ``T`` is v_m over the injection. The ``inj`` channel records the injection
    quantized to the v_m LSB, and nothing dithers it: at 4 mm/s (41 LSB) its fundamental is
    biased by about 5e-4 in amplitude and, at frequencies with short sample patterns, up to
    6e-4 rad in phase. That is harmless for T, but ``G = T / ((1 - T) C)`` multiplies a
    relative error of T by ``1 / |S|`` -- 20 to 40 where the loop gain is high -- so the
    plant would be off by percent at the low end. The injection is therefore reconstructed
    from the channels the noise dithers: ``i = v_m + e``, with the error ``e = z^d u_f / C``
    (u_f samples the DAC value held ``d`` ticks after the controller computed it), which
    gives ``L = z^-d C V_m / U_f`` and ``T = L / (1 + L)``. ``reference="auto"`` uses this
    when the capture has u_f, else the inj channel (with the register's amplitude when the
    demodulation was given it).

    Parameters
    ----------
    measurements : sequence of PointMeasurement
        From :func:`demodulate`, one per point, in any order (sorted by frequency here).
    controller : DiscreteController, QuantizedController, (z, p, k) or discrete control.LTI
        The controller read back from the board (V per m/s at the loop rate).
    fmt : BoardFormat
        Loop rate and computation delay.
    reference : {"auto", "uf", "inj"}

    Returns
    -------
    SweepResult
    """
    if reference not in ("auto", "uf", "inj"):
        raise SweepError(f"reference must be 'auto', 'uf' or 'inj', got {reference!r}")
    if len(measurements) < 1:
        raise SweepError("no sweep points to analyse")
    ms = sorted(measurements, key=lambda m: m.freq_hz)
    have_uf = all("uf" in m.phasors for m in ms)
    have_inj = all("inj" in m.phasors for m in ms)
    ref = ("uf" if have_uf else "inj") if reference == "auto" else reference
    if ref == "uf" and not have_uf:
        raise SweepError("reference 'uf' needs the uf channel in every capture")
    if ref == "inj" and not have_inj:
        raise SweepError("reference 'inj' needs the inj channel in every capture")
    rate = fmt.loop_rate_hz
    f = np.array([m.freq_hz for m in ms])
    c = controller_response(controller, f, rate)
    if np.any(c == 0) or not np.all(np.isfinite(c)):
        raise SweepError("the controller's response is zero or infinite at a sweep frequency")
    zd = np.exp(-2j * np.pi * f * fmt.delay_ticks / rate)  # z^-d
    n = f.size
    out = {q: np.zeros(n, complex) for q in ("T", "S", "L", "G")}
    std = {q: np.zeros(n) for q in ("T", "S", "L", "G")}
    t_inj = np.zeros(n, complex) if have_inj else None
    t_inj_std = np.zeros(n) if have_inj else None
    coh = np.zeros(n)
    for i, m in enumerate(ms):
        vm = m.phasors["vm"]
        if have_inj:
            inj = m.phasors["inj"]
            if m.injection_amplitude_m_s is not None:
                amp = m.injection_amplitude_m_s * float(
                    cic_gain(m.freq_hz, m.point.decimation, m.point.loop_rate_hz))
                inj = ChannelPhasor(amp * inj.value / abs(inj.value), inj.deviations)
            ti, dti = _ratio(vm, inj)
            t_inj[i], t_inj_std[i] = ti, _std(dti)
            coh[i] = m.coherence("inj", "vm")
        else:
            coh[i] = m.coherence("uf", "vm")
        if ref == "uf":
            r, dr = _ratio(vm, m.phasors["uf"])     # V_m / U_f = z^d G
            g, dg = zd[i] * r, zd[i] * dr
            loop = c[i] * g
            dl = c[i] * dg
            t = loop / (1 + loop)
            dt = dl / (1 + loop) ** 2
        else:
            t, dt = t_inj[i], dti
            loop = t / (1 - t)
            dl = dt / (1 - t) ** 2
            g, dg = loop / c[i], dl / c[i]
        for q, v, d in (("T", t, dt), ("S", 1 - t, -dt), ("L", loop, dl), ("G", g, dg)):
            out[q][i], std[q][i] = v, _std(d)
    log.info("sweep analysed: %d points, reference %s, median coherence %.4f", n, ref,
             float(np.median(coh)))
    dof = np.array([2.0 * (m.point.segments - 1) for m in ms])
    return SweepResult(f, out["T"], std["T"], out["S"], std["S"], out["L"], std["L"],
                       out["G"], std["G"], c, coh, ref, rate, t_inj, t_inj_std, dof)
