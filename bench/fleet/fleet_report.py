"""The report of `bench fleet relearn` (bench/fleet/fleet.py): report.json, report.md and fleet.png.

report.md has one row per turbine, skipped ones included with their reason: the twin's knobs
(+- SE, and the truth where the logs name it), the guard, and the held-out energy gain of the
new theta over the old one and over kw2 (on the true plant where known, else on the twin).
fleet.png: top, each turbine's identified knobs with +-SE bars (truth as crosses); bottom, the
held-out gains per turbine.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

KNOBS = ("tsr_scale", "cp_amp", "friction", "inertia")


def percent(gain: float | None) -> str:
    """A held-out gain as +x.xx %, or "n/a" where it has no reference energy (null)."""
    return "n/a (0 J reference)" if gain is None else f"{gain:+.2%}"


def judged_on(row: dict) -> str:
    """Which plant a turbine's held-out gains are read on: the truth if known, else the twin."""
    return "truth" if "truth" in row["heldout"] else "twin"


def write_report(out: Path, report: dict) -> None:
    """report.json, report.md and fleet.png into ``out``."""
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "report.md").write_text(markdown(report))
    (out / "fleet.png").write_bytes(figure(report))


def _knob(row: dict, k: str) -> str:
    text = f"{row['knobs'][k]:.4f} +- {row['se'][k]:.4f}"
    return text + (f" ({row['truth'][k]:.3f})" if row.get("truth") else "")


def markdown(report: dict) -> str:
    """report.md's text."""
    h = report["heldout"]
    lines = [f"# bench fleet relearn: {len(report['turbines'])} turbines", "",
             f"`{report['command']}`", "",
             f"{report['relearned']} relearned, {report['kept']} kept their theta (guard), "
             f"{report['skipped']} skipped; engine {report['engine']}, wall "
             f"{report['wall_s']:.0f} s. Held out: {', '.join(h['winds'])}, {h['duration_s']:g} s, "
             f"noise seed {h['noise_seed']}; gains = E_elec of the new theta / the old one's "
             "(and / kw2's) - 1, on the true plant where the logs name it, else on the twin.", "",
             "| turbine | status | " + " | ".join(f"{k} (truth)" for k in KNOBS)
             + " | windows | guard log J in -> out | held-out on | gain vs old | gain vs kw2 "
             "| gain vs kw2 on twin | theta |",
             "|---|---|" + "---:|" * len(KNOBS) + "---:|---|---|---:|---:|---:|---|"]
    for row in report["turbines"]:
        if row["status"] == "skipped":
            lines.append(f"| {row['name']} | skipped: {row['error']} |" + " |" * (len(KNOBS) + 7))
            continue
        g = row["guard"]
        on = judged_on(row)
        s = row["heldout"][on]
        lines.append(f"| {row['name']} | {row['status']} | "
                     + " | ".join(_knob(row, k) for k in KNOBS)
                     + f" | {row['windows_used']} | {g['log_J_input']:.6g} -> "
                       f"{g['log_J_candidate']:.6g} | {on} | {percent(s['gain_vs_old'])} | "
                       f"{percent(s['gain_vs_kw2'])} | {percent(s['gain_vs_kw2_twin'])} | "
                       f"{row['theta']} (v{row['version']}) |")
    lines += ["", "Push a theta: `bench push --theta OUT/<turbine>/theta.json --interface "
              "socketcan --channel vcan0 --key-file KEY` (docs/cli.md).", "",
              "![fleet](fleet.png)", ""]
    return "\n".join(lines)


def figure(report: dict) -> bytes:
    """fleet.png (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["turbines"]
    names = [r["name"] for r in rows]
    x = np.arange(len(rows))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(7.0, 1.1 * len(rows) + 3), 7.5))
    width = 0.8 / len(KNOBS)
    for j, k in enumerate(KNOBS):
        ok = [i for i, r in enumerate(rows) if r["status"] != "skipped"]
        xs = x[ok] + (j - (len(KNOBS) - 1) / 2) * width
        top.errorbar(xs, [rows[i]["knobs"][k] for i in ok], yerr=[rows[i]["se"][k] for i in ok],
                     fmt="o", ms=4, capsize=2, label=k, color=f"C{j}")
        truth = [(xx, rows[i]["truth"][k]) for xx, i in zip(xs, ok) if rows[i].get("truth")]
        if truth:
            top.plot(*zip(*truth), "x", color=f"C{j}", ms=7)
    top.axhline(1.0, color="k", lw=0.5)
    top.set_xticks(x, names, fontsize=8)
    top.set_ylabel("identified knob (x: truth)")
    top.legend(fontsize=7, ncol=4)
    top.set_title("twins identified from each turbine's logs, +- SE", fontsize=9)
    for i, r in enumerate(rows):
        if r["status"] == "skipped":
            top.axvspan(i - 0.45, i + 0.45, color="tab:red", alpha=0.12)
            bottom.text(i, 0, "skipped", ha="center", va="bottom", fontsize=7, color="tab:red")
    for j, (key, label) in enumerate((("gain_vs_old", "new / old theta"),
                                      ("gain_vs_kw2", "new theta / kw2"))):
        vals = [100 * (r["heldout"][judged_on(r)][key] or 0.0) if r["status"] != "skipped"
                else 0.0 for r in rows]
        bottom.bar(x + (j - 0.5) * 0.38, vals, width=0.38, label=label, color=f"C{j + 4}")
    bottom.axhline(0.0, color="k", lw=0.5)
    bottom.set_xticks(x, names, fontsize=8)
    bottom.set_ylabel("held-out E_elec gain [%]")
    bottom.legend(fontsize=7)
    bottom.set_title("held-out winds, on the true plant where the logs name it, else the twin",
                     fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()
