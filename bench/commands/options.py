"""The options several verbs share, each defined once: the scenario (wind, controller, plant,
noise, seed), the bus, the node supervisor, the key file, --live, relearning and the engines.
Light on purpose (no numba, no python-can): every parser imports it for `bench --help`."""

from __future__ import annotations

import argparse
import importlib

from bench.commands.common import positive_int, positive_seconds, seed_number
from bench.live.live_address import DEFAULT_ADDRESS

CHANNEL_HELP = "python-can channel (e.g. vcan0)"


def add_scenario_args(parser: argparse.ArgumentParser, duration_default: float | None) -> None:
    """--wind, --controller, --duration, --plant, --noise, --seed, --json."""
    parser.add_argument("--wind", required=True, metavar="SPEC",
                        help="step:10 | sine:10,2,0.2 | dryden:seed=3 | kaimal:mean=8,ti=0.25,seed=1 "
                             "| file:PATH.csv")
    parser.add_argument("--controller", required=True, metavar="SPEC",
                        help="kw2 | mppt1 | mppt2 | oracle | rlmcmc | rbf:PATH.json | ddpg | "
                             "ddpg:ACTOR.json")
    parser.add_argument("--duration", type=positive_seconds, default=duration_default,
                        required=duration_default is None, metavar="S",
                        help="simulated seconds" + (f" (default {duration_default:g})"
                                                    if duration_default else ""))
    parser.add_argument("--plant", default="", metavar="K=V,...",
                        help="variation knobs: cp_amp, tsr_scale, friction, inertia; "
                             "omega0_rad_s, the start speed")
    parser.add_argument("--noise", choices=("on", "off"), default="on", help="sensor noise")
    parser.add_argument("--seed", type=seed_number, default=0, help="sensor-noise seed")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")


def add_bus_args(parser: argparse.ArgumentParser, interface_help: str,
                 channel_help: str = CHANNEL_HELP) -> None:
    """--interface NAME and --channel CH (resolved by dbc/bus.py); the interface's help names
    what the verb accepts."""
    parser.add_argument("--interface", metavar="NAME", help=interface_help)
    parser.add_argument("--channel", metavar="CH", help=channel_help)


def add_nodes_arg(parser: argparse.ArgumentParser) -> None:
    """--nodes auto|threads|processes: how the bench's nodes run."""
    parser.add_argument("--nodes", choices=("auto", "threads", "processes"), default="auto",
                        help="auto: threads on 'virtual', separate processes otherwise")


KEY_FILE_HELP = ("file holding the parameter block's key, at least 32 random bytes "
                 "(head -c 32 /dev/urandom > FILE); default $BENCH_PARAM_KEY_FILE")


def add_key_file_arg(parser: argparse.ArgumentParser, helptext: str | None = None) -> None:
    """--key-file, shared by every verb that starts a controller node or pushes to one."""
    parser.add_argument("--key-file", metavar="KEY", help=helptext or (
        KEY_FILE_HELP + "; none: the controller accepts parameter blocks on CRC alone"))


def add_live_args(parser: argparse.ArgumentParser) -> None:
    """--live [HOST:PORT] and --live-allow-remote (docs/cli.md)."""
    parser.add_argument("--live", nargs="?", const=DEFAULT_ADDRESS, metavar="HOST:PORT",
                        help="serve the bus live to Foxglove (its WebSocket protocol, which "
                             "foxglove-sdk names foxglove.sdk.v1) on HOST:PORT (default "
                             f"{DEFAULT_ADDRESS}; loopback only unless --live-allow-remote); "
                             "docs/live.md")
    parser.add_argument("--live-allow-remote", action="store_true",
                        help="let --live listen on an address other machines can reach (prints "
                             "a warning)")


class SettingsDefault:
    """An option's default read from a field of a settings class (``module:Class``) when first
    used, never re-typed here: the settings live in learner/ (or import it), which building the
    parser does not (`bench --help` and `bench run` stay light); ``unit``: the field's value per
    unit of the option (60 for seconds given in minutes). ``%(default)s`` in a help text shows it;
    :func:`settle` puts the value into the parsed arguments."""

    def __init__(self, where: str, field: str, unit: float = 1.0) -> None:
        self.where, self.field, self.unit = where, field, unit

    @property
    def value(self):
        module, _, name = self.where.partition(":")
        value = getattr(getattr(importlib.import_module(module), name), self.field)
        return value if self.unit == 1.0 else value / self.unit

    def __str__(self) -> str:
        value = self.value
        if isinstance(value, tuple):
            return " ".join(map(str, value))
        return f"{value:g}" if isinstance(value, float) else str(value)


def show_default(action: argparse.Action, where: str, field: str) -> argparse.Action:
    """Let ``action``'s help show a settings default as ``%(settings)s`` while its own default
    stays None (an option whose absence the verb must see, or an ``append`` one)."""
    action.settings = SettingsDefault(where, field)  # type: ignore[attr-defined]
    return action


def settle(args: argparse.Namespace) -> argparse.Namespace:
    """``args`` with every option left at a :class:`SettingsDefault` set to the settings' value."""
    for name, value in vars(args).items():
        if isinstance(value, SettingsDefault):
            setattr(args, name, value.value)
    return args


RELEARN_SETTINGS = "learner.relearn.relearn:RelearnConfig"


def add_relearn_args(parser: argparse.ArgumentParser, per: str = "") -> None:
    """--window S, --iterations N, --chains K and --max-windows N of a relearning (`bench
    relearn`, and per round or per turbine `bench field` and `bench fleet relearn`), their
    defaults RelearnConfig's; ``per`` ends the help of the counts (" per round")."""
    parser.add_argument("--window", type=positive_seconds, metavar="S",
                        default=SettingsDefault(RELEARN_SETTINGS, "window_s"),
                        help="relearning window, simulated seconds (default %(default)s)")
    parser.add_argument("--iterations", type=int,
                        default=SettingsDefault(RELEARN_SETTINGS, "iterations"),
                        help=f"MH iterations per chain{per} (default %(default)s)")
    parser.add_argument("--chains", type=int, default=SettingsDefault(RELEARN_SETTINGS, "chains"),
                        help=f"parallel chains{per} (default %(default)s)")
    parser.add_argument("--max-windows", type=positive_int, default=None, metavar="N",
                        help="relearn on at most N windows, evenly spread (default all)")


def add_engine_args(parser: argparse.ArgumentParser, workers: bool = True) -> None:
    """--engine local|ray, --ray-address HOST:PORT and (``workers``) --workers N."""
    parser.add_argument("--engine", choices=("local", "ray"), default="local",
                        help="where the jobs run: local forked processes (default) or Ray")
    parser.add_argument("--ray-address", metavar="HOST:PORT", default=None,
                        help="--engine ray: a running Ray cluster's head (default $RAY_ADDRESS, "
                             "else an embedded Ray on this machine, loopback only)")
    if workers:
        parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                            help="local: worker processes; ray: the embedded Ray's CPUs "
                                 "(default: this machine's CPUs)")


def add_fault_arg(parser: argparse.ArgumentParser) -> None:
    """--fault KIND:TARGET:T0:DURATION[:VALUE], repeatable (plant_emulator/faults.py)."""
    parser.add_argument("--fault", action="append", default=[], metavar="KIND:TARGET:T0:DUR[:V]",
                        help="insert a plant fault (repeatable): stuck|offset|gain|noise on "
                             "U_w|Omega_r|I_L|V_L, drop on PlantMeasA|PlantMeasB (bench run "
                             "only), open|short on load; docs/plant-model.md 'Fault insertion'")
