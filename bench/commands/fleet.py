"""`bench fleet`: a fleet of turbines, each relearned from its own logs (docs/fleet.md).

    bench fleet make --turbines N --out DIR [--seed S] [--minutes M] [engine options]
    bench fleet relearn DIR [DIR ...] --out OUT [--theta IN.json|rlmcmc] [--heldout-wind SPEC]
                        [--iterations N] [--chains K] [--seed N] [...] [engine options]
    bench fleet perf --out DIR [--winds W] [--duration S] [--repeats N] [--json]

make: N simulated aged turbines, each a bus run with its MCAP log (bench/fleet/fleet_make.py).
relearn: each turbine's twin identified and its theta relearned from its logs as `bench relearn`
does, scored on held-out winds, a fleet report and theta files for `bench push`
(bench/fleet/fleet.py). perf: the engines' measured costs (bench/fleet/fleet_perf.py).
Engine options: --engine local|ray, --ray-address HOST:PORT, --workers N.
"""

from __future__ import annotations

import argparse

from bench.commands.common import (
    Output,
    positive_int,
    positive_number,
    seed_number,
    simulated_minutes,
    writing,
)
from bench.commands.engines import engine_from_args
from bench.commands.extras import needs_extra
from bench.commands.options import (
    SettingsDefault,
    add_engine_args,
    add_relearn_args,
    show_default,
)

REPORT_FILES = ("report.md", "report.json", "fleet.png")
FLEET_SETTINGS = "bench.fleet.fleet:FleetConfig"


def _fleet_default(field: str) -> SettingsDefault:
    """The default of FleetConfig's ``field`` (read when used: bench/fleet imports learner)."""
    return SettingsDefault(FLEET_SETTINGS, field)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("fleet", help="make or relearn a fleet of turbines",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="fleet_verb", metavar="make|relearn|perf",
                           parser_class=type(p))
    sub.required = True
    make = sub.add_parser("make", help="simulated aged turbines' logs from the bus")
    make.add_argument("--turbines", type=positive_int, required=True, metavar="N")
    make.add_argument("--out", required=True, metavar="DIR")
    make.add_argument("--seed", type=seed_number, default=1, help="the fleet's seed (1)")
    make.add_argument("--minutes", type=simulated_minutes, default=10.0,
                      metavar="M", help="simulated minutes per turbine (default 10)")
    add_engine_args(make)
    make.add_argument("--no-progress", action="store_true")
    make.set_defaults(func=run_make)
    rel = sub.add_parser("relearn", help="identify and relearn every turbine from its logs")
    rel.add_argument("dirs", nargs="+", metavar="DIR", help="a turbine's folder of MCAP logs")
    rel.add_argument("--out", required=True, metavar="OUT", help="report folder")
    rel.add_argument("--theta", default=_fleet_default("theta"), metavar="IN.json|rlmcmc",
                     help="the theta the turbines run (default %(default)s)")
    show_default(rel.add_argument("--heldout-wind", action="append", default=None,
                                  metavar="SPEC",
                                  help="a held-out wind (repeatable; default %(settings)s)"),
                 FLEET_SETTINGS, "heldout_winds")
    rel.add_argument("--heldout-duration", type=positive_number("s"),
                     default=_fleet_default("heldout_s"), metavar="S",
                     help="held-out simulated seconds (%(default)s)")
    add_relearn_args(rel, per=" per turbine")
    rel.add_argument("--seed", type=seed_number, default=_fleet_default("seed"),
                     help="chain seed (as bench relearn) and held-out noise seed (%(default)s)")
    add_engine_args(rel)
    rel.add_argument("--no-progress", action="store_true")
    rel.add_argument("--json", action="store_true", help="report.json's object on stdout")
    rel.set_defaults(func=run_relearn)
    perf = sub.add_parser("perf", help="the engines' measured costs (a sweep on 1 and 2 Ray "
                                       "workers, Ray's cost per job)")
    perf.add_argument("--out", required=True, metavar="DIR", help="the sweeps and perf.json")
    perf.add_argument("--winds", type=positive_int, default=10,
                      help="Dryden winds; rollouts = 4 controllers x winds x 5 seeds (200)")
    perf.add_argument("--duration", type=positive_number("s"), default=150.0, metavar="S",
                      help="simulated seconds per rollout (150)")
    perf.add_argument("--repeats", type=positive_int, default=3,
                      help="sweeps per configuration; the fastest and the median count (3)")
    perf.add_argument("--json", action="store_true", help="perf.json's object on stdout")
    perf.set_defaults(func=run_perf)


def _engine_words(args: argparse.Namespace) -> list[str]:
    words = ["--engine", args.engine]
    for option, value in (("--ray-address", args.ray_address), ("--workers", args.workers)):
        words += [option, str(value)] if value else []
    return words


def _bar(total: int, desc: str, unit: str, off: bool):
    from learner.progress import progress_bar

    return progress_bar(total=total, desc=desc, unit=unit, disable=off)


def run_make(args: argparse.Namespace) -> int:
    import shlex
    from pathlib import Path

    from bench.fleet.fleet_make import draw_turbines, make_fleet

    turbines = draw_turbines(args.turbines, args.seed)
    out = Path(args.out)
    command = shlex.join(["bench", "fleet", "make", "--turbines", str(args.turbines), "--out",
                          args.out, "--seed", str(args.seed), "--minutes", f"{args.minutes:g}",
                          *_engine_words(args)])
    files = ["fleet.json", *(t.name for t in turbines)]
    with writing([Output("--out", out, "dir", writes=tuple(files))]):
        with engine_from_args(args) as engine:
            bar = _bar(len(turbines), "fleet make", "turbine", args.no_progress)
            try:
                fleet = make_fleet(out, turbines, args.minutes, engine, command=command,
                                   on_done=lambda doc: bar.update(1))
            finally:
                bar.close()
    for doc in fleet["turbines"]:
        print(f"fleet make: {doc['name']}: {doc['plant']} on {doc['wind']}, "
              f"{doc['duration_s']:g} s, E_elec {doc['energy_elec_J']:.0f} J, "
              f"{doc['command_timeouts']} timeouts -> {doc['log']}")
    print(f"fleet make: {len(turbines)} turbines in {out} ({fleet['wall_s']:.0f} s); relearn "
          f"them with `bench fleet relearn {out} --out OUT`")
    return 0


def run_relearn(args: argparse.Namespace) -> int:
    import json
    import shlex
    import sys
    from dataclasses import replace
    from pathlib import Path

    from bench.fleet.fleet import FleetConfig, relearn_fleet, turbine_folders
    from bench.fleet.fleet_report import judged_on, percent, write_report
    from learner.engine.engine import LocalPool
    from learner.relearn.relearn import load_input_theta

    out = Path(args.out)
    winds = tuple(args.heldout_wind or FleetConfig.heldout_winds)
    cfg = FleetConfig(out, args.theta, winds, args.heldout_duration, args.seed,  # bad settings:
                      args.window, args.iterations, args.chains, args.max_windows,  # SpecError
                      args.workers)
    turbines = turbine_folders(args.dirs)
    load_input_theta(args.theta)
    command = shlex.join(["bench", "fleet", "relearn", *args.dirs, "--out", args.out,
                          "--theta", args.theta, *(w for wind in winds
                                                   for w in ("--heldout-wind", wind)),
                          "--iterations", str(args.iterations), "--chains", str(args.chains),
                          "--seed", str(args.seed), *_engine_words(args)])
    cfg = replace(cfg, command=command)
    inputs = [log for t in turbines for log in t.logs]
    if args.theta != "rlmcmc":
        inputs.append(args.theta)
    writes = (*REPORT_FILES, *(t.name for t in turbines))
    with writing([Output("--out", out, "dir", writes=writes)], inputs):
        with engine_from_args(args) as engine:
            on_ray = engine.name == "ray"
            cfg = replace(cfg, chains_engine=engine if on_ray else None)
            bar = _bar(len(turbines), "fleet relearn", "turbine", args.no_progress)
            try:
                report = relearn_fleet(cfg, turbines, engine if on_ray else LocalPool(1),
                                       on_done=lambda row: bar.update(1))
            finally:
                bar.close()
    write_report(out, report)
    if args.json:
        sys.stdout.write(json.dumps(report) + "\n")
    else:
        for row in report["turbines"]:
            if row["status"] == "skipped":
                print(f"fleet relearn: {row['name']}: skipped ({row['error']})")
                continue
            s = row["heldout"][judged_on(row)]
            print(f"fleet relearn: {row['name']}: {row['status']}, twin "
                  + ", ".join(f"{k} {v:.4g}" for k, v in row["knobs"].items())
                  + f"; held-out ({judged_on(row)}) vs old {percent(s['gain_vs_old'])}, vs kw2 "
                    f"{percent(s['gain_vs_kw2'])}; {row['theta']}")
        print(f"fleet relearn: {report['relearned']} relearned, {report['kept']} kept, "
              f"{report['skipped']} skipped; report {out / 'report.md'}")
    return 0 if report["relearned"] + report["kept"] else 1


def run_perf(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    out = Path(args.out)
    with writing([Output("--out", out, "dir", writes=("perf.json",))]):
        with needs_extra("fleet", "bench fleet perf"):
            from bench.fleet.fleet_perf import measure
        r = measure(out, args.winds, args.duration, args.repeats)
    if args.json:
        sys.stdout.write(json.dumps(r) + "\n")
        return 0
    for name, runs in (("ray", r["ray"]), ("local", r["local"])):
        for n, e in runs.items():
            extra = (f" (start {e['start_s']:.1f} s, warm-up {e['warm_s']:.1f} s apart)"
                     if name == "ray" else "")
            print(f"fleet perf: {name} x {n}: {e['ran']} rollouts of {r['duration_s']:g} s in "
                  f"{e['jobs']} jobs, wall " + " / ".join(f"{w:.2f}" for w in e["walls_s"])
                  + f" s, in the workers {e['task_s']:.2f} s (last run){extra}")
    print(f"fleet perf: speed-up 2 vs 1 worker: ray {r['speedup_ray_2_vs_1']:.2f}x (fastest "
          f"runs; medians {r['speedup_ray_2_vs_1_median']:.2f}x), local "
          f"{r['speedup_local_2_vs_1']:.2f}x; one rollout {r['rollout_s'] * 1e3:.1f} ms "
          "(local, 1 process)")
    e = r["ray"][2]
    print(f"fleet perf: ray per job: {e['noop_job_s'] * 1e3:.2f} ms (no-op jobs, 2 slots), "
          f"round trip {e['round_trip_s'] * 1e3:.2f} ms; in the 1-worker sweep "
          f"{r['overhead_per_job_s_ray_1'] * 1e3:.1f} ms per job beyond its rollouts")
    print(f"fleet perf: Ray listened on {', '.join(e['listeners']) or '(ss not found)'}")
    print(f"fleet perf: {out / 'perf.json'}")
    return 0
