"""What an identification needs from a log beyond the training windows of learner.logs.logwindows.

- :func:`window_signals`: the logged rotor speed and load current of every tick of a
  :class:`~learner.logs.logwindows.Window` (a window holds only its denoised wind and its start state).
- :func:`run_from_scenario`: the :class:`~learner.logs.logwindows.LoggedRun` a bench log of an offline
  run would give: the readings the plant node sends (U_w, omega_r and I_L as measured: true value
  + the seeded sensor noise, rounded to the bus resolution, docs/plant-model.md "Sensors"), every
  tick in PlantMode CONTROLLER, and the ``bench`` metadata of a bus run. The plant node measures
  with the same kernel and the same noise draws, so a lockstep bus log of that run holds the same
  numbers; tests use it to get a log in a second instead of a minute on the bus.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dbc.database import MODE_CONTROLLER
from learner.logs.logwindows import LoggedRun, Window
from learner.sim.simulator import RunResult, Scenario


def window_signals(run: LoggedRun, window: Window) -> tuple[np.ndarray, np.ndarray]:
    """(omega_r [rad/s], I_L [A]) logged at the start of each of the window's ticks.

    Ticks whose PlantMeasB (I_L) was lost hold the previous tick's current (the first ticks of
    the window, if they lack it, the first logged one; 0 if the window has none). The current is
    clipped at 0 like the window's start state. omega_r is as logged (NaN where absent).
    """
    a = window.start_tick - run.first_tick
    if a < 0 or a + window.n_ticks > run.n_ticks:
        raise ValueError(f"window at tick {window.start_tick} is not inside run {run.name}")
    omega = np.array(run.omega_rad_s[a:a + window.n_ticks], dtype=float)
    current = np.array(run.i_l_a[a:a + window.n_ticks], dtype=float)
    ok = np.isfinite(current)
    if not ok.any():
        return omega, np.zeros_like(current)
    if not ok.all():
        last = np.maximum.accumulate(np.where(ok, np.arange(current.size), -1))
        first = int(np.argmax(ok))
        current = current[np.where(last >= 0, last, first)]
    return omega, np.maximum(current, 0.0)


def run_from_scenario(scenario: Scenario, result: RunResult, knobs: str = "",
                      name: str = "offline.mcap", controller: str = "") -> LoggedRun:
    """The LoggedRun of ``scenario`` run with ``record=True`` (``result``), as its bench log reads.

    ``knobs``: the ``--plant`` text the scenario's plant was made from; it goes to the metadata
    only (as in a bus log), the caller keeps scenario.plant consistent with it.
    """
    trace = result.trace
    if trace is None:
        raise ValueError("run the scenario with record=True")
    plant = scenario.plant
    sd = plant.noise.i_l_a
    q = plant.quant.i_l_a
    i_true = result.column("i_l_a")
    i_meas = np.round((i_true + sd * scenario.draws[: scenario.n_ticks, 2]) / q) * q
    noise = "on" if plant.noise.u_w_m_s > 0 else "off"
    n = scenario.n_ticks
    meta = {"wind": getattr(scenario.wind, "spec", ""), "seed": str(scenario.seed),
            "controller": controller or str(result.metrics.get("controller", "")),
            "duration_s": str(scenario.duration_s), "plant": knobs, "noise": noise,
            "mode": "offline"}
    return LoggedRun(files=[Path(name)], metadata=meta, complete=True, first_tick=0,
                     u_w_m_s=result.column("z_u_w_m_s").copy(),
                     omega_rad_s=result.column("z_omega_rad_s").copy(), i_l_a=i_meas,
                     mode=np.full(n, MODE_CONTROLLER, dtype=np.int64),
                     faults=result.column("faults").astype(np.int64))
