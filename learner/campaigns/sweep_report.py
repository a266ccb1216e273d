"""The summary of a `bench sweep` table: summary.json, summary.md and sweep.png (learner/campaigns/sweep.py).

Per controller and plant: the rollouts, the mean E_elec [J] and efficiency_elec, the rollouts
with a fault, and, when the grid has kw2, E_elec / kw2's on the same wind, seed and plant (mean
and min; null with a note when kw2 delivered 0 J, plant_emulator.ratios). The figure shows
that ratio (else efficiency_elec) per controller and plant, and the rollouts' cost in their
workers (task_s) beside the sweep's wall time per rollout.
"""

from __future__ import annotations

import io
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from learner.campaigns.sweep import table_rows
from plant_emulator.ratios import ratio

REFERENCE = "kw2"


def summarise(out: Path, run: dict) -> dict:
    """summary.json's object from ``out``/table.csv and the run's counts (learner.campaigns.sweep.sweep)."""
    rows = list(table_rows(out))
    kw2 = {(r["wind"], r["seed"], r["plant"]): r["energy_elec_J"] for r in rows
           if r["controller_spec"] == REFERENCE}
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["controller_spec"], r["plant"])].append(r)
    table = []
    for (controller, plant), rs in groups.items():
        ratios = [ratio(r["energy_elec_J"], kw2[k]) for r in rs
                  if (k := (r["wind"], r["seed"], r["plant"])) in kw2]
        undefined = sum(x is None for x in ratios)  # E_elec > 0 against kw2's 0 J
        ok = ratios and not undefined
        table.append({"controller": controller, "plant": plant or "nominal", "rollouts": len(rs),
                      "energy_elec_J_mean": float(np.mean([r["energy_elec_J"] for r in rs])),
                      "efficiency_elec_mean": float(np.mean([r["efficiency_elec"] for r in rs])),
                      "with_faults": sum(1 for r in rs if r["faults"]),
                      "vs_kw2_mean": float(np.mean(ratios)) if ok else None,
                      "vs_kw2_min": float(np.min(ratios)) if ok else None,
                      "vs_kw2_note": (f"kw2 delivered 0 J on {undefined} of {len(ratios)} "
                                      "scenarios: no ratio against 0 J") if undefined else None})
    task = np.array([r["task_s"] for r in rows])
    timing = dict(run, task_s_mean=float(task.mean()) if len(task) else None,
                  wall_per_row_s=run["wall_s"] / run["ran"] if run["ran"] else None)
    return {"rows": len(rows), "groups": table, "timing": timing}


def write_summary(out: Path, summary: dict, command: str) -> None:
    """summary.json, summary.md and sweep.png into ``out``."""
    (out / "summary.json").write_text(json.dumps(dict(summary, command=command), indent=1) + "\n")
    t = summary["timing"]
    lines = [f"# bench sweep: {summary['rows']} rollouts", "", f"`{command}`", "",
             f"This run: {t['ran']} rollouts in {t['jobs']} jobs on {t['slots']} slot(s), "
             f"{t['skipped']} already in the table; wall {t['wall_s']:.1f} s, rollouts "
             f"{t['task_s']:.1f} s in their workers"
             + (f", mean {t['task_s_mean'] * 1e3:.1f} ms per rollout" if t["task_s_mean"] else "")
             + ".", "",
             "| controller | plant | rollouts | mean E_elec [J] | mean eff_elec | vs kw2 mean "
             "| vs kw2 min | with faults |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for g in summary["groups"]:
        ratio = ("-", "-") if g["vs_kw2_mean"] is None else (f"{g['vs_kw2_mean']:.4f}",
                                                             f"{g['vs_kw2_min']:.4f}")
        lines.append(f"| {g['controller']} | {g['plant']} | {g['rollouts']} | "
                     f"{g['energy_elec_J_mean']:.0f} | {g['efficiency_elec_mean']:.4f} | "
                     f"{ratio[0]} | {ratio[1]} | {g['with_faults']} |")
    lines += [f"\n{g['controller']} on {g['plant']}: {g['vs_kw2_note']}." for g in summary["groups"]
              if g.get("vs_kw2_note")]
    lines += ["", "![sweep](sweep.png)", ""]
    (out / "summary.md").write_text("\n".join(lines))
    (out / "sweep.png").write_bytes(_figure(out, summary))


def _figure(out: Path, summary: dict) -> bytes:
    """Left: E_elec / kw2 (else efficiency_elec) per controller and plant, one box each.
    Right: the rollouts' cost in their workers, a histogram of task_s [ms]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(table_rows(out))
    kw2 = {(r["wind"], r["seed"], r["plant"]): r["energy_elec_J"] for r in rows
           if r["controller_spec"] == REFERENCE}
    use_ratio = bool(kw2)
    data: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        key = (r["wind"], r["seed"], r["plant"])
        if use_ratio and key not in kw2:
            continue
        value = ratio(r["energy_elec_J"], kw2[key]) if use_ratio else r["efficiency_elec"]
        if value is not None:  # no ratio against kw2's 0 J
            data[f"{r['controller_spec']}\n{r['plant'] or 'nominal'}"].append(value)
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.8),
                                      gridspec_kw={"width_ratios": [2.2, 1]})
    labels = list(data)
    left.boxplot([data[k] for k in labels], tick_labels=labels)
    left.tick_params(axis="x", labelsize=7, rotation=30 if len(labels) > 6 else 0)
    left.set_ylabel("E_elec / kw2 (same wind, seed, plant)" if use_ratio else "efficiency_elec")
    left.set_title(f"{summary['rows']} rollouts", fontsize=9)
    left.grid(alpha=0.3)
    task_ms = np.array([r["task_s"] for r in rows]) * 1e3
    right.hist(task_ms, bins=30, color="tab:gray")
    t = summary["timing"]
    if t["wall_per_row_s"]:
        right.axvline(t["wall_per_row_s"] * 1e3 * t["slots"], color="tab:red",
                      label=f"wall x slots / rollout ({t['slots']} slots)")
        right.legend(fontsize=7)
    right.set_xlabel("rollout in its worker, task_s [ms]")
    right.set_ylabel("rollouts")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()
