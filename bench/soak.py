"""`bench soak`: a long lockstep run on the bus that looks for leaks and lost or doubled commands.

:func:`soak` (here) runs one :func:`bench.orchestration.runner.run_bench` over ``hours`` of
simulated time, with the plant's tick hook feeding a progress bar and a resource sampler,
compares its energy with the offline simulator, and returns the ``--json`` object of
docs/cli.md (bench/soak_report.py writes the files). Decisions, where docs/cli.md leaves them open:

Run
    Lockstep only (realtime would measure the wall clock, not leaks). Defaults: wind
    ``dryden:seed=1`` (the paper's realistic wind) generated for the whole run, controller
    ``rlmcmc``, sensor noise on, noise seed 1, the bus of dbc/bus.py (``virtual`` with thread
    nodes here; SocketCAN or a real adapter with node processes). A C node spec (``c:kw2``,
    ``c:rlmcmc``, ``c:rbf:FILE``, docs/c-controller.md) runs on SocketCAN with node processes
    only (on thread nodes: its one-line refusal); its offline reference is the Python policy it
    runs (:func:`offline_controller`). ``wall_s`` is the bus run's wall
    time [s], ``wall_total_s`` the whole command's. The offline reference (``Scenario.run``, no
    faults) runs first, on the same Scenario the thread nodes then use: the wind is sampled once
    and one copy of it is alive (node processes each sample their own).

Resources
    Sampled in simulated time by the tick hook, every ``min(60 s, run / 100)`` simulated and at the
    last tick: per node process, VmRSS of /proc/PID/status [MiB, reported as ``_mb``] and the
    entries of /proc/PID/fd. With thread nodes every node is this one process (node ``bench``). With
    processes: this process (``supervisor``: fault injector, tick watcher) and each child ``python
    -m bench.orchestration.child --node ROLE`` (the recorder's: ``python -m
    bench.orchestration.recorder_child --node recorder``), as ``ROLE:PID``, and the C node (its
    built program, ``controller:PID``); a restarted controller is a new series. Growth = last sample
    - baseline sample, per node alive at the baseline and to the end (its last sample or the one
    before: the C node ends when the plant reports DONE); ``rss_growth_mb`` and ``fd_growth`` are
    the largest over nodes. Baseline: the first sample at or after ``min(1 h, max(10 % of the run,
    run - 1 h))``, i.e. hour 1 for runs of 2 h or more (docs/cli.md), the last hour for runs of 1.1
    to 2 h, and after the first 10 % (warm-up) for shorter runs; ``rss_growth_mb_per_h`` scales the
    growth to one hour for comparing short and long runs.

Commands (lockstep: every tick is stepped once, by the command answering it or by a timeout)
    ``commands_lost``: timed-out ticks while a controller was alive, i.e. every tick of the
    plant's ``timeout_spans`` except the spans that begin during a controller outage of the fault
    plan (from a kill's tick to its restart's tick); an excused span ends when the restarted
    controller's commands are applied again (``takeover_ticks_max`` after the restart). Lost
    ticks within 5 ticks of a flood are also counted in ``lost_after_floods``: 2 or more foreign
    frames with valid CRCs resynchronise the plant's alive-counter check (dbc/codec.py), so
    the genuine controller's next command fails as bad_counter and its tick times out.
    ``commands_double_applied``: commands applied to a tick other than the one they answer
    (applied - applied_ticks), ticks stepped twice (applied_ticks + timeouts - ticks), and
    commands applied beyond what the controllers sent (applied - controller steps: an injected,
    replayed or flooded frame was applied; only when every controller reported, which a SIGKILLed
    controller process cannot).

Faults (``--faults``)
    ``none``; ``standard``: the run is cut into equal cycles of 5 to 10 simulated minutes (one cycle
    if it is shorter) and every cycle injects, at fixed fractions of it, CRC-corrupted commands,
    7-byte commands, unknown IDs, out-of-range commands, replayed commands, corrupted measurements,
    a burst of 20 foreign commands with valid CRCs (flood), a theta block with a wrong CRC-32, then
    kills the controller and restarts it 1 s (simulated) later. ``faults_recovered``: kills after
    which the plant entered its safe law and left it again on the restarted controller's commands;
    injected frames counted as rejected by the node they target, under the reasons they must fail
    with (replay and flood: bad_counter or stale_tick; on SocketCAN, unknown IDs never pass the
    nodes' kernel receive filters and count as rejected); theta blocks rejected. With node processes
    a SIGKILLed controller's counters die with it: its rejects are missing from
    ``bad_frames_rejected`` and ``commands_sent`` is None.

Bounds of ``--hours``
    Memory grows with the run by design: the wind is sampled at 1 ms for the whole run (28.8 MB
    per simulated hour, and its generation's temporaries, which the allocator keeps), plus the
    noise draws (11.5 MB/h); measured here, one scenario raises the peak RSS by about 190 MB per
    simulated hour. (The plant node kept one latency per tick, 12 MB/h of ``rss_growth_mb``,
    until the soak found it; latencies are now a fixed-size histogram.)
    :data:`plant_emulator.params.RUN_MB_PER_SIM_HOUR` = 200 per scenario copy (one with threads,
    three with processes); :func:`validate` refuses a run that does not fit in
    80 % of MemAvailable (about 95 simulated hours on 24 GiB with threads). Wall time: about
    80 s per simulated hour on the virtual bus here (45x real time), plus about 6 s per fault
    cycle (a controller kill costs 10 lockstep timeouts and the safe law's short waits until the
    restart, a flood one lost tick's timeout, and the injector is one more listener on the bus).
"""

from __future__ import annotations

import math
import time

from bench.orchestration.nodes import run_scenario
from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from bench.soak_faults import command_accounting, fault_plan, fault_recovery
from bench.soak_resources import TickMonitor, baseline_s, largest, resource_growth
from controller.specs import C_PREFIX, c_inner_spec, parse_controller
from dbc.errors import SpecError
from dbc.protocol import LOCKSTEP_TIMEOUT_S
from plant_emulator.params import RUN_MB_PER_SIM_HOUR, PlantParams, check_memory
from plant_emulator.wind import parse_wind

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
        "energy_rel_diff_vs_offline": (result["energy_elec_J"] / offline["energy_elec_J"] - 1.0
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

