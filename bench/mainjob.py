"""The README's main job (`bench main`, `make run`): controllers on the bus and offline, a report.

On the CAN bus (resolved like `bench run`: vcan0 when present, else python-can's `virtual`), in
lockstep, the learned controller (rlmcmc, or kw2 while no theta is shipped) and the paper's MPPT
(mppt1) each run the paper's realistic Dryden wind with an MCAP log; kw2 and the oracle run
offline as yardsticks. :func:`main_job` writes summary.md, summary.json, response.png (drawn from
the MCAP logs) and the logs into its folder and returns the summary table for the command to print.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.orchestration.nodes import run_scenario
from bench.orchestration.probe import probe_bus
from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from controller.thetas import shipped_theta_path
from dbc.bus import resolve_bus
from dbc.errors import SpecError
from dbc.mcap_reader import read_decoded
from dbc.ticks import unwrap_sequence
from learner.progress import progress_bar
from learner.sim.scores import vs_oracle
from plant_emulator.params import LAMBDA_STAR, PlantParams, p_star_w
from plant_emulator.ratios import rel_diff


@dataclass(frozen=True)
class MainReport:
    """What `bench main` prints: the summary table, the bus-vs-offline line, the files written."""

    table: str
    fidelity: str
    summary_md: Path
    summary_json: Path
    png: Path
    logs: dict[str, list[str]]


def _shown(rel: float | None) -> str:
    return "n/a (the offline energy is 0 J)" if rel is None else f"{rel:+.1e}"


def learned_controller() -> str:
    """rlmcmc when a trained theta is shipped, else kw2."""
    try:
        shipped_theta_path()
    except SpecError:
        return "kw2"
    return "rlmcmc"


def summary_table(rows: dict[str, dict]) -> str:
    """Markdown table; "vs oracle" with the KE term (learner.sim.scores.vs_oracle: E_elec + KE_end
    over the oracle's) when the oracle ran."""
    oracle = rows.get("oracle (offline)")
    lines = ["| controller | E_elec [J] | eff_aero | eff_elec | vs oracle | frames sent/rejected "
             "| timeouts | wall [s] |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, m in rows.items():
        ratio = ""
        if oracle:
            ratio = f"{vs_oracle(m, oracle, with_ke=True):.4f}"
        frames = (f"{m['frames_sent']}/{m['frames_rejected']}" if "frames_sent" in m else "-")
        lines.append(f"| {name} | {m['energy_elec_J']:.0f} | {m['efficiency_aero']:.4f} | "
                     f"{m['efficiency_elec']:.4f} | {ratio} | {frames} | "
                     f"{m.get('command_timeouts', '-')} | {m.get('wall_s', 0.0):.1f} |")
    return "\n".join(lines)


def sim_time_s(tick16: list[int], dt_s: float) -> np.ndarray:
    """Simulated time [s] from the measurement frames' 16-bit tick counters, unwrapped."""
    return unwrap_sequence(tick16) * dt_s


def plot_logs(logs: dict[str, list[str]], wind: str, path: Path) -> Path:
    """Measured power, rotor speed and load current of each bus run, read back from its MCAP."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plant = PlantParams()
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for i, (name, files) in enumerate(logs.items()):
        a = [m for _, m in read_decoded(files, "PlantMeasA")]
        b = [m for _, m in read_decoded(files, "PlantMeasB")]
        ta = sim_time_s([m["MeasA_Tick16"] for m in a], plant.dt_control_s)
        tb = sim_time_s([m["MeasB_Tick16"] for m in b], plant.dt_control_s)
        if i == 0:
            raw = np.array([m["U_w"] for m in a])
            box = np.ones(100)
            u = np.convolve(raw, box, mode="same") / np.convolve(np.ones_like(raw), box, mode="same")
            axes[0].plot(ta, p_star_w(u, plant), "k--",
                         lw=0.8, label="P* of measured U_w (1 s mean)")
            axes[1].plot(ta, LAMBDA_STAR * u / plant.r_r_m, "k--", lw=0.8, label="omega*")
        p_el = np.array([m["I_L"] * m["V_L"] for m in b])
        axes[0].plot(tb, p_el, lw=0.8, label=f"{name}: V_L I_L")
        axes[1].plot(ta, [m["Omega_r"] for m in a], lw=0.8, label=name)
        axes[2].plot(tb, [m["I_L"] for m in b], lw=0.8, label=name)
    axes[0].set_ylabel("power [W]")
    axes[1].set_ylabel("omega_r [rad/s]")
    axes[2].set_ylabel("I_L [A]")
    axes[2].set_xlabel("simulated time [s] (from the frames' tick counters)")
    axes[0].set_title(f"{wind}: measurements as logged on the bus (MCAP)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main_files() -> tuple[str, ...]:
    """The files :func:`main_job` writes into its folder."""
    return ("summary.md", "summary.json", "response.png",
            *(f"{c}.mcap" for c in (learned_controller(), "mppt1")))


def main_job(out: Path, wind: str, duration_s: float, seed: int) -> MainReport:
    """The runs (a progress bar on stderr, and the bus's notice line if it has one), the files.

    Every input is checked (the scenario built, the bus opened and closed once) before ``out``
    is created. An interrupted bus run (Ctrl-C, SIGTERM) ends the job: KeyboardInterrupt, with
    that run's log finished."""
    bus = resolve_bus()
    scenario = run_scenario(BenchSpec(wind, "kw2", duration_s, seed=seed))
    probe_bus(bus)
    out.mkdir(parents=True, exist_ok=True)
    if bus.notice:
        print(bus.notice, file=sys.stderr)
    on_bus = [learned_controller(), "mppt1"]
    rows: dict[str, dict] = {}
    logs: dict[str, list[str]] = {}
    steps = [(c, "bus") for c in on_bus] + [("kw2", "offline"), ("oracle", "offline")]
    for controller, where in progress_bar(steps, desc="runs", unit="run"):
        if where == "bus":
            spec = BenchSpec(wind, controller, duration_s, seed=seed)
            m = run_bench(spec, bus, log=str(out / f"{controller}.mcap"), scenario=scenario)
            if m["interrupted"]:
                raise KeyboardInterrupt
            offline = scenario.run(controller).metrics
            m["offline_energy_elec_rel_diff"] = rel_diff(m["energy_elec_J"],
                                                         offline["energy_elec_J"])
            logs[controller] = m["log"]
        else:
            m = scenario.run(controller).metrics
        rows[f"{controller} ({where})"] = m
    table = summary_table(rows)
    png = plot_logs(logs, wind, out / "response.png")
    keep = {k: {kk: vv for kk, vv in v.items() if kk != "nodes"} for k, v in rows.items()}
    (out / "summary.json").write_text(json.dumps(
        {"wind": wind, "duration_s": duration_s, "seed": seed,
         "bus": bus.as_json(), "runs": keep}, indent=2, default=float, allow_nan=False))
    fidelity = "; ".join(f"{c}: bus vs offline E_elec "
                         + _shown(rows[f"{c} (bus)"]["offline_energy_elec_rel_diff"])
                         for c in on_bus)
    (out / "summary.md").write_text(
        f"# {wind}, {duration_s:g} s, noise seed {seed}, bus {bus.describe()}\n\n"
        f"{table}\n\n{fidelity}\n\n![response](response.png)\n")
    return MainReport(table, fidelity, out / "summary.md", out / "summary.json", png, logs)
