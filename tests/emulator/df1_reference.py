"""An independent, deliberately plain reading of docs/dsp_format.md in Python integers.

Used to check the numba kernel bit for bit; it shares no code with emulator/.
"""

from __future__ import annotations

import numpy as np

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


def wrap64(v: int) -> int:
    """Two's complement int64 wrap-around."""
    return ((v + 2**63) % 2**64) - 2**63


def sat(v: int, lo: int, hi: int) -> int:
    return lo if v < lo else hi if v > hi else v


def run_board_controller(error: np.ndarray, sections: np.ndarray, shifts: np.ndarray,
                         gain: int, coef_frac: int = 29, gain_frac: int = 16,
                         signal_frac: int = 16, dac_bits: int = 16) -> np.ndarray:
    """DAC codes for the int32 error sequence ``error`` (already saturated to int32)."""
    n_sec = len(shifts)
    hist = [[0, 0, 0, 0] for _ in range(n_sec)]       # x1 x2 y1 y2
    out = np.empty(len(error), dtype=np.int64)
    dac_lo, dac_hi = -(2 ** (dac_bits - 1)), 2 ** (dac_bits - 1) - 1
    for n, e in enumerate(error.tolist()):
        x = e
        for i in range(n_sec):
            b0, b1, b2, a1, a2 = (int(c) for c in sections[i])
            x1, x2, y1, y2 = hist[i]
            num = wrap64(b0 * x + b1 * x1 + b2 * x2)
            s = int(shifts[i])
            num = wrap64(num << s) if s >= 0 else num >> -s
            acc = wrap64(num - (a1 * y1 + a2 * y2))
            y = sat(wrap64(acc + 2 ** (coef_frac - 1)) >> coef_frac, INT32_MIN, INT32_MAX)
            hist[i] = [x, x1, y, y1]
            x = y
        shift = gain_frac + signal_frac
        out[n] = sat((gain * x + 2 ** (shift - 1)) >> shift, dac_lo, dac_hi)
    return out


def board_error(cap) -> np.ndarray:
    """The error the DSP formed at each tick, from the capture's codes: sat32(r - vm<<16 + inj)."""
    e = (cap.codes["vr"].astype(np.int64) - (cap.codes["vm"].astype(np.int64) << 16)
         + cap.codes["inj"].astype(np.int64))
    return np.clip(e, INT32_MIN, INT32_MAX)
