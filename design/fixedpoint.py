"""The board's fixed-point controller: its format, a realization of a discrete controller in
that format, and a bit-exact integer reference of the board's DF1 cascade.

The arithmetic is the contract of ``docs/dsp_format.md`` ("FSQ29-DF1"). :class:`BoardFormat`
is the one definition of the board's format (``boardspec``, shared with protocol and bench,
which reads it from the board's identification block).

Units. ``C_phys(z)`` is the controller in V per m/s (u_f = C_phys (v_r - v_m)). The board
runs the dimensionless ``C_code(z) = C_phys(z) * vm_lsb_m_s / dac_lsb_v`` (DAC LSB per v_m-ADC
LSB). Internal signals are integers with ``signal_frac`` fractional bits, in v_m-ADC LSB.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.signal as sig

import boardspec
import boardspec.controller
from design.errors import DesignError

log = logging.getLogger(__name__)


class FixedPointError(DesignError):
    """A controller cannot be realized in (or does not fit) the board's integer format."""


class BoardFormat(boardspec.BoardFormat):
    """The board's converters, loop timing and integer format: :class:`boardspec.BoardFormat`,
    the one definition protocol/ and bench/ use too. This name adds nothing but design's error
    for a mapping it cannot build (:class:`FixedPointError`)."""

    @classmethod
    def from_dict(cls, values: dict) -> BoardFormat:
        """Build from a mapping (e.g. the board's identification), rejecting unknown keys."""
        try:
            return super().from_dict(values)
        except boardspec.FormatError as exc:
            raise FixedPointError(str(exc)) from None

DEFAULT_BOARD = BoardFormat()


class QuantizedController(boardspec.controller.FixedPointController):
    """A controller in the board's integer format (the one model,
    :class:`boardspec.controller.FixedPointController`) with what the design computes from
    it, raising :class:`FixedPointError`.

    Attributes
    ----------
    sections : ndarray of int64, shape (n, 5)
        ``b0 b1 b2 a1 a2`` per section, ``fmt.coef_frac`` fractional bits.
    shifts : ndarray of int64, shape (n,)
        Numerator shift per section (numerator gain ``2**shift``).
    gain : int
        Gain register, ``fmt.gain_frac`` fractional bits.
    fmt : BoardFormat
        The board the integers are for.
    """

    error = FixedPointError

    def sos_phys(self) -> np.ndarray:
        """Float SOS of ``C_phys(z)`` in V per m/s."""
        sos = self.sos_code()
        sos[0, 0:3] /= self.fmt.code_per_phys
        return sos

    def zpk_phys(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Zeros, poles and gain of ``C_phys(z)`` (discrete, at the loop rate)."""
        z, p, k = sig.sos2zpk(self.sos_phys())
        return z, p, float(k)

    def with_gain_factor(self, factor: float) -> QuantizedController:
        """The same sections with the gain register multiplied by ``factor`` (rounded)."""
        return QuantizedController(self.sections.copy(), self.shifts.copy(),
                                   round(self.gain * factor), self.fmt)


@dataclass(frozen=True)
class Realization:
    """A :class:`QuantizedController` and how much room it leaves.

    Attributes
    ----------
    controller : QuantizedController
    input_peak_lsb : float
        The error amplitude the scaling was sized for, v_m-ADC LSB.
    section_peak_gain : ndarray
        Peak frequency gain from the cascade input to each section output.
    section_l1_gain : ndarray
        l1 norm of the impulse response from the cascade input to each section output (the
        worst-case amplitude gain for any bounded input).
    signal_margin_bits : float
        ``log2(signal_limit / (input_peak * max l1 gain))``: bits before any section output can
        overflow for any input bounded by ``input_peak_lsb``.
    coef_margin_bits : float
        ``log2(coef_limit / max |coefficient|)``.
    gain_margin_bits : float
        ``log2(gain_limit / |gain|)``.
    max_coef_error : float
        Largest absolute coefficient rounding error (after shifts), dimensionless.
    pairing : str
        How roots were grouped into sections: ``"nearest"`` (scipy's) or ``"separated"``
        (:func:`separated_sos`).
    """

    controller: QuantizedController
    input_peak_lsb: float
    section_peak_gain: np.ndarray
    section_l1_gain: np.ndarray
    signal_margin_bits: float
    coef_margin_bits: float
    gain_margin_bits: float
    max_coef_error: float
    pairing: str = "nearest"

    @property
    def margin_bits(self) -> float:
        """The smallest of the three margins."""
        return min(self.signal_margin_bits, self.coef_margin_bits, self.gain_margin_bits)


def _frequency_grid(n: int = 4000) -> np.ndarray:
    """Normalized angular frequencies in (0, pi], log-spaced so that poles near z = 1 are
    resolved, plus DC."""
    return np.concatenate([[0.0], np.geomspace(1e-7, np.pi, n)])


def _prefix_gains(sos: np.ndarray, n_impulse: int) -> tuple[np.ndarray, np.ndarray]:
    w = _frequency_grid()
    zinv = np.exp(-1j * w)
    resp = np.ones_like(zinv)
    peaks, l1s = [], []
    imp = np.zeros(n_impulse)
    imp[0] = 1.0
    h = imp
    for row in sos:
        resp = resp * np.polyval(row[2::-1], zinv) / np.polyval(row[:2:-1], zinv)
        h = sig.sosfilt(row[None, :], h)
        peaks.append(np.max(np.abs(resp)))
        l1s.append(np.sum(np.abs(h)))
    return np.asarray(peaks), np.asarray(l1s)


def _impulse_length(p: np.ndarray) -> int:
    """Samples until the slowest pole has decayed by 1e-9."""
    r = np.max(np.abs(p)) if p.size else 0.0
    if r >= 1.0:
        raise FixedPointError(f"controller pole on or outside the unit circle (|p| = {r:.9f})")
    if r == 0.0:
        return 16
    return int(min(2_000_000, max(64, np.ceil(np.log(1e-9) / np.log(r)))))


def _root_groups(r: np.ndarray) -> list[np.ndarray]:
    """Complex pairs as they are; the real roots nearest z = 1 each beside the farthest."""
    tol = 1e-12
    groups = [np.array([x, np.conj(x)]) for x in r if x.imag > tol * max(abs(x), 1.0)]
    real = sorted((float(x.real) for x in r if abs(x.imag) <= tol * max(abs(x), 1.0)),
                  key=lambda x: abs(1.0 - x))
    while len(real) >= 2:
        groups.append(np.array([real.pop(0), real.pop(-1)], dtype=complex))
    if real:
        groups.append(np.array(real, dtype=complex))
    return groups


def separated_sos(z: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Second-order sections (gain 1) in which no two real roots near z = 1 share a section.

    scipy's nearest pairing puts a real pole beside the real pole nearest it; at 500 kHz two
    poles within 1e-3 of z = 1 then share a section whose ``A(1) = (1 - p1)(1 - p2)`` is a few
    coefficient LSBs, and rounding moves the section's low-frequency gain by percent. Here
    the real poles (and the real zeros) are grouped nearest-to-1 with farthest-from-1, so
    each near-1 root's section has ``A(1)`` of order ``(1 - p1)`` and rounding moves it by parts
    per million; complex pairs stay together, and each group of zeros goes to the group of
    poles it is nearest to (the groups nearest the unit circle served first).
    """
    pg, zg = _root_groups(np.asarray(p, dtype=complex)), _root_groups(np.asarray(z, dtype=complex))
    while len(zg) < len(pg):
        zg.append(np.zeros(0, dtype=complex))
    order = sorted(range(len(pg)), key=lambda i: -float(np.max(np.abs(pg[i]))))
    free = list(range(len(zg)))
    rows = []
    def dist(zeros: np.ndarray, poles: np.ndarray) -> float:
        return float(np.min(np.abs(zeros[:, None] - poles[None, :]))) if zeros.size else math.inf

    for i in order:
        j = min(free, key=lambda j, i=i: dist(zg[j], pg[i]))
        free.remove(j)
        b = np.real(np.poly(zg[j])) if zg[j].size else np.array([1.0])
        a = np.real(np.poly(pg[i]))
        rows.append(np.concatenate([np.pad(b, (0, 3 - b.size)), np.pad(a, (0, 3 - a.size))]))
    if free and any(zg[j].size for j in free):
        raise FixedPointError("more zeros than poles: the controller is not proper")
    return np.asarray(rows)


def realize(z: np.ndarray, p: np.ndarray, k: float, fmt: BoardFormat = DEFAULT_BOARD,
            input_peak_lsb: float | None = None, *, all_orders: bool = False
            ) -> Realization | list[Realization]:
    """Realize a discrete controller ``C_phys(z)`` in the board's integer format.

    The poles are paired with their nearest zeros into second-order sections (scipy's
    ``zpk2sos``). Every order of the sections is realized, and the one whose integer
    arithmetic follows its own coefficients most closely on a small multi-tone error wins
    (:func:`arithmetic_fidelity`; at 500 kHz the order changes that error several-fold, and no
    linear noise figure predicts the deadbands). Each section is scaled so that the peak
    frequency gain from the cascade input to its output is 1 (L-infinity scaling), then every
    section signal is lifted by the headroom the word leaves for an error of
    ``input_peak_lsb`` (a power of two, keeping one bit of margin on the l1 gains); the
    overall gain goes to the gain register. Each numerator gets the shift that brings its
    largest coefficient into (1, 2], so that small numerators keep their precision;
    denominators are rounded directly.

    Why the headroom matters: at 500 kHz a controller pole at tens of Hz sits within 1e-3 of
    z = 1, and a DF1 section rounds its output every tick. A section whose per-tick increment
    ``N(1) x`` is below half an LSB never leaves zero (a deadband): with unit scaling that
    swallowed errors of several converter LSB. Lifting the signals by ``2^h`` shrinks the
    deadband by the same factor; :func:`arithmetic_fidelity` measures what remains.

    Parameters
    ----------
    z, p : ndarray
        Zeros and poles of ``C_phys(z)`` at ``fmt.loop_rate_hz`` (complex pairs conjugate).
    k : float
        Gain of ``C_phys(z)`` in V per m/s (zpk gain, as scipy defines it).
    fmt : BoardFormat
        The board's format.
    input_peak_lsb : float, optional
        Largest error the cascade must carry linearly, v_m-ADC LSB (larger ones saturate
        its int32 signals); default ``2**adc_bits`` (the reference and a full-scale v_m of
        opposite signs).
    all_orders : bool
        Return every order that fits, best arithmetic first, instead of the best only (a
        caller with further checks can take the first that passes them).

    Returns
    -------
    Realization, or list of Realization with ``all_orders``

    Raises
    ------
    FixedPointError
        If the controller is unstable, has too high an order, or does not fit the words.
    """
    z = np.atleast_1d(np.asarray(z, dtype=complex))
    p = np.atleast_1d(np.asarray(p, dtype=complex))
    if input_peak_lsb is None:
        input_peak_lsb = float(2 ** fmt.adc_bits)
    if p.size > 2 * fmt.max_sections or z.size > 2 * fmt.max_sections:
        raise FixedPointError(f"controller order {max(p.size, z.size)} exceeds the board's "
                              f"{2 * fmt.max_sections} ({fmt.max_sections} sections)")
    if not np.isfinite(k) or k == 0.0:
        raise FixedPointError(f"controller gain {k!r} is zero or not finite")
    n_imp = _impulse_length(p)
    k_code = k * fmt.code_per_phys
    bases = {"nearest": sig.zpk2sos(z, p, 1.0, pairing="nearest")}
    sep = separated_sos(z, p)
    if sep.shape != bases["nearest"].shape or not np.allclose(sep, bases["nearest"]):
        bases["separated"] = sep
    candidates, errors = [], []
    for pairing, base in bases.items():
        for order in itertools.permutations(range(base.shape[0])):
            try:
                real = _realize_ordered(base[list(order)], k_code, fmt, float(input_peak_lsb),
                                        n_imp)
                candidates.append(dataclasses.replace(real, pairing=pairing))
            except FixedPointError as exc:
                errors.append(exc)
    if not candidates:
        raise errors[0]
    if len(candidates) > 1:
        fid = _fidelity_many([c.controller for c in candidates], seconds=0.02,
                             freqs_hz=(60.0, 120.0, 360.0, 1000.0))
        candidates = [candidates[i] for i in np.argsort(fid, kind="stable")]
    best = candidates[0]
    log.info("realized %d sections: margins signal %.1f, coef %.1f, gain %.1f bits",
             best.controller.n_sections, best.signal_margin_bits, best.coef_margin_bits,
             best.gain_margin_bits)
    return candidates if all_orders else best


def _realize_ordered(sos: np.ndarray, k_code: float, fmt: BoardFormat, input_peak_lsb: float,
                     n_imp: int) -> Realization:
    """:func:`realize` for one order of the sections."""
    peaks, _ = _prefix_gains(sos, 16)
    scaled = sos.copy()
    prev = 1.0
    for i, m in enumerate(peaks):
        scaled[i, 0:3] *= prev / m
        prev = m
    register = k_code * peaks[-1]
    if register < 0:
        # a section with a zero outside the unit circle (harmless far above the crossover)
        # turns the zpk gain negative: the sign goes into the first numerator, so the gain
        # register stays positive, which the bench's interlock requires of every controller
        scaled[0, 0:3] *= -1.0
        register = -register
    # use the word's headroom: lift every section's signal by 2^h so that an error of
    # input_peak_lsb still fits (worst case, l1 gains) with one bit to spare
    _, l1 = _prefix_gains(scaled, n_imp)
    headroom = math.floor(math.log2(fmt.signal_limit_lsb / (input_peak_lsb * float(np.max(l1))))
                          - 1.0)
    headroom = int(np.clip(headroom, 0, fmt.shift_max))
    if headroom:
        scaled[0, 0:3] *= 2.0**headroom
        register /= 2.0**headroom
    if abs(register) < 1.0:
        # Keep the register's 16 fractional bits meaningful: move the gain into the last section.
        scaled[-1, 0:3] *= register
        register = 1.0
    if abs(register) >= fmt.gain_limit:
        raise FixedPointError(
            f"controller gain {register:.4g} (DAC LSB per ADC LSB) exceeds the gain register")

    sections = np.zeros((scaled.shape[0], 5), dtype=np.int64)
    shifts = np.zeros(scaled.shape[0], dtype=np.int64)
    max_err = 0.0
    for i, row in enumerate(scaled):
        b, a = row[0:3], row[4:6]
        bmax = np.max(np.abs(b))
        s = int(np.ceil(np.log2(bmax))) - 1 if bmax > 0 else 0
        s = int(np.clip(s, fmt.shift_min, fmt.shift_max))
        bm = b / 2.0**s
        if np.max(np.abs(bm)) >= fmt.coef_limit or np.max(np.abs(a)) >= fmt.coef_limit:
            q_int = fmt.coef_bits - 1 - fmt.coef_frac
            raise FixedPointError(f"section {i} coefficients do not fit Q{q_int}.{fmt.coef_frac}"
                                  " even with the shift range")
        bq = np.round(bm * fmt.one)
        aq = np.round(a * fmt.one)
        max_err = max(max_err, float(np.max(np.abs(bq / fmt.one - bm)) * 2.0**s),
                      float(np.max(np.abs(aq / fmt.one - a))))
        sections[i, 0:3] = bq.astype(np.int64)
        sections[i, 3:5] = aq.astype(np.int64)
        shifts[i] = s
    gain = round(register * (1 << fmt.gain_frac))
    q = QuantizedController(sections, shifts, gain, fmt)

    qsos = q.sos_code()
    qsos[0, 0:3] /= q.gain / float(1 << fmt.gain_frac)  # section signals exclude the register
    peak_gain, l1_gain = _prefix_gains(qsos, n_imp)
    worst = input_peak_lsb * float(np.max(l1_gain))
    coef_max = float(np.max(np.abs(sections))) / fmt.one
    return Realization(
        controller=q,
        input_peak_lsb=float(input_peak_lsb),
        section_peak_gain=peak_gain,
        section_l1_gain=l1_gain,
        signal_margin_bits=float(np.log2(fmt.signal_limit_lsb / worst)),
        coef_margin_bits=float(np.log2(fmt.coef_limit / coef_max)),
        gain_margin_bits=float(np.log2(fmt.gain_limit / abs(register))),
        max_coef_error=max_err,
    )


class CascadeState:
    """The board's controller, tick by tick, in exact integer arithmetic.

    This is the reference of ``docs/dsp_format.md``: error formation, DF1 sections with
    numerator shifts, 64-bit accumulation (Python integers, checked against the accumulator
    width), round half up, int32 saturation, the gain register and the saturating DAC.
    It is meant for checks and simulations of a few hundred thousand ticks, not for speed.

    Parameters
    ----------
    controller : QuantizedController
    """

    def __init__(self, controller: QuantizedController) -> None:
        self.q = controller
        f = controller.fmt
        self._b = [tuple(int(v) for v in row[0:3]) for row in controller.sections]
        self._a = [tuple(int(v) for v in row[3:5]) for row in controller.sections]
        self._s = [int(s) for s in controller.shifts]
        self._hist = [[0, 0, 0, 0] for _ in self._b]  # x1 x2 y1 y2
        self._round = 1 << (f.coef_frac - 1)
        self._frac = f.coef_frac
        self._out_shift = f.gain_frac + f.signal_frac
        self._out_round = 1 << (self._out_shift - 1)
        self._dac_max = (1 << (f.dac_bits - 1)) - 1
        self._acc_max = (1 << (f.acc_bits - 1)) - 1
        self.peak = [0] * len(self._b)
        self.saturations = 0
        self.acc_overflows = 0

    @staticmethod
    def sat32(v: int) -> int:
        return -(1 << 31) if v < -(1 << 31) else (1 << 31) - 1 if v > (1 << 31) - 1 else v

    def reset(self) -> None:
        self._hist = [[0, 0, 0, 0] for _ in self._b]

    def step(self, e: int) -> int:
        """Run one tick.

        Parameters
        ----------
        e : int
            The error ``r - (c_vm << signal_frac) + inj``, already saturated to int32.

        Returns
        -------
        int
            The DAC code.
        """
        x = e
        for i in range(len(self._b)):
            b0, b1, b2 = self._b[i]
            a1, a2 = self._a[i]
            h = self._hist[i]
            num = b0 * x + b1 * h[0] + b2 * h[1]
            s = self._s[i]
            num = num << s if s >= 0 else num >> -s
            acc = num - (a1 * h[2] + a2 * h[3])
            if abs(acc) > self._acc_max:
                self.acc_overflows += 1
            y = (acc + self._round) >> self._frac
            ys = self.sat32(y)
            if ys != y:
                self.saturations += 1
            h[1], h[0] = h[0], x
            h[3], h[2] = h[2], ys
            if abs(ys) > self.peak[i]:
                self.peak[i] = abs(ys)
            x = ys
        out = (self.q.gain * x + self._out_round) >> self._out_shift
        return -self._dac_max - 1 if out < -self._dac_max - 1 else min(out, self._dac_max)


def error_input(vm_codes: np.ndarray, reference: np.ndarray | None = None,
                injection: np.ndarray | None = None,
                fmt: BoardFormat = DEFAULT_BOARD) -> np.ndarray:
    """The board's error signal ``sat32(r - (c_vm << signal_frac) + inj)`` as int64.

    Parameters
    ----------
    vm_codes : ndarray of int
        v_m ADC codes.
    reference, injection : ndarray of int, optional
        Reference and injection in v_m-ADC LSB with ``signal_frac`` fractional bits.
    """
    e = -(np.asarray(vm_codes, dtype=np.int64) << fmt.signal_frac)
    if reference is not None:
        e = e + np.asarray(reference, dtype=np.int64)
    if injection is not None:
        e = e + np.asarray(injection, dtype=np.int64)
    return np.clip(e, -(1 << 31), (1 << 31) - 1)


def run_cascade(controller: QuantizedController, e: np.ndarray) -> tuple[np.ndarray, CascadeState]:
    """Run the integer controller over an error sequence.

    Parameters
    ----------
    controller : QuantizedController
    e : ndarray of int
        Error signal (int32 range, ``signal_frac`` fractional bits, v_m-ADC LSB).

    Returns
    -------
    dac : ndarray of int64
        DAC codes, one per input sample (before the computation delay).
    state : CascadeState
        Final state, with per-section peak magnitudes and saturation counts.
    """
    st = CascadeState(controller)
    out = np.empty(len(e), dtype=np.int64)
    step = st.step
    for n, v in enumerate(np.asarray(e, dtype=np.int64).tolist()):
        out[n] = step(v)
    return out, st


def _multitone(fmt: BoardFormat, amplitude_lsb: float, freqs_hz, seconds: float) -> np.ndarray:
    n = int(round(seconds * fmt.loop_rate_hz))
    t = np.arange(n) / fmt.loop_rate_hz
    e = sum(amplitude_lsb * np.sin(2 * np.pi * fk * t + k) for k, fk in enumerate(freqs_hz))
    return np.round(e * (1 << fmt.signal_frac)).astype(np.int64)


def _cascades(controllers: list[QuantizedController], e: np.ndarray) -> np.ndarray:
    """The board's integer cascade (as :class:`CascadeState`) for several controllers of one
    format at once, vectorized across them; DAC codes, shape (len(controllers), len(e)).

    Products stay within int64 for signals inside the int32 range (|b x| < 2^62)."""
    f = controllers[0].fmt
    ns = max(c.n_sections for c in controllers)
    m = len(controllers)
    B = np.zeros((m, ns, 3), dtype=np.int64)
    A = np.zeros((m, ns, 2), dtype=np.int64)
    S = np.zeros((m, ns), dtype=np.int64)
    for j, c in enumerate(controllers):
        B[j, :c.n_sections] = c.sections[:, 0:3]
        A[j, :c.n_sections] = c.sections[:, 3:5]
        S[j, :c.n_sections] = c.shifts
        if c.n_sections < ns:  # pass-through sections
            B[j, c.n_sections:, 0] = f.one
    gain = np.array([c.gain for c in controllers], dtype=np.int64)
    rnd = np.int64(1 << (f.coef_frac - 1))
    lo, hi = np.int64(-(1 << 31)), np.int64((1 << 31) - 1)
    out_shift = f.gain_frac + f.signal_frac
    dmax = (1 << (f.dac_bits - 1)) - 1
    out = np.empty((m, e.size), dtype=np.int64)
    sp, sn = np.maximum(S, 0), np.maximum(-S, 0)
    b0, b1, b2 = (np.ascontiguousarray(B[:, :, k].T) for k in range(3))
    a1, a2 = (np.ascontiguousarray(A[:, :, k].T) for k in range(2))
    sp, sn = np.ascontiguousarray(sp.T), np.ascontiguousarray(sn.T)
    x1, x2, y1, y2 = (np.zeros((ns, m), dtype=np.int64) for _ in range(4))
    out_rnd = np.int64(1 << (out_shift - 1))
    for n, v in enumerate(e.tolist()):
        x = np.full(m, v, dtype=np.int64)
        for i in range(ns):
            num = ((b0[i] * x + b1[i] * x1[i] + b2[i] * x2[i]) << sp[i]) >> sn[i]
            y = (num - (a1[i] * y1[i] + a2[i] * y2[i]) + rnd) >> f.coef_frac
            np.minimum(np.maximum(y, lo, out=y), hi, out=y)
            x2[i], x1[i], y2[i], y1[i] = x1[i], x, y1[i], y
            x = y
        out[:, n] = (gain * x + out_rnd) >> out_shift
    np.clip(out, -dmax - 1, dmax, out=out)
    return out


def _fidelity_many(controllers: list[QuantizedController], amplitude_lsb: float = 0.5,
                   freqs_hz=(20.0, 60.0, 120.0, 360.0, 1000.0), seconds: float = 0.05
                   ) -> np.ndarray:
    e = _multitone(controllers[0].fmt, amplitude_lsb, freqs_hz, seconds)
    dac = _cascades(controllers, e)
    skip = e.size // 5
    err = np.empty(len(controllers))
    scale = float(1 << controllers[0].fmt.signal_frac)
    for j, c in enumerate(controllers):
        ref = sig.sosfilt(c.sos_code(), e / scale)
        diff = dac[j, skip:] - ref[skip:]
        err[j] = np.sqrt(np.mean(diff**2)) / max(np.sqrt(np.mean(ref[skip:] ** 2)), 1e-30)
    return err


def arithmetic_fidelity(controller: QuantizedController, amplitude_lsb: float = 0.5,
                        freqs_hz: tuple[float, ...] = (20.0, 60.0, 120.0, 360.0, 1000.0),
                        seconds: float = 0.05) -> float:
    """Relative rms difference between the board's integer cascade and the same coefficients
    in floating point, for a small multi-tone error.

    The coefficient check (the quantized loop's ``||W S||``) sees the rounded coefficients but
    not the arithmetic: rounding every section output every tick, deadbands of sections with
    poles near z = 1, saturation. This runs the integer cascade on
    ``sum_k amplitude sin(2 pi f_k t)`` (v_m-ADC LSB: half an LSB per tone by default, the
    size of a track-following error) and compares it with ``scipy.signal.sosfilt`` of the
    quantized sections, after the first 20 % of the record.

    Returns
    -------
    float
        ``rms(integer - float) / rms(float)`` [-].
    """
    return float(_fidelity_many([controller], amplitude_lsb, freqs_hz, seconds)[0])
