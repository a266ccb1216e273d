"""Evaluate controllers on many (wind, duration, seed) cases as independent jobs (learner/engine/engine.py:
forked processes by default, or Ray), with progress.

A case is (wind spec, duration_s, controller, noise seed); a controller is a spec string of docs/cli.md
(kw2, mppt1, mppt2, oracle, rlmcmc, rbf:PATH.json) or a theta (list/array) of the paper or rich
policy. Results are the metrics dicts of :meth:`learner.sim.simulator.Scenario.run`, in case order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.policies import rbf_policy
from learner.engine.engine import Engine, current
from learner.progress import progress_bar
from learner.sim.simulator import TRACE_COLUMNS, Scenario
from plant_emulator.params import PlantParams

KEYS = ("energy_star_J", "energy_aero_J", "energy_elec_J", "efficiency_aero", "efficiency_elec",
        "energy_error_J", "ke_end_J", "max_current_A", "max_voltage_V", "max_omega_rad_s",
        "faults")


@dataclass(frozen=True)
class Case:
    wind: str
    duration_s: float
    controller: object   # spec string or theta tuple
    seed: int = 1
    noise: bool = True
    record: bool = False


def _policy(controller, plant):
    if isinstance(controller, str):
        return controller

    return rbf_policy(np.asarray(controller, dtype=float), plant)


_SCEN_CACHE: dict = {}


def run_case(case: Case):
    key = (case.wind, case.duration_s, case.seed, case.noise)
    sc = _SCEN_CACHE.get(key)
    if sc is None:
        sc = Scenario(case.wind, case.duration_s, PlantParams.from_knobs(noise=case.noise),
                      seed=case.seed)
        _SCEN_CACHE.clear()
        _SCEN_CACHE[key] = sc
    res = sc.run(_policy(case.controller, sc.plant), record=case.record)
    m = {k: res.metrics[k] for k in KEYS if k in res.metrics}
    m["controller"] = res.metrics.get("controller")
    if case.record:
        m["trace"] = {c: res.trace[:, i].copy() for i, c in enumerate(TRACE_COLUMNS)}
    return m


def _run_cases(_shared: None, cases: list[Case]) -> list[dict]:
    """One job: a run of adjacent cases (they share the worker's scenario cache)."""
    return [run_case(c) for c in cases]


def evaluate(cases: list[Case], processes: int | None = None, progress: bool = True,
             desc: str = "evaluate", engine: Engine | None = None) -> list[dict]:
    """Run every case, in jobs of adjacent cases on ``engine`` (default
    :func:`learner.engine.engine.current`, a local pool of ``processes`` workers); results in case
    order. Cases sharing a wind and seed should be adjacent (a scenario cache per worker)."""
    engine = engine or current(processes)
    chunk = max(1, len(cases) // (engine.slots() * 8))
    jobs = [cases[k:k + chunk] for k in range(0, len(cases), chunk)]
    bar = None
    if progress:
        bar = progress_bar(total=len(cases), desc=desc, unit="run", mininterval=0.5)
    out: list = [None] * len(jobs)
    try:
        for k, metrics in engine.run(_run_cases, jobs, poll=None if bar is None else bar.refresh):
            out[k] = metrics
            if bar is not None:
                bar.update(len(metrics))
        return [m for job in out for m in job]
    finally:
        if bar is not None:
            bar.close()
