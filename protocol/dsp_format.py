"""The board's fixed-point controller format (see docs/dsp_format.md).

A :class:`DspFormat` describes the integer arithmetic of the board's controller; a
:class:`FixedPointController` is one controller in that format (sections, shifts, gain
register). Both are plain data: the emulator executes them, the coefficient image packs them,
and the bench converts a design's realization into one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.errors import DataError


class FormatError(DataError):
    """A controller does not fit the board's fixed-point format."""


@dataclass(frozen=True)
class DspFormat:
    """Integer format of the board's controller (defaults: the emulated board, ``FSQ29-DF1``).

    Attributes
    ----------
    name : str
        Identifier reported by the board.
    coef_bits, coef_frac : int
        Coefficient word length and fractional bits (int32, Q2.29: range [-4, 4)).
    shift_min, shift_max : int
        Range of the per-section numerator shift ``s_i`` (numerator gain ``2**s_i``).
    max_sections : int
        Second-order sections the board runs (controller order <= 2 * max_sections).
    gain_frac : int
        Fractional bits of the int32 gain register (Q15.16: 1.0 is 65536).
    signal_frac : int
        Fractional bits of internal int32 signals, in converter LSB.
    acc_bits : int
        Accumulator width.
    dac_bits : int
        Width of the controller output DAC.
    """

    name: str = "FSQ29-DF1"
    coef_bits: int = 32
    coef_frac: int = 29
    shift_min: int = -16
    shift_max: int = 16
    max_sections: int = 4
    gain_frac: int = 16
    signal_frac: int = 16
    acc_bits: int = 64
    dac_bits: int = 16

    @property
    def coef_min(self) -> int:
        return -(1 << (self.coef_bits - 1))

    @property
    def coef_max(self) -> int:
        return (1 << (self.coef_bits - 1)) - 1

    @property
    def one(self) -> int:
        """The coefficient value 1.0."""
        return 1 << self.coef_frac

    @property
    def gain_one(self) -> int:
        """The gain register value 1.0."""
        return 1 << self.gain_frac


DEFAULT_FORMAT = DspFormat()


@dataclass
class FixedPointController:
    """A controller in the board's integer format.

    Attributes
    ----------
    sections : ndarray of int64, shape (n, 5)
        ``b0 b1 b2 a1 a2`` per section, integers with ``fmt.coef_frac`` fractional bits.
    shifts : ndarray of int64, shape (n,)
        Numerator shift per section.
    gain : int
        Gain register, ``fmt.gain_frac`` fractional bits.
    fmt : DspFormat
        The format the integers are in.
    """

    sections: np.ndarray
    shifts: np.ndarray
    gain: int
    fmt: DspFormat = field(default_factory=DspFormat)

    def __post_init__(self) -> None:
        self.sections = np.asarray(self.sections, dtype=np.int64).reshape(-1, 5)
        self.shifts = np.asarray(self.shifts, dtype=np.int64).reshape(-1)
        self.gain = int(self.gain)
        self.validate()

    @property
    def n_sections(self) -> int:
        return int(self.sections.shape[0])

    def validate(self) -> None:
        """Raise :class:`FormatError` if anything falls outside the format."""
        f = self.fmt
        if self.sections.shape[0] != self.shifts.shape[0]:
            raise FormatError("sections and shifts differ in count")
        if not 1 <= self.n_sections <= f.max_sections:
            raise FormatError(f"{self.n_sections} sections; the board runs 1..{f.max_sections}")
        if self.sections.min() < f.coef_min or self.sections.max() > f.coef_max:
            raise FormatError(f"a coefficient overflows the {f.coef_bits}-bit word")
        if self.shifts.min() < f.shift_min or self.shifts.max() > f.shift_max:
            raise FormatError(f"a section shift is outside {f.shift_min}..{f.shift_max}")
        if not f.coef_min <= self.gain <= f.coef_max:
            raise FormatError("the gain register overflows its 32-bit word")

    def float_sos(self) -> np.ndarray:
        """The sections as a float SOS array ``[b0 b1 b2 1 a1 a2]`` per row, shifts and gain
        folded in (scipy.signal layout): the dimensionless C_code(z), DAC LSB per v_m-ADC LSB."""
        f = self.fmt
        c = self.sections.astype(float) / f.one
        sos = np.zeros((self.n_sections, 6))
        sos[:, 0:3] = c[:, 0:3] * (2.0 ** self.shifts.astype(float))[:, None]
        sos[:, 3] = 1.0
        sos[:, 4:6] = c[:, 3:5]
        sos[0, 0:3] *= self.gain / f.gain_one
        return sos

    @classmethod
    def identity(cls, fmt: DspFormat = DEFAULT_FORMAT, gain: float = 1.0) -> FixedPointController:
        """One pass-through section and the given gain."""
        return cls(np.array([[fmt.one, 0, 0, 0, 0]]), np.array([0]),
                   round(gain * fmt.gain_one), fmt)
