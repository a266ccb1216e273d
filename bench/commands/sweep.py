"""`bench sweep`: controllers x winds x seeds x plant knobs as jobs, one table, a summary.

    bench sweep --grid GRID.toml --out DIR [--engine local|ray] [--ray-address HOST:PORT]
                [--workers N] [--no-progress] [--json]

Every combination of the grid (a TOML file: controllers, winds, seeds, duration_s, noise,
[plant] knob = [values]) is one offline rollout, as `bench simulate`; each is one row of
DIR/table.csv with every metric of `bench simulate --json`. Resumable: a rerun into the same DIR
runs only the rows the table lacks. DIR/summary.md, summary.json and sweep.png summarise it.
Decisions: learner/campaigns/sweep.py; the engines and their costs: docs/fleet.md.
"""

from __future__ import annotations

import argparse

from bench.commands.common import Output, writing
from bench.commands.engines import engine_from_args
from bench.commands.options import add_engine_args

OUT_FILES = ("table.csv", "grid.json", "summary.md", "summary.json", "sweep.png")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sweep", help="a campaign of offline rollouts as one table",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--grid", required=True, metavar="GRID.toml", help="the grid (TOML)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (resumable)")
    add_engine_args(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="summary.json's object on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import shlex
    import sys
    from pathlib import Path

    from bench.commands.common import spec_files
    from learner.campaigns.sweep import check_out, load_grid, sweep
    from learner.campaigns.sweep_report import summarise, write_summary
    from learner.progress import progress_bar

    grid = load_grid(args.grid)
    out = Path(args.out)
    inputs = [args.grid, *spec_files(*grid.controllers, *grid.winds)]
    with writing([Output("--out", out, "dir", writes=OUT_FILES)], inputs):
        check_out(out, grid)  # before Ray starts (seconds), not only in sweep()
        with engine_from_args(args) as engine:
            bar = progress_bar(total=len(grid.rows()), desc="sweep", unit="run",
                               disable=args.no_progress)
            try:
                def progress(done: int, todo: int) -> None:
                    bar.n = len(grid.rows()) - todo + done
                    bar.refresh()

                result = sweep(grid, out, engine, on_progress=progress)
            finally:
                bar.close()
    result["engine"] = engine.name
    summary = summarise(out, result)
    command = ["bench", "sweep", "--grid", args.grid, "--out", args.out, "--engine", args.engine]
    for option, value in (("--ray-address", args.ray_address), ("--workers", args.workers)):
        command += [option, str(value)] if value else []
    write_summary(out, summary, shlex.join(command))
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
        return 0
    t = summary["timing"]
    print(f"sweep: {summary['rows']} rows in {out / 'table.csv'} ({t['ran']} run now on "
          f"{engine.name} with {t['slots']} slot(s), {t['skipped']} already there); wall "
          f"{t['wall_s']:.1f} s, rollouts {t['task_s']:.1f} s in their workers")
    for g in summary["groups"]:
        ratio = (f", vs kw2 n/a ({g['vs_kw2_note']})" if g.get("vs_kw2_note") else
                 "" if g["vs_kw2_mean"] is None else (f", vs kw2 {g['vs_kw2_mean']:.4f} "
                                                      f"(min {g['vs_kw2_min']:.4f})"))
        print(f"sweep: {g['controller']} on {g['plant']}: {g['rollouts']} rollouts, mean E_elec "
              f"{g['energy_elec_J_mean']:.0f} J{ratio}, {g['with_faults']} with faults")
    print(f"sweep: summary {out / 'summary.md'}, figure {out / 'sweep.png'}")
    return 0
