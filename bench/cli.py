"""`bench`: the one console command. Bad arguments: one line on stderr, exit status 2."""

from __future__ import annotations

import argparse
import importlib
import sys

from bench.commands import VERBS
from bench.commands.common import (
    EXIT_TERMINATED,
    interrupt_status,
    sigterm_as_interrupt,
    with_flags,
)
from bench.commands.options import settle
from dbc.errors import SpecError


_entered: list[argparse.ArgumentParser] = []  # the parsers of one parse_args, outermost first


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are a single line (no usage dump) and exit status 2; an
    unrecognized argument is the error of the verb's parser (`bench perf: error: ...`), not the
    top parser's (argparse collects the leftovers of every subparser at the top)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        _entered.append(self)  # a verb's parser is entered after the parsers above it
        return super().parse_known_args(args, namespace)

    def parse_args(self, args=None, namespace=None):  # type: ignore[override]
        _entered.clear()
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:
            _entered[-1].error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="bench", description=__doc__)
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=OneLineParser)
    sub.required = True
    for verb in VERBS:
        try:
            module = importlib.import_module(f"bench.commands.{verb}")
        except ModuleNotFoundError as exc:
            if exc.name == f"bench.commands.{verb}":
                continue
            raise
        module.add_subparser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = settle(build_parser().parse_args(argv))  # the settings' defaults (options.py)
    # SIGTERM (what `timeout` and CI runners send) stops a verb as Ctrl-C does; exit status 143
    with sigterm_as_interrupt():
        try:
            return int(args.func(args) or 0)
        except SpecError as exc:
            sys.stderr.write(f"bench {args.verb}: error: {with_flags(str(exc))}\n")
            return 2
        except KeyboardInterrupt:
            status = interrupt_status()
            how = "terminated (SIGTERM)" if status == EXIT_TERMINATED else "interrupted"
            sys.stderr.write(f"bench {args.verb}: {how}\n")
            return status
