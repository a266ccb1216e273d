"""Matplotlib figures (PNG) of runs: the paper's kind of time response and comparisons."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from learner.sim.simulator import RunResult  # noqa: E402
from plant_emulator.params import LAMBDA_STAR, PlantParams, p_star_w  # noqa: E402


def time_response(runs: dict[str, RunResult], plant: PlantParams, path: str | Path,
                  title: str = "") -> Path:
    """Four panels: power vs nominal, omega vs omega*, V_L and I_L, R_L; one line per run."""
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    first = next(iter(runs.values()))
    t = first.column("t_s")
    u = first.column("u_w_m_s")
    axes[0].plot(t, p_star_w(u, plant), "k--", lw=1, label="P* (nominal)")
    axes[1].plot(t, LAMBDA_STAR * u / plant.r_r_m, "k--", lw=1, label="omega* = lambda* U / r")
    for name, run in runs.items():
        t = run.column("t_s")
        axes[0].plot(t, run.column("p_aero_w"), lw=1, label=f"{name} P_aero")
        axes[1].plot(t, run.column("omega_rad_s"), lw=1, label=name)
        line, = axes[2].plot(t, run.column("i_l_a"), lw=1, label=f"{name} I_L [A]")
        axes[2].plot(t, run.column("v_l_v"), lw=1, ls=":", color=line.get_color(),
                     label=f"{name} V_L [V]")
        i = run.column("i_l_a")
        r_l = np.where(i > 1e-3, run.column("v_l_v") / np.maximum(i, 1e-3), np.nan)
        axes[3].plot(t, r_l, lw=1, label=name)
    axes[0].set_ylabel("power [W]")
    axes[1].set_ylabel("omega_r [rad/s]")
    axes[2].set_ylabel("I_L [A], V_L [V]")
    axes[3].set_ylabel("R_L [ohm]")
    axes[3].set_yscale("log")
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best", ncol=2)
    axes[0].set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
