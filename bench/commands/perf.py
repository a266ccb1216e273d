"""`bench perf`: measured speed of the compiled rollout (and of the learner when present)."""

from __future__ import annotations

import argparse


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("perf", help="benchmarks: rollout speed, MH iterations/s",
                                   description=__doc__)
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench.commands.common import print_metrics
    from bench.perf import collect

    print_metrics(collect(), args.json)
    return 0
