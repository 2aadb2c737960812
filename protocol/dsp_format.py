"""A controller in the board's fixed-point format (see docs/dsp_format.md).

The format itself is :class:`boardspec.BoardFormat`, the one definition protocol/, design/
and bench/ share. A :class:`FixedPointController` is one controller in that format (sections,
shifts, gain register; the model is :mod:`boardspec.controller`), plain data: the emulator
executes it and the coefficient image packs it.
"""

from __future__ import annotations

import boardspec.controller
from boardspec import DEFAULT_BOARD, BoardFormat
from protocol.errors import DataError


class FormatError(DataError):
    """A controller does not fit the board's fixed-point format."""


#: Older names of the one definition (``boardspec``), kept for the emulator and the tests.
DspFormat = BoardFormat
DEFAULT_FORMAT = DEFAULT_BOARD


class FixedPointController(boardspec.controller.FixedPointController):
    """A controller in the board's integer format (the one model,
    :class:`boardspec.controller.FixedPointController`), raising this package's
    :class:`FormatError`: plain data that the emulator executes and the coefficient image
    packs."""

    error = FormatError
