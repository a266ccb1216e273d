"""`bench reproduce`: the evaluation protocol of the spec as report.md, PNG figures, results.json.

    bench reproduce [--out DIR] [--quick] [--thetas DIR] [--extra NAME=THETA.json ...]
                    [--oracle auto|all|none] [--processes N]

Step 10 m/s onset (rlmcmc(theta_S2) vs mppt1 vs kw2 vs oracle), the paper's Dryden wind with its
efficiency table (ratios to the oracle), the 10-seed energy-error table (seeds 1..10, 600 s),
S0/S1/S2/S3 side by side, held-out Dryden and gusty Kaimal winds vs kw2 and the oracle, and the
paper's numbers beside ours. --quick: 200 s winds, 3 seeds, the oracle on a few cases only.
--oracle auto: the oracle (a DP, ~1 min per 600 s wind) on every 10-seed case and six held-out
winds in the full protocol; all: everywhere; none: skip it.
"""

from __future__ import annotations


def add_subparser(subparsers) -> None:
    import argparse

    p = subparsers.add_parser("reproduce", help="the paper's evaluation protocol as a report",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/reproduce")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--thetas", default=None,
                   help="directory with theta_S1/S2/S3.json (default: the shipped ones)")
    p.add_argument("--extra", action="append", default=[], metavar="NAME=THETA.json",
                   help="another theta to report beside the stages (e.g. rich=out/rich/theta_S3.json)")
    p.add_argument("--oracle", choices=["auto", "all", "none"], default="auto")
    p.add_argument("--processes", type=int, default=None)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from dbc.errors import SpecError
    from learner.report import reproduce

    extra = {}
    for item in args.extra:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise SpecError(f"--extra '{item}': expected NAME=THETA.json")
        if name in ("S0", "S1", "S2", "S3", "rlmcmc", "kw2", "mppt1", "mppt2", "oracle"):
            raise SpecError(f"--extra name '{name}' is taken")
        if not Path(path).exists():
            raise SpecError(f"--extra '{item}': no such file {path}")
        extra[name] = path
    if args.thetas and not Path(args.thetas).is_dir():
        raise SpecError(f"--thetas {args.thetas}: not a directory")
    r = reproduce(Path(args.out), quick=args.quick, theta_dir=Path(args.thetas) if args.thetas else None,
                  extra=extra, processes=args.processes, progress=not args.no_progress,
                  oracle=args.oracle)
    print(f"report: {Path(args.out) / 'report.md'} ({r['wall_s']:.0f} s)")
    return 0
