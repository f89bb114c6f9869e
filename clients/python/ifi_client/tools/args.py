"""Command-line helpers every ifi tool shares (the gateway too): one-line usage errors and
argument types that name the bad value and what is expected."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise UsageError instead of printing a usage block.

    argparse reports a missing required argument before an unknown one, so ``serve --bogus``
    would say "--serial is required"; an unknown option is named first here."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)

    def parse_known_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                         namespace: argparse.Namespace | None = None) -> Any:
        try:
            return super().parse_known_args(args, namespace)
        except UsageError:
            unknown = self._first_unknown_option(sys.argv[1:] if args is None else args)
            if unknown is not None:
                raise UsageError(f"unrecognized argument {unknown} (see --help)") from None
            raise

    def _first_unknown_option(self, args: Sequence[str]) -> str | None:
        known = list(self._option_string_actions)
        for arg in args:
            if arg == "--":
                return None
            if not arg.startswith("-") or arg == "-" or arg[1:2].isdigit():
                if self._subparsers is not None:
                    return None  # a subcommand checks its own arguments
                continue
            name = arg.split("=", 1)[0]
            if name not in known and not (name.startswith("--") and self.allow_abbrev
                                          and any(k.startswith(name) for k in known)):
                return arg
        return None


def run(prog: str, main: Callable[[], int]) -> int:
    """Run a tool's main: a UsageError is one line on stderr and exit 2, never a traceback;
    a reader that left (``tool | head``) is not an error; Ctrl-C is exit 130."""
    try:
        return main()
    except UsageError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        return 130


def int_range(lo: int, hi: int, what: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text, 0)
        except ValueError:
            msg = f"{what} must be a whole number, not {text!r}"
            raise argparse.ArgumentTypeError(msg) from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be {lo}-{hi}, not {value}")
        return value

    return parse


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, not {text!r}") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number above 0, not {text}")
    return value
