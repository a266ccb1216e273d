"""The per-tick wind [m/s] and electrical power [W] the method of bins averages, from two sources.

:func:`log_runs` reads bench logs (learner.logs.logwindows: rotated parts grouped, ticks of
simulated time, bulk column reads): the anemometer PlantMeasA.U_w and PlantMeasB V_L * I_L,
NaN on ticks that lack either reading or where the plant is not run by the controller or its
own protection (INIT, SAFE_LAW, DONE, STOPPED). SpecError for a missing or non-MCAP file, a log
without PlantMeasA or PlantStatus frames, or one without PlantMeasB frames.
:func:`sweep_runs` simulates the offline sweep of `bench powercurve --controller`: NTM winds
``iec:ntm,class=C,v_hub=V,seed=S`` at SWEEP_SPEEDS, RUN_S each, seeds 1..k (evaluation seeds),
sensor noise on and seeded like the wind, on a job engine (learner.engine.engine); each run
gives the simulated anemometer z_u_w_m_s, p_elec_w and the true wind u_w_m_s of its trace."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.specs import parse_controller
from dbc.database import MODE_CONTROLLER, MODE_PROTECTION
from dbc.errors import SpecError
from learner.engine.engine import LocalPool
from learner.logs.logwindows import DT_TICK_S, group_logs, read_run
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams, check_duration
from plant_emulator.winds.iec_wind import CLASSES, V_HUB_MAX_SHARE

SWEEP_SPEEDS = tuple(3.0 + 0.5 * k for k in range(25))  # NTM hub winds 3 .. 15 m/s [m/s]
RUN_S = 600.0                                          # simulated seconds per sweep run
DEFAULT_HOURS = len(SWEEP_SPEEDS) * 3 * RUN_S / 3600.0   # three seeds per speed: 12.5 h


@dataclass
class Run:
    """One run's ticks (every dt_s [s]): anemometer [m/s], electrical power [W], the true wind
    [m/s] where known (offline), and where it came from."""

    name: str
    u_m_s: np.ndarray
    p_w: np.ndarray
    dt_s: float = DT_TICK_S
    u_true_m_s: np.ndarray | None = None

    @property
    def wind_m_s(self) -> np.ndarray:
        """The wind the rotor saw where known (offline), else the anemometer's readings."""
        return self.u_m_s if self.u_true_m_s is None else self.u_true_m_s


def log_runs(paths: list[str | Path]) -> list[Run]:
    """The runs of the given bench logs (module docstring)."""
    if not paths:
        raise SpecError("no log given")
    runs = []
    for files in group_logs(paths):
        run = read_run(files)
        if run.v_l_v is None or not np.isfinite(run.v_l_v).any():
            raise SpecError(f"log {files[0]}: no decoded PlantMeasB frames (no V_L, I_L: no "
                            "electrical power)")
        ok = (run.mode == MODE_CONTROLLER) | (run.mode == MODE_PROTECTION)
        u = np.where(ok & np.isfinite(run.u_w_m_s), run.u_w_m_s, np.nan)
        p = np.where(ok, run.v_l_v * run.i_l_a, np.nan)
        runs.append(Run(str(files[0]), u, np.where(np.isfinite(p), p, np.nan)))
    return runs


def sweep_winds(wind_class: str, hours: float) -> list[tuple[str, int]]:
    """(wind spec, seed) of every sweep run: seeds 1..k per speed, k = round(hours / (speeds x
    RUN_S)) and at least 1; speeds above the class's V_ref / 2 are left out."""
    if wind_class not in CLASSES:
        raise SpecError(f"unknown class {wind_class!r} (classes: {', '.join(CLASSES)})")
    hours = check_duration(hours * 3600.0, "`hours`") / 3600.0  # finite, > 0
    top = V_HUB_MAX_SHARE * CLASSES[wind_class][0]
    speeds = [v for v in SWEEP_SPEEDS if v <= top]
    seeds = max(1, round(hours * 3600.0 / (len(speeds) * RUN_S)))
    return [(f"iec:ntm,class={wind_class},v_hub={v:g},seed={s}", s)
            for s in range(1, seeds + 1) for v in speeds]


def simulate_run(controller: str, wind: str, seed: int, plant: PlantParams | None = None,
                 duration_s: float = RUN_S) -> Run:
    """One offline run's Run: the trace's anemometer, electrical power and true wind."""
    plant = plant or PlantParams()
    result = Scenario(wind, duration_s, plant, seed=seed).run(controller, record=True)
    f32 = np.float32  # 60 000 ticks a run: halves what workers send back
    return Run(wind, result.column("z_u_w_m_s").astype(f32), result.column("p_elec_w").astype(f32),
               plant.dt_control_s, result.column("u_w_m_s").astype(f32))


def _sweep_job(shared: tuple[str, PlantParams], item: tuple[str, int]) -> Run:
    return simulate_run(shared[0], item[0], item[1], shared[1])


def sweep_runs(controller: str, wind_class: str = "II", hours: float = DEFAULT_HOURS,
               plant: PlantParams | None = None, processes: int = 1, poll=None) -> list[Run]:
    """The sweep's runs in (seed, speed) order (module docstring); ``poll`` after each run."""
    items = sweep_winds(wind_class, hours)
    plant = plant or PlantParams()
    parse_controller(controller)  # a bad spec: one line before any work
    out: list[Run | None] = [None] * len(items)
    for index, run in LocalPool(processes).run(_sweep_job, items, (controller, plant)):
        out[index] = run
        if poll is not None:
            poll()
    return [r for r in out if r is not None]


def sweep_hours(runs: list[Run]) -> float:
    """Simulated hours of the runs."""
    return math.fsum(r.u_m_s.size * r.dt_s for r in runs) / 3600.0
