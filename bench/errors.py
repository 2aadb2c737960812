"""Exception hierarchy of the bench package, and the one table that maps every library
error to the CLI's exit codes.

=====  ============================================================================
exit   when
=====  ============================================================================
0      ok
1      a check failed: seek out of tolerance, design infeasible, interlock refused
2      usage, configuration or a bad file (an image, a scenario, a value out of range)
3      the link or the board failed
130    interrupted (Ctrl-C)
=====  ============================================================================

:data:`EXIT_CODES` is that table, by exception class; :func:`exit_code_for` looks an
exception up in it. The CLI (``bench.cli.main``), the step framework's outcome
(``bench.steps``) and :attr:`BenchError.exit_code` all go through it. Classes are named by
module and name and only looked up in modules already imported, so the table costs nothing
at start-up (``fineseek --help`` imports no protocol or numerics), and an exception of a
module not imported cannot be raised anyway.
"""

from __future__ import annotations

import sys

EXIT_OK = 0
EXIT_CHECK_FAILED = 1   # a check failed: seek out of tolerance, design infeasible
EXIT_USAGE = 2          # usage or configuration error, a bad file
EXIT_LINK = 3           # link or board error
EXIT_INTERRUPTED = 130  # Ctrl-C (the shell's convention for SIGINT)

#: (module, class name, exit code), most specific first; the first class the exception is an
#: instance of decides
EXIT_CODES: tuple[tuple[str, str, int], ...] = (
    ("builtins", "KeyboardInterrupt", EXIT_INTERRUPTED),
    # the bench's own errors
    ("bench.errors", "CheckFailed", EXIT_CHECK_FAILED),      # incl. interlocks
    ("bench.errors", "UsageError", EXIT_USAGE),              # incl. recording, summary
    ("bench.errors", "LinkError", EXIT_LINK),                # incl. flash steps
    ("bench.errors", "BenchError", EXIT_USAGE),              # e.g. a plot's bad input
    # the design package: a bad configuration, or a design that fails its checks
    ("design.errors", "ConfigError", EXIT_USAGE),
    ("design.errors", "DesignError", EXIT_CHECK_FAILED),     # infeasible, verification
    # the emulator: a bad scenario, or a simulation it refuses
    ("emulator.errors", "EmulatorError", EXIT_USAGE),
    # the protocol package: bad data or arguments, then the link or the board
    ("protocol.errors", "DataError", EXIT_USAGE),            # image, format, map, A2L, args
    ("protocol.errors", "XcpError", EXIT_LINK),              # timeouts, refusals, packets
)


def exit_code_for(exc: BaseException) -> int | None:
    """The exit code :data:`EXIT_CODES` gives ``exc``, or None for an exception it does not
    know (a bug, which the caller reports with its traceback).

    Parameters
    ----------
    exc : BaseException
        Any exception.

    Returns
    -------
    int or None
    """
    for module, name, code in EXIT_CODES:
        cls = getattr(sys.modules.get(module), name, None)
        if cls is not None and isinstance(exc, cls):
            return code
    return None


class BenchError(Exception):
    """Base class of bench errors; :attr:`exit_code` is what the CLI returns for it."""

    @property
    def exit_code(self) -> int:
        """The exit code of this error (from :data:`EXIT_CODES`)."""
        code = exit_code_for(self)
        return EXIT_USAGE if code is None else code


class UsageError(BenchError):
    """Bad arguments, missing or corrupt input files, bad configuration."""


class CheckFailed(BenchError):
    """A measured or designed result failed its limit."""


class LinkError(BenchError):
    """The board did not answer, or answered wrongly."""
