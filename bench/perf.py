"""Benchmarks behind `bench perf`: compiled rollout speed against the same code uncompiled, and
how often the machine itself stalls a busy thread (what bounds realtime bench runs)."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

import numpy as np

from controller.policies import rbf_policy
from learner.mh.perf import mh_iterations_per_s
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams
from plant_emulator.winds.wind import parse_wind

ROLLOUT_S = 150.0


def _scenario(duration_s: float):
    return Scenario("step:10", duration_s, PlantParams(), seed=1)


def _policy():
    return rbf_policy(np.array([3.0, 3.0, 1.0, 5.0, 5.0, 1.0, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]))


def rollout_timings(runs: int = 25, controller=None) -> list[float]:
    """Wall times [s] of warm 150 s rollouts (the paper-RBF policy above, or ``controller``, a
    spec or policy; sensor noise on, plant step 1 ms)."""
    scenario = _scenario(ROLLOUT_S)
    policy = scenario.bind(controller) if controller is not None else _policy()
    scenario.run(policy)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        scenario.run(policy)
        times.append(time.perf_counter() - t0)
    return times


def uncompiled_rollout_s(sim_s: float = 1.5) -> float:
    """Seconds per 150 s rollout of the same code with NUMBA_DISABLE_JIT=1 (pure Python/numpy),
    measured on a shorter run in a subprocess and scaled linearly."""
    code = ("import time,bench.perf as p; s=p._scenario(%r); pol=p._policy(); t=time.perf_counter();"
            " s.run(pol); print(time.perf_counter()-t)" % sim_s)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True)
    return float(out.stdout.strip().splitlines()[-1]) * ROLLOUT_S / sim_s


def host_stalls(seconds: float = 3.0, threshold_s: float = 0.0005) -> dict:
    """How often this machine takes the CPU away from a busy thread: a tight loop reads the
    clock for ``seconds`` and counts the gaps between reads longer than ``threshold_s``.

    On a bare-metal idle machine gaps are rare and short; on a virtual machine whose host
    deschedules it they bound what a realtime run can reach (a gap longer than the 10 ms
    control period is a deadline miss whatever the bench does).
    """
    gaps = []
    clock = time.perf_counter
    last = t0 = clock()
    end = t0 + seconds
    while last < end:
        now = clock()
        if now - last > threshold_s:
            gaps.append(now - last)
        last = now
    g = np.array(gaps)
    span = last - t0
    return {
        "host_stalls_over_2ms_per_s": float(np.sum(g > 0.002) / span),
        "host_stalls_over_10ms_per_s": float(np.sum(g > 0.010) / span),
        "host_stall_max_ms": float(g.max() * 1e3) if g.size else 0.0,
        "host_stalled_fraction": float(g.sum() / span),
    }


def wind_sample_ms(specs: tuple[str, ...] = ("dryden:seed=3", "kaimal:mean=8,ti=0.25,seed=1"),
                   duration_s: float = 600.0) -> float:
    """The slowest of ``specs`` sampled for ``duration_s`` at the plant's 1 ms step [ms]."""
    worst = 0.0
    for spec in specs:
        wind = parse_wind(spec)
        start = time.perf_counter()
        wind.sample(duration_s, PlantParams().dt_plant_s)
        worst = max(worst, time.perf_counter() - start)
    return worst * 1e3


def collect() -> dict:
    """All figures of `bench perf --json`."""

    times = rollout_timings()
    median = statistics.median(times)
    shipped = rollout_timings(controller="rlmcmc")
    steps = ROLLOUT_S / PlantParams().dt_plant_s
    python_s = uncompiled_rollout_s()
    figures = {
        "rollout_ms_150s": median * 1e3,
        "rollout_ms_150s_min": min(times) * 1e3,
        "rollout_runs": len(times),
        "rollout_ms_150s_rlmcmc": statistics.median(shipped) * 1e3,
        "steps_per_s": steps / median,
        "python_rollout_ms_150s": python_s * 1e3,
        "python_steps_per_s": steps / python_s,
        "speedup_vs_python": python_s / median,
        **host_stalls(),
        "mh_iterations_per_s": mh_iterations_per_s(),
        "wind_sample_ms_600s": wind_sample_ms(),
    }
    return figures
