"""A capture: what the board's converters and DSP saw over a run, with the truth for tests."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Channels of :attr:`Capture.codes`, with their integer type and meaning.
CODE_CHANNELS: dict[str, tuple[str, str]] = {
    "vm": ("int16", "v_m ADC code"),
    "uf": ("int16", "u_f ADC code (the DAC voltage held over the tick)"),
    "vr": ("int32", "board reference velocity, v_m LSB * 2^16"),
    "inj": ("int32", "board injection, v_m LSB * 2^16"),
    "dac": ("int16", "DAC code computed at the tick (applied delay_ticks later)"),
}

#: Units of :attr:`Capture.lsb` per channel.
LSB_UNITS: dict[str, str] = {"vm": "m/s", "uf": "V", "vr": "m/s", "inj": "m/s", "dac": "V"}


@dataclass
class Capture:
    """Converter codes of one run, their scaling, and the emulator's truth.

    Attributes
    ----------
    rate_hz : float
        Sample rate (one sample per loop tick).
    codes : dict of str to ndarray
        ``vm``, ``uf`` (int16 ADC codes), ``vr``, ``inj`` (int32, v_m LSB with 16 fractional
        bits, as the board generates them) and ``dac`` (int16, the DAC code the DSP computed).
    lsb : dict of str to float
        SI value of one code per channel (units in :data:`LSB_UNITS`).
    truth : dict
        ``vd``, ``vf`` (m/s), ``current`` (A), ``xf`` (actuator displacement, m) per tick;
        ``vd_harmonics`` (dict of ``frequency_hz``, ``amplitude_m_s``, ``phase_rad`` arrays;
        ``v_d(t) = sum A cos(2 pi f t + phase)`` with t from the first sample of this capture);
        ``rpm``, ``disk``, ``bias_m_s``, ``noise_m_s``; ``saturation`` (counters).
    start_s : float
        Virtual time of the first sample (s).
    mode : str
        The run mode.
    meta : dict
        Run parameters (injection, tracks, gain register, ...), plain data.
    """

    rate_hz: float
    codes: dict[str, np.ndarray]
    lsb: dict[str, float]
    truth: dict[str, Any] = field(default_factory=dict)
    start_s: float = 0.0
    mode: str = "idle"
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.codes["vm"].shape[0])

    @property
    def vm(self) -> np.ndarray:
        """Measured velocity v_m (m/s) from the ADC codes."""
        return self.codes["vm"] * self.lsb["vm"]

    @property
    def uf(self) -> np.ndarray:
        """Controller output u_f (V) from the ADC codes."""
        return self.codes["uf"] * self.lsb["uf"]

    @property
    def vr(self) -> np.ndarray:
        """Reference velocity v_r (m/s)."""
        return self.codes["vr"] * self.lsb["vr"]

    @property
    def inj(self) -> np.ndarray:
        """Injection (m/s)."""
        return self.codes["inj"] * self.lsb["inj"]

    @property
    def time_s(self) -> np.ndarray:
        """Virtual time of each sample (s)."""
        return self.start_s + np.arange(len(self)) / self.rate_hz
