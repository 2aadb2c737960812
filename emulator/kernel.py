"""The per-tick loop of the emulated drive, compiled with numba (one call per run chunk).

The kernel knows nothing of scenarios or protocols: it takes plain arrays and scalars and
updates the state arrays it is given in place, so a caller can run any number of chunks
back to back and the drive keeps its state (the disk keeps turning).

Per tick ``n`` (time ``t_n = n / loop_rate``), in this order:

1. sample: ``v_m = k w + v_d(t_n) + bias + noise`` into the v_m ADC. The disturbance of one
   revolution is tabulated (emulator.disturbance.revolution_table) and interpolated linearly
   at the disk position, which advances by ``dpos`` per tick and is re-anchored to the exact
   ``pos0 + n * dpos`` every ``REANCHOR_TICKS`` ticks (no drift over long runs). The noise
   is white, from a xorshift64* generator (one step per tick feeds both converters) through
   an inverse-CDF Gaussian table (:func:`gauss_table`);
2. the DSP (closed-loop modes) forms ``e = sat32(r - (c_vm << 16) + inj)`` and runs the
   direct-form-I second-order sections and the gain register exactly as docs/dsp_format.md
   specifies; in open-loop modes the DAC code comes from the caller (or is 0);
3. the DAC code enters a ``delay_ticks`` pipeline; the code leaving it is held over
   ``[t_n, t_n+1)``; the u_f ADC samples that held voltage (plus its noise);
4. physics over the tick with the held voltage: exact ZOH of driver + actuator while the
   driver current stays inside its limit at both ends of the tick (the first-order current is
   monotonic within a tick, so it then stays inside throughout); otherwise the driver state is
   advanced exactly on its own and the actuator is driven by the clipped mean current of the
   tick, held constant. The linear update is evaluated with fused multiply-adds
   (:func:`_fma`), the same on every machine.

ADCs round to the nearest code (half up) and clip to ``[-2^(b-1), 2^(b-1) - 1]``.

How the work is laid out (the results are those of the plain per-tick order above, bit for
bit): the run goes in blocks of ``BLOCK`` ticks, each starting at an anchor of the disk
position. Per block, whatever does not depend on the
loop is computed first in loops the compiler vectorizes: the disturbance, the noise samples
and with them everything of the v_m ADC input but the actuator term (:func:`_sample_block`).
Then the serial tick loop runs the feedback path only: v_m ADC, DSP, delay line, physics
(:func:`_plant_step`). Last, the u_f ADC converts the held DAC codes of the block, again
vectorized (:func:`_uf_block`): u_f feeds nothing back. Without recording only its clip count
is wanted: the sample pass then keeps the generator's output for the u_f converter instead
of drawing its sample, and the u_f pass draws the samples only for a block where a clip is
possible (otherwise the count is 0 for certain).

In the closed loop the serial chain from one DAC code to the v_m sample it affects (one or
more ticks later) would be int -> float, two multiply-adds, float -> int: about 20 cycles of
latency. The kernel shortens it with an exact prediction: the v_m ADC input is
``k w[n] + p[n]`` with ``w[n] = b u + r`` (``u`` the held DAC code, ``r`` the rest of the
state update), so the code is predicted in 40-bit fixed point as
``floor(fix(k r + p[n]) + fix(k b) u)``, one integer multiply-add on the held code. The base
``fix(k r)`` is itself formed two ticks ahead, from the state and the code held then
(:func:`_prediction_weights`), so a DAC code reaches it in one multiply-add. The prediction
is checked against the float input of the plain formula (the check passes unless the input
lies within about 1e-8 LSB of a code boundary) and replaced by the plain code when it fails,
so the code used is always the plain formula's.

With the board's format, one section and ``delay_ticks = 1`` (the fast variant) a block
first runs on speculation (:func:`_closed_spec`): the predicted codes are used unchecked,
nothing saturates or clips and the physics is the linear update. The loop keeps what the
checks need (the predictions, the section outputs, the held codes, the state ``w`` and the
driver current of each tick), and one branch-free pass after the block
(:func:`_speculation_held`) tells whether every tick is what the checked loop makes of it:
each prediction equals the plain formula's code, no v_m code, section output or DAC code
leaves its range, and the driver current stays inside its limit. If any fails, the block runs
again from its first tick with every check (:func:`_closed_body`, counted in
``STAT_RECHECKED``), and so does the next block if that one saturated or clipped anything;
the results are the checked loop's in every case.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import cgutils, types
from numba.extending import intrinsic

from protocol.dsp_format import DEFAULT_FORMAT

MODE_IDLE = 0        # loop open, DAC code 0
MODE_CLOSED = 1      # the controller runs (regulate, seek, inject)
MODE_OPENLOOP = 2    # loop open, the caller supplies the DAC codes

GAUSS_BINS = 4096
REANCHOR_TICKS = 1024   # power of two
BLOCK = 2 * REANCHOR_TICKS  # ticks per block; each starts at an anchor

# Indices of the counters returned in ``stats``: the saturation counters, then diagnostics.
STAT_CURRENT_CLIP = 0   # ticks with the driver current at its limit
STAT_VM_CLIP = 1        # v_m ADC samples clipped
STAT_UF_CLIP = 2        # u_f ADC samples clipped
STAT_DAC_SAT = 3        # DAC codes saturated
STAT_SIGNAL_SAT = 4     # int32 saturations inside the DSP (error or a section output)
N_SATURATION = 5
STAT_PREDICTION_MISS = 5  # closed-loop v_m codes whose fast prediction was corrected
STAT_RECHECKED = 6        # fast-variant blocks run again with the checks (speculation failed)
N_STATS = 7
#: Names of the saturation counters (``stats[:N_SATURATION]``), in index order.
SATURATION_NAMES = ("current_clip", "vm_clip", "uf_clip", "dac_saturation",
                    "signal_saturation")

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1

# Fractional bits of the fixed-point v_m code prediction (see the module docstring). The
# predicted input stays below 2^63 while it is below 2^22 codes (ADC_OFFSET is 2^20).
PREDICT_BITS = 40


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (IEEE 754 fusedMultiplyAdd, ``llvm.fma.f64``): one
    instruction where the CPU has FMA, a correctly rounded library call where it has not, so
    the same result on every machine (unlike ``fastmath``, which lets the compiler choose)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType()] * 3)
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.fma.f64")
        return builder.call(fn, args)
    return sig, codegen


@intrinsic
def _rare(typingctx, cond):
    """``cond``, hinted as almost always false (``llvm.expect``): the compiler then lays the
    branch it guards out of the loop's straight path (a taken branch per check otherwise)."""
    sig = types.boolean(types.boolean)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(1), [ir.IntType(1), ir.IntType(1)])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.expect.i1")
        return builder.call(fn, [args[0], ir.Constant(ir.IntType(1), 0)])
    return sig, codegen


def gauss_table(bins: int = GAUSS_BINS) -> np.ndarray:
    """Inverse-CDF table of a unit-variance Gaussian for the kernel's noise generator.

    ``bins`` equal-probability bins, each sampled uniformly between its quantile edges (linear
    interpolation of the inverse CDF). The two outer bins end where a uniform bin has the mean
    of the true Gaussian tail, and the table is scaled so the variance of the generated
    samples is exactly 1 (the tails end at 4.0 sigma for 4096 bins).
    """
    from scipy.special import ndtri

    p = np.arange(bins + 1) / bins
    edges = np.empty(bins + 1)
    edges[1:-1] = ndtri(p[1:-1])
    tail_mean = -np.exp(-0.5 * edges[1] ** 2) / np.sqrt(2 * np.pi) * bins  # E[z | z < e1]
    edges[0] = 2.0 * tail_mean - edges[1]
    edges[-1] = -edges[0]
    lo, hi = edges[:-1], edges[1:]
    variance = np.mean((lo * lo + lo * hi + hi * hi) / 3.0)   # uniform in each bin
    return edges / np.sqrt(variance)


def noise_table(table: np.ndarray) -> np.ndarray:
    """A :func:`gauss_table` as the kernel reads it, float64[bins, 2]: sample =
    ``t[bin, 0] + point * t[bin, 1]`` with ``point`` the 20-bit position within the bin. A
    bin's edge and slope share a cache line (the bins are drawn at random)."""
    out = np.empty((table.shape[0] - 1, 2))
    out[:, 0] = table[:-1]
    out[:, 1] = (table[1:] - table[:-1]) * (1.0 / 1048576.0)
    return out


@njit(cache=True, inline="always")
def _xorshift(state: np.uint64) -> tuple[np.uint64, np.uint64]:
    """One xorshift64* step: the new state and the 64-bit output (two samples' bits)."""
    state ^= state >> np.uint64(12)
    state ^= state << np.uint64(25)
    state ^= state >> np.uint64(27)
    return state, state * np.uint64(2685821657736338717)


@njit(cache=True, inline="always")
def _gauss_hi(r: np.uint64, gauss: np.ndarray) -> float:
    """Unit-variance sample from the upper half of ``r``: 12 bits pick the bin of the
    inverse-CDF table (:func:`noise_table`), 20 bits the point within it (feeds the v_m
    converter)."""
    ia = np.int64(r >> np.uint64(52))
    fa = np.float64(np.int64((r >> np.uint64(32)) & np.uint64(0xFFFFF)))
    return gauss[ia, 0] + fa * gauss[ia, 1]


@njit(cache=True, inline="always")
def _gauss_lo(r: np.uint64, gauss: np.ndarray) -> float:
    """Unit-variance sample from the lower half of ``r`` (feeds the u_f converter)."""
    ib = np.int64((r >> np.uint64(20)) & np.uint64(0xFFF))
    fb = np.float64(np.int64(r & np.uint64(0xFFFFF)))
    return gauss[ib, 0] + fb * gauss[ib, 1]


@njit(cache=True, inline="always")
def _anchor(pos0: float, dpos: float, n: int, n_table: int, inv_table: float) -> float:
    """The exact disk position at tick ``n``, ``(pos0 + n dpos) mod n_table`` (table steps)."""
    pos = pos0 + n * dpos
    return pos - n_table * math.floor(pos * inv_table)


@njit(cache=True, inline="always")
def _advance(pos: float, dpos: float, n_table: int) -> float:
    """The disk position one tick on (between anchors)."""
    pos += dpos
    if pos >= n_table:
        pos -= n_table
    return pos


@njit(cache=True, inline="always")
def _interpolate(pos: float, table: np.ndarray, slope: np.ndarray) -> float:
    """v_d (m/s) at disk position ``pos`` in ``[0, N)``: linear interpolation in the
    revolution table, ``slope[j] = table[j + 1] - table[j]``. The anchor and the wrap keep
    ``pos`` in that range (``0 <= dpos < N``), so ``j`` is an index of ``slope``."""
    j = np.uint64(pos)                 # pos >= 0: truncation is floor
    return table[j] + (pos - np.float64(j)) * slope[j]


@njit(cache=True)
def disturbance(table: np.ndarray, pos0: float, dpos: float, out: np.ndarray) -> None:
    """v_d (m/s) at ticks ``0 .. len(out) - 1`` of a run into ``out``, as the kernel samples it.

    Parameters
    ----------
    table : float64[N + 1]
        v_d over one revolution at N equally spaced angles (m/s), ``table[N] = table[0]``.
    pos0, dpos : float
        Disk position at tick 0 of the run and its increment per tick, in table steps.
    out : float64[n]
        Filled with v_d (m/s).
    """
    n_table = table.shape[0] - 1
    inv_table = 1.0 / n_table
    slope = table[1:] - table[:-1]
    pos = 0.0
    for n in range(out.shape[0]):
        if (n & (REANCHOR_TICKS - 1)) == 0:
            pos = _anchor(pos0, dpos, n, n_table, inv_table)
        else:
            pos = _advance(pos, dpos, n_table)
        out[n] = _interpolate(pos, table, slope)


@njit(cache=True, inline="always")
def _ticks_before_wrap(pos: float, dpos: float, n_table: int, limit: int) -> int:
    """Ticks that certainly advance ``pos`` without reaching ``n_table`` (at most ``limit``).
    Two ticks of margin cover the rounding of the sums (ulp(n_table) per tick)."""
    if dpos <= 0.0:
        return np.uint64(limit)
    room = (n_table - pos) / dpos - 2.0
    if room >= limit:
        return np.uint64(limit)
    if room <= 0.0:
        return np.uint64(0)
    return np.uint64(room)


@njit(cache=True, inline="always")
def _sample_tick(k, pos, rng, table, slope, n_table, gauss, noise_vm_std,
                 uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm, noise_uf, rand_b, noise,
                 noise_uf_on, defer_uf):
    """One tick of :func:`_sample_block` at disk position ``pos``; returns the rng state."""
    vd = _interpolate(pos, table, slope)
    if noise:
        rng, r = _xorshift(rng)
        vd += noise_vm_std * _gauss_hi(r, gauss)
        if noise_uf_on:
            if defer_uf:
                rand_b[k] = r
            else:
                noise_uf[k] = uf_noise_scale * _gauss_lo(r, gauss)
    pre_vm[k] = vd * inv_vm_lsb + vm_offset
    return rng


@njit(cache=True, inline="always")
def _sample_body(n0, m, table, slope, pos0, dpos, gauss, rng, noise_vm_std,
                 uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm, noise_uf, rand_b, noise,
                 noise_uf_on, defer_uf):
    n_table = table.shape[0] - 1
    m = np.uint64(m)
    for a in range(0, m, REANCHOR_TICKS):       # each anchor's ticks
        a = np.uint64(a)
        end = min(a + np.uint64(REANCHOR_TICKS), m)
        pos = _anchor(pos0, dpos, n0 + a, n_table, 1.0 / n_table)
        rng = _sample_tick(a, pos, rng, table, slope, n_table, gauss, noise_vm_std,
                           uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm, noise_uf, rand_b,
                           noise, noise_uf_on, defer_uf)
        k = a + np.uint64(1)
        while k < end:
            # the position's recursion is the loop's dependency chain: keep the rare wrap
            # check off it (as a compare-and-select it would triple the chain)
            free = k + _ticks_before_wrap(pos, dpos, n_table, end - k)
            for j in range(k, free):
                pos += dpos
                rng = _sample_tick(j, pos, rng, table, slope, n_table, gauss,
                                   noise_vm_std, uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm,
                                   noise_uf, rand_b, noise, noise_uf_on, defer_uf)
            k = free
            if k < end:
                pos = _advance(pos, dpos, n_table)
                rng = _sample_tick(k, pos, rng, table, slope, n_table, gauss,
                                   noise_vm_std, uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm,
                                   noise_uf, rand_b, noise, noise_uf_on, defer_uf)
                k += np.uint64(1)
    return rng


@njit(cache=True)
def _sample_block(n0, m, table, slope, pos0, dpos, gauss, rng, noise_vm_std,
                  uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm, noise_uf, rand_b, defer_uf):
    """The loop-independent part of one block's samples, ticks ``n0 .. n0 + m - 1`` (``n0``
    an anchor). ``pre_vm[k]`` is the v_m ADC input but for the actuator term,
    ``(v_d + noise) / lsb + (bias / lsb + 0.5 + ADC_OFFSET)`` grouped as the plain formula;
    ``noise_uf[k]`` the u_f noise in LSB (if any), or with ``defer_uf`` the generator's
    output of the tick in ``rand_b[k]`` instead: :func:`_uf_block` then draws the sample
    from it only if it needs it. Returns the rng state (unchanged without noise: the
    generator steps only while some converter has noise)."""
    if uf_noise_scale > 0.0 and defer_uf:
        return _sample_body(n0, m, table, slope, pos0, dpos, gauss, rng,
                            noise_vm_std, uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm,
                            noise_uf, rand_b, True, True, True)
    if uf_noise_scale > 0.0:
        return _sample_body(n0, m, table, slope, pos0, dpos, gauss, rng,
                            noise_vm_std, uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm,
                            noise_uf, rand_b, True, True, False)
    if noise_vm_std > 0.0:
        return _sample_body(n0, m, table, slope, pos0, dpos, gauss, rng,
                            noise_vm_std, uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm,
                            noise_uf, rand_b, True, False, False)
    return _sample_body(n0, m, table, slope, pos0, dpos, gauss, rng, noise_vm_std,
                        uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm, noise_uf, rand_b,
                        False, False, False)


@njit(cache=True, inline="always")
def _uf_pass(m, applied, noise_uf, rand_b, gauss, uf_noise_scale, noise_uf_on,
             deferred, dac_to_uf, uf_offset, adc_lo, adc_hi, record, out_uf):
    clips = 0
    for k in range(m):
        scaled = np.float64(applied[k]) * dac_to_uf + uf_offset
        if noise_uf_on:
            if deferred:
                scaled += uf_noise_scale * _gauss_lo(rand_b[k], gauss)
            else:
                scaled += noise_uf[k]
        code = np.int64(scaled) - ADC_OFFSET
        clips += np.int64((code > adc_hi) | (code < adc_lo))
        if record:
            out_uf[k] = min(max(code, adc_lo), adc_hi)
    return clips


@njit(cache=True)
def _uf_block(m, applied, noise_uf, rand_b, gauss, uf_noise_scale, uf_noise_max,
              dac_to_uf, uf_offset, adc_lo, adc_hi, record, out_uf):
    """u_f ADC over one block: the held DAC voltage plus its noise (recording: the samples
    ``noise_uf`` of the sample pass; else drawn here from the generator outputs
    ``rand_b``, see :func:`_sample_block`). Returns the clip count.

    Without recording only the clip count is wanted, and it is 0 for certain when the held
    codes of the block keep the converter input at least one code inside its range even with
    the largest noise sample (``uf_noise_max``, the table's bound): then the pass is skipped.
    """
    if not record:
        lo = applied[0]
        hi = applied[0]
        for k in range(1, m):
            lo = min(lo, applied[k])
            hi = max(hi, applied[k])
        # the input without noise is monotonic in the code: its extremes are at lo and hi
        at_lo = np.float64(lo) * dac_to_uf + uf_offset
        at_hi = np.float64(hi) * dac_to_uf + uf_offset
        top = max(at_lo, at_hi) + uf_noise_max
        bottom = min(at_lo, at_hi) - uf_noise_max
        if top < adc_hi + ADC_OFFSET and bottom >= adc_lo + ADC_OFFSET + 1:
            return 0
    if uf_noise_scale > 0.0 and record:
        return _uf_pass(m, applied, noise_uf, rand_b, gauss, uf_noise_scale, True,
                        False, dac_to_uf, uf_offset, adc_lo, adc_hi, True, out_uf)
    if uf_noise_scale > 0.0:
        return _uf_pass(m, applied, noise_uf, rand_b, gauss, uf_noise_scale, True,
                        True, dac_to_uf, uf_offset, adc_lo, adc_hi, False, out_uf)
    return _uf_pass(m, applied, noise_uf, rand_b, gauss, uf_noise_scale, False, False,
                    dac_to_uf, uf_offset, adc_lo, adc_hi, record, out_uf)


# Rounding to the nearest code (half up) is floor(x + 0.5); the kernel computes it as
# int(x + 0.5 + ADC_OFFSET) - ADC_OFFSET, a truncation of a positive number, which is one
# instruction shorter on the loop's critical path. Exact for x > -ADC_OFFSET codes; the
# physics bounds |x| far below that (the driver clips the current), and anything below
# -2^(b-1) clips to the lowest code either way.
ADC_OFFSET = 1 << 20


@njit(cache=True, inline="always")
def _linear_parts(i_c, q, w, u, a00, a10, a11, a12, a20, a21, a22, b0_):
    """The linear (exact ZOH) update's parts: the next driver current, and ``q``, ``w`` less
    their held-input terms ``b1_ u``, ``b2_ u`` (see :func:`_plant_step`)."""
    # fused multiply-adds, the held input's term last: it is the end of the loop's feedback
    # chain (DAC code -> state), the state terms are ready earlier
    i_next = _fma(b0_, u, a00 * i_c)
    rest_q = _fma(a12, w, _fma(a11, q, a10 * i_c))
    rest_w = _fma(a22, w, _fma(a21, q, a20 * i_c))
    return i_next, rest_q, rest_w


@njit(cache=True, inline="always")
def _plant_step(i_c, q, w, u, out_before, a00, a10, a11, a12, a20, a21, a22, b0_, b1_, b2_,
                ad2, bd2, current_limit):
    """Driver + actuator over one tick with the DAC code ``u`` (float) held.

    Returns ``(i_c, q, w, rest, out, clipped)`` after the tick: ``rest`` is ``w`` less the
    input's term ``b2_ u`` (the whole ``w`` when clipping), ``out`` whether the new driver
    current lies outside its limit, ``clipped`` whether this tick ran the clipping model
    (the current was outside its limit at either end, ``out_before`` telling the start)."""
    i_next, rest_q, rest_w = _linear_parts(i_c, q, w, u, a00, a10, a11, a12, a20, a21, a22,
                                           b0_)
    if _rare(out_before or not (abs(i_next) <= current_limit)):
        out = not (abs(i_next) <= current_limit)
        i_held = 0.5 * (i_c + i_next)
        if i_held > current_limit:
            i_held = current_limit
        elif i_held < -current_limit:
            i_held = -current_limit
        q_next = ad2[0, 0] * q + ad2[0, 1] * w + bd2[0] * i_held
        w_next = ad2[1, 0] * q + ad2[1, 1] * w + bd2[1] * i_held
        return i_next, q_next, w_next, w_next, out, True
    return i_next, _fma(b1_, u, rest_q), _fma(b2_, u, rest_w), rest_w, False, False


@njit(cache=True)
def replay_plant(x, pending, dac, ad3, bd3, ad2, bd2, k_act, current_limit, dac_lsb,
                 out_vf, out_i, out_x):
    """The physics truth of a run, recomputed from its DAC codes as the kernel ran it.

    Parameters
    ----------
    x : float64[3]
        ``[i_c, q, w]`` at the first tick (not changed).
    pending : int array [delay_ticks]
        The codes in the delay line at the first tick, in the order they are held.
    dac : int16[n]
        The DAC code computed at each tick (held ``delay_ticks`` later).
    ad3, bd3, ad2, bd2, k_act, current_limit, dac_lsb
        As for :func:`run_kernel`.
    out_vf, out_i, out_x : float64[n]
        Actuator velocity ``k w`` (m/s), clipped driver current (A) and actuator
        displacement ``k q`` (m) at each tick (before its update).
    """
    i_c = x[0]
    q = x[1]
    w = x[2]
    b0_ = bd3[0] * dac_lsb
    b1_ = bd3[1] * dac_lsb
    b2_ = bd3[2] * dac_lsb
    delay = pending.shape[0]
    out = not (-current_limit <= i_c <= current_limit)
    for n in range(out_vf.shape[0]):
        i_out = i_c
        if i_out > current_limit:
            i_out = current_limit
        elif i_out < -current_limit:
            i_out = -current_limit
        out_vf[n] = k_act * w
        out_i[n] = i_out
        out_x[n] = k_act * q
        u = np.float64(pending[n]) if n < delay else np.float64(dac[n - delay])
        i_c, q, w, _, out, _ = _plant_step(
            i_c, q, w, u, out, ad3[0, 0], ad3[1, 0], ad3[1, 1], ad3[1, 2], ad3[2, 0],
            ad3[2, 1], ad3[2, 2], b0_, b1_, b2_, ad2, bd2, current_limit)


# The board's format, compiled into the fast closed-loop variant as constants.
FAST_COEF_FRAC = DEFAULT_FORMAT.coef_frac
FAST_OUT_SHIFT = DEFAULT_FORMAT.gain_frac + DEFAULT_FORMAT.signal_frac
SIGNAL_FRAC = DEFAULT_FORMAT.signal_frac   # the kernel's signals: v_m LSB << 16


@njit(cache=True, inline="always")
def _clip_dac(dac: int, dac_lo: int, dac_hi: int, stats: np.ndarray) -> int:
    """The DAC code saturated to its range (counted)."""
    if _rare(np.uint64(dac - dac_lo) > np.uint64(dac_hi - dac_lo)):   # both ends at once
        stats[STAT_DAC_SAT] += 1
        return np.int64(dac_hi) if dac > dac_hi else np.int64(dac_lo)
    return dac


@njit(cache=True, inline="always")
def _sat32(v: int, stats: np.ndarray) -> int:
    """``v`` saturated to int32 (counted as a DSP signal saturation)."""
    if _rare(np.uint64(v - INT32_MIN) > np.uint64(0xFFFFFFFF)):   # both ends at once
        stats[STAT_SIGNAL_SAT] += 1
        return np.int64(INT32_MAX) if v > 0 else np.int64(INT32_MIN)
    return v


@njit(cache=True, inline="always")
def _prediction_weights(cst):
    """The weights of a v_m code's prediction base (fixed point, ``k_code * 2^PREDICT_BITS``
    per unit of ``w``): ``k w`` less the last held code's term, from the state one tick
    before (``g``), or from the state two ticks before and the code held then (``r``, ``h_u``:
    the third row of A applied once more)."""
    (k_code, fix_one, kb2_fix, raw_lo, raw_hi, off16, s0b0, s0b1, s0b2, s0a1, s0a2, shl_0,
     shr_0, coef_frac, gain64, out_shift, dac_lo, dac_hi, n_sec, n_pipe,
     a00, a10, a11, a12, a20, a21, a22, b0_, b1_, b2_, current_limit) = cst
    kfix = k_code * fix_one
    return (kfix, kfix * a20, kfix * a21, kfix * a22,
            kfix * (a20 * a00 + a21 * a10 + a22 * a20), kfix * (a21 * a11 + a22 * a21),
            kfix * (a21 * a12 + a22 * a22), kfix * (a20 * b0_ + a21 * b1_ + a22 * b2_))


@njit(cache=True, inline="always")
def _clip_vm(c, raw_lo, raw_hi, stats):
    """The v_m code (offset by ADC_OFFSET) clipped to the converter's range (counted)."""
    if _rare(np.uint64(c - raw_lo) > np.uint64(raw_hi - raw_lo)):   # both ends at once
        stats[STAT_VM_CLIP] += 1
        return np.int64(raw_hi) if c > raw_hi else np.int64(raw_lo)
    return c


@njit(cache=True, inline="always")
def _error(k, c, has_ref, has_inj, fast, ref_b, inj_b, off16, stats):
    """The DSP's error at tick ``k`` of the block, ``sat32(r + inj - ((c - ADC_OFFSET) <<
    16))`` for the offset code ``c`` (``off16`` is ``ADC_OFFSET << 16``)."""
    base = off16
    if has_ref:
        base += ref_b[k]
    if has_inj:
        base += inj_b[k]
    e = base - (c << SIGNAL_FRAC)
    if has_ref or has_inj or not fast:   # else e stays in int32 (fast: ADC <= 15 bits)
        e = _sat32(e, stats)
    return e


@njit(cache=True, inline="always")
def _section0_raw(e, x1, x2, y1, y2, b0, b1, b2, a1, a2, shl, shr, coef_round, coef_frac):
    """Section 0 of the controller (docs/dsp_format.md) on the error ``e`` with the history
    ``x1 x2 y1 y2``: its output before the int32 saturation."""
    num = ((b0 * e + (b1 * x1 + b2 * x2)) << shl) >> shr
    return (num - (a1 * y1 + a2 * y2) + coef_round) >> coef_frac


@njit(cache=True, inline="always")
def _section0(e, x1, x2, y1, y2, b0, b1, b2, a1, a2, shl, shr, coef_round, coef_frac, stats):
    """:func:`_section0_raw`, saturated to int32 (counted)."""
    return _sat32(_section0_raw(e, x1, x2, y1, y2, b0, b1, b2, a1, a2, shl, shr, coef_round,
                                coef_frac), stats)


@njit(cache=True, inline="always")
def _closed_body(m, fast, has_ref, has_inj, ref_b, inj_b, pre_vm, applied_b, record, out_vm,
                 out_dac, st, cst, sections, shifts, hist, pipe, ad2, bd2, stats):
    """The serial tick loop of one block in the closed loop: v_m ADC, DSP, delay line,
    physics. ``st`` is the loop state tuple, ``cst`` the constants; returns the new state.
    ``fast`` (a constant): one section, ``delay_ticks = 1`` and the board's format, with
    the delay line in a register and the format's shifts as immediates."""
    (i_c, q, w, rest, rest2, u_code, out_i, h0x1, h0x2, h0y1, h0y2, held, wpos) = st
    (k_code, fix_one, kb2_fix, raw_lo, raw_hi, off16, s0b0, s0b1, s0b2, s0a1, s0a2, shl_0,
     shr_0, coef_frac, gain64, out_shift, dac_lo, dac_hi, n_sec, n_pipe,
     a00, a10, a11, a12, a20, a21, a22, b0_, b1_, b2_, current_limit) = cst
    kfix, g_i, g_q, g_w, r_i, r_q, r_w, h_u = _prediction_weights(cst)
    if fast:
        coef_frac = FAST_COEF_FRAC
        out_shift = FAST_OUT_SHIFT
        n_sec = 1
        n_pipe = 2
    coef_round = np.int64(1) << (coef_frac - 1)
    out_round = np.int64(1) << (out_shift - 1)
    for k in range(m):
        pv = pre_vm[k]
        # -- v_m ADC: the fixed-point prediction, checked against the plain input ------------
        c = (np.int64(rest + pv * fix_one) + kb2_fix * u_code) >> PREDICT_BITS
        exact = np.int64(k_code * w + pv)
        if _rare(c != exact):
            c = exact
            stats[STAT_PREDICTION_MISS] += 1
        c = _clip_vm(c, raw_lo, raw_hi, stats)
        # -- DSP: e = sat32(r + inj - ((c - ADC_OFFSET) << 16)) -------------------------------
        e = _error(k, c, has_ref, has_inj, fast, ref_b, inj_b, off16, stats)
        # section 0 with its coefficients and history in registers, further sections from
        # the arrays
        y = _section0(e, h0x1, h0x2, h0y1, h0y2, s0b0, s0b1, s0b2, s0a1, s0a2, shl_0, shr_0,
                      coef_round, coef_frac, stats)
        h0x2 = h0x1
        h0x1 = e
        h0y2 = h0y1
        h0y1 = y
        sig = y
        for s in range(1, n_sec):
            num = (sections[s, 0] * sig
                   + (sections[s, 1] * hist[s, 0] + sections[s, 2] * hist[s, 1]))
            sh = shifts[s]
            if sh >= 0:
                num = num << sh
            else:
                num = num >> (-sh)
            acc = num - (sections[s, 3] * hist[s, 2] + sections[s, 4] * hist[s, 3])
            y = _sat32((acc + coef_round) >> coef_frac, stats)
            hist[s, 1] = hist[s, 0]
            hist[s, 0] = sig
            hist[s, 3] = hist[s, 2]
            hist[s, 2] = y
            sig = y
        dac = _clip_dac((gain64 * sig + out_round) >> out_shift, dac_lo, dac_hi, stats)
        if record:
            out_vm[k] = c - ADC_OFFSET
            out_dac[k] = dac
        # -- DAC pipeline: the code computed delay_ticks ago is held over this tick ----------
        if n_pipe == 2:
            applied = held
            held = dac
        else:
            pipe[wpos] = dac
            wpos += 1
            if wpos == n_pipe:
                wpos = 0
            applied = pipe[wpos]
        applied_b[k] = applied
        # -- physics over [t_n, t_n+1) ------------------------------------------------------
        # the prediction base two ticks on, from this tick's state and held code: the code
        # joins last, so a DAC code reaches the prediction in one multiply-add
        u = np.float64(applied)
        ahead = _fma(h_u, u, _fma(r_w, w, _fma(r_q, q, r_i * i_c)))
        i_c, q, w, _, out_i, clipped = _plant_step(
            i_c, q, w, u, out_i, a00, a10, a11, a12, a20, a21, a22,
            b0_, b1_, b2_, ad2, bd2, current_limit)
        rest = rest2
        rest2 = ahead
        u_code = applied
        if _rare(clipped):
            # the clipping model is not the linear update both bases assumed: the next
            # code is all of k w, the one after follows from the new state
            stats[STAT_CURRENT_CLIP] += 1
            rest = kfix * w
            rest2 = _fma(g_w, w, _fma(g_q, q, g_i * i_c))
            u_code = np.int64(0)
    return (i_c, q, w, rest, rest2, u_code, out_i, h0x1, h0x2, h0y1, h0y2, held, wpos)


@njit(cache=True, inline="always")
def _open_body(m, has_ol, ol_b, pre_vm, applied_b, record, out_vm, out_dac, st, cst,
               pipe, ad2, bd2, stats):
    """The serial tick loop of one block with the loop open (DAC codes ``ol_b`` or 0)."""
    (i_c, q, w, rest, rest2, u_code, out_i, h0x1, h0x2, h0y1, h0y2, held, wpos) = st
    (k_code, fix_one, kb2_fix, raw_lo, raw_hi, off16, s0b0, s0b1, s0b2, s0a1, s0a2, shl_0,
     shr_0, coef_frac, gain64, out_shift, dac_lo, dac_hi, n_sec, n_pipe,
     a00, a10, a11, a12, a20, a21, a22, b0_, b1_, b2_, current_limit) = cst
    for k in range(m):
        c = np.int64(k_code * w + pre_vm[k])
        if c > raw_hi:
            c = np.int64(raw_hi)
            stats[STAT_VM_CLIP] += 1
        elif c < raw_lo:
            c = np.int64(raw_lo)
            stats[STAT_VM_CLIP] += 1
        dac = np.int64(0)
        if has_ol:
            dac = _clip_dac(ol_b[k], dac_lo, dac_hi, stats)
        if record:
            out_vm[k] = c - ADC_OFFSET
            out_dac[k] = dac
        if n_pipe == 2:
            applied = held
            held = dac
        else:
            pipe[wpos] = dac
            wpos += 1
            if wpos == n_pipe:
                wpos = 0
            applied = pipe[wpos]
        applied_b[k] = applied
        i_c, q, w, rest, out_i, clipped = _plant_step(
            i_c, q, w, np.float64(applied), out_i, a00, a10, a11, a12, a20, a21, a22,
            b0_, b1_, b2_, ad2, bd2, current_limit)
        if clipped:
            stats[STAT_CURRENT_CLIP] += 1
    kfix = k_code * fix_one
    return (i_c, q, w, kfix * w, _fma(kfix * a22, w, _fma(kfix * a21, q, kfix * a20 * i_c)),
            np.int64(0), out_i, h0x1, h0x2, h0y1, h0y2, held, wpos)


@njit(cache=True)
def _closed_spec(m, has_ref, has_inj, ref_b, inj_b, pre_vm, codes, record, out_vm, out_dac,
                 st, cst, spec_f, stats):
    """The fast variant's tick loop of one block on speculation: each v_m code is the
    fixed-point prediction, nothing saturates or clips, and the physics is the linear
    update; none of it is checked in the loop. What the checks need is kept instead
    (``codes``: the held DAC code at ``[k]``, the predicted v_m code at ``[BLOCK + k]``, the
    section's output at ``[2 BLOCK + k]``; ``spec_f``: the ``w`` the plain formula takes at
    ``[k]``, the new driver current at ``[BLOCK + k]``), and :func:`_speculation_held` then
    tells whether every tick is what :func:`_closed_body` makes of it. Returns the state as
    :func:`_closed_body` does; ``stats`` counts only what the loop still checks (the error's
    saturation with a reference or an injection).

    Its own compiled function: the tick loop then has the registers to itself."""
    (i_c, q, w, rest, rest2, u_code, out_i, h0x1, h0x2, h0y1, h0y2, held, wpos) = st
    (k_code, fix_one, kb2_fix, raw_lo, raw_hi, off16, s0b0, s0b1, s0b2, s0a1, s0a2, shl_0,
     shr_0, coef_frac, gain64, out_shift, dac_lo, dac_hi, n_sec, n_pipe,
     a00, a10, a11, a12, a20, a21, a22, b0_, b1_, b2_, current_limit) = cst
    kfix, g_i, g_q, g_w, r_i, r_q, r_w, h_u = _prediction_weights(cst)
    coef_round = np.int64(1) << (FAST_COEF_FRAC - 1)
    out_round = np.int64(1) << (FAST_OUT_SHIFT - 1)
    for k in range(m):
        c = (np.int64(rest + pre_vm[k] * fix_one) + kb2_fix * u_code) >> PREDICT_BITS
        codes[BLOCK + k] = c
        spec_f[k] = w
        e = _error(k, c, has_ref, has_inj, True, ref_b, inj_b, off16, stats)
        y = _section0_raw(e, h0x1, h0x2, h0y1, h0y2, s0b0, s0b1, s0b2, s0a1, s0a2, shl_0,
                          shr_0, coef_round, FAST_COEF_FRAC)
        codes[2 * BLOCK + k] = y
        h0x2 = h0x1
        h0x1 = e
        h0y2 = h0y1
        h0y1 = y
        dac = (gain64 * y + out_round) >> FAST_OUT_SHIFT
        if record:
            out_vm[k] = c - ADC_OFFSET
            out_dac[k] = dac
        applied = held
        held = dac
        codes[k] = applied
        u = np.float64(applied)
        ahead = _fma(h_u, u, _fma(r_w, w, _fma(r_q, q, r_i * i_c)))
        i_c, rest_q, rest_w = _linear_parts(i_c, q, w, u, a00, a10, a11, a12, a20, a21, a22,
                                            b0_)
        q = _fma(b1_, u, rest_q)
        w = _fma(b2_, u, rest_w)
        spec_f[BLOCK + k] = i_c
        rest = rest2
        rest2 = ahead
        u_code = applied
    return (i_c, q, w, rest, rest2, u_code, out_i, h0x1, h0x2, h0y1, h0y2, held, wpos)


@njit(cache=True)
def _speculation_held(m, spec_f, pre_vm, codes, held, cst, limit_bits):
    """Whether a block run on speculation (:func:`_closed_spec`) is the checked one: at each
    tick the predicted v_m code equals the plain formula's and lies inside the converter's
    range, the section's output inside int32, the DAC code (``held``: the block's last)
    inside its range, and the driver current inside its limit (no tick needed the clipping
    model).

    One pass of integer arithmetic the compiler vectorizes: a difference that must be 0 is
    OR-ed into one word, a margin that must not be negative into another (its sign bit). The
    current's margin compares the IEEE bit patterns of ``|i|`` and the limit, which order as
    the numbers do for non-negative floats and put a NaN above any limit (``limit_bits``:
    the pattern of the limit)."""
    k_code, raw_lo, raw_hi, dac_lo, dac_hi = cst[0], cst[3], cst[4], cst[16], cst[17]
    bits = spec_f.view(np.int64)
    magnitude = np.int64(0x7FFFFFFFFFFFFFFF)
    differ = np.int64(0)
    margin = (held - dac_lo) | (dac_hi - held)
    for k in range(m):
        c = codes[BLOCK + k]
        y = codes[2 * BLOCK + k]
        u = codes[k]
        differ |= c ^ np.int64(k_code * spec_f[k] + pre_vm[k])
        margin |= ((c - raw_lo) | (raw_hi - c) | (y - INT32_MIN) | (INT32_MAX - y)
                   | (u - dac_lo) | (dac_hi - u) | (limit_bits - (bits[BLOCK + k] & magnitude)))
    return differ == 0 and margin >= 0


@njit(cache=True, inline="always")
def _closed_fast_block(m, has_ref, has_inj, ref_b, inj_b, pre_vm, applied_b, record, out_vm,
                       out_dac, st, cst, sections, shifts, hist, pipe, ad2, bd2, stats, spec):
    """One block of the fast variant: on speculation (:func:`_closed_spec`) unless the last
    block ran with the checks and saturated or clipped something, or this one starts with
    the driver current outside its limit; again with every check (:func:`_closed_body`)
    where the speculation did not hold. ``spec`` holds the speculative run's counters, its
    record, that flag and the current limit's bit pattern."""
    spec_stats, spec_f, codes, careful, limit_bits = spec
    if careful[0] == 0 and not st[6]:
        spec_stats[:] = 0
        if record:
            new = _closed_spec(m, has_ref, has_inj, ref_b, inj_b, pre_vm, codes, True, out_vm,
                               out_dac, st, cst, spec_f, spec_stats)
        else:
            new = _closed_spec(m, has_ref, has_inj, ref_b, inj_b, pre_vm, codes, False, out_vm,
                               out_dac, st, cst, spec_f, spec_stats)
        if (not spec_stats.any()) and _speculation_held(m, spec_f, pre_vm, codes, new[11],
                                                         cst, limit_bits):
            return new
        stats[STAT_RECHECKED] += 1
    before = stats[:N_SATURATION].copy()
    st = _closed_body(m, True, has_ref, has_inj, ref_b, inj_b, pre_vm, applied_b, record,
                      out_vm, out_dac, st, cst, sections, shifts, hist, pipe, ad2, bd2, stats)
    careful[0] = np.any(stats[:N_SATURATION] != before)
    return st


# One compiled function per loop variant (the flags above are constants in each).

@njit(cache=True)
def _closed_fast(m, ref_b, inj_b, pre_vm, applied_b, record, out_vm, out_dac, st, cst,
                 sections, shifts, hist, pipe, ad2, bd2, stats, spec):
    """Closed loop, fast variant, v_r = inj = 0 (regulate)."""
    return _closed_fast_block(m, False, False, ref_b, inj_b, pre_vm, applied_b, record,
                              out_vm, out_dac, st, cst, sections, shifts, hist, pipe, ad2, bd2,
                              stats, spec)


@njit(cache=True)
def _closed_fast_ref(m, ref_b, inj_b, pre_vm, applied_b, record, out_vm, out_dac, st, cst,
                     sections, shifts, hist, pipe, ad2, bd2, stats, spec):
    """Closed loop, fast variant, with a reference or an injection (either may be empty)."""
    return _closed_fast_block(m, ref_b.shape[0] > 0, inj_b.shape[0] > 0, ref_b, inj_b, pre_vm,
                              applied_b, record, out_vm, out_dac, st, cst, sections, shifts,
                              hist, pipe, ad2, bd2, stats, spec)


@njit(cache=True)
def _closed_any(m, ref_b, inj_b, pre_vm, applied_b, record, out_vm, out_dac, st, cst,
                sections, shifts, hist, pipe, ad2, bd2, stats):
    """Closed loop, any controller, delay and format (``ref_b``, ``inj_b`` may be empty)."""
    return _closed_body(m, False, ref_b.shape[0] > 0, inj_b.shape[0] > 0, ref_b, inj_b, pre_vm,
                        applied_b, record, out_vm, out_dac, st, cst, sections, shifts, hist,
                        pipe, ad2, bd2, stats)


@njit(cache=True)
def _open(m, ol_b, pre_vm, applied_b, record, out_vm, out_dac, st, cst, pipe, ad2, bd2,
          stats):
    """Open loop (``ol_b`` empty: DAC code 0)."""
    return _open_body(m, ol_b.shape[0] > 0, ol_b, pre_vm, applied_b, record, out_vm,
                      out_dac, st, cst, pipe, ad2, bd2, stats)


@njit(cache=True, error_model="numpy")
def run_kernel(n_ticks, mode,
               ad3, bd3, ad2, bd2, k_act, current_limit,
               x,
               table, pos0, dpos, bias,
               noise_gauss, rng_state, noise_vm_std, noise_uf_std,
               vm_lsb, uf_lsb, dac_lsb, adc_bits, dac_bits,
               sections, shifts, gain, hist, coef_frac, out_shift,
               pipe, pipe_pos,
               ref, inj, ol_dac,
               record, out_vm, out_uf, out_dac,
               stats):
    """Advance the drive by ``n_ticks`` ticks. Returns the disk position (table units) at the end.

    Parameters (all SI; arrays are updated in place where marked *state*)
    ------------------------------------------------------------------
    n_ticks : int
    mode : int
        ``MODE_IDLE``, ``MODE_CLOSED`` or ``MODE_OPENLOOP``.
    ad3, bd3, ad2, bd2 : float arrays
        ZOH matrices from :func:`emulator.plant.zoh_matrices`.
    k_act, current_limit : float
        Actuator gain ((m/s)/A) and driver current clip (A).
    x : float64[3], *state*
        ``[i_c, q, w]``.
    table : float64[N + 1]
        v_d over one revolution at N equally spaced angles (m/s), ``table[N] = table[0]``.
    pos0, dpos : float
        Disk position at the first tick and its increment per tick, in table steps.
    bias : float
        DC bias of the v_m channel (m/s).
    noise_gauss : float64[GAUSS_BINS, 2]
        The unit-variance inverse-CDF table (:func:`noise_table`).
    rng_state : uint64[1], *state*
        xorshift64* state of the noise generator (one step per tick gives both samples).
    noise_vm_std, noise_uf_std : float
        White noise at the converter inputs, rms (m/s, V); 0 means none.
    vm_lsb, uf_lsb, dac_lsb : float
        Converter LSBs (m/s, V, V).
    adc_bits, dac_bits : int
    sections : int64[S, 5]; shifts : int64[S]; gain : int
        The fixed-point controller (docs/dsp_format.md).
    hist : int64[S, 4], *state*
        Section histories ``x1 x2 y1 y2``.
    coef_frac, out_shift : int
        Coefficient fractional bits; ``gain_frac + signal_frac``.
    pipe : int64[delay_ticks + 1], *state*; pipe_pos : int64[1], *state*
        DAC delay line and its write index.
    ref, inj : int32[n_ticks] or empty
        Reference and injection in v_m LSB << 16 (empty: zero).
    ol_dac : int64[n_ticks] or empty
        DAC codes in ``MODE_OPENLOOP``.
    record : bool
        Write the per-tick codes (``out_*`` must then have ``n_ticks`` elements).
    out_vm, out_uf, out_dac : int16[n_ticks]
        ADC codes and the DAC code computed at each tick.
    stats : int64[N_STATS], *state*
        Saturation and diagnostic counters, incremented.
    """
    n_table = table.shape[0] - 1
    inv_table = 1.0 / n_table
    slope = table[1:] - table[:-1]
    rng = rng_state[0]
    adc_hi = (1 << (adc_bits - 1)) - 1
    adc_lo = -(1 << (adc_bits - 1))
    inv_vm_lsb = 1.0 / vm_lsb
    inv_uf_lsb = 1.0 / uf_lsb
    k_code = k_act * inv_vm_lsb            # v_m codes per unit of the state w
    vm_offset = bias * inv_vm_lsb + 0.5 + ADC_OFFSET
    uf_offset = 0.5 + ADC_OFFSET
    uf_noise_scale = noise_uf_std * inv_uf_lsb
    dac_to_uf = dac_lsb * inv_uf_lsb       # u_f codes per DAC code
    b2_ = bd3[2] * dac_lsb
    fix_one = float(np.int64(1) << PREDICT_BITS)
    s0sh = shifts[0]
    cst = (k_code, fix_one, np.int64(round(k_code * b2_ * fix_one)),
           np.int64(adc_lo + ADC_OFFSET), np.int64(adc_hi + ADC_OFFSET),
           np.int64(ADC_OFFSET) << 16,
           sections[0, 0], sections[0, 1], sections[0, 2], sections[0, 3], sections[0, 4],
           max(s0sh, 0), max(-s0sh, 0), coef_frac, np.int64(gain), out_shift,
           np.int64(-(1 << (dac_bits - 1))), np.int64((1 << (dac_bits - 1)) - 1),
           sections.shape[0], pipe.shape[0],
           ad3[0, 0], ad3[1, 0], ad3[1, 1], ad3[1, 2], ad3[2, 0], ad3[2, 1], ad3[2, 2],
           bd3[0] * dac_lsb, bd3[1] * dac_lsb, b2_, current_limit)
    n_pipe = pipe.shape[0]
    wpos = pipe_pos[0]
    i_c = x[0]
    # state: i_c, q, w, the prediction bases of the next two ticks' v_m codes (_closed_body),
    # the DAC code held over the last tick (0: none, the base is all of k w), driver current
    # outside its limit, the section-0 history, the delay_ticks = 1 delay line in a
    # register, the ring's index
    kfix = k_code * fix_one
    st = (i_c, x[1], x[2], kfix * x[2],
          _fma(kfix * ad3[2, 2], x[2], _fma(kfix * ad3[2, 1], x[1], kfix * ad3[2, 0] * i_c)),
          np.int64(0),
          not (-current_limit <= i_c <= current_limit),
          hist[0, 0], hist[0, 1], hist[0, 2], hist[0, 3], pipe[(wpos + 1) % n_pipe], wpos)

    pre_vm = np.empty(BLOCK)
    noise_uf = np.empty(BLOCK)
    rand_b = np.empty(BLOCK, dtype=np.uint64)
    # the largest u_f noise sample (LSB): the table's outermost edge, with room for rounding
    table_max = max(abs(noise_gauss[0, 0]),
                    abs(noise_gauss[-1, 0]) + abs(noise_gauss[-1, 1]) * 1048576.0)
    uf_noise_max = max(uf_noise_scale, 0.0) * table_max * (1.0 + 1e-9) + 1e-9
    # the held DAC codes of a block, then (the fast variant's speculation) its predicted v_m
    # codes and section outputs; the speculation's counter, its w and driver current, and
    # whether the last block saturated or clipped anything
    codes = np.empty(3 * BLOCK, dtype=np.int64)
    applied_b = codes[:BLOCK]
    spec = (np.zeros(N_STATS, dtype=np.int64), np.empty(2 * BLOCK), codes,
            np.zeros(1, dtype=np.int64), np.array([current_limit]).view(np.int64)[0])
    has_ref = ref.shape[0] > 0 or inj.shape[0] > 0
    fast = (sections.shape[0] == 1 and n_pipe == 2 and coef_frac == FAST_COEF_FRAC
            and out_shift == FAST_OUT_SHIFT and adc_bits <= 15)
    for n0 in range(0, n_ticks, BLOCK):
        m = min(BLOCK, n_ticks - n0)
        rng = _sample_block(n0, m, table, slope, pos0, dpos, noise_gauss, rng,
                            noise_vm_std, uf_noise_scale, inv_vm_lsb, vm_offset, pre_vm,
                            noise_uf, rand_b, not record)
        ovm = out_vm[n0:n0 + m]
        odac = out_dac[n0:n0 + m]
        ref_b = ref[n0:n0 + m]
        inj_b = inj[n0:n0 + m]
        if mode != MODE_CLOSED:
            st = _open(m, ol_dac[n0:n0 + m], pre_vm, applied_b, record, ovm, odac, st, cst,
                       pipe, ad2, bd2, stats)
        elif not fast:
            st = _closed_any(m, ref_b, inj_b, pre_vm, applied_b, record, ovm, odac, st, cst,
                             sections, shifts, hist, pipe, ad2, bd2, stats)
        elif has_ref:
            st = _closed_fast_ref(m, ref_b, inj_b, pre_vm, applied_b, record, ovm, odac, st,
                                  cst, sections, shifts, hist, pipe, ad2, bd2, stats, spec)
        else:
            st = _closed_fast(m, ref_b, inj_b, pre_vm, applied_b, record, ovm, odac, st, cst,
                              sections, shifts, hist, pipe, ad2, bd2, stats, spec)
        stats[STAT_UF_CLIP] += _uf_block(m, applied_b, noise_uf, rand_b, noise_gauss,
                                         uf_noise_scale, uf_noise_max, dac_to_uf, uf_offset,
                                         adc_lo, adc_hi, record, out_uf[n0:n0 + m])

    (i_c, q, w, rest, rest2, u_code, out_i, h0x1, h0x2, h0y1, h0y2, held, wpos) = st
    x[0] = i_c
    x[1] = q
    x[2] = w
    hist[0, 0] = h0x1
    hist[0, 1] = h0x2
    hist[0, 2] = h0y1
    hist[0, 3] = h0y2
    if n_pipe == 2:
        # hand the register back in the ring's layout: the next tick reads pipe[wpos + 1]
        pipe[(wpos + 1) % n_pipe] = held
    pipe_pos[0] = wpos
    rng_state[0] = rng
    end = pos0 + n_ticks * dpos
    return end - n_table * math.floor(end * inv_table)
