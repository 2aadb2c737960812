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
   tick, held constant.

ADCs round to the nearest code (half up) and clip to ``[-2^(b-1), 2^(b-1) - 1]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MODE_IDLE = 0        # loop open, DAC code 0
MODE_CLOSED = 1      # the controller runs (regulate, seek, inject)
MODE_OPENLOOP = 2    # loop open, the caller supplies the DAC codes

GAUSS_BINS = 4096
REANCHOR_TICKS = 1024   # power of two

# Indices of the saturation counters returned in ``stats``.
STAT_CURRENT_CLIP = 0   # ticks with the driver current at its limit
STAT_VM_CLIP = 1        # v_m ADC samples clipped
STAT_UF_CLIP = 2        # u_f ADC samples clipped
STAT_DAC_SAT = 3        # DAC codes saturated
STAT_SIGNAL_SAT = 4     # int32 saturations inside the DSP (error or a section output)
N_STATS = 5

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1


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


@njit(cache=True, inline="always")
def _gauss_pair(state: np.uint64, edge: np.ndarray,
                slope: np.ndarray) -> tuple[np.uint64, float, float]:
    """Two unit-variance samples from one xorshift64* step: each half of the 64-bit output
    gives 12 bits for the bin and 20 bits for the point within it (inverse-CDF table)."""
    state ^= state >> np.uint64(12)
    state ^= state << np.uint64(25)
    state ^= state >> np.uint64(27)
    r = state * np.uint64(2685821657736338717)
    ia = np.int64(r >> np.uint64(52))
    fa = np.float64((r >> np.uint64(32)) & np.uint64(0xFFFFF))
    ib = np.int64((r >> np.uint64(20)) & np.uint64(0xFFF))
    fb = np.float64(r & np.uint64(0xFFFFF))
    return state, edge[ia] + fa * slope[ia], edge[ib] + fb * slope[ib]


# Rounding to the nearest code (half up) is floor(x + 0.5); the kernel computes it as
# int(x + 0.5 + ADC_OFFSET) - ADC_OFFSET, a truncation of a positive number, which is one
# instruction shorter on the loop's critical path. Exact for x > -ADC_OFFSET codes; the
# physics bounds |x| far below that (the driver clips the current), and anything below
# -2^(b-1) clips to the lowest code either way.
ADC_OFFSET = 1 << 20


@njit(cache=True, inline="always")
def _adc(scaled: float, lo: int, hi: int) -> tuple[int, bool]:
    """ADC code of ``scaled`` = value / LSB + 0.5 + ADC_OFFSET; returns (code, clipped)."""
    code = int(scaled) - ADC_OFFSET
    if code > hi:
        return hi, True
    if code < lo:
        return lo, True
    return code, False


@njit(cache=True, error_model="numpy")
def run_kernel(n_ticks, mode,
               ad3, bd3, drv_a, drv_b, ad2, bd2, k_act, current_limit,
               x,
               table, pos0, dpos, bias,
               gauss_table, rng_state, noise_vm_std, noise_uf_std,
               vm_lsb, uf_lsb, dac_lsb, adc_bits, dac_bits,
               sections, shifts, gain, hist, coef_frac, out_shift,
               pipe, pipe_pos,
               ref, inj, ol_dac,
               record, out_vm, out_uf, out_dac, out_vd, out_vf, out_i, out_x,
               stats):
    """Advance the drive by ``n_ticks`` ticks. Returns the disk position (table units) at the end.

    Parameters (all SI; arrays are updated in place where marked *state*)
    ------------------------------------------------------------------
    n_ticks : int
    mode : int
        ``MODE_IDLE``, ``MODE_CLOSED`` or ``MODE_OPENLOOP``.
    ad3, bd3, drv_a, drv_b, ad2, bd2 : float arrays / floats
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
    gauss_table : float64[GAUSS_BINS + 1]
        Unit-variance inverse-CDF table (:func:`gauss_table`).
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
        Write the per-tick outputs (``out_*`` must then have ``n_ticks`` elements).
    out_vm, out_uf, out_dac : int16[n_ticks]
        ADC codes and the DAC code computed at each tick.
    out_vd, out_vf, out_i, out_x : float64[n_ticks]
        Truth: disturbance harmonics (m/s), actuator velocity (m/s), current (A),
        actuator displacement k q (m).
    stats : int64[N_STATS], *state*
        Saturation counters, incremented.
    """
    n_table = table.shape[0] - 1
    inv_table = 1.0 / n_table
    rng = rng_state[0]
    edge = gauss_table[:-1]
    slope = (gauss_table[1:] - gauss_table[:-1]) * (1.0 / 1048576.0)
    g_uf = 0.0
    n_sec = sections.shape[0]
    adc_hi = (1 << (adc_bits - 1)) - 1
    adc_lo = -(1 << (adc_bits - 1))
    inv_vm_lsb = 1.0 / vm_lsb
    inv_uf_lsb = 1.0 / uf_lsb
    k_code = k_act * inv_vm_lsb            # v_m codes per unit of the state w
    vm_offset = bias * inv_vm_lsb + 0.5 + ADC_OFFSET
    uf_offset = 0.5 + ADC_OFFSET
    dac_to_uf = dac_lsb * inv_uf_lsb       # u_f codes per DAC code
    dac_hi = (1 << (dac_bits - 1)) - 1
    dac_lo = -(1 << (dac_bits - 1))
    coef_round = np.int64(1) << (coef_frac - 1)
    out_round = np.int64(1) << (out_shift - 1)
    has_noise_vm = noise_vm_std > 0.0
    has_noise_uf = noise_uf_std > 0.0
    has_ref = ref.shape[0] > 0
    has_inj = inj.shape[0] > 0
    n_pipe = pipe.shape[0]
    wpos = pipe_pos[0]
    i_c = x[0]
    q = x[1]
    w = x[2]
    a00 = ad3[0, 0]
    a10 = ad3[1, 0]
    a11 = ad3[1, 1]
    a12 = ad3[1, 2]
    a20 = ad3[2, 0]
    a21 = ad3[2, 1]
    a22 = ad3[2, 2]
    b0_ = bd3[0] * dac_lsb                 # the held input enters as a DAC code
    b1_ = bd3[1] * dac_lsb
    b2_ = bd3[2] * dac_lsb
    gain64 = np.int64(gain)
    s0b0 = sections[0, 0]
    s0b1 = sections[0, 1]
    s0b2 = sections[0, 2]
    s0a1 = sections[0, 3]
    s0a2 = sections[0, 4]
    s0sh = shifts[0]
    h0x1 = hist[0, 0]
    h0x2 = hist[0, 1]
    h0y1 = hist[0, 2]
    h0y2 = hist[0, 3]
    held = pipe[(wpos + 1) % n_pipe]       # delay_ticks = 1: the delay line in a register

    for n in range(n_ticks):
        # -- disturbance: one revolution tabulated; the position advances by dpos per tick
        #    and is re-anchored to the exact pos0 + n dpos every REANCHOR_TICKS ticks ------
        if (n & (REANCHOR_TICKS - 1)) == 0:
            pos = pos0 + n * dpos
            pos -= n_table * math.floor(pos * inv_table)
        else:
            pos += dpos
            if pos >= n_table:
                pos -= n_table
        j = int(pos)
        if j >= n_table:
            j = n_table - 1
        frac = pos - j
        vd = table[j] + frac * (table[j + 1] - table[j])
        # -- sampling (everything but the state term first: shortest path from w) ----------
        other = vd
        if has_noise_vm or has_noise_uf:
            rng, g_vm, g_uf = _gauss_pair(rng, edge, slope)
            other += noise_vm_std * g_vm
        c_vm, clipped = _adc(k_code * w + (other * inv_vm_lsb + vm_offset), adc_lo, adc_hi)
        if clipped:
            stats[STAT_VM_CLIP] += 1
        # -- DSP ----------------------------------------------------------------------------
        if mode == MODE_CLOSED:
            base = np.int64(0)
            if has_ref:
                base += ref[n]
            if has_inj:
                base += inj[n]
            e = base - (np.int64(c_vm) << 16)
            if e > INT32_MAX:
                e = np.int64(INT32_MAX)
                stats[STAT_SIGNAL_SAT] += 1
            elif e < INT32_MIN:
                e = np.int64(INT32_MIN)
                stats[STAT_SIGNAL_SAT] += 1
            # section 0 with its coefficients and history in registers (the common
            # low-order case), further sections from the arrays
            num = s0b0 * e + (s0b1 * h0x1 + s0b2 * h0x2)
            if s0sh >= 0:
                num = num << s0sh
            else:
                num = num >> (-s0sh)
            y = (num - (s0a1 * h0y1 + s0a2 * h0y2) + coef_round) >> coef_frac
            if y > INT32_MAX:
                y = np.int64(INT32_MAX)
                stats[STAT_SIGNAL_SAT] += 1
            elif y < INT32_MIN:
                y = np.int64(INT32_MIN)
                stats[STAT_SIGNAL_SAT] += 1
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
                y = (acc + coef_round) >> coef_frac
                if y > INT32_MAX:
                    y = np.int64(INT32_MAX)
                    stats[STAT_SIGNAL_SAT] += 1
                elif y < INT32_MIN:
                    y = np.int64(INT32_MIN)
                    stats[STAT_SIGNAL_SAT] += 1
                hist[s, 1] = hist[s, 0]
                hist[s, 0] = sig
                hist[s, 3] = hist[s, 2]
                hist[s, 2] = y
                sig = y
            dac = (gain64 * sig + out_round) >> out_shift
            if dac > dac_hi:
                dac = np.int64(dac_hi)
                stats[STAT_DAC_SAT] += 1
            elif dac < dac_lo:
                dac = np.int64(dac_lo)
                stats[STAT_DAC_SAT] += 1
        elif mode == MODE_OPENLOOP:
            dac = ol_dac[n]
            if dac > dac_hi:
                dac = np.int64(dac_hi)
                stats[STAT_DAC_SAT] += 1
            elif dac < dac_lo:
                dac = np.int64(dac_lo)
                stats[STAT_DAC_SAT] += 1
        else:
            dac = np.int64(0)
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
        u = np.float64(applied)            # DAC code held over this tick
        uf_scaled = u * dac_to_uf + uf_offset
        if has_noise_uf:
            uf_scaled += noise_uf_std * inv_uf_lsb * g_uf
        c_uf, clipped = _adc(uf_scaled, adc_lo, adc_hi)
        if clipped:
            stats[STAT_UF_CLIP] += 1
        # -- record -----------------------------------------------------------------------
        if record:
            i_out = i_c
            if i_out > current_limit:
                i_out = current_limit
            elif i_out < -current_limit:
                i_out = -current_limit
            out_vm[n] = c_vm
            out_uf[n] = c_uf
            out_dac[n] = dac
            out_vd[n] = vd
            out_vf[n] = k_act * w
            out_i[n] = i_out
            out_x[n] = k_act * q
        # -- physics over [t_n, t_n+1) ------------------------------------------------------
        i_next = a00 * i_c + b0_ * u
        if (-current_limit <= i_c <= current_limit
                and -current_limit <= i_next <= current_limit):
            q_next = b1_ * u + (a10 * i_c + a11 * q + a12 * w)
            w_next = b2_ * u + (a20 * i_c + a21 * q + a22 * w)
        else:
            stats[STAT_CURRENT_CLIP] += 1
            i_held = 0.5 * (i_c + i_next)
            if i_held > current_limit:
                i_held = current_limit
            elif i_held < -current_limit:
                i_held = -current_limit
            q_next = ad2[0, 0] * q + ad2[0, 1] * w + bd2[0] * i_held
            w_next = ad2[1, 0] * q + ad2[1, 1] * w + bd2[1] * i_held
        i_c = i_next
        q = q_next
        w = w_next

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
