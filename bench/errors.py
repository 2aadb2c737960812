"""Exception hierarchy of the bench package and the CLI's exit codes."""

EXIT_OK = 0
EXIT_CHECK_FAILED = 1   # a check failed: seek out of tolerance, design infeasible
EXIT_USAGE = 2          # usage or configuration error
EXIT_LINK = 3           # link or board error


class BenchError(Exception):
    """Base class of bench errors; ``exit_code`` is what the CLI returns for it."""

    exit_code = EXIT_USAGE


class UsageError(BenchError):
    """Bad arguments, missing or corrupt input files, bad configuration."""

    exit_code = EXIT_USAGE


class CheckFailed(BenchError):
    """A measured or designed result failed its limit."""

    exit_code = EXIT_CHECK_FAILED


class LinkError(BenchError):
    """The board did not answer, or answered wrongly."""

    exit_code = EXIT_LINK
