"""The run's figures as PNG files: the paper's Figs. 7-11, loop Bode plots, gain adjustment.

Every function takes plain numpy arrays in SI units (m/s, s, Hz, linear magnitudes, complex
frequency responses), converts to the operator's units (mm/s, ms, dB) only for drawing, and
writes one PNG atomically (temporary file + ``os.replace``). matplotlib is imported inside the
functions, with the Agg canvas and no pyplot state, so importing this module is cheap and
plotting works without a display.

The standard file names and their captions are in :data:`FIGURES`; the report
(:mod:`bench.report`) shows them in that order.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import BenchError
from bench.files import AtomicFile
from bench.report import STANDARD_FIGURES
from bench.units import MM_PER_M, MS_PER_S

__all__ = [
    "FIGURES",
    "PlotError",
    "loop_band",
    "loop_responses",
    "plot_disturbance_spectra",
    "plot_gain_adjustment",
    "plot_lmin_weight",
    "plot_loop_bode",
    "plot_reference_profile",
    "plot_seek",
    "plot_seek_comparison",
    "plot_sweep_bode",
]

FIGURES: dict[str, str] = STANDARD_FIGURES
"""Standard figure file stems (``figures/<stem>.png``) and their captions, in report order."""


_COLORS = {
    "main": "#1f4e9a", "second": "#c0392b", "third": "#2e8b57", "band": "#7fa6d9",
    "ref": "#444444", "tol": "#c0392b", "limit": "#e67e22", "grid": "#d0d0d0",
}


class PlotError(BenchError):
    """Data that cannot be plotted (wrong shape, non-finite, empty); exit code 2."""


# ---------------------------------------------------------------------------------------------
# input checks


def _vector(name: str, value: Any, *, positive: bool = False, complex_ok: bool = False,
            length: int | None = None) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.size == 0:
        raise PlotError(f"{name} must be a non-empty 1-D array, got shape {arr.shape}")
    if np.iscomplexobj(arr) and not complex_ok:
        raise PlotError(f"{name} must be real")
    arr = arr.astype(complex if complex_ok else float)
    if not np.all(np.isfinite(arr)):
        raise PlotError(f"{name} holds {int(np.sum(~np.isfinite(arr)))} non-finite value(s)")
    if positive and np.any(arr.real <= 0):
        raise PlotError(f"{name} must be > 0 everywhere (it is drawn on a log axis)")
    if length is not None and arr.size != length:
        raise PlotError(f"{name} has {arr.size} points, expected {length}")
    return arr


def _positive_scalar(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PlotError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise PlotError(f"{name} must be a positive finite number, got {value!r}")
    return v


# ---------------------------------------------------------------------------------------------
# figure plumbing


def _figure(rows: int = 1, *, height: float = 4.2, sharex: bool = True,
            ratios: Sequence[float] | None = None) -> tuple[Any, list[Any]]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.6, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=sharex, squeeze=False,
                        gridspec_kw={"height_ratios": ratios} if ratios else None)[:, 0]
    for ax in axes:
        ax.grid(True, which="major", color=_COLORS["grid"], linewidth=0.8)
        ax.grid(True, which="minor", color=_COLORS["grid"], linewidth=0.4, alpha=0.6)
        ax.tick_params(labelsize=9)
    return fig, list(axes)


def _save(fig: Any, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise PlotError(f"{path}: figures are written as PNG; use a .png file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    with AtomicFile(path) as f:
        fig.savefig(f.stream, format="png", dpi=fig.dpi)
    return path


def _db(mag: np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.maximum(np.abs(mag), 1e-300))


def _log_frequency_axis(ax: Any, f: np.ndarray) -> None:
    ax.set_xscale("log")
    ax.set_xlim(float(f.min()), float(f.max()))


def _ordinal(n: int) -> str:
    return f"{n}×"


# ---------------------------------------------------------------------------------------------
# paper figures 7-11


def plot_disturbance_spectra(
    path: str | os.PathLike[str],
    spectra: Mapping[float, tuple[Any, Any]],
    harmonics: Mapping[float, tuple[Any, Any]] | None = None,
    *,
    disks: Mapping[float, int] | None = None,
    frequency_range_hz: tuple[float, float] | None = None,
    title: str = "Estimated velocity disturbance",
) -> Path:
    """Amplitude spectra of the estimated velocity disturbance, one panel per disk speed.

    Parameters
    ----------
    path : path-like
        The PNG to write.
    spectra : mapping rpm -> (frequency_hz, amplitude_m_s)
        The amplitude spectrum at each speed: frequencies in Hz (the DC bin is dropped, the
        axis is logarithmic) and amplitudes in m/s of the sinusoid at each frequency.
    harmonics : mapping rpm -> (frequency_hz, amplitude_m_s), optional
        The rotation harmonics picked at each speed, marked and numbered (1x, 2x, ...).
    disks : mapping rpm -> int, optional
        How many disks each spectrum averages (shown in the panel title).
    frequency_range_hz : (float, float), optional
        The frequency axis' range in Hz; by default from a quarter of the lowest rotation
        frequency to 60 times the highest (the harmonics that matter), within the data.
    title : str
        Figure title.

    Returns
    -------
    pathlib.Path
    """
    if not spectra:
        raise PlotError("spectra is empty: nothing to plot")
    speeds = sorted(spectra, key=float)
    fig, axes = _figure(len(speeds), height=2.0 + 2.3 * len(speeds))
    f_lo, f_hi = math.inf, 0.0
    for ax, rpm in zip(axes, speeds, strict=True):
        f, a = spectra[rpm]
        f = _vector(f"spectra[{rpm}] frequency_hz", f)
        a = _vector(f"spectra[{rpm}] amplitude_m_s", a, length=f.size)
        keep = f > 0
        if not np.any(keep):
            raise PlotError(f"spectra[{rpm}] has no positive frequency")
        f, a = f[keep], a[keep]
        f_lo, f_hi = min(f_lo, float(f.min())), max(f_hi, float(f.max()))
        rot_hz = float(rpm) / 60.0
        ax.plot(f, a * MM_PER_M, color=_COLORS["main"], linewidth=0.9, label="spectrum")
        if harmonics and rpm in harmonics:
            hf, ha = harmonics[rpm]
            hf = _vector(f"harmonics[{rpm}] frequency_hz", hf, positive=True)
            ha = _vector(f"harmonics[{rpm}] amplitude_m_s", ha, length=hf.size)
            ax.plot(hf, ha * MM_PER_M, "o", color=_COLORS["second"], markersize=5,
                    markerfacecolor="none", markeredgewidth=1.4, label="picked harmonics")
            for fk, ak in zip(hf, ha, strict=True):
                n = int(round(fk / rot_hz))
                ax.annotate(_ordinal(n), (fk, ak * MM_PER_M), textcoords="offset points",
                            xytext=(4, 5), fontsize=8, color=_COLORS["second"])
        n_disks = f", average of {disks[rpm]} disks" if disks and rpm in disks else ""
        ax.set_title(f"{float(rpm):g} rpm (rotation {rot_hz:g} Hz){n_disks}", fontsize=10)
        ax.set_ylabel("amplitude [mm/s]")
        ax.legend(fontsize=8, loc="upper right")
    if frequency_range_hz is None:
        rot = [float(r) / 60.0 for r in speeds]
        lo, hi = max(f_lo, min(rot) / 4.0), min(f_hi, 60.0 * max(rot))
        frequency_range_hz = (lo, hi) if lo < hi else (f_lo, f_hi)
    lo, hi = (float(x) for x in frequency_range_hz)
    if not 0 < lo < hi:
        raise PlotError(f"frequency_range_hz must be (low, high) with 0 < low < high, "
                        f"got {frequency_range_hz}")
    for ax, rpm in zip(axes, speeds, strict=True):
        ax.set_xscale("log")
        ax.set_xlim(lo, hi)
        f, a = (np.asarray(x, dtype=float) for x in spectra[rpm])
        inside = (f >= lo) & (f <= hi)
        top = float(np.max(a[inside])) if np.any(inside) else float(np.max(a))
        if harmonics and rpm in harmonics:
            top = max(top, float(np.max(np.asarray(harmonics[rpm][1], dtype=float))))
        ax.set_ylim(0.0, 1.15 * top * MM_PER_M if top > 0 else 1.0)
    axes[-1].set_xlabel("frequency [Hz]")
    fig.suptitle(title, fontsize=12)
    return _save(fig, path)


def plot_reference_profile(
    path: str | os.PathLike[str],
    time_s: Any,
    reference_m_s: Any,
    *,
    tracks: int | None = None,
    track_pitch_m: float | None = None,
    title: str = "Reference velocity of the fine seek",
) -> Path:
    """The seek's reference velocity against time (paper Fig. 9).

    Parameters
    ----------
    path : path-like
        The PNG to write.
    time_s, reference_m_s : array_like
        Time in s and the reference velocity v_r in m/s.
    tracks : int, optional
        The seek length in tracks (shown in the title).
    track_pitch_m : float, optional
        Track pitch in m; with it the distance covered (integral of v_r) is drawn on a second
        axis in tracks.
    title : str
        Figure title.
    """
    t = _vector("time_s", time_s)
    v = _vector("reference_m_s", reference_m_s, length=t.size)
    fig, (ax,) = _figure(1)
    ax.plot(t * MS_PER_S, v * MM_PER_M, color=_COLORS["main"], linewidth=1.4, label="v_r")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("reference velocity [mm/s]")
    ax.set_xlim(float(t.min() * MS_PER_S), float(t.max() * MS_PER_S))
    peak = int(np.argmax(np.abs(v)))
    ax.annotate(f"peak {v[peak] * MM_PER_M:.1f} mm/s", (t[peak] * MS_PER_S, v[peak] * MM_PER_M),
                textcoords="offset points", xytext=(8, -14), fontsize=8)
    handles, labels = ax.get_legend_handles_labels()
    if track_pitch_m is not None:
        pitch = _positive_scalar("track_pitch_m", track_pitch_m)
        distance = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        ax2 = ax.twinx()
        line = ax2.plot(t * MS_PER_S, distance / pitch, color=_COLORS["third"], linewidth=1.0,
                        linestyle="--", label="distance")[0]
        ax2.set_ylabel("distance [tracks]", color=_COLORS["third"])
        ax2.tick_params(axis="y", colors=_COLORS["third"], labelsize=9)
        handles.append(line)
        labels.append("distance")
    if float(v.min()) >= 0.0:  # a forward seek: both axes start at 0 so their zeros align
        ax.set_ylim(0.0, 1.08 * float(v.max()) * MM_PER_M)
        if track_pitch_m is not None:
            ax2.set_ylim(0.0, 1.08 * float(distance.max()) / pitch)
    ax.legend(handles, labels, fontsize=8, loc="center right")
    ax.set_title(title + (f" ({tracks} tracks)" if tracks else ""), fontsize=11)
    return _save(fig, path)


def plot_lmin_weight(
    path: str | os.PathLike[str],
    frequency_hz: Any,
    lmin: Any,
    weight: Any,
    *,
    loop: Any = None,
    rotation_hz: Sequence[float] = (),
    title: str = "Minimum open-loop gain and weight",
) -> Path:
    """L_min against |W| in dB (paper Fig. 10).

    Parameters
    ----------
    path : path-like
        The PNG to write.
    frequency_hz : array_like
        Frequency grid in Hz (> 0).
    lmin : array_like
        The minimum open-loop gain magnitude (linear, dimensionless) on that grid.
    weight : array_like
        |W(j 2 pi f)| (linear) or the complex response W(j 2 pi f).
    loop : array_like, optional
        |L| (or complex L) of the designed nominal loop, for comparison.
    rotation_hz : sequence of float
        Rotation frequencies to mark with vertical lines (one per disk speed).
    title : str
        Figure title.

    Notes
    -----
    Frequencies where |W| < L_min, i.e. where the weight does not cover the requirement, are
    marked in red: the design would not guarantee the velocity error there.
    """
    f = _vector("frequency_hz", frequency_hz, positive=True)
    lm = np.abs(_vector("lmin", lmin, complex_ok=True, length=f.size))
    w = np.abs(_vector("weight", weight, complex_ok=True, length=f.size))
    fig, (ax,) = _figure(1, height=4.6)
    ax.plot(f, _db(lm), color=_COLORS["second"], linewidth=1.2, label="L_min")
    ax.plot(f, _db(w), color=_COLORS["main"], linewidth=1.6, label="|W|")
    if loop is not None:
        lo = np.abs(_vector("loop", loop, complex_ok=True, length=f.size))
        ax.plot(f, _db(lo), color=_COLORS["third"], linewidth=1.0, linestyle="--",
                label="|L| nominal")
    short = (w < lm) & (lm > 1e-12)
    if np.any(short):
        ax.plot(f[short], _db(lm[short]), "x", color=_COLORS["tol"], markersize=5,
                label="|W| < L_min")
    for i, fr in enumerate(rotation_hz):
        ax.axvline(float(fr), color=_COLORS["ref"], linewidth=0.8, linestyle=":",
                   label="rotation" if i == 0 else None)
    ax.axhline(0.0, color=_COLORS["ref"], linewidth=0.8)
    _log_frequency_axis(ax, f)
    finite = np.concatenate([_db(lm[lm > 0]), _db(w)])
    ax.set_ylim(max(float(finite.min()) - 5.0, -80.0), float(finite.max()) + 10.0)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("magnitude [dB]")
    ax.set_title(title, fontsize=11)
    ax.legend(fontsize=8, loc="upper right")
    return _save(fig, path)


def _seek_data(name: str, score: Any) -> dict[str, Any]:
    """The arrays and checks of a :class:`bench.seek_test.SeekScore`, checked for drawing."""
    try:
        t = _vector(f"{name}.time_s", score.time_s)
        n = t.size
        data = {
            "t": t,
            "vm": _vector(f"{name}.velocity_m_s", score.velocity_m_s, length=n),
            "vr": _vector(f"{name}.reference_m_s", score.reference_m_s, length=n),
            "e": _vector(f"{name}.error_m_s", score.error_m_s, length=n),
            "end": int(score.profile_end), "stop": int(score.arrival_end),
            "checks": {c.key: c for c in score.checks},
            "f_h": np.asarray(score.harmonic_hz, dtype=float),
            "a_h": np.asarray(score.harmonic_error_m_s, dtype=float),
            "passed": bool(score.passed),
        }
    except AttributeError as exc:
        raise PlotError(f"{name}: not a scored seek test ({exc})") from None
    if not 0 < data["end"] < data["stop"] <= n:
        raise PlotError(f"{name}: the arrival window [{data['end']}, {data['stop']}) does not "
                        f"lie in the {n}-sample capture")
    missing = {"tracking_error_mm_s", "max_error_mm_s", "residual_mm_s"} - set(data["checks"])
    if missing:
        raise PlotError(f"{name}: the score lacks the check(s) {', '.join(sorted(missing))}")
    for c in data["checks"].values():
        _positive_scalar(f"{name} limit of {c.label}", c.limit_m_s)
    if data["f_h"].shape != data["a_h"].shape:
        raise PlotError(f"{name}: {data['f_h'].size} harmonic frequencies but "
                        f"{data['a_h'].size} amplitudes")
    return data


def _verdict_text(c: Any) -> str:
    """``"2.47 mm/s > 1 mm/s: FAIL"`` for a check."""
    sign = "≤" if c.passed else ">"
    return (f"{c.value_m_s * MM_PER_M:.3g} mm/s {sign} {c.spec.limit} "
            f"{c.limit_m_s * MM_PER_M:.3g} mm/s: {'pass' if c.passed else 'FAIL'}")


def _title(title: str, passed: bool, failed: Sequence[str]) -> tuple[str, str]:
    if passed:
        return f"{title}: PASS", _COLORS["third"]
    return f"{title}: FAIL ({', '.join(failed)})", _COLORS["second"]


def plot_seek(path: str | os.PathLike[str], score: Any, *, title: str = "Seek test") -> Path:
    """A scored seek test as the paper's Fig. 11, with the limits its verdict used.

    Three panels: the measured velocity against the reference; the velocity error during the
    move and at arrival against ±tolerance (the worst point of each window marked and
    labelled with its figure, limit and verdict; the trace after the arrival window, which is
    not scored, in grey); the track-following error at each rotation harmonic against v_emx
    (eq. 12). The title carries the verdict and names the failed checks.

    Parameters
    ----------
    path : path-like
        The PNG to write.
    score : bench.seek_test.SeekScore
        The scored seek test (SI units); its checks give the figures, the limits and the
        verdicts drawn, so the figure cannot disagree with the verdict.
    title : str
        Figure title (the verdict is appended).
    """
    d = _seek_data("score", score)
    t_ms = d["t"] * MS_PER_S
    e_mm = d["e"] * MM_PER_M
    end, stop = d["end"], d["stop"]
    tracking, harmonic, residual = (d["checks"][k] for k in (
        "tracking_error_mm_s", "max_error_mm_s", "residual_mm_s"))
    tol = tracking.limit_m_s
    fig, (ax_v, ax_e, ax_h) = _figure(3, height=9.4, sharex=False, ratios=(1.0, 1.1, 0.8))
    ax_e.sharex(ax_v)
    ax_v.plot(t_ms, d["vr"] * MM_PER_M, color=_COLORS["ref"], linewidth=1.0, linestyle="--",
              label="reference v_r")
    ax_v.plot(t_ms, d["vm"] * MM_PER_M, color=_COLORS["main"], linewidth=0.9,
              label="measured v_m (bias removed)")
    ax_v.set_ylabel("velocity [mm/s]")
    ax_v.legend(fontsize=8, loc="upper right")
    text, color = _title(title, d["passed"], [c.label for c in score.failed])
    ax_v.set_title(text, fontsize=11, color=color)

    ax_e.plot(t_ms[:stop], e_mm[:stop], color=_COLORS["main"], linewidth=0.8,
              label="error v_r - v_m, scored")
    if stop < t_ms.size:
        ax_e.plot(t_ms[stop - 1:], e_mm[stop - 1:], color="#9aa0a8", linewidth=0.8,
                  label="after arrival (not scored in time; see the harmonics)")
    for sign in (1, -1):
        ax_e.axhline(sign * tol * MM_PER_M, color=_COLORS["tol"], linewidth=1.2, linestyle="--",
                     label=f"±tolerance {tol * MM_PER_M:.3g} mm/s" if sign > 0 else None)
    for ax in (ax_v, ax_e):
        ax.axvspan(t_ms[end], t_ms[stop - 1], color=_COLORS["band"], alpha=0.25,
                   label="arrival window" if ax is ax_e else None)
    i_move = int(np.argmax(np.abs(e_mm[:stop])))
    i_arr = end + int(np.argmax(np.abs(e_mm[end:stop])))
    ax_e.plot([t_ms[i_move]], [e_mm[i_move]], "o", markersize=6, markerfacecolor="none",
              markeredgecolor=_COLORS["second"] if not tracking.passed else _COLORS["third"],
              markeredgewidth=1.5,
              label=f"tracking error during the move {_verdict_text(tracking)}")
    ax_e.plot([t_ms[i_arr]], [e_mm[i_arr]], "s", markersize=5,
              color=_COLORS["second"] if not residual.passed else _COLORS["third"],
              label=f"residual at arrival {_verdict_text(residual)}")
    span = max(1.6 * tol * MM_PER_M, 1.12 * float(np.max(np.abs(e_mm))))
    ax_e.set_ylim(-span, span)
    ax_e.set_xlim(float(t_ms.min()), float(t_ms.max()))
    ax_e.set_xlabel("time [ms]")
    ax_e.set_ylabel("velocity error [mm/s]")
    # below the panel: inside it would hide part of the trace it explains
    ax_e.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2,
                frameon=False)

    _harmonic_panel(ax_h, [("", d)], harmonic.limit_m_s)
    return _save(fig, path)


def _harmonic_panel(ax: Any, items: Sequence[tuple[str, dict[str, Any]]],
                    v_emx_m_s: float) -> None:
    """Bars of the track-following error at each rotation harmonic against v_emx."""
    colors = [_COLORS["main"], _COLORS["second"], _COLORS["third"], "#8e44ad"]
    width = 0.8 / len(items)
    top = v_emx_m_s * MM_PER_M
    for j, (label, d) in enumerate(items):
        c = d["checks"]["max_error_mm_s"]
        n = np.arange(1, d["a_h"].size + 1)
        amp = d["a_h"] * MM_PER_M
        name = f"{label}: " if label else ""
        ax.bar(n + (j - (len(items) - 1) / 2) * width, amp, width=width * 0.95,
               color=colors[j % len(colors)], alpha=0.85,
               label=f"{name}track-following error at a harmonic, max {_verdict_text(c)}")
        if amp.size:
            top = max(top, float(amp.max()))
    ax.axhline(v_emx_m_s * MM_PER_M, color=_COLORS["limit"], linewidth=1.2, linestyle=":",
               label=f"v_emx {v_emx_m_s * MM_PER_M:.3g} mm/s (eq. 12)")
    ax.set_ylim(0.0, 1.25 * top)
    ax.set_xlabel("rotation harmonic")
    ax.set_ylabel("|V_e| [mm/s]")
    ax.legend(fontsize=7.5, loc="upper right")


# ---------------------------------------------------------------------------------------------
# loop shapes


def loop_responses(controller: Any, plants: Sequence[Any], frequency_hz: Any) -> np.ndarray:
    """Frequency responses of ``L = C P`` for each plant, as the Bode plot takes them.

    Parameters
    ----------
    controller : control.LTI
        The controller, continuous or discrete (then evaluated at ``z = exp(j w dt)``).
    plants : sequence of control.LTI
        Plant models (driver included), the nominal one first.
    frequency_hz : array_like
        Frequencies in Hz.

    Returns
    -------
    numpy.ndarray, complex, shape (len(plants), len(frequency_hz))
    """
    f = _vector("frequency_hz", frequency_hz, positive=True)
    w = 2.0 * math.pi * f

    def response(sys: Any) -> np.ndarray:
        dt = getattr(sys, "dt", 0)
        x = np.exp(1j * w * dt) if dt not in (0, None, True) else 1j * w
        return np.asarray(sys(x), dtype=complex).reshape(-1)

    c = response(controller)
    return np.array([c * response(p) for p in plants])


def loop_band(loops: Any) -> dict[str, np.ndarray]:
    """Min/max over plants of |L|, angle L, |S| and |T| from open-loop responses.

    Parameters
    ----------
    loops : array_like, complex, shape (n_plants, n_frequencies)
        ``L(j w)`` for each plant.

    Returns
    -------
    dict
        ``"L"``, ``"S"``, ``"T"``: arrays of shape (2, n) with the min and max magnitude
        (linear); ``"phase_deg"``: (2, n) min and max of the unwrapped phase of L in degrees.
    """
    L = np.atleast_2d(np.asarray(loops, dtype=complex))
    if L.ndim != 2 or L.size == 0 or not np.all(np.isfinite(L)):
        raise PlotError("loops must be a finite complex array of shape (plants, frequencies)")
    S = 1.0 / (1.0 + L)
    T = L * S
    ph = np.degrees(np.unwrap(np.angle(L), axis=1))
    return {
        "L": np.vstack([np.abs(L).min(0), np.abs(L).max(0)]),
        "S": np.vstack([np.abs(S).min(0), np.abs(S).max(0)]),
        "T": np.vstack([np.abs(T).min(0), np.abs(T).max(0)]),
        "phase_deg": np.vstack([ph.min(0), ph.max(0)]),
    }


def _crossover(f: np.ndarray, L: np.ndarray) -> float | None:
    mag = np.abs(L)
    idx = np.flatnonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))
    if idx.size == 0:
        return None
    i = int(idx[-1])
    # interpolate log|L| linearly in log f
    x0, x1 = math.log(f[i]), math.log(f[i + 1])
    y0, y1 = math.log(mag[i]), math.log(mag[i + 1])
    return math.exp(x0 + (0.0 - y0) * (x1 - x0) / (y1 - y0))


def plot_loop_bode(
    path: str | os.PathLike[str],
    frequency_hz: Any,
    loops: Any,
    *,
    nominal_index: int = 0,
    weight: Any = None,
    title: str = "Loop shapes over the uncertainty set",
) -> Path:
    """Bode plots of L, S and T for the nominal plant with the uncertainty band.

    Parameters
    ----------
    path : path-like
        The PNG to write.
    frequency_hz : array_like
        Frequencies in Hz.
    loops : array_like, complex, shape (n_plants, n_frequencies)
        Open-loop responses L(j w) for the nominal plant and the vertex and sampled plants
        (see :func:`loop_responses`); the band is their min/max (:func:`loop_band`).
    nominal_index : int
        Row of ``loops`` that is the nominal plant.
    weight : array_like, optional
        |W| (or complex W) on the grid; ``1/|W|`` is drawn on the S panel: the design meets
        ``||W S||inf < 1`` where |S| stays below it.
    title : str
        Figure title.
    """
    f = _vector("frequency_hz", frequency_hz, positive=True)
    L = np.atleast_2d(np.asarray(loops, dtype=complex))
    if L.ndim != 2 or L.shape[1] != f.size:
        raise PlotError(f"loops must have shape (plants, {f.size}), got {L.shape}")
    if not 0 <= nominal_index < L.shape[0]:
        raise PlotError(f"nominal_index {nominal_index} is outside the {L.shape[0]} plants")
    band = loop_band(L)
    Ln = L[nominal_index]
    Sn = 1.0 / (1.0 + Ln)
    Tn = Ln * Sn
    phase_n = np.degrees(np.unwrap(np.angle(Ln)))
    fig, (ax_m, ax_p, ax_s) = _figure(3, height=8.4, ratios=(1.1, 0.8, 1.1))
    n = L.shape[0]
    band_label = f"band over {n - 1} other plants" if n > 1 else None

    def shade(ax: Any, key: str, color: str) -> None:
        if n > 1:
            ax.fill_between(f, _db(band[key][0]), _db(band[key][1]), color=color, alpha=0.25,
                            linewidth=0, label=band_label if key != "T" else None)

    shade(ax_m, "L", _COLORS["band"])
    ax_m.plot(f, _db(Ln), color=_COLORS["main"], linewidth=1.4, label="|L| nominal")
    ax_m.axhline(0.0, color=_COLORS["ref"], linewidth=0.8)
    fc = _crossover(f, Ln)
    if fc is not None:
        ax_m.axvline(fc, color=_COLORS["ref"], linewidth=0.8, linestyle=":",
                     label=f"crossover {fc:.4g} Hz")
        ax_p.axvline(fc, color=_COLORS["ref"], linewidth=0.8, linestyle=":")
        pm = 180.0 + float(np.interp(math.log(fc), np.log(f), phase_n))
        pm = (pm + 180.0) % 360.0 - 180.0
        ax_p.annotate(f"phase margin {pm:.1f}°", (fc, -180.0 + pm), textcoords="offset points",
                      xytext=(6, 6), fontsize=8)
    ax_m.set_ylabel("|L| [dB]")
    ax_m.legend(fontsize=8, loc="upper right")
    ax_m.set_title(title, fontsize=11)

    if n > 1:
        ax_p.fill_between(f, band["phase_deg"][0], band["phase_deg"][1],
                          color=_COLORS["band"], alpha=0.25, linewidth=0)
    ax_p.plot(f, phase_n, color=_COLORS["main"], linewidth=1.4)
    ax_p.axhline(-180.0, color=_COLORS["tol"], linewidth=0.8, linestyle="--", label="-180°")
    ax_p.set_ylabel("∠L [deg]")
    ax_p.legend(fontsize=8, loc="lower left")

    shade(ax_s, "S", _COLORS["band"])
    shade(ax_s, "T", "#e8b07a")
    ax_s.plot(f, _db(Sn), color=_COLORS["main"], linewidth=1.4, label="|S| nominal")
    ax_s.plot(f, _db(Tn), color=_COLORS["limit"], linewidth=1.4, label="|T| nominal")
    if weight is not None:
        w = np.abs(_vector("weight", weight, complex_ok=True, length=f.size))
        ax_s.plot(f, -_db(w), color=_COLORS["tol"], linewidth=1.0, linestyle="--",
                  label="1/|W| (bound on |S|)")
    ax_s.axhline(0.0, color=_COLORS["ref"], linewidth=0.8)
    s_db = _db(band["S"])
    ax_s.set_ylim(max(float(s_db.min()) - 5.0, -100.0), max(10.0, float(s_db.max()) + 6.0))
    ax_s.set_ylabel("|S|, |T| [dB]")
    ax_s.set_xlabel("frequency [Hz]")
    ax_s.legend(fontsize=8, loc="lower right", ncol=2)
    for ax in (ax_m, ax_p, ax_s):
        _log_frequency_axis(ax, f)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------
# gain adjustment and comparison


def plot_gain_adjustment(
    path: str | os.PathLike[str],
    phase_error_deg: Any,
    gain: Any,
    *,
    tolerance_deg: float = 0.2,
    frequency_hz: float | None = None,
    title: str = "Loop gain adjustment",
) -> Path:
    """Convergence of the loop gain adjustment: phase error and controller gain per iteration.

    Parameters
    ----------
    path : path-like
        The PNG to write.
    phase_error_deg : array_like
        Phase of the measured x/I minus the nominal phase, in degrees, at each iteration.
    gain : array_like
        The controller gain multiplier (dimensionless, 1 = the bootstrap controller) used at
        each iteration; the last is K_delta, and K_c = 1/K_delta.
    tolerance_deg : float
        The stopping tolerance on the phase error, in degrees.
    frequency_hz : float, optional
        The injection frequency (shown in the title).
    title : str
        Figure title.
    """
    ph = _vector("phase_error_deg", phase_error_deg)
    g = _vector("gain", gain, positive=True, length=ph.size)
    tol = _positive_scalar("tolerance_deg", tolerance_deg)
    it = np.arange(ph.size)
    fig, (ax_p, ax_g) = _figure(2, height=5.6)
    ax_p.axhspan(-tol, tol, color=_COLORS["third"], alpha=0.18,
                 label=f"tolerance ±{tol:g}°")
    ax_p.plot(it, ph, "o-", color=_COLORS["main"], linewidth=1.2, markersize=5,
              label="phase error")
    ax_p.axhline(0.0, color=_COLORS["ref"], linewidth=0.8)
    ax_p.annotate(f"{ph[-1]:+.3g}°", (it[-1], ph[-1]), textcoords="offset points",
                  xytext=(-10, 10), fontsize=8, ha="right")
    top = max(float(np.max(np.abs(ph))), 2.0 * tol)
    ax_p.set_ylim(-1.15 * top, 1.15 * top)
    ax_p.set_ylabel("phase error [deg]")
    ax_p.legend(fontsize=8, loc="upper right")
    at = f" at {frequency_hz:.5g} Hz" if frequency_hz else ""
    ax_p.set_title(f"{title}{at}", fontsize=11)
    ax_g.plot(it, g, "s-", color=_COLORS["second"], linewidth=1.2, markersize=5,
              label="controller gain")
    ax_g.annotate(f"K_delta = {g[-1]:.4g}\nK_c = {1.0 / g[-1]:.4g}", (it[-1], g[-1]),
                  textcoords="offset points", xytext=(-70, 12), fontsize=8)
    ax_g.set_ylabel("gain multiplier [1]")
    ax_g.set_xlabel("iteration")
    ax_g.set_xticks(it)
    ax_g.legend(fontsize=8, loc="lower right")
    pad = 0.5
    ax_g.set_xlim(-pad, it[-1] + pad)
    return _save(fig, path)


def plot_seek_comparison(
    path: str | os.PathLike[str],
    scores: Mapping[str, Any],
    *,
    title: str = "Seek test: designed loop and the paper's controller (16)",
) -> Path:
    """Several controllers' seek tests on the same board and disk, scored the same way.

    Two panels: each controller's velocity error against ±tolerance, the legend giving its
    tracking error and residual with their verdicts (each trace drawn over its own scored
    window); the track-following error at each rotation harmonic against v_emx.

    Parameters
    ----------
    path : path-like
        The PNG to write.
    scores : mapping label -> bench.seek_test.SeekScore
        The scored seek tests (e.g. ``"designed"`` and ``"paper's (16)"``); all must have
        been scored against the same limits.
    title : str
        Figure title.
    """
    if not scores:
        raise PlotError("scores is empty: nothing to compare")
    items = [(label, _seek_data(f"scores[{label!r}]", sc)) for label, sc in scores.items()]
    limits = {(d["checks"]["tracking_error_mm_s"].limit_m_s,
               d["checks"]["max_error_mm_s"].limit_m_s) for _, d in items}
    if len(limits) != 1:
        raise PlotError("the seek tests were scored against different limits; they cannot "
                        "share one figure")
    tol, v_emx = limits.pop()
    fig, (ax, ax_h) = _figure(2, height=7.2, sharex=False, ratios=(1.3, 0.8))
    colors = [_COLORS["main"], _COLORS["second"], _COLORS["third"], "#8e44ad"]
    peak = 0.0
    # the largest error first, so that the smaller one stays visible on top
    order = sorted(range(len(items)), key=lambda i: -float(np.max(np.abs(
        items[i][1]["e"][:items[i][1]["stop"]]))))
    for z, i in enumerate(order):
        label, d = items[i]
        stop = d["stop"]
        e_mm = d["e"][:stop] * MM_PER_M
        peak = max(peak, float(np.max(np.abs(e_mm))))
        tr, res = d["checks"]["tracking_error_mm_s"], d["checks"]["residual_mm_s"]
        ax.plot(d["t"][:stop] * MS_PER_S, e_mm, color=colors[i % len(colors)], linewidth=0.9,
                zorder=2 + z, label=f"{label}: tracking {_verdict_text(tr)}; residual "
                                    f"{res.value_m_s * MM_PER_M:.3g} mm/s "
                                    f"{'pass' if res.passed else 'FAIL'}"
                                    f" -> {'PASS' if d['passed'] else 'FAIL'}")
    for sign in (1, -1):
        ax.axhline(sign * tol * MM_PER_M, color=_COLORS["tol"], linewidth=1.2, linestyle="--",
                   label=f"±tolerance {tol * MM_PER_M:.3g} mm/s" if sign > 0 else None)
    d0 = items[0][1]
    ax.axvspan(d0["t"][d0["end"]] * MS_PER_S, d0["t"][d0["stop"] - 1] * MS_PER_S,
               color=_COLORS["band"], alpha=0.25, label="arrival window")
    span = max(1.6 * tol * MM_PER_M, 1.12 * peak)
    ax.set_ylim(-span, span)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("velocity error [mm/s]")
    ax.set_title(title, fontsize=11)
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1,
              frameon=False)
    _harmonic_panel(ax_h, items, v_emx)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------
# the loop as measured


def _bars(z: np.ndarray, std: np.ndarray, k: float = 2.0) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """dB magnitude, its lower and upper bar lengths, and the phase bar (deg) of ``k``
    standard uncertainties of the radial and tangential components (each ``std / sqrt 2``)."""
    r = k * std / math.sqrt(2.0) / np.maximum(np.abs(z), 1e-300)
    mag = _db(z)
    lo = mag - _db(np.abs(z) * np.maximum(1.0 - r, 1e-6))
    hi = _db(np.abs(z) * (1.0 + r)) - mag
    return mag, np.vstack([lo, hi]), np.degrees(np.minimum(r, np.pi))


def _margin_text(label: str, m: Mapping[str, Any] | None) -> str:
    if not m:
        return f"{label}: —"
    xo = [x for x in (m.get("crossover_hz") or []) if x > 10.0] or (m.get("crossover_hz") or [])
    pm, gm = m.get("phase_margin_deg"), m.get("gain_margin_db")
    parts = [f"PM {pm:.1f}°" if pm is not None else "PM —",
             f"GM {gm:.1f} dB" if gm is not None else "GM none",
             f"crossover {xo[-1]:.4g} Hz" if xo else "no crossover"]
    return f"{label}: " + ", ".join(parts)


def plot_sweep_bode(
    path: str | os.PathLike[str],
    frequency_hz: Any,
    plant: Any,
    plant_std: Any,
    loop: Any,
    loop_std: Any,
    *,
    models: Mapping[str, tuple[Any, Any, Any]] | None = None,
    margins: Mapping[str, Mapping[str, Any] | None] | None = None,
    deviation: Mapping[str, Any] | None = None,
    title: str = "The loop as measured (stepped sine)",
) -> Path:
    """Bode plots of the measured plant G and loop L with their uncertainty, beside models.

    Parameters
    ----------
    path : path-like
        The PNG to write.
    frequency_hz : array_like
        Sweep frequencies, Hz.
    plant, loop : array_like, complex
        Measured G (DAC voltage to v_m, m/s per V) and L at those frequencies.
    plant_std, loop_std : array_like
        Their standard uncertainties (both quadratures together); the bars are ±2 of them
        (radial component for the magnitude, tangential for the phase).
    models : mapping label -> (f_hz, G, L), optional
        Model responses on their own grids (the identified plant, the datasheet plant),
        drawn as lines.
    margins : mapping label -> margins dict, optional
        ``phase_margin_deg``, ``gain_margin_db`` (None: no phase crossover),
        ``crossover_hz`` of each loop (``"measured"`` and the models), listed in the title
        panel.
    deviation : mapping label -> array_like complex, optional
        Model plants at the sweep's frequencies: a last panel shows ``|G - G_model| / |G|`` of
        each (%) against the measurement's own ±2 standard uncertainties (a band), where the
        bars of the Bode panels are too small to see.
    title : str
        Figure title.
    """
    f = _vector("frequency_hz", frequency_hz, positive=True)
    g = _vector("plant", plant, complex_ok=True, length=f.size)
    l_ = _vector("loop", loop, complex_ok=True, length=f.size)
    g_sd = _vector("plant_std", plant_std, length=f.size)
    l_sd = _vector("loop_std", loop_std, length=f.size)
    rows = 5 if deviation else 4
    fig, axes = _figure(rows, height=12.0 if deviation else 10.0,
                        ratios=(1.1, 0.8, 1.1, 0.8, 0.9)[:rows])
    styles = [("-", _COLORS["second"]), ("--", _COLORS["third"]), (":", "#8e44ad")]
    f_all = [f]
    for (row, z, sd, name) in ((0, g, g_sd, "G"), (2, l_, l_sd, "L")):
        ax_m, ax_p = axes[row], axes[row + 1]
        mag, bars, ph_bar = _bars(z, sd)
        phase = np.degrees(np.unwrap(np.angle(z)))
        ax_m.errorbar(f, mag, yerr=bars, fmt="o", markersize=3.5, color=_COLORS["main"],
                      ecolor=_COLORS["main"], elinewidth=1.0, capsize=2,
                      label=f"|{name}| measured (±2σ)", zorder=3)
        ax_p.errorbar(f, phase, yerr=ph_bar, fmt="o", markersize=3.5, color=_COLORS["main"],
                      elinewidth=1.0, capsize=2, zorder=3)
        for i, (label, (fm, gm, lm)) in enumerate((models or {}).items()):
            fm = _vector(f"models[{label!r}] f_hz", fm, positive=True)
            zm = _vector(f"models[{label!r}] {name}", gm if name == "G" else lm,
                         complex_ok=True, length=fm.size)
            f_all.append(fm)
            ls, color = styles[i % len(styles)]
            pm = np.degrees(np.unwrap(np.angle(zm)))
            # the model's phase on the measured branch (unwrapping may differ by 360)
            ref = float(np.interp(f[0], fm, pm))
            pm = pm + 360.0 * round((phase[0] - ref) / 360.0)
            ax_m.plot(fm, _db(zm), ls, color=color, linewidth=1.3, label=f"|{name}| {label}")
            ax_p.plot(fm, pm, ls, color=color, linewidth=1.3)
        ax_m.set_ylabel(f"|{name}| [dB]" + (" (m/s per V)" if name == "G" else ""))
        ax_p.set_ylabel(f"∠{name} [deg]")
        ax_m.legend(fontsize=7.5, loc="upper right")
    ax_l = axes[2]
    ax_l.axhline(0.0, color=_COLORS["ref"], linewidth=0.8)
    axes[3].axhline(-180.0, color=_COLORS["tol"], linewidth=0.8, linestyle="--")
    if margins:
        text = "\n".join(_margin_text(k, v) for k, v in margins.items())
        ax_l.text(0.01, 0.03, text, transform=ax_l.transAxes, fontsize=7.5, va="bottom",
                  bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": _COLORS["grid"]})
    if deviation:
        ax_d = axes[4]
        band = 2.0 * g_sd / np.abs(g) * 100.0
        ax_d.fill_between(f, 0.0, band, color=_COLORS["band"], alpha=0.35, linewidth=0,
                          label="±2σ of the measurement")
        for i, (label, gm) in enumerate(deviation.items()):
            gm = _vector(f"deviation[{label!r}]", gm, complex_ok=True, length=f.size)
            _, color = styles[i % len(styles)]
            ax_d.plot(f, np.abs(g - gm) / np.abs(g) * 100.0, "s-", color=color, markersize=3,
                      linewidth=0.9, label=f"measured vs {label}")
        ax_d.set_yscale("log")
        ax_d.set_ylabel("|G − model| / |G| [%]")
        ax_d.legend(fontsize=7.5, loc="upper right")
    axes[0].set_title(title, fontsize=11)
    axes[-1].set_xlabel("frequency [Hz]")
    lo = min(float(x.min()) for x in f_all)
    hi = max(float(x.max()) for x in f_all)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlim(max(lo, f.min() / 1.5), min(hi, f.max() * 1.5))
    return _save(fig, path)
