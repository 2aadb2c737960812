"""A capture: what the board's converters and DSP saw over a run, with the truth for tests."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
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


class Truth(Mapping[str, Any]):
    """The emulator's truth of a capture: a read-only mapping whose per-tick arrays are
    computed on first access.

    The emulator does not record its physical state per tick while it runs (four float64
    arrays would cost more than the run); it keeps what the state follows from (the state at
    the first tick and the held DAC codes) and replays the same float operations when a key
    is read, so the arrays are bit-identical to the state the kernel ran with.

    Parameters
    ----------
    values : dict
        Keys known at once (harmonics, rpm, saturation, ...).
    derived : dict of str to callable
        Key -> a function without arguments returning a dict of arrays that holds that key
        (and possibly others computed with it, which are kept too).
    """

    def __init__(self, values: dict[str, Any],
                 derived: dict[str, Callable[[], dict[str, np.ndarray]]] | None = None) -> None:
        self._values = dict(values)
        self._derived = dict(derived or {})

    def __getitem__(self, key: str) -> Any:
        if key not in self._values and key in self._derived:
            self._values.update(self._derived[key]())
        return self._values[key]

    def __contains__(self, key: object) -> bool:
        return key in self._values or key in self._derived

    def __iter__(self) -> Iterator[str]:
        yield from self._values
        yield from (k for k in self._derived if k not in self._values)

    def __len__(self) -> int:
        return len(self._values.keys() | self._derived.keys())

    def __repr__(self) -> str:
        pending = sorted(k for k in self._derived if k not in self._values)
        return f"Truth({sorted(self._values)}, computed on access: {pending})"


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
        A run without a reference or an injection gives a read-only view of zeros for that
        channel (no memory: ``np.broadcast_to``).
    lsb : dict of str to float
        SI value of one code per channel (units in :data:`LSB_UNITS`).
    truth : Mapping (:class:`Truth` from the emulator)
        ``vd``, ``vf`` (m/s), ``current`` (A), ``xf`` (actuator displacement, m) per tick
        (computed when first read);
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
    truth: Mapping[str, Any] = field(default_factory=dict)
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
