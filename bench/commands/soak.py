"""`bench soak`: hours of simulated wind on the bus (lockstep), looking for leaks (RSS and open
fds of every node) and for lost or double-applied commands, optionally under injected faults.

Writes resources.csv, resources.png, summary.json (the --json object) and summary.md into --out;
prints the figures (or with --json one JSON object on stdout); a progress bar over simulated time
goes to stderr. The design decisions (defaults, baseline, accounting, fault profiles, what bounds
--hours) are in bench/soak/soak.py.
"""

from __future__ import annotations

import argparse
import sys

from bench.commands.common import positive_number, seed_number, wait_seconds
from bench.commands.options import add_bus_args, add_key_file_arg, add_live_args, add_nodes_arg
from bench.live.live_address import listen_address
from dbc.protocol import LOCKSTEP_TIMEOUT_S


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    from bench.orchestration.spec import SOAK_PROFILES

    parser = subparsers.add_parser("soak", help="long lockstep bus run: leaks, lost commands",
                                   description=__doc__)
    parser.add_argument("--hours", type=positive_number("simulated hours"), required=True, metavar="H",
                        help="simulated hours (e.g. 0.25 = 15 min, about 20 s of wall time here)")
    parser.add_argument("--wind", default="dryden:seed=1", metavar="SPEC",
                        help="wind spec for the whole run (default dryden:seed=1)")
    parser.add_argument("--controller", default="rlmcmc", metavar="SPEC",
                        help="kw2 | mppt1 | mppt2 | oracle | rlmcmc | rbf:PATH.json "
                             "(default rlmcmc)")
    parser.add_argument("--faults", choices=SOAK_PROFILES, default="none",
                        help="fault profile: none (default) or standard (every 5 simulated min: "
                             "bad frames, a flood, a bad theta block, a controller kill + restart)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.add_argument("--plant", default="", metavar="K=V,...",
                        help="variation knobs: cp_amp, tsr_scale, friction, inertia; "
                             "omega0_rad_s, the start speed")
    parser.add_argument("--noise", choices=("on", "off"), default="on", help="sensor noise")
    parser.add_argument("--seed", type=seed_number, default=1,
                        help="sensor-noise seed (default 1)")
    add_bus_args(parser, "python-can interface (as bench run)")
    add_nodes_arg(parser)
    parser.add_argument("--lockstep-timeout", type=wait_seconds, default=LOCKSTEP_TIMEOUT_S,
                        metavar="S", help="wall seconds the plant waits for a tick's command "
                                          f"(default {LOCKSTEP_TIMEOUT_S:g})")
    add_key_file_arg(parser)
    add_live_args(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from contextlib import nullcontext
    from pathlib import Path

    from bench.commands.common import Output, interrupt_status, print_metrics, spec_files, writing
    from bench.orchestration.probe import probe_bus
    from bench.soak.soak import soak, validate
    from bench.soak.soak_report import OUTPUT_FILES, TABLE_KEYS, write_outputs
    from dbc.auth import controller_key_file
    from dbc.bus import resolve_bus

    live = (None if args.live is None  # a bad address or a port in use: one line, exit 2
            else listen_address(args.live, args.live_allow_remote, "soak"))
    bus = resolve_bus(args.interface, args.channel)
    threads = bus.node_threads(args.nodes)
    validate(args.hours, args.wind, args.controller, args.plant, threads)
    key_file = controller_key_file(args.key_file)  # a bad key file: one line, exit 2
    out = [Output("--out", args.out, "dir", writes=OUTPUT_FILES)]
    with writing(out, spec_files(args.wind, args.controller) + [key_file]):  # created at the end
        probe_bus(bus)  # before the offline reference and any node
        if bus.notice:
            sys.stderr.write(bus.notice + "\n")
        if live is not None:  # the server and its listener node before any node (docs/live.md)
            from bench.live.live import announced_live_view
        with nullcontext() if live is None else announced_live_view(bus, live, "soak") as viewer:
            summary = soak(args.hours, bus, wind=args.wind, controller=args.controller,
                           faults=args.faults, seed=args.seed, noise=args.noise, plant=args.plant,
                           lockstep_timeout_s=args.lockstep_timeout, nodes=args.nodes,
                           key_file=key_file)
        if viewer is not None:
            summary["live"] = viewer.report()
        samples = summary.pop("samples")
        paths = write_outputs(summary, samples, Path(args.out))
    if args.json:
        print_metrics(summary, True)
    else:
        print_metrics(summary, False, TABLE_KEYS)
        print("wrote " + ", ".join(str(p) for p in paths))
    return interrupt_status() if summary["interrupted"] else 0
