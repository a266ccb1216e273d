"""`bench fleet make`: a simulated fleet of aged turbines, each a folder of MCAP logs from the bus.

Turbine i (1 .. N) of a fleet with seed S gets its own aging, drawn from
``numpy.random.default_rng([S, i])`` uniformly within AGING_RANGES (rounded to 3 decimals),
and runs one lockstep bus run (bench/orchestration/runner.py ``run_bench``, as `bench run --log`:
the virtual bus, thread nodes, the MCAP recorder) of ``minutes`` simulated minutes with the
controller it ships with (``rlmcmc``), on a Dryden wind whose seed is drawn from the same
generator (a training wind, seed >= 1000) and sensor-noise seed i. It writes DIR/turbine-<i>/log.mcap
and DIR/turbine-<i>/turbine.json (the knobs, the truth a field learner never sees; the wind; the
bus figures), and DIR/fleet.json. The runs are independent jobs (learner/engine/engine.py): one bus run
per worker process, its node threads on one CPU (bench/orchestration/threads.py).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from dbc.bus import resolve_bus
from dbc.errors import SpecError
from learner.engine.engine import Engine
from plant_emulator.params import PlantParams, check_duration, check_seed

# the aging of a fleet's rotors: knob -> (low, high), drawn uniformly per turbine
AGING_RANGES = {"tsr_scale": (0.82, 1.18), "cp_amp": (0.92, 1.0), "friction": (1.0, 1.5),
                "inertia": (0.95, 1.1)}
WIND_SEEDS = (1000, 2**31 - 1)   # training winds only (learner/mh/train.py TRAINING_SEED_MIN)
MAX_TURBINES = 999


@dataclass(frozen=True)
class Turbine:
    """One simulated turbine: its folder, aging knobs (``plant``), wind and noise seed."""

    index: int
    name: str
    plant: str
    wind: str
    noise_seed: int


def draw_turbines(n: int, seed: int) -> list[Turbine]:
    """The fleet's turbines (module docstring); SpecError for n outside 1 .. MAX_TURBINES."""
    if not 1 <= n <= MAX_TURBINES:
        raise SpecError(f"--turbines must be within 1 .. {MAX_TURBINES}, got {n}")
    check_seed(seed, "--seed")
    out = []
    for i in range(1, n + 1):
        rng = np.random.default_rng([seed, i])
        knobs = {k: round(float(rng.uniform(lo, hi)), 3) for k, (lo, hi) in AGING_RANGES.items()}
        plant = ",".join(f"{k}={v:g}" for k, v in knobs.items())
        PlantParams.from_knobs(plant)
        wind = f"dryden:seed={int(rng.integers(*WIND_SEEDS))}"
        out.append(Turbine(i, f"turbine-{i:0{len(str(n))}d}", plant, wind, i))
    return out


def run_turbine(settings: tuple[Path, float, str], turbine: Turbine) -> dict:
    """One job: the turbine's bus run with its log; returns turbine.json's object."""
    out, duration_s, controller = settings
    folder = out / turbine.name
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / "log.mcap"
    spec = BenchSpec(turbine.wind, controller, duration_s, turbine.plant, "on", turbine.noise_seed,
                     lockstep_timeout_s=1.0)
    result = run_bench(spec, resolve_bus("virtual"), log=str(log))
    if result["interrupted"]:
        raise KeyboardInterrupt
    doc = {"name": turbine.name, "plant": turbine.plant, "wind": turbine.wind,
           "noise_seed": turbine.noise_seed, "controller": controller, "duration_s": duration_s,
           "log": str(log), "energy_elec_J": result["energy_elec_J"],
           "command_timeouts": result["command_timeouts"], "wall_s": result["wall_s"]}
    (folder / "turbine.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def make_fleet(out: Path, turbines: list[Turbine], minutes: float, engine: Engine,
               controller: str = "rlmcmc", command: str = "",
               on_done: Callable[[dict], None] | None = None) -> dict:
    """Every turbine's bus run on ``engine``; writes DIR/fleet.json and returns its object.
    ``on_done(turbine_doc)`` after each turbine (the progress bar)."""
    duration_s = check_duration(minutes * 60.0, "--minutes")
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    docs: list = [None] * len(turbines)
    for k, doc in engine.run(run_turbine, turbines, shared=(out, duration_s, controller)):
        docs[k] = doc
        if on_done is not None:
            on_done(doc)
    fleet = {"command": command, "turbines": docs, "aging_ranges": AGING_RANGES,
             "minutes": minutes, "controller": controller, "engine": engine.name,
             "wall_s": time.perf_counter() - t0}
    (out / "fleet.json").write_text(json.dumps(fleet, indent=1) + "\n")
    return fleet
