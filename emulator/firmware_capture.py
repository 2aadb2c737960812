"""The board's capture engine: on-board decimation with an integer anti-alias filter, and the
layout of the capture buffer.

Decimation by an integer factor ``D`` runs, per channel, a third-order cascaded
integrator-comb filter (three moving sums of ``D`` samples, all in int64, so exact) and keeps
every ``D``-th output, rounded half up after division by the filter's DC gain ``D**3``::

    H(f) = ( sin(pi f D / fs) / (D sin(pi f / fs)) )**3          (fs: the loop rate)

It is unity at DC, nulls every multiple of the output rate ``fs / D`` (where aliases of DC
would land) and attenuates a tone just below the output Nyquist frequency by 3 x 3.9 = 11.7 dB
(``D`` large); the group delay is ``3 (D - 1) / 2`` loop ticks, the same for every channel, so
phase *between* channels is unaffected. Output sample ``k`` is the filter's value at loop tick
``t0 + k D`` where ``t0`` is the first tick with a full ``3 D - 2`` tick history;
``capture_time`` is the board time of that tick. With ``D = 1`` the buffer holds the raw
codes.

Channels ``vm`` and ``uf`` are ADC codes; ``vr`` and ``inj`` (the board's reference and
injection, in v_m LSB with ``signal_frac`` fractional bits) are stored in v_m ADC LSB, rounded
half up and saturated to int16. Enabled channels are stored one after another in the order
vm, uf, vr, inj, each ``samples`` int16 words long.
"""

from __future__ import annotations

import numpy as np

from protocol.memory_map import CHANNEL_NAMES, CHANNEL_ORDER, Channel

CIC_ORDER = 3


def warmup_ticks(decimation: int) -> int:
    """Ticks of history the filter needs before its first full output."""
    return CIC_ORDER * (decimation - 1)


def group_delay_ticks(decimation: int) -> float:
    """Group delay of the anti-alias filter, loop ticks."""
    return CIC_ORDER * (decimation - 1) / 2.0


def filter_response(f_hz: np.ndarray | float, decimation: int, rate_hz: float) -> np.ndarray:
    """Complex response of the anti-alias filter at ``f_hz`` (referred to the capture's
    sample instants: the group delay is included as a linear phase)."""
    f = np.asarray(f_hz, dtype=float)
    d = decimation
    x = np.pi * f / rate_hz
    with np.errstate(invalid="ignore", divide="ignore"):
        mag = np.where(np.abs(np.sin(x)) < 1e-300, 1.0, np.sin(d * x) / (d * np.sin(x)))
    return mag**CIC_ORDER * np.exp(-1j * 2.0 * x * group_delay_ticks(d))


def _round_div(num: np.ndarray, den: int) -> np.ndarray:
    """``round(num / den)``, half up, exact in int64 (den > 0)."""
    return (num + den // 2) // den


def decimate(codes: np.ndarray, decimation: int, samples: int, extra_shift: int = 0) -> np.ndarray:
    """Filter and decimate one channel.

    Parameters
    ----------
    codes : ndarray of int
        ``warmup_ticks(D) + (samples - 1) * D + 1`` or more consecutive codes, oldest first.
    decimation : int
        ``D`` >= 1.
    samples : int
        Output samples.
    extra_shift : int
        Fractional bits of the input to drop (16 for ``vr`` and ``inj``), folded into the
        final rounding.

    Returns
    -------
    ndarray of int16
        ``samples`` codes, saturated to int16.
    """
    d = int(decimation)
    x = np.asarray(codes, dtype=np.int64)
    need = warmup_ticks(d) + (samples - 1) * d + 1
    if x.size < need:
        raise ValueError(f"decimate needs {need} input codes, got {x.size}")
    y = x[:need]
    if d > 1:
        for _ in range(CIC_ORDER):
            c = np.concatenate(([0], np.cumsum(y)))
            y = c[d:] - c[:-d]            # moving sum of d samples (exact in int64)
    y = y[::d][:samples]
    den = d**CIC_ORDER << extra_shift
    out = _round_div(y, den) if den > 1 else y
    return np.clip(out, -32768, 32767).astype(np.int16)


def enabled_channels(mask: int) -> list[str]:
    """Names of the channels ``mask`` enables, in buffer order."""
    return [CHANNEL_NAMES[c] for c in CHANNEL_ORDER if mask & c]


def pack_buffer(capture_codes: dict[str, np.ndarray], mask: int, decimation: int, samples: int,
                signal_frac: int) -> bytes:
    """The capture buffer's bytes for the enabled channels of a raw capture."""
    parts = []
    for name in enabled_channels(mask):
        shift = signal_frac if name in (CHANNEL_NAMES[Channel.VR], CHANNEL_NAMES[Channel.INJ]) \
            else 0
        parts.append(decimate(capture_codes[name], decimation, samples, shift))
    return np.concatenate(parts).astype("<i2").tobytes() if parts else b""
