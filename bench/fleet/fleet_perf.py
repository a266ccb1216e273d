"""`bench fleet perf`: what the engines cost, measured (docs/fleet.md "Measured").

1. A sweep of 4 controllers (kw2, rlmcmc, mppt1, mppt2) x ``winds`` Dryden winds (seeds 1 ..) x
   5 sensor-noise seeds, ``duration_s`` each (200 rollouts of 150 s by default), on an embedded
   Ray of 1 CPU and then of 2 (learner/campaigns/sweep.py, each into a fresh folder), and on the local
   pool of 1 and 2 processes, ``repeats`` times each (a shared machine's other jobs come and go:
   the speed-ups are taken from the fastest run of each, and from the medians). Ray's start-up
   (``ray.init``) and its workers' warm-up (their first job: imports and the numba kernels from
   the disk cache) are timed apart from the sweeps.
2. Ray's cost per job: NOOP_JOBS jobs that do nothing, through the engine with its 2 slots
   (throughput), and ROUND_TRIPS jobs one at a time (latency).
3. The Ray servers' listening addresses while it runs (``ss -tlnp``).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import time
from pathlib import Path

import ray

from learner.campaigns.sweep import Grid, sweep
from learner.engine.engine import Engine, LocalPool
from learner.engine.engine_ray import RayEngine
from learner.sim.simulator import Scenario

NOOP_JOBS = 400
ROUND_TRIPS = 50
CONTROLLERS = ["kw2", "rlmcmc", "mppt1", "mppt2"]
NOISE_SEEDS = [1, 2, 3, 4, 5]


def _noop(_shared: None, item: int) -> int:
    return item


def _warm(_shared: None, _item: int) -> int:
    """A worker's first job: the project's imports and a short rollout (kernels from the cache)."""
    Scenario("step:8", 20.0).run("rlmcmc")
    return os.getpid()


def grid(winds: int, duration_s: float) -> Grid:
    return Grid(CONTROLLERS, [f"dryden:seed={s}" for s in range(1, winds + 1)], NOISE_SEEDS,
                [""], duration_s)


def _sweeps(g: Grid, out: Path, engine: Engine, repeats: int) -> dict:
    """``repeats`` sweeps of ``g``, each into a fresh ``out``: the last one's counts, with
    ``walls_s`` (every run's wall), ``wall_s`` (the fastest) and ``wall_median_s``."""
    walls = []
    for _ in range(repeats):
        shutil.rmtree(out, ignore_errors=True)
        run = sweep(g, out, engine)
        walls.append(run["wall_s"])
    return dict(run, walls_s=walls, wall_s=min(walls), wall_median_s=statistics.median(walls))


def ray_listeners() -> list[str]:
    """Local addresses of the TCP listeners of Ray's processes (empty without ``ss``)."""
    if shutil.which("ss") is None:
        return []
    lines = subprocess.run(["ss", "-Htlnp"], capture_output=True, text=True).stdout.splitlines()
    return sorted(ln.split()[3] for ln in lines
                  if any(n in ln for n in ('"raylet"', '"gcs_server"', '"ray::')))


def measure(out: Path, winds: int = 10, duration_s: float = 150.0, repeats: int = 3) -> dict:
    """Everything of the module docstring; writes DIR/perf.json and returns it."""
    out.mkdir(parents=True, exist_ok=True)
    g = grid(winds, duration_s)
    result: dict = {"rollouts": len(g.rows()), "duration_s": duration_s, "jobs": winds * 5,
                    "cpus": os.cpu_count(), "load_before": os.getloadavg(), "ray": {},
                    "local": {}}
    for cpus in (1, 2):
        if ray.is_initialized():
            raise RuntimeError("bench fleet perf starts its own Ray; one runs in this process")
        t0 = time.perf_counter()
        engine = RayEngine(num_cpus=cpus)
        engine.start()
        try:
            started = time.perf_counter() - t0
            t0 = time.perf_counter()
            pids = {pid for _, pid in engine.run(_warm, range(cpus))}
            warm = time.perf_counter() - t0
            run = _sweeps(g, out / f"ray-{cpus}", engine, repeats)
            entry = {"start_s": started, "warm_s": warm, "warm_workers": len(pids), **run}
            if cpus == 2:
                t0 = time.perf_counter()
                assert len(list(engine.run(_noop, range(NOOP_JOBS)))) == NOOP_JOBS
                entry["noop_job_s"] = (time.perf_counter() - t0) / NOOP_JOBS
                t0 = time.perf_counter()
                for k in range(ROUND_TRIPS):
                    list(engine.run(_noop, [k]))
                entry["round_trip_s"] = (time.perf_counter() - t0) / ROUND_TRIPS
                entry["listeners"] = ray_listeners()
            result["ray"][cpus] = entry
        finally:
            engine.close()
    for processes in (1, 2):
        result["local"][processes] = _sweeps(g, out / f"local-{processes}", LocalPool(processes),
                                             repeats)
    r1, r2 = result["ray"][1], result["ray"][2]
    result["speedup_ray_2_vs_1"] = r1["wall_s"] / r2["wall_s"]
    result["speedup_ray_2_vs_1_median"] = r1["wall_median_s"] / r2["wall_median_s"]
    result["speedup_local_2_vs_1"] = result["local"][1]["wall_s"] / result["local"][2]["wall_s"]
    result["rollout_s"] = result["local"][1]["task_s"] / result["local"][1]["ran"]
    result["overhead_per_job_s_ray_1"] = (r1["wall_s"] - r1["task_s"]) / r1["jobs"]
    result["load_after"] = os.getloadavg()
    (out / "perf.json").write_text(json.dumps(result, indent=1) + "\n")
    return result
