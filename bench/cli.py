"""The `fineseek` command line: a thin dispatcher over ``bench.commands``.

Heavy packages are imported by the subcommands themselves, only when they run, so that
``fineseek --help`` starts fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from bench.errors import EXIT_INTERRUPTED, EXIT_USAGE, UsageError, exit_code_for

# Subcommand modules under bench.commands, in the order `fineseek --help` lists them.
COMMANDS = ["run", "info", "adjust", "sweep", "capture", "estimate", "design", "flash", "seek",
            "report", "export", "simulate", "emulate", "a2l", "campaign"]

log = logging.getLogger("fineseek")


class Parser(argparse.ArgumentParser):
    """argparse with one line for bad arguments: :meth:`error` raises
    :class:`~bench.errors.UsageError` (exit 2) instead of printing the usage block."""

    def error(self, message: str) -> None:  # type: ignore[override]
        command = self.prog.split()[-1]
        raise UsageError(f"{command}: {message} (see fineseek {command} --help)"
                         if command != "fineseek" else f"{message} (see fineseek --help)")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="fineseek",
        description="Bench driver for the fine seek (velocity) loop of an optical disk drive.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress (INFO)")
    parser.add_argument("--json", action="store_true", help="machine-readable output on stdout")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name in COMMANDS:
        importlib.import_module(f"bench.commands.{name}").register(sub)
    # the global options also work after the subcommand (fineseek run --json); SUPPRESS keeps
    # a subcommand from overriding the value given before it
    for subparser in sub.choices.values():
        have = subparser._option_string_actions
        if "--json" not in have:
            subparser.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                                   help="machine-readable output on stdout")
        if "--debug" not in have:
            subparser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                                   help="show tracebacks and debug logs")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``fineseek ARGV``; return the exit code.

    Every error of the libraries ends here as one line ``fineseek: error: ...`` on stderr
    and the exit code of :data:`bench.errors.EXIT_CODES`; ``--debug`` shows the traceback
    instead. An exception the table does not know is a bug and keeps its traceback.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(f"fineseek: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    level = logging.DEBUG if args.debug else logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except BaseException as exc:  # noqa: BLE001 - sorted by the table, unknown ones re-raised
        code = exit_code_for(exc)
        if code is None or (args.debug and code != EXIT_INTERRUPTED):
            raise
        if code == EXIT_INTERRUPTED:
            print("fineseek: interrupted", file=sys.stderr)
        else:
            print(f"fineseek: error: {_one_line(exc)}", file=sys.stderr)
        return code


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
