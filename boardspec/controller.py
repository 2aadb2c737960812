"""One controller in the board's integer format: the sections, their numerator shifts and the
gain register (docs/dsp_format.md).

This is the one model of the integers the board runs. The design produces it
(``design.fixedpoint.QuantizedController``), the coefficient image packs and unpacks it
(``protocol.dsp_format.FixedPointController``) and the emulator executes it; those subclasses
only add what their side computes from it and raise their own package's error. Kept out of
``boardspec/__init__`` so that what only needs the format does not import numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from boardspec import DEFAULT_BOARD, BoardFormat, FormatError

__all__ = ["FixedPointController"]


@dataclass
class FixedPointController:
    """A controller in the board's integer format.

    Attributes
    ----------
    sections : ndarray of int64, shape (n, 5)
        ``b0 b1 b2 a1 a2`` per section, integers with ``fmt.coef_frac`` fractional bits.
    shifts : ndarray of int64, shape (n,)
        Numerator shift per section (numerator gain ``2**shift``).
    gain : int
        Gain register, ``fmt.gain_frac`` fractional bits.
    fmt : BoardFormat
        The format the integers are in.

    Raises
    ------
    FormatError
        (or the subclass's :attr:`error`) when an integer falls outside the format.
    """

    sections: np.ndarray
    shifts: np.ndarray
    gain: int
    fmt: BoardFormat = field(default_factory=BoardFormat)

    #: The exception a subclass raises for integers outside the format.
    error: ClassVar[type[Exception]] = FormatError

    def __post_init__(self) -> None:
        self.sections = np.asarray(self.sections, dtype=np.int64).reshape(-1, 5)
        self.shifts = np.asarray(self.shifts, dtype=np.int64).reshape(-1)
        self.gain = int(self.gain)
        self.validate()

    @property
    def n_sections(self) -> int:
        """Number of second-order sections."""
        return int(self.sections.shape[0])

    def validate(self) -> None:
        """Raise :attr:`error` if anything falls outside the format."""
        problem = self.fmt.controller_problem(self.sections, self.shifts, self.gain)
        if problem is not None:
            raise self.error(problem)

    def sos_code(self) -> np.ndarray:
        """Exact float SOS ``[b0 b1 b2 1 a1 a2]`` per row (scipy.signal layout) of the
        dimensionless ``C_code(z)``, DAC LSB per v_m-ADC LSB, shifts and gain folded in."""
        f = self.fmt
        c = self.sections.astype(float) / f.one
        sos = np.zeros((self.n_sections, 6))
        sos[:, 0:3] = c[:, 0:3] * np.ldexp(1.0, self.shifts.astype(int))[:, None]
        sos[:, 3] = 1.0
        sos[:, 4:6] = c[:, 3:5]
        sos[0, 0:3] *= self.gain / f.gain_one
        return sos

    def copy(self) -> FixedPointController:
        """An independent copy (same class)."""
        return type(self)(self.sections.copy(), self.shifts.copy(), self.gain, self.fmt)

    @classmethod
    def identity(cls, fmt: BoardFormat = DEFAULT_BOARD, gain: float = 1.0
                 ) -> FixedPointController:
        """One pass-through section and the given gain."""
        return cls(np.array([[fmt.one, 0, 0, 0, 0]]), np.array([0]),
                   round(gain * fmt.gain_one), fmt)
