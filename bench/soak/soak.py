"""`bench soak`: a long lockstep run on the bus that looks for leaks and lost or doubled commands.

:func:`soak` runs one :func:`bench.orchestration.runner.run_bench` over ``hours`` of simulated
time, with the plant's tick hook feeding a progress bar and a resource sampler, compares its
energy with the offline simulator and returns the ``--json`` object of docs/cli.md "bench soak"
(bench/soak/soak_report.py writes the files). Units: ``wall_s`` and ``wall_total_s`` [s], memory
[MiB, keys ``_mb``], ``rss_growth_mb_per_h`` [MiB per simulated hour]. :func:`validate` raises
SpecError (one line) on bad input, a run that does not fit in 80 % of MemAvailable, or a C node
spec on thread nodes. How resources, lost and doubled commands and faults are counted, and the
run's memory and time bounds: docs/cli.md "bench soak", "Decisions"."""

from __future__ import annotations

import math
import time

from bench.orchestration.nodes import run_scenario
from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from bench.soak.soak_faults import command_accounting, fault_plan, fault_recovery
from bench.soak.soak_resources import TickMonitor, baseline_s, largest, resource_growth
from controller.specs import C_PREFIX, c_inner_spec, parse_controller
from dbc.errors import SpecError
from dbc.protocol import LOCKSTEP_TIMEOUT_S
from plant_emulator.params import RUN_MB_PER_SIM_HOUR, PlantParams, check_memory
from plant_emulator.ratios import rel_diff
from plant_emulator.winds.wind import parse_wind

# ---- inputs ------------------------------------------------------------------------------------

def validate(hours: float, wind: str, controller: str, plant: str, threads: bool) -> None:
    """Check every input before anything long starts; SpecError (one line) if one is bad.

    ``hours``: > 0, and the run's memory (``RUN_MB_PER_SIM_HOUR`` per simulated hour in each process
    that holds the scenario: one with thread nodes; plant, controller and this one with
    processes) must fit in 80 % of MemAvailable.
    """

    if not (math.isfinite(hours) and hours > 0):
        raise SpecError(f"--hours must be a positive number of simulated hours, got {hours}")
    check_memory(hours * RUN_MB_PER_SIM_HOUR * (1 if threads else 3), f"--hours {hours:g}",
                 f"{RUN_MB_PER_SIM_HOUR:.0f} MB per simulated hour and scenario copy: the 1 ms "
                 "wind and its temporaries, noise draws")
    period_s = PlantParams().dt_control_s  # checked here, before the bus notice and the bar
    if round(hours * 3600.0 / period_s) < 1:
        raise SpecError(f"--hours {hours:g} is shorter than one control period "
                        f"({period_s * 1e3:g} ms)")
    parse_wind(wind)
    if threads or not controller.strip().startswith(C_PREFIX):
        parse_controller(controller)   # a C node spec on thread nodes: its one-line refusal
    offline_controller(controller)
    PlantParams.from_knobs(plant)


def offline_controller(controller: str) -> str:
    """The spec the offline reference runs: the controller's own, or for the C node
    (``c:kw2 | c:rlmcmc | c:rbf:FILE``, docs/c-controller.md) the Python policy it runs
    (checked, theta files read)."""
    if controller.strip().startswith(C_PREFIX):
        c_inner_spec(controller)
        return controller.strip()[len(C_PREFIX):]
    return controller


# ---- the soak ----------------------------------------------------------------------------------

def soak(hours: float, bus, wind: str = "dryden:seed=1", controller: str = "rlmcmc",
         faults: str = "none", seed: int = 1, noise: str = "on", plant: str = "",
         lockstep_timeout_s: float = LOCKSTEP_TIMEOUT_S, nodes: str = "auto", progress: bool = True,
         key_file: str | None = None) -> dict:
    """Run the soak; returns the ``bench soak --json`` object (plus ``samples``, a list of
    :class:`Sample`, which the report writes to resources.csv and takes out of the JSON)."""

    t_start = time.perf_counter()
    threads = bus.node_threads(nodes)
    validate(hours, wind, controller, plant, threads)
    spec = BenchSpec(wind, controller, hours * 3600.0, plant, noise, seed, "lockstep",
                     lockstep_timeout_s=lockstep_timeout_s, key_file=key_file)
    dt = spec.plant_params().dt_control_s
    scenario = run_scenario(spec)
    n_ticks = scenario.n_ticks
    plan = fault_plan(faults, n_ticks, dt)
    offline = scenario.run(offline_controller(controller)).metrics
    monitor = TickMonitor(n_ticks, dt, threads, progress)
    try:  # thread nodes reuse the scenario: the wind is sampled once
        result = run_bench(spec, bus, faults=plan, nodes=nodes, tick_hook=monitor,
                           scenario=scenario)
    finally:
        monitor.close()
    growth = resource_growth(monitor.samples, int(math.ceil(baseline_s(spec.duration_s) / dt)))
    commands = command_accounting(result, plan)
    complete = result["ticks"] == n_ticks
    return {
        "sim_hours": result["ticks"] * dt / 3600.0,
        "wall_s": result["wall_s"],
        "rss_growth_mb": largest(growth, "rss_growth_mb"),
        "fd_growth": largest(growth, "fd_growth"),
        "commands_lost": commands["commands_lost"],
        "commands_double_applied": commands["commands_double_applied"],
        "energy_rel_diff_vs_offline": (rel_diff(result["energy_elec_J"], offline["energy_elec_J"])
                                       if complete else None),
        "faults_injected": result["faults_injected"],
        "faults_recovered": fault_recovery(result, plan),
        "rss_growth_mb_per_h": largest(growth, "rss_growth_mb_per_h"),
        "baseline_sim_h": baseline_s(spec.duration_s) / 3600.0,
        "resources": growth,
        "commands": commands,
        "energy_elec_J": result["energy_elec_J"],
        "offline_energy_elec_J": offline["energy_elec_J"],
        "frames_sent": result["frames_sent"], "frames_received": result["frames_received"],
        "frames_rejected": result["frames_rejected"],
        "frames_rejected_by_reason": result["frames_rejected_by_reason"],
        "faults": result["faults"],
        "hours": hours, "wind": wind, "controller": result["controller"], "seed": seed,
        "noise": noise, "plant": plant, "fault_profile": faults, "mode": "lockstep",
        "lockstep_timeout_s": lockstep_timeout_s, "speedup": result["speedup"],
        "wall_total_s": time.perf_counter() - t_start, "bus": result["bus"],
        "interrupted": result["interrupted"],
        "samples": monitor.samples,
    }

