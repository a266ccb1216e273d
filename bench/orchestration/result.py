"""One bus run under a given supervisor (:func:`supervise`) and its ``bench run --json`` object
(:func:`bench_result`, docs/cli.md).

Light on purpose: with node processes (processes.py) the supervising process imports only this,
processes.py and dbc, never the plant or controller code its node processes load.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

from bench import __version__
from bench.orchestration.probe import probe_bus
from bench.orchestration.spec import BenchSpec, Fault
from dbc.bus import BusConfig
from dbc.errors import SpecError
from plant_emulator.faults import parse_faults


def supervise(supervisor: type, spec: BenchSpec, bus: BusConfig, faults: list[Fault] | None = None,
              log: str | None = None, tick_hook: Callable[[int], None] | None = None,
              scenario=None) -> dict:
    """One bus run with ``supervisor`` (ThreadSupervisor or ProcessSupervisor); returns the
    --json object (metrics of `bench simulate` + bus figures). The arguments are run_bench's
    (bench/orchestration/runner.py)."""
    threads = supervisor.threads
    metadata = {"wind": spec.wind, "seed": spec.seed, "controller": spec.controller,
                "project_version": __version__,
                "duration_s": spec.duration_s, "plant": spec.plant, "noise": spec.noise,
                "mode": spec.mode, "bus": bus.describe()}
    if spec.plant_faults:  # the recorder's /faults channel (bench/recorder/fault_channel.py)
        dt = spec.plant_params().dt_control_s
        metadata["plant_faults"] = [f.plan(dt) for f in parse_faults(spec.plant_faults,
                                                                     spec.duration_s)]
    t0 = time.perf_counter()
    probe_bus(bus)  # a bus that does not open: one line, before any node starts
    sup = supervisor(spec, bus, log, metadata, tick_hook, scenario)
    plant_rep, others, interrupted = sup.run(list(faults or ()))
    wall_total = time.perf_counter() - t0
    if "metrics" not in plant_rep:
        if "spec_error" in plant_rep:  # bad input found by the plant (protocol.failure_report)
            raise SpecError(plant_rep["spec_error"])
        if interrupted:  # stopped before the plant ran: nothing measured
            raise KeyboardInterrupt
        raise RuntimeError(f"the plant node failed: {plant_rep.get('error', 'no report')}")
    bus_json = dict(bus.as_json(), nodes="threads" if threads else "processes",
                    **({"cpu": sup.cpu} if threads else {}))
    return bench_result(spec, plant_rep, others, wall_total, bus_json, interrupted)


def bench_result(spec: BenchSpec, plant_rep: dict, others: list[dict], wall_total: float,
                 bus_json: dict, interrupted: bool) -> dict:
    """The --json object from the plant's report and the other nodes' (and supervisor's)."""
    counted = [plant_rep] + [r for r in others if r.get("role") not in ("injector", "recorder")]
    by_reason: Counter[str] = Counter()
    for r in counted:
        by_reason.update(r.get("frames_rejected_by_reason", {}))
    ctrl = [r for r in others if r.get("role") == "controller"]
    injected: Counter[str] = Counter()
    for r in others:
        injected.update(r.get("injected", {}))
    out = dict(plant_rep["metrics"])
    out.update({
        "wind": spec.wind, "seed": spec.seed, "noise": spec.noise,
        "controller": (ctrl[0].get("policy") if ctrl else spec.controller),
        "mode": spec.mode,
        "frames_sent": sum(r.get("frames_sent", 0) for r in counted),
        "frames_received": sum(r.get("frames_received", 0) for r in counted),
        "frames_recorded": sum(r.get("frames_received", 0) for r in others
                               if r.get("role") == "recorder"),
        "frames_rejected": sum(by_reason.values()),
        "frames_rejected_by_reason": {k: v for k, v in sorted(by_reason.items())},
        "command_timeouts": plant_rep["command_timeouts"],
        "deadline_misses": plant_rep["deadline_misses"],
        "latency_ms": plant_rep["latency_ms"],
        "wake_late_ms": plant_rep["wake_late_ms"],
        "overruns": plant_rep["overruns"],
        "ticks": plant_rep["ticks"],
        "commands_applied": plant_rep["commands_applied"],
        "applied_ticks": plant_rep["applied_ticks"],
        "controller_steps": sum(r.get("steps", 0) for r in ctrl),
        "safe_law_ticks": plant_rep["safe_law_ticks"],
        "safe_law_entries": plant_rep["safe_law_entries"],
        "first_safe_tick": plant_rep["first_safe_tick"],
        "param_version": ctrl[-1].get("param_version") if ctrl else None,
        "faults_injected": dict(injected),
        "log": next((r.get("files") for r in others if r.get("role") == "recorder"), None),
        "wall_s": plant_rep["run_wall_s"],
        "wall_total_s": wall_total,
        "speedup": (plant_rep["ticks"] * spec.plant_params().dt_control_s / plant_rep["run_wall_s"]
                    if plant_rep["run_wall_s"] else None),
        "bus": bus_json,
        "interrupted": interrupted,
        **({"plant_faults": plant_rep["plant_faults"]} if "plant_faults" in plant_rep else {}),
        "nodes": [plant_rep | {"metrics": None}] + others,
    })
    return out
