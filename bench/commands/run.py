"""`bench run`: the plant emulator, the controller and the recorder as nodes on a CAN bus.

The bus comes from dbc/bus.py (arguments, python-can config, vcan0, else `virtual`). On
`virtual` the nodes are threads of this process (one notice line on stderr); on any other
interface they are separate OS processes (``--nodes`` overrides). The supervisor starts the
controller and the recorder, then the plant; the run ends when the wind ends (the plant reports
DONE) or on Ctrl-C, and prints the metrics of `bench simulate` plus the bus figures.

Library use: bench.orchestration.runner.run_bench (with a BenchSpec and optional Fault list from
bench.orchestration.spec, and a bus) is what the tests, `bench main` and `bench soak` call. This
command picks the supervisor itself (bench.orchestration.result.supervise), so that with node
processes it loads no plant or controller code: those processes check the wind and controller
specs (one line, exit 2, as with threads), and start their imports at once.
"""

from __future__ import annotations

import argparse
import sys

from bench.commands.common import (
    Output,
    interrupt_status,
    print_metrics,
    spec_files,
    wait_seconds,
    writing,
)
from bench.commands.options import (
    add_bus_args,
    add_fault_arg,
    add_key_file_arg,
    add_live_args,
    add_nodes_arg,
    add_scenario_args,
)
from bench.live.live_address import listen_address
from dbc.protocol import LOCKSTEP_TIMEOUT_S


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("run", help="plant, controller and recorder on a CAN bus",
                                   description=__doc__)
    add_bus_args(parser, "python-can interface (socketcan, virtual, pcan, kvaser, slcan, ...)")
    add_scenario_args(parser, duration_default=None)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: simulated time advances per answered tick (default); "
                             "realtime: the plant runs against the wall clock")
    parser.add_argument("--log", metavar="FILE.mcap",
                        help="record the bus to FILE.mcap (bench/recorder/recorder.py)")
    add_nodes_arg(parser)
    parser.add_argument("--lockstep-timeout", type=wait_seconds, default=LOCKSTEP_TIMEOUT_S,
                        metavar="S", help="lockstep: wall seconds the plant waits for a tick's "
                        f"command (default {LOCKSTEP_TIMEOUT_S:g}; raise it on slow machines)")
    add_key_file_arg(parser)
    add_live_args(parser)
    add_fault_arg(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from contextlib import nullcontext

    from bench.orchestration.probe import probe_bus
    from bench.orchestration.result import supervise
    from bench.orchestration.spec import BenchSpec
    from dbc.auth import controller_key_file
    from dbc.bus import resolve_bus
    from plant_emulator.faults import parse_faults

    live = (None if args.live is None  # a bad address or a port in use: one line, exit 2
            else listen_address(args.live, args.live_allow_remote, "run"))
    bus = resolve_bus(args.interface, args.channel)
    key_file = controller_key_file(args.key_file)  # a bad key file: one line, exit 2
    spec = BenchSpec(args.wind, args.controller, args.duration, args.plant, args.noise, args.seed,
                     args.mode, lockstep_timeout_s=args.lockstep_timeout, key_file=key_file,
                     plant_faults=tuple(f.spec for f in parse_faults(args.fault, args.duration)))
    threads = bus.node_threads(args.nodes)
    if threads:  # bad specs: one line, exit 2, before any node starts
        from bench.orchestration.nodes import run_scenario
        from bench.orchestration.threads import ThreadSupervisor
        from controller.specs import parse_controller

        parse_controller(args.controller)
        supervisor, scenario = ThreadSupervisor, run_scenario(spec)
    else:  # this process loads no plant or controller code: the node processes check the specs
        from bench.orchestration.processes import ProcessSupervisor

        supervisor, scenario = ProcessSupervisor, None
    log = [Output("--log", args.log, suffixes=(".mcap",))]
    inputs = spec_files(args.wind, args.controller) + [key_file]
    with writing(log, inputs):  # checked before any node starts
        probe_bus(bus)  # opened and closed once here: one line if it cannot open
        if bus.notice:
            sys.stderr.write(bus.notice + "\n")
        elif threads:
            sys.stderr.write(f"bench run: nodes run as threads of this process on "
                             f"{bus.describe()}\n")
        if live is not None:  # the server and its listener node before any node (docs/live.md)
            from bench.live.live import announced_live_view
        with nullcontext() if live is None else announced_live_view(bus, live, "run") as viewer:
            result = supervise(supervisor, spec, bus, log=args.log, scenario=scenario)
        if viewer is not None:
            result["live"] = viewer.report()
    if not args.json:
        result = {k: v for k, v in result.items() if k != "nodes"}
    print_metrics(result, args.json)
    return interrupt_status() if result["interrupted"] else 0
