"""What a fine seek board is: one definition for protocol/, design/ and bench/.

:class:`BoardFormat` is the board's converters, loop timing and integer controller format
(``FSQ29-DF1``, docs/dsp_format.md); :class:`BoardIdentity` is what its identification block
says (name, firmware, track pitch, capture buffer, layout versions) around that format.

protocol/ packs the format into coefficient images and serves it from the memory map, design/
realizes controllers in it, bench/ reads it from the board once per connection and hands the
same object to both. This package is a leaf: it imports nothing but the standard library, so
protocol/ and design/ can both use it and still import nothing else of fineseek's
(docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

__all__ = [
    "DEFAULT_BOARD",
    "BoardFormat",
    "BoardIdentity",
    "BoardSpecError",
    "FormatError",
]


class BoardSpecError(ValueError):
    """Base class of the errors of this package (bad data: a ``ValueError``)."""


class FormatError(BoardSpecError):
    """A board format that cannot be built (an unknown key, say)."""


@dataclass(frozen=True, eq=False)
class BoardFormat:
    """The board's converters, loop timing and integer controller format.

    Defaults are the emulated board's (docs/dsp_format.md); a real board reports its own values
    in its identification block. Two formats are equal when their fields are.

    Attributes
    ----------
    name : str
        Format identifier (``FSQ29-DF1``).
    coef_bits, coef_frac : int
        Coefficient word and its fractional bits (Q2.29: range [-4, 4)).
    shift_min, shift_max : int
        Range of the per-section numerator shift ``s_i`` (numerator gain ``2**s_i``).
    max_sections : int
        Second-order sections the board runs (controller order <= 2 * max_sections).
    gain_frac : int
        Fractional bits of the int32 gain register (Q15.16: 1.0 is 65536).
    signal_frac : int
        Fractional bits of internal int32 signals, in converter LSB.
    acc_bits : int
        Accumulator width, bits (64).
    dac_bits : int
        Controller output DAC width, bits.
    adc_bits : int
        Width of the v_m and u_f ADCs, bits.
    vm_full_scale_m_s : float
        v_m ADC range is +- this, m/s.
    uf_full_scale_v : float
        u_f ADC and DAC range is +- this, V.
    loop_rate_hz : float
        Controller update rate (= ADC rate), Hz.
    delay_ticks : int
        Computation delay: the DAC applies the value computed this many ticks earlier.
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
    adc_bits: int = 12
    vm_full_scale_m_s: float = 0.2
    uf_full_scale_v: float = 0.25
    loop_rate_hz: float = 500_000.0
    delay_ticks: int = 1

    #: The integer format alone: the fields a coefficient image's header declares.
    INTEGER_FIELDS: ClassVar[tuple[str, ...]] = (
        "name", "coef_bits", "coef_frac", "shift_min", "shift_max", "max_sections",
        "gain_frac", "signal_frac", "acc_bits", "dac_bits")

    # -- equality by value ---------------------------------------------------------------------
    def _values(self) -> tuple[Any, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BoardFormat):
            return NotImplemented
        return self._values() == other._values()

    def __hash__(self) -> int:
        return hash(self._values())

    # -- mappings ------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> BoardFormat:
        """Build from a mapping of field names, rejecting unknown keys.

        Raises
        ------
        FormatError
            Naming the unknown key(s).
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise FormatError(f"unknown board format key(s): {', '.join(unknown)}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Every field by name (design.json's ``format``)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def integer_format(self) -> dict[str, Any]:
        """The integer format alone (:attr:`INTEGER_FIELDS`), by name."""
        return {k: getattr(self, k) for k in self.INTEGER_FIELDS}

    def integer_differences(self, other: BoardFormat) -> list[str]:
        """``"field value (other: value)"`` for every integer-format field that differs."""
        return [f"{k} {getattr(self, k)!r} (board: {getattr(other, k)!r})"
                for k in self.INTEGER_FIELDS if getattr(self, k) != getattr(other, k)]

    # -- what fits -----------------------------------------------------------------------------
    def controller_problem(self, sections: Any, shifts: Any, gain: int) -> str | None:
        """Why a controller's integers do not fit this format, or None if they do.

        Parameters
        ----------
        sections : sequence of sequences of int, shape (n, 5)
            ``b0 b1 b2 a1 a2`` per section, ``coef_frac`` fractional bits.
        shifts : sequence of int, shape (n,)
            Numerator shift per section.
        gain : int
            The int32 gain register, ``gain_frac`` fractional bits.

        Returns
        -------
        str or None
            One line naming the first problem.
        """
        rows = [[int(v) for v in row] for row in sections]
        shifts = [int(s) for s in shifts]
        if len(rows) != len(shifts):
            return "sections and shifts differ in count"
        if not 1 <= len(rows) <= self.max_sections:
            return f"{len(rows)} sections; the board runs 1..{self.max_sections}"
        words = [v for row in rows for v in row]
        if min(words) < self.coef_min or max(words) > self.coef_max:
            return f"a coefficient overflows the {self.coef_bits}-bit word"
        if min(shifts) < self.shift_min or max(shifts) > self.shift_max:
            return f"a section shift is outside {self.shift_min}..{self.shift_max}"
        if not -(1 << 31) <= int(gain) < (1 << 31):
            return "the gain register overflows its 32-bit word"
        return None

    # -- converters and timing -----------------------------------------------------------------
    @property
    def vm_lsb_m_s(self) -> float:
        """v_m ADC LSB, m/s."""
        return self.vm_full_scale_m_s / 2 ** (self.adc_bits - 1)

    @property
    def uf_lsb_v(self) -> float:
        """u_f ADC LSB, V."""
        return self.uf_full_scale_v / 2 ** (self.adc_bits - 1)

    @property
    def dac_lsb_v(self) -> float:
        """DAC LSB, V."""
        return self.uf_full_scale_v / 2 ** (self.dac_bits - 1)

    @property
    def code_per_phys(self) -> float:
        """C_code / C_phys: DAC LSB per v_m-ADC LSB for one V/(m/s)."""
        return self.vm_lsb_m_s / self.dac_lsb_v

    @property
    def sample_time_s(self) -> float:
        """One loop tick, s."""
        return 1.0 / self.loop_rate_hz

    # -- the integer format --------------------------------------------------------------------
    @property
    def coef_min(self) -> int:
        """Smallest coefficient word."""
        return -(1 << (self.coef_bits - 1))

    @property
    def coef_max(self) -> int:
        """Largest coefficient word."""
        return (1 << (self.coef_bits - 1)) - 1

    @property
    def one(self) -> int:
        """The coefficient value 1.0."""
        return 1 << self.coef_frac

    @property
    def gain_one(self) -> int:
        """The gain register value 1.0."""
        return 1 << self.gain_frac

    @property
    def coef_limit(self) -> float:
        """Largest coefficient magnitude the word holds (exclusive), e.g. 4.0."""
        return float(2 ** (self.coef_bits - 1 - self.coef_frac))

    @property
    def signal_limit_lsb(self) -> float:
        """Largest internal signal magnitude, converter LSB (2^15 for int32 with 16 frac bits)."""
        return float(2 ** (31 - self.signal_frac))

    @property
    def gain_limit(self) -> float:
        """Largest gain register value (exclusive), e.g. 32768.0."""
        return float(2 ** (31 - self.gain_frac))


DEFAULT_BOARD = BoardFormat()


@dataclass(frozen=True)
class BoardIdentity:
    """The board's identification block: who it is, and its :class:`BoardFormat`.

    Attributes
    ----------
    board, firmware : str
        Board name and firmware version.
    track_pitch_m : float
        Track pitch of the disks, m.
    capture_words : int
        Capture buffer size, int16 words.
    layout_version, image_version : int
        Memory map layout and coefficient image format versions.
    format : BoardFormat
        Converters, loop timing and the integer controller format.
    """

    board: str
    firmware: str
    track_pitch_m: float
    capture_words: int
    layout_version: int
    image_version: int
    format: BoardFormat = field(default_factory=BoardFormat)

    @property
    def loop_rate_hz(self) -> float:
        """Controller loop rate, Hz."""
        return self.format.loop_rate_hz

    @property
    def vm_lsb_m_s(self) -> float:
        """One v_m ADC code, m/s."""
        return self.format.vm_lsb_m_s

    @property
    def uf_lsb_v(self) -> float:
        """One u_f ADC code, V."""
        return self.format.uf_lsb_v

    def to_dict(self) -> dict[str, Any]:
        """The identification as JSON-ready data (the MCAP ``board`` metadata, ``fineseek info
        --json``): the converters and timing at the top level, the integer format under
        ``dsp``."""
        f = self.format
        return {"board": self.board, "firmware": self.firmware, "adc_bits": f.adc_bits,
                "dac_bits": f.dac_bits, "delay_ticks": f.delay_ticks,
                "vm_full_scale_m_s": f.vm_full_scale_m_s, "uf_full_scale_v": f.uf_full_scale_v,
                "loop_rate_hz": f.loop_rate_hz, "track_pitch_m": self.track_pitch_m,
                "capture_words": self.capture_words, "dsp": f.integer_format(),
                "layout_version": self.layout_version, "image_version": self.image_version}
