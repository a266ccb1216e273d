"""`bench reproduce`: the evaluation protocol of the spec as report.md, PNG figures, results.json.

    bench reproduce [--out DIR] [--quick] [--thetas DIR] [--extra NAME=THETA.json ...]
                    [--oracle auto|all|none] [--gusts DIR] [--processes N]
                    [--engine local|ray] [--ray-address HOST:PORT]

Step 10 m/s onset (rlmcmc(theta_S2) vs mppt1 vs kw2 vs oracle), the paper's Dryden wind with its
efficiency table (ratios to the oracle), the 10-seed energy-error table (seeds 1..10, 600 s),
S0/S1/S2/S3/S4 side by side, held-out Dryden and gusty Kaimal winds vs kw2 and the oracle, the
paper's numbers beside ours, and with --gusts DIR the per-wind-class table of a `bench gusts`
report (DIR/report.json). --quick: 200 s winds, 3 seeds, the oracle on a few cases only.
--oracle auto: the oracle (a DP, ~1 min per 600 s wind) on every 10-seed case and six held-out
winds in the full protocol; all: everywhere; none: skip it. --engine ray runs the rollouts as
Ray tasks (docs/fleet.md); the results are the same.
"""

from __future__ import annotations

from bench.commands.common import Output, positive_int, writing
from bench.commands.engines import engine_from_args
from bench.commands.options import add_engine_args

REPORT_FILES = ("report.md", "results.json", "onset_step10.png", "dryden_seed1.png",
                "ten_seeds_energy_error.png")
NAMES = ("S0", "rlmcmc", "kw2", "mppt1", "mppt2", "oracle", "ddpg")  # --extra may not take


def add_subparser(subparsers) -> None:
    import argparse

    p = subparsers.add_parser("reproduce", help="the paper's evaluation protocol as a report",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/reproduce")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--thetas", default=None,
                   help="directory with theta_S1..S4.json (default: the shipped ones)")
    p.add_argument("--extra", action="append", default=[], metavar="NAME=THETA.json",
                   help="another theta to report beside the stages (e.g. rich=out/rich/theta_S3.json)")
    p.add_argument("--oracle", choices=["auto", "all", "none"], default="auto")
    p.add_argument("--gusts", default=None, metavar="DIR",
                   help="a `bench gusts` report folder whose per-class table becomes section 8")
    p.add_argument("--processes", type=positive_int, default=None)
    add_engine_args(p, workers=False)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from controller.thetas import DATA_DIR, load_theta
    from dbc.errors import SpecError
    from learner.campaigns.report import STAGES, gusts_table, reproduce
    from learner.engine.engine import using

    extra = {}
    for item in args.extra:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise SpecError(f"--extra '{item}': expected NAME=THETA.json")
        if name in NAMES or name in STAGES:
            raise SpecError(f"--extra name '{name}' is taken")
        if name in extra:
            raise SpecError(f"--extra name '{name}' given twice")
        load_theta(path)  # a missing or bad theta file: one line, before the folder exists
        extra[name] = path
    if args.thetas and not Path(args.thetas).is_dir():
        raise SpecError(f"--thetas {args.thetas}: not a directory")
    theta_dir = Path(args.thetas) if args.thetas else DATA_DIR
    stages = [theta_dir / f"theta_{s}.json" for s in STAGES]
    for path in stages:
        if path.exists():
            load_theta(path)
    if not stages[1].exists():
        raise SpecError(f"no theta_S2.json in {theta_dir} (run `bench train --stage all` first)")
    if args.gusts is not None:
        gusts_table(Path(args.gusts))  # not a gusts report: one line, before the folder exists
    out = [Output("--out", args.out, "dir", writes=REPORT_FILES)]
    with writing(out, [*stages, *extra.values()]), \
            engine_from_args(args, args.processes) as engine, using(engine):
        r = reproduce(Path(args.out), quick=args.quick,
                      theta_dir=Path(args.thetas) if args.thetas else None, extra=extra,
                      processes=args.processes, progress=not args.no_progress,
                      oracle=args.oracle, gusts=args.gusts)
    print(f"report: {Path(args.out) / 'report.md'} ({r['wall_s']:.0f} s)")
    return 0
