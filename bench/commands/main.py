"""`bench main`: the README's main job (`make run`).

On the CAN bus (resolved like `bench run`: vcan0 when present, else python-can's `virtual`), in
lockstep, the learned controller (rlmcmc, or kw2 while no theta is shipped) and the paper's MPPT
(mppt1) each run the paper's realistic Dryden wind with an MCAP log; kw2 and the oracle run
offline as yardsticks. Prints a summary table; writes summary.md, summary.json, response.png
(drawn from the MCAP logs) and the logs into --out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.commands.common import Output, positive_seconds, seed_number, spec_files, writing


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("main", help="the README's main job: controllers on the bus",
                                   description=__doc__)
    parser.add_argument("--out", default="out/main", help="output folder (default out/main)")
    parser.add_argument("--wind", default="dryden:seed=1", help="wind spec (default dryden:seed=1)")
    parser.add_argument("--duration", type=positive_seconds, default=600.0,
                        help="simulated seconds (default 600)")
    parser.add_argument("--seed", type=seed_number, default=1, help="sensor-noise seed")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench.mainjob import main_files, main_job

    out = Path(args.out)
    with writing([Output("--out", out, "dir", writes=main_files())], spec_files(args.wind)):
        report = main_job(out, args.wind, args.duration, args.seed)
    print(report.table)
    print(f"\n{report.fidelity}")
    print(f"wrote {report.summary_md}, {report.summary_json}, {report.png}, "
          + ", ".join(f for files in report.logs.values() for f in files))
    return 0
