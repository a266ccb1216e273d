"""`bench gusts`: mpc, rlmcmc and the oracle against kw2 per wind class, as report.md,
report.json and gusts.png (learner/campaigns/gusts.py; docs/learning.md, "The causal MPC").

    bench gusts [--out DIR] [--duration S] [--per-mean N] [--mpc SPEC] [--processes N]
                [--no-progress]

Wind classes (held out, seeds < 1000, sensor noise on): the paper's Dryden and Kaimal ti 0.15,
0.25, 0.35 at means 6, 7, 8, 9 m/s, --per-mean seeds each (Dryden: 4 x --per-mean seeds).
Also times the mpc's ControllerRuntime.step per control period against the 10 ms budget.
One worker process by default (the campaign shares the machine).
"""

from __future__ import annotations

from bench.commands.common import Output, positive_int, positive_seconds, writing

REPORT_FILES = ("report.md", "report.json", "gusts.png")
# the rotor starts from rest: in the first second or so kw2 delivers no energy, and every ratio
# of the report is to kw2's E_elec
MIN_DURATION_S = 4.0


def add_subparser(subparsers) -> None:
    import argparse

    p = subparsers.add_parser("gusts", help="mpc, rlmcmc, oracle vs kw2 per wind class",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/gusts")
    p.add_argument("--duration", type=positive_seconds, default=600.0,
                   help=f"per wind [s], at least {MIN_DURATION_S:g}")
    p.add_argument("--per-mean", type=positive_int, default=1,
                   help="seeds per mean wind and class (at most 9)")
    p.add_argument("--mpc", default="mpc", help="the mpc spec to score (docs/cli.md)")
    p.add_argument("--processes", type=positive_int, default=1)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from controller.specs import parse_controller
    from dbc.errors import SpecError
    from learner.campaigns.gusts import gusts

    if not args.mpc.startswith("mpc"):
        raise SpecError(f"--mpc '{args.mpc}': expected an mpc spec (mpc or mpc:KEY=V,...)")
    parse_controller(args.mpc)
    if args.duration < MIN_DURATION_S:
        raise SpecError(f"--duration {args.duration:g}: at least {MIN_DURATION_S:g} s (the rotor "
                        "starts from rest; the ratios are to kw2's E_elec)")
    if args.per_mean > 9:
        raise SpecError(f"--per-mean {args.per_mean}: at most 9 (seeds stay below 1000)")
    with writing([Output("--out", args.out, "dir", writes=REPORT_FILES)]):
        r = gusts(Path(args.out), duration_s=args.duration, per_mean=args.per_mean, mpc=args.mpc,
                  processes=args.processes, progress=not args.no_progress)
    for cls, row in r["classes"].items():
        cells = ", ".join(f"{c} {v['mean']:.4f}" for c, v in row["controllers"].items())
        print(f"{cls}: E_elec / kw2 {cells}")
    print(f"report: {Path(args.out) / 'report.md'} ({r['wall_s']:.0f} s)")
    return 0
