"""The figure of `bench gusts` (learner/campaigns/gusts.py): E_elec / kw2 per wind class, one bar per
controller (class mean, the whisker down to the class minimum), as a PNG (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_classes(path: Path, result: dict) -> None:
    """Bars of the mean E_elec / kw2 per wind class and controller; the kw2 line at 1."""
    classes = list(result["classes"])
    names = list(next(iter(result["classes"].values()))["controllers"])
    x = np.arange(len(classes))
    width = 0.8 / len(names)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, name in enumerate(names):
        rows = [result["classes"][c]["controllers"][name] for c in classes]
        mean = np.array([r["mean"] for r in rows])
        low = mean - np.array([r["min"] for r in rows])
        ax.bar(x + (i - (len(names) - 1) / 2) * width, mean, width, label=name,
               yerr=[low, np.zeros_like(low)], capsize=3)
    ax.axhline(1.0, color="k", lw=1, ls="--", label="kw2")
    ax.set_xticks(x, classes)
    ax.set_ylabel("E_elec / kw2 (class mean; whisker: min)")
    lo = min(r["min"] for c in classes for r in result["classes"][c]["controllers"].values())
    hi = max(r["mean"] for c in classes for r in result["classes"][c]["controllers"].values())
    ax.set_ylim(min(0.99, lo - 0.002), hi + 0.005)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=len(names) + 1)
    ax.set_title(f"Held-out winds, {result['duration_s']:g} s, sensor noise on; "
                 f"mpc = {result['mpc']}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
