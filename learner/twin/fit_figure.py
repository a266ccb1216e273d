"""The twin's fit figure: logged against simulated rotor speed on a few windows
(learner.twin.identify's check by eye; docs/learning.md "Identifying the twin")."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from learner.logs.logwindows import DT_TICK_S, LoggedRun, Window
from learner.twin.fit_data import SEGMENT_S, fit_data, simulate, stretches
from learner.twin.twin import KNOBS, Twin
from plant_emulator.params import PlantParams


def fit_figure(twin: Twin, runs: list[LoggedRun], windows: list[Window],
               path: str | Path | None = None, n_windows: int = 3, segment_s: float | None = None,
               base: PlantParams | None = None) -> bytes:
    """PNG: logged vs twin omega_r (and the nominal plant's, dashed) on ``n_windows`` windows
    spread over ``windows``, each simulated as in the fit (segments restarted from their best
    start speed; the segments the fit leaves out shaded); written to ``path`` when given.
    Returns the PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    segment_s = segment_s or float(twin.fit.get("segment_s", SEGMENT_S))
    pick = np.unique(np.linspace(0, len(windows) - 1, min(n_windows, len(windows)))
                     .round().astype(int))
    chosen = [windows[k] for k in pick]
    data = fit_data(runs, chosen, segment_s, base, twin.knobs["tsr_scale"])
    sim_twin, r_twin, _ = simulate(data, twin.plant_params(base))
    sim_nom, r_nom, _ = simulate(data, base or PlantParams())
    fig, axes = plt.subplots(len(chosen), 1, figsize=(10, 2.6 * len(chosen) + 0.6), squeeze=False)
    for j, (ax, w, (a, n)) in enumerate(zip(axes[:, 0], chosen, data.window_ticks)):
        t = w.start_s + np.arange(n) * DT_TICK_S
        sl = slice(a, a + n)
        ok = data.valid[sl]
        rms_t = float(np.sqrt(np.mean(r_twin[sl][ok] ** 2))) if ok.any() else math.nan
        rms_n = float(np.sqrt(np.mean(r_nom[sl][ok] ** 2))) if ok.any() else math.nan
        ax.plot(t, data.omega[sl], ".", ms=1.5, color="0.55", label="logged")
        ax.plot(t, sim_nom[sl], "--", lw=0.9, color="tab:red",
                label=f"nominal plant (RMS {rms_n:.3f} rad/s)")
        ax.plot(t, sim_twin[sl], lw=1.0, color="tab:blue",
                label=f"twin (RMS {rms_t:.3f} rad/s)")
        for g in np.flatnonzero(data.seg_window == j):
            ax.axvline(w.start_s + (data.seg_tick[g] - a) * DT_TICK_S, color="0.85", lw=0.5)
        for c, e in stretches(~data.valid[sl]):
            ax.axvspan(t[c], t[e - 1] + DT_TICK_S, color="tab:orange", alpha=0.15, lw=0)
        ax.set_ylabel("omega_r [rad/s]")
        ax.set_title(f"run {w.run}, {w.start_s:g} .. {w.start_s + w.duration_s:g} s "
                     f"({segment_s:g} s segments; shaded: not fitted, fit_ticks)",
                     fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("simulated time [s]")
    knobs = ", ".join(f"{k} {twin.knobs[k]:.4g}+-{twin.se[k]:.2g}" for k in KNOBS)
    fig.suptitle(f"twin: {knobs}", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    png = buf.getvalue()
    if path is not None:
        Path(path).write_bytes(png)
    return png
