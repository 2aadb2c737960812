"""A controller in the board's fixed-point format (see docs/dsp_format.md).

The format itself is :class:`boardspec.BoardFormat`, the one definition protocol/, design/
and bench/ share. A :class:`FixedPointController` is one controller in that format (sections,
shifts, gain register), plain data: the emulator executes it and the coefficient image packs
it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from boardspec import DEFAULT_BOARD, BoardFormat
from protocol.errors import DataError


class FormatError(DataError):
    """A controller does not fit the board's fixed-point format."""


#: Older names of the one definition (``boardspec``), kept for the emulator and the tests.
DspFormat = BoardFormat
DEFAULT_FORMAT = DEFAULT_BOARD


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
    fmt : boardspec.BoardFormat
        The format the integers are in.
    """

    sections: np.ndarray
    shifts: np.ndarray
    gain: int
    fmt: BoardFormat = field(default_factory=BoardFormat)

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
        problem = self.fmt.controller_problem(self.sections, self.shifts, self.gain)
        if problem is not None:
            raise FormatError(problem)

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
    def identity(cls, fmt: BoardFormat = DEFAULT_BOARD, gain: float = 1.0) -> FixedPointController:
        """One pass-through section and the given gain."""
        return cls(np.array([[fmt.one, 0, 0, 0, 0]]), np.array([0]),
                   round(gain * fmt.gain_one), fmt)
