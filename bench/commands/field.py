"""`bench field`: the field loop as one command (docs/cli.md "bench field").

Each round runs the bus in lockstep on the aged plant with the controller's theta, logging to
DIR/round-K.mcap; identifies the twin and relearns from every log so far (as `bench relearn`
does); scores the new theta, the nominal kw2, kw2 on the twin and the aged plant's oracle on a
held-out wind offline; and pushes the new theta to the controller over CAN (authenticated with a
key file) at the start of the next round's run. Writes report.md, report.json and field.png.
--live serves every round's bus to Foxglove (docs/live.md). Options and decisions: docs/cli.md
"bench field"."""

from __future__ import annotations

import argparse

from bench.commands.common import (
    Output,
    positive_int,
    positive_seconds,
    seed_number,
    simulated_minutes,
    wait_seconds,
    writing,
)
from bench.commands.options import (
    SettingsDefault,
    add_bus_args,
    add_key_file_arg,
    add_live_args,
    add_relearn_args,
)
from bench.live.live_address import listen_address

FIELD_SETTINGS = "bench.field.field:FieldConfig"


def _default(field: str, unit: float = 1.0) -> SettingsDefault:
    """The default of FieldConfig's ``field`` (read when used: bench/field imports learner)."""
    return SettingsDefault(FIELD_SETTINGS, field, unit)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("field", help="the field loop: run, identify, relearn, push, "
                                            "repeat", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plant", default=_default("plant"), metavar="K=V,...",
                   help="the aged plant's knobs: cp_amp, tsr_scale, friction, inertia "
                        "(default nominal)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--rounds", type=int, default=_default("rounds"),
                   help="rounds (default %(default)s)")
    p.add_argument("--round-minutes", type=simulated_minutes, default=_default("round_s", 60.0),
                   metavar="M", help="simulated minutes per round, rounded to 10 ms (default "
                                     "%(default)s)")
    p.add_argument("--wind", default=_default("wind"), metavar="SPEC",
                   help="the field wind; a Dryden or Kaimal seed advances by one per round; "
                        "seeds >= 1000 (default %(default)s)")
    p.add_argument("--theta", default=_default("theta"), metavar="IN.json|rlmcmc",
                   help="the theta the controller starts with (default %(default)s)")
    p.add_argument("--heldout-wind", default=None, metavar="SPEC",
                   help="the held-out wind (default Dryden, the seed after the rounds')")
    p.add_argument("--heldout-duration", type=positive_seconds, default=_default("heldout_s"),
                   metavar="S", help="held-out simulated seconds (default %(default)s)")
    p.add_argument("--seed", type=seed_number, default=_default("seed"),
                   help="noise seed of round 1 (round k: + k - 1), the held-out run's and the "
                        "chains' seed (default %(default)s)")
    add_key_file_arg(parser=p)
    add_relearn_args(p, per=" per round")
    p.add_argument("--processes", type=positive_int, default=None,
                   help="relearning worker processes (default automatic)")
    add_bus_args(p, "python-can interface (default virtual)")
    p.add_argument("--lockstep-timeout", type=wait_seconds,
                   default=_default("lockstep_timeout_s"), metavar="S",
                   help="wall seconds the plant waits for a tick's command (default %(default)s)")
    add_live_args(p)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true", help="print report.json's object on stdout")
    p.set_defaults(func=run)


def _command(args: argparse.Namespace) -> str:
    """The full command line of this run, defaults included (provenance)."""
    import shlex

    parts = ["bench", "field", "--plant", args.plant, "--out", args.out,
             "--rounds", str(args.rounds), "--round-minutes", f"{args.round_minutes:g}",
             "--wind", args.wind, "--theta", args.theta,
             "--heldout-duration", f"{args.heldout_duration:g}", "--seed", str(args.seed),
             "--window", f"{args.window:g}", "--iterations", str(args.iterations),
             "--chains", str(args.chains), "--lockstep-timeout", f"{args.lockstep_timeout:g}"]
    for name in ("heldout_wind", "max_windows", "interface", "channel", "processes", "live"):
        value = getattr(args, name)
        if value is not None:
            parts += [f"--{name.replace('_', '-')}", str(value)]
    if args.live_allow_remote:
        parts.append("--live-allow-remote")
    return shlex.join(parts)


def _outputs(rounds: int) -> tuple[str, ...]:
    """Every file and folder bench field writes into DIR (bench/field/field.py FieldConfig)."""
    from bench.field.field_report import FILES

    per_round = [name for k in range(1, rounds + 1)
                 for name in (f"round-{k}.mcap", f"theta-{k}.json", f"theta-{k}.twin.json",
                              f"relearn-{k}")]
    return (*FILES, *per_round)


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from contextlib import nullcontext
    from pathlib import Path

    from bench.commands.common import spec_files
    from bench.field.field import FieldConfig, check_field, run_field
    from bench.field.field_report import energy_table, round_line, twin_table, write_report
    from controller.thetas import shipped_theta_path

    live = (None if args.live is None  # a bad address or a port in use: one line, exit 2
            else listen_address(args.live, args.live_allow_remote, "field"))
    cfg = FieldConfig(
        out=Path(args.out), plant=args.plant, rounds=args.rounds,
        round_s=round(args.round_minutes * 60.0, 2), wind=args.wind, theta=args.theta,
        heldout_wind=args.heldout_wind, heldout_s=args.heldout_duration, seed=args.seed,
        key_file=args.key_file, interface=args.interface, channel=args.channel,
        lockstep_timeout_s=args.lockstep_timeout, window_s=args.window,
        iterations=args.iterations, chains=args.chains, max_windows=args.max_windows,
        processes=args.processes, progress=not args.no_progress, command=_command(args))
    plan = check_field(cfg)  # bad input: one line, exit 2, nothing written
    theta_file = shipped_theta_path() if args.theta == "rlmcmc" else args.theta
    inputs = [theta_file, *spec_files(args.wind, args.heldout_wind)]
    if plan.key is not None:
        inputs.append(plan.key.path)

    def on_round(row: dict) -> None:
        if not args.json:
            from tqdm import tqdm

            tqdm.write(round_line(row), file=sys.stdout)

    with writing([Output("--out", cfg.out, "dir", writes=_outputs(cfg.rounds))], inputs):
        if plan.key is None:
            sys.stderr.write("bench field: no key (--key-file or $BENCH_PARAM_KEY_FILE): the "
                             "pushes go unauthenticated, taken on CRC alone\n")
        if live is not None:  # one server and listener node for every round (docs/live.md)
            from bench.live.live import announced_live_view
        with nullcontext() if live is None else announced_live_view(plan.bus, live,
                                                                     "field") as viewer:
            report = run_field(cfg, plan, on_round)
        if viewer is not None:
            report["live"] = viewer.report()
        write_report(cfg.out, report)
    if args.json:
        sys.stdout.write(json.dumps(report, default=float) + "\n")
        return 0
    print(twin_table(report))
    print()
    print(energy_table(report))
    print(f"field: report {cfg.out / 'report.md'}, {cfg.out / 'report.json'}, "
          f"{cfg.out / 'field.png'}")
    return 0
