"""What a relearning (learner.relearn.relearn) writes, and how: atomic writes, the writability check
before any work, and the report folder (report.json, chains.npz, trace.png, windows.png;
docs/learning.md "bench relearn")."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from dbc.errors import SpecError, output_problem
from learner.logs.logwindows import DT_TICK_S, LoggedRun, RunWindows
from learner.mh.diagnostics import trace_plot
from learner.mh.mh import Chain
from learner.mh.train import save_chains


def check_writable(path: Path, what: str) -> None:
    """SpecError unless ``path`` can be written as a file (dbc.errors.output_problem, the one
    rule bench's outputs follow too)."""
    problem = output_problem(path, "file")
    if problem:
        raise SpecError(f"{what} {path}: {problem}")


def write_atomic(path: Path, data: bytes) -> None:
    """Write to a temporary name next to ``path``, then rename: never a half-written file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise SpecError(f"cannot write {path} ({exc.strerror})") from None


def run_summary(index: int, run: LoggedRun, cut: RunWindows) -> dict:
    """One run's entry in report.json: files, ticks, windows used and skipped, wind check."""
    return {"run": index, "files": [str(f) for f in run.files], "complete": run.complete,
            "metadata": run.metadata, "first_tick": run.first_tick,
            "duration_s": round(run.n_ticks * DT_TICK_S, 2),
            "missing_ticks": int(np.sum(~np.isfinite(run.u_w_m_s))),
            "duplicate_ticks": run.duplicate_ticks, "param_versions": run.param_versions,
            "policy_ids": run.policy_ids, "windows_used": len(cut.windows),
            "windows_skipped": cut.skipped, "unused_tail_s": round(cut.tail_s, 2),
            "anemometer_noise_sd_m_s": run.noise_sd_m_s,
            "wind_residual_sd_m_s": cut.residual_sd_m_s(run)}


def write_report(report_dir: Path, report: dict, chains: list[Chain], theta0: np.ndarray,
                  cut: list[RunWindows], runs: list[LoggedRun]) -> None:
    """report.json, chains.npz, trace.png and windows.png into report_dir (each atomically)."""

    buf = io.BytesIO()
    save_chains(buf, chains, theta0)
    write_atomic(report_dir / "chains.npz", buf.getvalue())
    buf = io.BytesIO()
    trace_plot(chains, buf, f"relearn K={len(chains)} reward={report['settings']['reward']} "
                            f"acc={report['diagnostics']['acceptance_mean']:.2f}")
    write_atomic(report_dir / "trace.png", buf.getvalue())
    write_atomic(report_dir / "windows.png", windows_png(report, cut, runs))
    write_atomic(report_dir / "report.json", (json.dumps(report, indent=1) + "\n").encode())


def windows_png(report: dict, cut: list[RunWindows], runs: list[LoggedRun]) -> bytes:
    """Top: reconstructed wind of each run over simulated time, skipped windows shaded.
    Bottom: log J per used window (guard seeds), input vs candidate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 6.5))
    window_s = report["settings"]["window_s"]
    for i, (run, c) in enumerate(zip(runs, cut)):
        t = (run.first_tick + np.arange(run.n_ticks)) * DT_TICK_S
        top.plot(t, c.wind_m_s, lw=0.8, label=f"run {i}: {Path(run.name).name}")
        for s in c.skipped:
            top.axvspan(s["start_s"], s["start_s"] + window_s, color="tab:red", alpha=0.15)
    top.set_xlabel("simulated time [s]")
    top.set_ylabel("U_w (denoised) [m/s]")
    windows = report["windows"]
    top.set_title(f"{len(windows)} window(s) of {window_s:g} s used, "
                  f"{report['windows_skipped']} skipped (shaded)", fontsize=9)
    top.legend(fontsize=7, loc="upper right")
    x = np.arange(len(windows))
    bottom.plot(x, [w["log_J_input"] for w in windows], "o-", label="input theta")
    bottom.plot(x, [w["log_J_candidate"] for w in windows], "x--",
                label="relearned (candidate)")
    bottom.set_xticks(x, [f"r{w['run']}@{w['start_s']:g}s" for w in windows], fontsize=7,
                      rotation=45 if len(windows) > 8 else 0)
    bottom.set_ylabel("log J (guard seeds)")
    guard = report["guard"]
    verdict = "written" if guard["passed"] else "rejected by the guard, input kept"
    bottom.set_title(f"mean log J {guard['log_J_input']:.6g} -> {guard['log_J_candidate']:.6g} "
                     f"({verdict})", fontsize=9)
    bottom.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()
