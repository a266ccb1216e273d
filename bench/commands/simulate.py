"""`bench simulate`: one offline run of a controller on a wind (docs/plant-model.md metrics)."""

from __future__ import annotations

import argparse
import sys

from bench.commands.common import (
    PLOT_SUFFIXES,
    Output,
    plant_from_args,
    print_metrics,
    spec_files,
    writing,
)
from bench.commands.options import add_fault_arg, add_scenario_args


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("simulate", help="offline run: plant + estimator + policy",
                                   description=__doc__)
    add_scenario_args(parser, duration_default=150.0)
    parser.add_argument("--plot", metavar="FILE.png",
                        help="time-response figure (.png, .svg or .pdf)")
    add_fault_arg(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from controller.specs import parse_controller
    from learner.sim.simulator import Scenario

    plot = [Output("--plot", args.plot, suffixes=PLOT_SUFFIXES)]
    with writing(plot, spec_files(args.wind, args.controller)):  # before the run, not after
        plant = plant_from_args(args)
        parse_controller(args.controller)
        scenario = Scenario(args.wind, args.duration, plant, seed=args.seed)
        scenario.fault_inputs(args.fault)  # bad faults: one line, before the run
        result = scenario.run(args.controller, record=bool(args.plot), faults=args.fault)
        metrics = dict(result.metrics, wind=args.wind, seed=args.seed, noise=args.noise)
        if args.plot:
            from bench.plots import time_response

            path = time_response({result.metrics["controller"]: result}, plant, args.plot,
                                 title=f"{args.controller} on {args.wind}")
            if not args.json:
                print(f"plot: {path}", file=sys.stderr)
    print_metrics(metrics, args.json)
    return 0
