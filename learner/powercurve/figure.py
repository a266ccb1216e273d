"""The figure of `bench powercurve` (learner/powercurve/report.py): the binned curve with error
bars (two standard errors) against the model's steady kw2 curve, its steady optimum and P*, and
C_p per bin, as a PNG (matplotlib, Agg). Powers in W, winds in m/s."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_curve(path: Path, result: dict, u: np.ndarray, kw2_w: np.ndarray, opt_w: np.ndarray,
               ideal_w: np.ndarray) -> None:
    """Left: power against wind; right: C_p of the bins. Incomplete bins hollow."""
    bins = result["bins"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    ax.plot(u, ideal_w, color="0.6", ls=":", lw=1, label="P* (ideal, C_p*, mechanical)")
    ax.plot(u, opt_w, color="tab:green", lw=1.2, label="model: steady optimum (oracle)")
    ax.plot(u, kw2_w, color="tab:orange", lw=1.2, ls="--", label="model: kw2 steady")
    for complete, style in ((True, dict(fmt="o", color="tab:blue", label="binned (complete)")),
                            (False, dict(fmt="o", color="tab:blue", mfc="none",
                                         label="binned (incomplete)"))):
        sel = [b for b in bins if b["complete"] == complete]
        if sel:
            ax.errorbar([b["mean_u_m_s"] for b in sel], [b["mean_p_w"] for b in sel],
                        yerr=[2 * (b["se_p_w"] or 0.0) for b in sel], ms=3.5, capsize=2,
                        lw=0.8, **style)
    top = max(b["mean_p_w"] for b in bins)
    ax.set_ylim(0, 1.15 * max(top, float(np.max(kw2_w[u <= max(b["mean_u_m_s"] for b in bins)]))))
    ax.set_xlim(0, u[-1])
    ax.set_xlabel("wind speed, bin mean [m/s]")
    ax.set_ylabel("electrical power [W]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(result["source"].get("what", ""), fontsize=9)
    sel = [b for b in bins if b["cp"] is not None]
    bx.plot([b["mean_u_m_s"] for b in sel], [b["cp"] for b in sel], "o-", ms=3, color="tab:blue")
    bx.set_xlabel("wind speed, bin mean [m/s]")
    bx.set_ylabel("C_p = P / (0.5 rho A U^3)")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
