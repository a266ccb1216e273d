"""Options shared by several verbs (wind, controller, plant knobs, noise, seed) in one place."""

from __future__ import annotations

import argparse
import json
import math
import sys

from plant_emulator.params import PlantParams


def positive_number(unit: str):
    """An argparse type: a finite number > 0 of ``unit`` (e.g. "s", "simulated hours")."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number ({unit})") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0 {unit}, got {text}")
        return value

    return parse


positive_seconds = positive_number("s")


def after_dashes(argv: list[str]) -> list[str]:
    """An argparse REMAINDER without the ``--`` that separates it from the verb's options."""
    return argv[1:] if argv[:1] == ["--"] else argv


def add_scenario_args(parser: argparse.ArgumentParser, duration_default: float | None) -> None:
    """--wind, --controller, --duration, --plant, --noise, --seed, --json."""
    parser.add_argument("--wind", required=True, metavar="SPEC",
                        help="step:10 | sine:10,2,0.2 | dryden:seed=3 | kaimal:mean=8,ti=0.25,seed=1 "
                             "| file:PATH.csv")
    parser.add_argument("--controller", required=True, metavar="SPEC",
                        help="kw2 | mppt1 | mppt2 | oracle | rlmcmc | rbf:PATH.json")
    parser.add_argument("--duration", type=positive_seconds, default=duration_default,
                        required=duration_default is None, metavar="S",
                        help="simulated seconds" + (f" (default {duration_default:g})"
                                                    if duration_default else ""))
    parser.add_argument("--plant", default="", metavar="K=V,...",
                        help="variation knobs: cp_amp, tsr_scale, friction, inertia")
    parser.add_argument("--noise", choices=("on", "off"), default="on", help="sensor noise")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")


def plant_from_args(args: argparse.Namespace) -> PlantParams:
    return PlantParams.from_knobs(args.plant, noise=args.noise == "on")


def print_metrics(metrics: dict, as_json: bool, keys: tuple[str, ...] | None = None) -> None:
    """The --json object, or an aligned human-readable table."""
    if as_json:
        sys.stdout.write(json.dumps(metrics, default=float) + "\n")
        return
    for key in keys or tuple(metrics):
        value = metrics[key]
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"  {key:<22} {text}")
