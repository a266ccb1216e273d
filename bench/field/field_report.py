"""The report of `bench field` (docs/cli.md "bench field"): the line printed per round, report.md,
report.json and field.png (identified knobs per round; held-out energy ratios per round).

Energies are E_elec [J] on the held-out wind and the aged plant (bench/field/field_heldout.py);
``vs kw2`` is E_elec / the nominal kw2's, ``vs oracle`` (E_elec + KE_end) / the oracle's.
"""

from __future__ import annotations

import json
from pathlib import Path

from plant_emulator.params import KNOB_RANGES

KNOBS = tuple(KNOB_RANGES)           # the variation knobs (docs/plant-model.md)
ROWS = (("rlmcmc", "rlmcmc (round's theta)"), ("kw2", "kw2 nominal"),
        ("kw2_twin", "kw2 on the twin"), ("oracle", "oracle (aged plant)"))
FILES = ("report.md", "report.json", "field.png")


def knob_text(row: dict, sep: str = ", ") -> str:
    """The round's identified knobs, each ``value +- SE``."""
    r = row["relearn"]
    return sep.join(f"{k} {r['knobs'][k]:.4f} +- {r['se'][k]:.4f}" for k in KNOBS)


def round_line(row: dict) -> str:
    """The line `bench field` prints when a round ends."""
    h = row["heldout"]
    energies = ", ".join(f"{name} {h[name]['energy_elec_J']:.0f} J" for name, _ in ROWS)
    return (f"field: round {row['round']} (ran ParamVersion {row['ran_version']}, "
            f"{row['relearn']['windows_used']} windows): twin {knob_text(row)}; held-out "
            f"E_elec {energies}; rlmcmc/kw2 {h['rlmcmc']['vs_kw2']:.4f}, kw2 twin/kw2 "
            f"{h['kw2_twin']['vs_kw2']:.4f}, rlmcmc/oracle {h['rlmcmc']['vs_oracle']:.4f}; "
            f"theta version {row['relearn']['version']} "
            f"({'relearned' if row['relearn']['relearned'] else 'guard kept the input'})")


def energy_table(report: dict) -> str:
    """Markdown: per round the ran and pushed versions, the four held-out E_elec and the ratios."""
    lines = [("| round | ran version | pushed version (confirmed) | rlmcmc E_elec [J] | kw2 "
              "E_elec [J] | kw2 twin E_elec [J] | oracle E_elec (+KE) [J] | rlmcmc / kw2 | kw2 "
              "twin / kw2 | rlmcmc / oracle | kw2 / oracle | kw2 twin / oracle |"),
             "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    start = report["heldout"]["reference"]["start"]
    lines.append(f"| start ({report['settings']['theta']}) | - | - | "
                 f"{start['energy_elec_J']:.0f} | | | | {start['vs_kw2']:.4f} | | "
                 f"{start['vs_oracle']:.4f} | | |")
    for row in report["rounds"]:
        h, push = row["heldout"], row["push"]
        pushed = (f"{push['version']} ({'yes' if push['confirmed'] else 'no'}, {push['ran_in']})"
                  if push else "-")
        o = h["oracle"]
        lines.append(
            f"| {row['round']} | {row['ran_version']} | {pushed} | "
            f"{h['rlmcmc']['energy_elec_J']:.0f} | {h['kw2']['energy_elec_J']:.0f} | "
            f"{h['kw2_twin']['energy_elec_J']:.0f} | {o['energy_elec_J']:.0f} "
            f"(+{o['ke_end_J']:.0f}) | {h['rlmcmc']['vs_kw2']:.4f} | "
            f"{h['kw2_twin']['vs_kw2']:.4f} | {h['rlmcmc']['vs_oracle']:.4f} | "
            f"{h['kw2']['vs_oracle']:.4f} | {h['kw2_twin']['vs_oracle']:.4f} |")
    return "\n".join(lines)


def twin_table(report: dict) -> str:
    """Markdown: per round and knob the truth (the plant's knobs), the identified value +- SE."""
    lines = ["| round | windows | " + " | ".join(KNOBS) + " | residual RMS [rad/s] |",
             "|---:|---:|" + "---:|" * len(KNOBS) + "---:|"]
    truth = next((r["relearn"]["truth"] for r in report["rounds"] if r["relearn"]["truth"]), None)
    if truth:
        lines.append("| truth | | " + " | ".join(f"{truth[k]:g}" for k in KNOBS) + " | |")
    for row in report["rounds"]:
        r = row["relearn"]
        lines.append(f"| {row['round']} | {r['windows_used']} | "
                     + " | ".join(f"{r['knobs'][k]:.4f} +- {r['se'][k]:.4f}" for k in KNOBS)
                     + f" | {r['residual_rms_rad_s']:.4f} |")
    return "\n".join(lines)


def markdown(report: dict) -> str:
    """report.md: the campaign's inputs, the twin table, the energy table, the figure."""
    s, h = report["settings"], report["heldout"]
    auth = "authenticated" if s["authenticated"] else "unauthenticated (no key)"
    return (f"# bench field: plant {report['plant'] or 'nominal'}, {len(report['rounds'])} "
            f"round(s) of {s['round_s']:g} s\n\n"
            f"`{report['command']}`\n\n"
            f"Field wind {s['wind']} (seed advanced per round), starting theta {s['theta']} "
            f"(version {s['start_version']}), pushes {auth}, bus "
            f"{report['bus']['interface']}:{report['bus']['channel']}. Held-out: "
            f"{h['wind']}, {h['duration_s']:g} s, noise seed {h['noise_seed']}, offline on the "
            f"aged plant. Wall {report['wall_s']:.0f} s.\n\n"
            f"## Identified twin (value +- SE)\n\n{twin_table(report)}\n\n"
            f"## Held-out energy\n\nvs kw2: E_elec / the nominal kw2's; vs oracle: "
            f"(E_elec + KE_end) / the oracle's.\n\n{energy_table(report)}\n\n"
            f"![field](field.png)\n")


def write_figure(report: dict, path: Path) -> None:
    """field.png at ``path``. Top: each knob identified per round / its truth, +-SE bars. Bottom: held-out
    (E_elec + KE_end) / the oracle's per round for rlmcmc, kw2 and kw2 on the twin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["rounds"]
    x = [r["round"] for r in rows]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for i, k in enumerate(KNOBS):
        truth = [(r["relearn"]["truth"] or {}).get(k, 1.0) for r in rows]
        value = [r["relearn"]["knobs"][k] / t for r, t in zip(rows, truth)]
        se = [r["relearn"]["se"][k] / t for r, t in zip(rows, truth)]
        top.errorbar([xi + 0.05 * (i - 1.5) for xi in x], value, yerr=se, fmt="o-", capsize=3,
                     label=k)
    top.axhline(1.0, color="k", lw=0.8, ls="--")
    top.set_ylabel("identified / truth (+- SE)")
    top.set_title(f"bench field, plant {report['plant'] or 'nominal'}: the twin per round",
                  fontsize=9)
    top.legend(fontsize=8, ncol=4)
    for name, label in ROWS[:3]:
        bottom.plot(x, [r["heldout"][name]["vs_oracle"] for r in rows], "o-", label=label)
    start = report["heldout"]["reference"]["start"]["vs_oracle"]
    bottom.axhline(start, color="grey", ls=":", label=f"start ({report['settings']['theta']})")
    bottom.set_ylabel("held-out (E_elec + KE) / oracle's")
    bottom.set_xlabel("round")
    bottom.set_xticks(x)
    bottom.set_title(f"held-out {report['heldout']['wind']}, "
                     f"{report['heldout']['duration_s']:g} s, aged plant", fontsize=9)
    bottom.legend(fontsize=8)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(out: Path, report: dict) -> list[Path]:
    """report.json, report.md and field.png into ``out``; returns their paths."""
    paths = [out / name for name in FILES]
    paths[0].write_text(markdown(report))
    paths[1].write_text(json.dumps(report, indent=1, default=float) + "\n")
    write_figure(report, paths[2])
    return paths
