"""`bench gusts`: E_elec / kw2 per wind class of mpc, rlmcmc and the oracle, with the share of the
oracle's gain over kw2 each takes, and the mpc's cost per control period (docs/learning.md,
"The causal MPC").

Wind classes (all held out: seeds < 1000, sensor noise on, noise seed 1): the paper's Dryden
(seeds 11, 12, ...) and Kaimal at turbulence intensity 0.15, 0.25 and 0.35 with means 6, 7, 8
and 9 m/s. share = (mean ratio - 1) / (oracle's mean ratio - 1), the part of the oracle's
headroom over kw2 a causal controller takes (undefined where the oracle gains < 0.1 %). The
ratios are of E_elec alone; the oracle maximises E_elec + the final kinetic energy (report.json
keeps ke_end_J per run), so on short winds, where the start-up's stored energy weighs, its E_elec
can fall below kw2's.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from controller.runtime import ControllerRuntime
from controller.specs import parse_controller
from learner.campaigns.gusts_figure import plot_classes
from learner.sim.evaluate import Case, evaluate
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams

MEANS_M_S = (6, 7, 8, 9)
KAIMAL_TI = (0.15, 0.25, 0.35)
CONTROLLERS = ("kw2", "rlmcmc", "mpc", "oracle")
MIN_ORACLE_GAIN = 1e-3  # below it the share is not reported
BUDGET_MS = 10.0  # one control period
COST_WIND = "kaimal:mean=7,ti=0.35,seed=1011"  # a training wind: cost only, not a score


def wind_classes(per_mean: int = 1) -> dict[str, list[str]]:
    """The held-out winds of each class: per_mean seeds per mean wind (Dryden: 4 x per_mean)."""
    classes = {"dryden": [f"dryden:seed={11 + i}" for i in range(len(MEANS_M_S) * per_mean)]}
    for c, ti in enumerate(KAIMAL_TI):
        classes[f"kaimal ti {ti:g}"] = [
            f"kaimal:mean={m},ti={ti:g},seed={100 * (c + 1) + 10 * j + m}"
            for j in range(per_mean) for m in MEANS_M_S]
    return classes


def controller_cost(spec: str, duration_s: float = 30.0) -> dict:
    """Wall time of ControllerRuntime.step (what the controller node runs) per control period,
    on COST_WIND's measurements under kw2: mean, p99 and max [ms], and the share over BUDGET_MS."""
    plant = PlantParams.from_knobs(noise=True)
    sc = Scenario(COST_WIND, duration_s, plant, seed=1)
    rec = sc.run("kw2", record=True)
    z = np.column_stack([rec.column(c) for c in ("z_u_w_m_s", "z_omega_rad_s", "i_l_a", "v_l_v")])
    rt = ControllerRuntime(parse_controller(spec).bind(plant, sc.u), plant)
    rt.step(z[0])  # compiled or loaded before timing
    rt.reset()
    wall = np.empty(len(z))
    for k in range(len(z)):
        t0 = time.perf_counter()
        rt.step(z[k])
        wall[k] = time.perf_counter() - t0
    ms = wall * 1e3
    return {"spec": spec, "periods": len(z), "mean_ms": float(ms.mean()),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "over_budget": float(np.mean(ms > BUDGET_MS)), "budget_ms": BUDGET_MS}


def _class_rows(classes: dict[str, list[str]], energies: dict) -> dict:
    rows = {}
    for name, winds in classes.items():
        ratios = {c: [energies[w][c] / energies[w]["kw2"] for w in winds]
                  for c in CONTROLLERS if c != "kw2"}
        o_gain = float(np.mean(ratios["oracle"])) - 1.0
        row = {}
        for c, r in ratios.items():
            mean = float(np.mean(r))
            row[c] = {"mean": mean, "min": float(np.min(r)),
                      "share_of_oracle_gain": ((mean - 1.0) / o_gain
                                               if o_gain > MIN_ORACLE_GAIN else None)}
        rows[name] = {"winds": winds, "controllers": row}
    return rows


def markdown(result: dict) -> str:
    """report.md: the table per wind class, the per-wind ratios and the mpc's cost."""
    names = [c for c in CONTROLLERS if c != "kw2"]
    lines = ["# Gusts: E_elec / kw2 per wind class", "",
             f"{result['duration_s']:g} s winds, sensor noise on (noise seed 1), seeds < 1000 "
             f"(held out); mpc = `{result['mpc']}`. share = the part of the oracle's gain over "
             "kw2 (class means) the controller takes.", "",
             "| wind class | " + " | ".join(f"{c} / kw2 mean (min)" for c in names)
             + " | " + " | ".join(f"{c} share" for c in names[:-1]) + " |",
             "|---|" + "---:|" * (2 * len(names) - 1)]
    for cls, row in result["classes"].items():
        cells = [f"{row['controllers'][c]['mean']:.4f} ({row['controllers'][c]['min']:.4f})"
                 for c in names]
        shares = [row["controllers"][c]["share_of_oracle_gain"] for c in names[:-1]]
        cells += ["-" if s is None else f"{100 * s:.0f} %" for s in shares]
        lines.append(f"| {cls} | " + " | ".join(cells) + " |")
    lines += ["", "Per wind, E_elec / kw2:", "", "| wind | " + " | ".join(names) + " |",
              "|---|" + "---:|" * len(names)]
    for w, e in result["energies"].items():
        lines.append(f"| {w} | " + " | ".join(f"{e[c] / e['kw2']:.4f}" for c in names) + " |")
    cost = result["cost"]
    lines += ["", f"mpc cost per control period (ControllerRuntime.step, {cost['periods']} "
              f"periods of {COST_WIND}): mean {cost['mean_ms']:.2f} ms, p99 {cost['p99_ms']:.2f} "
              f"ms, max {cost['max_ms']:.2f} ms; {100 * cost['over_budget']:.2f} % of periods over "
              f"the {cost['budget_ms']:g} ms budget.", "",
              f"Wall time {result['wall_s']:.0f} s.", ""]
    return "\n".join(lines)


def gusts(out: Path, duration_s: float = 600.0, per_mean: int = 1, mpc: str = "mpc",
          processes: int = 1, progress: bool = True, cost_s: float = 30.0) -> dict:
    """Run the campaign; write report.md, report.json and gusts.png into out; return the result."""
    t0 = time.perf_counter()
    parse_controller(mpc)
    classes = wind_classes(per_mean)
    winds = [w for ws in classes.values() for w in ws]
    specs = {"kw2": "kw2", "rlmcmc": "rlmcmc", "mpc": mpc, "oracle": "oracle"}
    cases = [Case(w, duration_s, specs[c], 1) for w in winds for c in CONTROLLERS]
    res = evaluate(cases, processes=processes, progress=progress, desc="gusts")
    energies: dict = {w: {} for w in winds}
    ke_end: dict = {w: {} for w in winds}
    for case, c, m in zip(cases, [c for _ in winds for c in CONTROLLERS], res):
        energies[case.wind][c] = m["energy_elec_J"]
        ke_end[case.wind][c] = m["ke_end_J"]
    result = {"duration_s": duration_s, "mpc": mpc, "noise_seed": 1,
              "classes": _class_rows(classes, energies), "energies": energies, "ke_end": ke_end,
              "cost": controller_cost(mpc, cost_s)}
    result["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "report.md").write_text(markdown(result))
    plot_classes(out / "gusts.png", result)
    return result
