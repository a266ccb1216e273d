"""The files of `bench soak` in its --out folder: resources.csv, resources.png, summary.json,
summary.md (the summary's fields are described in bench/soak/soak.py)."""

from __future__ import annotations

import csv
import json
from dataclasses import astuple, fields
from pathlib import Path

from bench.soak.soak_resources import Sample

# the figures docs/cli.md requires, in the order the table and summary.md show them
CLI_KEYS = ("sim_hours", "wall_s", "rss_growth_mb", "fd_growth", "commands_lost",
            "commands_double_applied", "energy_rel_diff_vs_offline", "faults_injected",
            "faults_recovered")
TABLE_KEYS = CLI_KEYS + ("rss_growth_mb_per_h", "baseline_sim_h", "speedup", "frames_sent",
                         "frames_rejected", "fault_profile", "wind", "controller", "bus")


def write_csv(samples: list[Sample], path: Path) -> Path:
    """One row per node per sample: tick, sim_s, wall_s, node, pid, rss_mb (MiB), fds."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([fl.name for fl in fields(Sample)])
        w.writerows(astuple(s) for s in samples)
    return path


def plot_resources(samples: list[Sample], baseline_h: float, title: str, path: Path) -> Path:
    """RSS [MiB] and open fds of every node against simulated hours; the growth baseline dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_rss, ax_fd) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for node in dict.fromkeys(s.node for s in samples):
        mine = [s for s in samples if s.node == node]
        hours = [s.sim_s / 3600.0 for s in mine]
        ax_rss.plot(hours, [s.rss_mb for s in mine], lw=1, marker=".", ms=3, label=node)
        ax_fd.plot(hours, [s.fds for s in mine], lw=1, marker=".", ms=3, label=node)
    for ax in (ax_rss, ax_fd):
        ax.axvline(baseline_h, color="k", ls="--", lw=0.8, label="growth baseline")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    ax_rss.set_ylabel("RSS [MiB]")
    ax_fd.set_ylabel("open fds")
    ax_fd.set_xlabel("simulated time [h]")
    ax_rss.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_fmt(v)}" for k, v in value.items()) or "-"
    return "-" if value is None else str(value)


def summary_md(summary: dict) -> str:
    """The figures, per-node resources and command accounting as Markdown."""
    lines = [f"# bench soak: {summary['sim_hours']:.4g} simulated h, {summary['wind']}, "
             f"{summary['controller']}, faults {summary['fault_profile']}", "",
             "| figure | value |", "|---|---|"]
    lines += [f"| {k} | {_fmt(summary[k])} |" for k in TABLE_KEYS]
    lines += ["", f"Resource growth from the sample at {summary['baseline_sim_h']:.4g} simulated h "
              "to the last one (RSS in MiB).", "",
              "| node | pid | RSS first | RSS end | RSS max | RSS growth | growth per h | fds end "
              "| fd growth |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for node, r in summary["resources"].items():
        cells = [node, r["pid"]] + [_fmt(r[k]) for k in (
            "rss_first_mb", "rss_end_mb", "rss_max_mb", "rss_growth_mb", "rss_growth_mb_per_h",
            "fds_end", "fd_growth")]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    lines += ["", "Commands: " + _fmt(summary["commands"]), "",
              "Frames rejected by reason: " + _fmt(summary["frames_rejected_by_reason"]), "",
              "![resources](resources.png)", ""]
    return "\n".join(lines)


OUTPUT_FILES = ("resources.csv", "resources.png", "summary.json", "summary.md")


def write_outputs(summary: dict, samples: list[Sample], out: Path) -> list[Path]:
    """Write the four files (OUTPUT_FILES) into ``out``, created here (at the end of the run:
    bad input never leaves an empty folder); returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    title = (f"{summary['wind']}, {summary['controller']}, faults {summary['fault_profile']}, "
             f"{summary['bus']['interface']} ({summary['bus']['nodes']})")
    paths = [write_csv(samples, out / "resources.csv"),
             plot_resources(samples, summary["baseline_sim_h"], title, out / "resources.png"),
             out / "summary.json", out / "summary.md"]
    paths[2].write_text(json.dumps(summary, indent=2, default=float) + "\n")
    paths[3].write_text(summary_md(summary))
    return paths
