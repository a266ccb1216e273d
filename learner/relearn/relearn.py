"""Batch relearning from logged MCAP windows (field adaptation), the logic of `bench relearn`.

:func:`relearn` takes a :class:`RelearnConfig` (windows [s of simulated time], iterations,
chains, reward, twin mode) and runs: logs -> windows (learner.logs.logwindows) -> the twin
(learner.twin.identify, or nominal, or a TWIN file) -> K pseudo-marginal MH chains from the input
theta on all windows (learner.mh.parallel.run_chains) -> the best chain, selected as in training
(learner.mh.train.select_chain) -> the guard -> OUT.json (version + 1, the input's values if the
guard keeps them), OUT's twin file and a report directory; it returns the report. Bad input
(settings, theta, version beyond the bus's 16-bit ParamVersion, logs, outputs) raises SpecError
before any rollout. Decisions: docs/learning.md "Decisions", "Relearning"."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.policies import Policy, kw2_policy
from controller.thetas import load_theta, shipped_theta_path
from controller.twin import kw2_twin_policy
from dbc.errors import SpecError
from learner.logs.logwindows import (
    DT_TICK_S,
    LoggedRun,
    RunWindows,
    Window,
    cut_windows,
    group_logs,
    read_run,
)
from learner.mh.diagnostics import chain_diagnostics
from learner.mh.parallel import run_chains
from learner.mh.train import (
    NORMALISATION,
    SELECT_SEEDS,
    check_mh_settings,
    check_training_winds,
    select_chain,
)
from learner.relearn.relearn_files import check_writable, run_summary, write_atomic, write_report
from learner.sim.reward import RewardSettings, RolloutTarget
from learner.sim.scores import energy_J
from learner.twin.identified import SE_LIMITS, identification_problems, per_run_fits
from learner.twin.identify import identify
from learner.twin.twin import PINNED_SE, Twin
from plant_emulator.params import PlantParams, check_duration

GUARD_SEEDS = (201, 202, 203)
RELEARN_TAG = 10          # chain c of a run with seed s uses default_rng([s, RELEARN_TAG, c])
MIN_WINDOW_S = 10.0
MAX_VERSION = 0xFFFF      # ParamVersion / BlockVersion are 16-bit on the bus
TWIN_MODES = ("identify", "nominal")   # or the path of a TWIN file
TWIN_SUFFIX = ".twin.json"             # the twin beside OUT: OUT's stem + this


@dataclass
class RelearnConfig:
    """Inputs of one relearning (the options of `bench relearn`; units in the names)."""

    logs: list[str]
    theta: str                         # theta file, or "rlmcmc" (the shipped theta)
    out: str
    window_s: float = 150.0
    iterations: int = 300
    chains: int = 2
    seed: int = 1
    reward: str = "energy"
    q: float | None = None
    step: float = 0.5
    adaptive: bool = False
    noise: bool = True
    plant: str = ""
    twin: str = "identify"             # identify | nominal | the path of a TWIN file
    smoothing: str = "spectral"
    max_windows: int | None = None
    report: str | None = None
    allow_evaluation_winds: bool = False
    accept_unidentified_twin: bool = False  # relearn on a twin identification_problems refuses
    processes: int | None = None
    progress: bool = True
    command: str = ""

    def __post_init__(self) -> None:
        """SpecError (naming the field) for a setting out of its range (check_relearn_settings)
        or ``plant`` without ``twin`` nominal."""
        check_relearn_settings(self.window_s, self.iterations, self.chains, self.max_windows,
                               self.step, self.q)
        if self.plant and self.twin != "nominal":
            raise SpecError("`plant` sets the learner's model only with `twin` nominal (the twin "
                            f"'{self.twin}' is the model otherwise)")

    @property
    def report_dir(self) -> Path:
        out = Path(self.out)
        return Path(self.report) if self.report else out.with_name(out.stem + ".report")

    @property
    def twin_out(self) -> Path | None:
        """Where the twin used is written (OUT's stem + TWIN_SUFFIX); None for ``nominal``."""
        out = Path(self.out)
        return None if self.twin == "nominal" else out.with_name(out.stem + TWIN_SUFFIX)


def check_relearn_settings(window_s: float, iterations: int, chains: int,
                           max_windows: int | None, step: float | None = None,
                           q: float | None = None) -> None:
    """The ranges of a relearning's settings, the one rule of RelearnConfig and of the jobs that
    relearn per round or turbine (bench/field, bench/fleet): SpecError naming the field."""
    check_mh_settings(iterations, chains, step, q)
    if not (np.isfinite(window_s) and window_s >= MIN_WINDOW_S):
        raise SpecError(f"`window_s` must be >= {MIN_WINDOW_S:g} s of simulated time")
    check_duration(window_s, "`window_s`")  # a window is one rollout: it must fit in memory
    if abs(window_s / DT_TICK_S - round(window_s / DT_TICK_S)) > 1e-6:
        raise SpecError("`window_s` must be a whole number of 10 ms control ticks")
    if max_windows is not None and max_windows < 1:
        raise SpecError("`max_windows` must be >= 1")


def _check_outputs(cfg: RelearnConfig) -> None:
    outputs = [(Path(cfg.out), "`out`"), (cfg.report_dir / "report.json", "`report`")]
    if cfg.twin_out is not None:
        outputs.append((cfg.twin_out, "the twin beside `out`"))
    for path, what in outputs:
        check_writable(path, what)


def load_input_theta(spec: str) -> tuple[np.ndarray, dict, str]:
    """(theta, its file's document, where it came from) for a theta file or ``rlmcmc``."""

    path = shipped_theta_path() if spec == "rlmcmc" else Path(spec)
    theta, doc = load_theta(path)
    return theta, doc, f"rlmcmc ({path})" if spec == "rlmcmc" else str(path)


def _windows_of(cfg: RelearnConfig
                ) -> tuple[list[LoggedRun], list[RunWindows], list[Window], list[str]]:
    """Read every run, check its wind, cut its windows: (runs, their cuts, the windows used,
    warnings); SpecError if no window is usable."""
    runs = [read_run(files) for files in group_logs(cfg.logs)]
    cut = []
    warnings = []
    for i, run in enumerate(runs):
        wind = run.metadata.get("wind")
        if wind and not cfg.allow_evaluation_winds:
            try:
                check_training_winds([wind])
            except SpecError:
                raise SpecError(f"log {run.name} was recorded on the evaluation wind '{wind}' "
                                "(random winds with seed < 1000 judge controllers): relearn on "
                                "training winds, or pass `allow_evaluation_winds`") from None
        if not run.complete:  # said on the console too, not only in report.json's runs
            warnings.append(f"log {run.name} was cut short (no MCAP summary or footer: its "
                            f"recorder did not finish); using its first "
                            f"{run.n_ticks * DT_TICK_S:.1f} s")
        knobs = run.metadata.get("plant", "")
        if knobs and knobs != cfg.plant and cfg.twin == "nominal":
            warnings.append(f"log {run.name} ran the plant with knobs '{knobs}'; the learner "
                                f"trains on its own model ('{cfg.plant}' = nominal if empty)")
        cut.append(cut_windows(run, i, cfg.window_s, cfg.smoothing))
    windows = [w for c in cut for w in c.windows]
    if not windows:
        longest = max(r.n_ticks for r in runs) * DT_TICK_S
        skipped = sum(len(c.skipped) for c in cut)
        raise SpecError(f"no usable window of {cfg.window_s:g} s in the logs (longest run "
                        f"{longest:.1f} s, {skipped} window(s) skipped): give a shorter `window_s` "
                        "or longer logs")
    if cfg.max_windows is not None and len(windows) > cfg.max_windows:
        keep = np.unique(np.linspace(0, len(windows) - 1, cfg.max_windows).round().astype(int))
        windows = [windows[k] for k in keep]
    return runs, cut, windows, warnings


def _per_window(target: RolloutTarget, theta: np.ndarray, seeds: tuple[int, ...]
                ) -> tuple[np.ndarray, np.ndarray]:
    """(log J, E_elec + KE_end - KE_start [J]) of each window, means over the noise seeds."""
    n = len(target.scenarios)
    log_j, energy = [], []
    for s in seeds:
        log_j.append(target.evaluate_each(theta, [s] * n))
        energy.append([energy_J(m, True, ke0)
                       for m, ke0 in zip(target.last_metrics, target.ke_start_J)])
    return np.mean(log_j, axis=0), np.mean(energy, axis=0)


def _guard(target: RolloutTarget, theta0: np.ndarray, candidate: np.ndarray
           ) -> tuple[dict, list[dict]]:
    """Score input and candidate on every window with GUARD_SEEDS: (the guard's verdict, the
    per-window log J and energy of both)."""
    before_j, before_e = _per_window(target, theta0, GUARD_SEEDS)
    after_j, after_e = _per_window(target, candidate, GUARD_SEEDS)
    score0, score1 = float(before_j.mean()), float(after_j.mean())
    passed = score1 >= score0
    note = ("the relearned theta scores at least as well as the input on the logged windows"
            if passed else
            "kept the input theta's values: the relearned theta scored lower on the logged "
            f"windows (log J {score1:.6g} < {score0:.6g}, guard seeds {list(GUARD_SEEDS)})")
    gain = float(after_e.sum() / before_e.sum() - 1.0) if before_e.sum() > 0 else None
    guard = {"passed": bool(passed), "kept_input": not passed, "seeds": list(GUARD_SEEDS),
             "log_J_input": score0, "log_J_candidate": score1, "note": note,
             "energy_gain_candidate": gain}
    per_window = [{"log_J_input": float(b), "log_J_candidate": float(a),
                   "energy_J_input": float(eb), "energy_J_candidate": float(ea)}
                  for b, a, eb, ea in zip(before_j, after_j, before_e, after_e)]
    return guard, per_window


def relearn(cfg: RelearnConfig) -> dict:
    """Relearn theta on the windows of cfg.logs; write OUT and the report; return the report."""

    _check_outputs(cfg)
    theta0, doc0, parent = load_input_theta(cfg.theta)
    version0 = int(doc0.get("version", 0))
    version = version0 + 1
    if version > MAX_VERSION:
        raise SpecError(f"theta {parent}: version {version0} + 1 does not fit the bus's 16-bit "
                        "ParamVersion")
    reused = None if cfg.twin in TWIN_MODES else Twin.load(cfg.twin)
    settings = RewardSettings(cfg.reward, cfg.q, count_ke=True)
    runs, cut, windows, warnings = _windows_of(cfg)
    t_twin = time.perf_counter()
    twin = reused
    if cfg.twin == "identify":
        twin = identify(runs, [w for c in cut for w in c.windows], smoothing=cfg.smoothing,
                        seed=cfg.seed, command=cfg.command)
        warnings.extend(_unpinned(twin))
        warnings.extend(_identified(cfg, runs, [w for c in cut for w in c.windows], twin))
    twin_wall = time.perf_counter() - t_twin
    if twin is None:
        plant = PlantParams.from_knobs(cfg.plant, noise=cfg.noise)
    else:
        plant = twin.plant_params(PlantParams.from_knobs("", noise=cfg.noise))
    logged = sorted({v for r in runs for v in r.param_versions})
    if logged and max(logged) >= version:
        warnings.append(f"the logged controller ran ParamVersion {max(logged)}: it refuses a "
                        f"block of version {version} (BlockVersion must be greater)")
    winds = [w.wind for w in windows]
    initial = [(w.omega0_rad_s, w.i_l0_a) for w in windows]

    def make(policy: Policy | None = None) -> RolloutTarget:
        """The windows' target on ``plant``: theta -> the RBF policy, or always ``policy``."""
        return RolloutTarget(winds, cfg.window_s, plant, settings, noise=cfg.noise,
                             initial=initial,
                             policy_factory=None if policy is None else lambda _theta: policy)

    t0 = time.perf_counter()
    chains = run_chains(make, theta0, cfg.iterations, cfg.chains, cfg.seed, tag=RELEARN_TAG,
                        processes=cfg.processes, progress=cfg.progress, desc="relearn",
                        step=cfg.step, adaptive=cfg.adaptive)
    wall = time.perf_counter() - t0
    target = make()
    best, candidate, selection = select_chain(target, chains)
    guard, per_window = _guard(target, theta0, candidate)
    theta = candidate if guard["passed"] else theta0
    rivals = _rivals(make, plant, twin is not None, guard, per_window)
    diag = chain_diagnostics(chains)
    policy = doc0.get("policy", "rbf-paper")
    twin_record = _twin_record(cfg, twin, twin_wall)
    report = {
        "command": cfg.command,
        "relearned": guard["passed"], "version": version,
        "twin": None if twin is None else dict(twin.knobs),
        "twin_info": twin_record,
        "rivals": rivals,
        "input": {"theta": parent, "version": version0, "policy": policy,
                  "values": [float(x) for x in theta0]},
        "output": {"theta": cfg.out, "version": version, "kept_input": guard["kept_input"]},
        "settings": {"window_s": cfg.window_s, "iterations": cfg.iterations,
                     "chains": cfg.chains, "seed": cfg.seed, "reward": cfg.reward,
                     "q": settings.q_value, "count_ke": True, "step": cfg.step,
                     "adaptive": cfg.adaptive, "noise": cfg.noise, "plant": cfg.plant,
                     "twin": cfg.twin, "smoothing": cfg.smoothing, "max_windows": cfg.max_windows,
                     "chain_tag": RELEARN_TAG},
        "runs": [run_summary(i, r, c) for i, (r, c) in enumerate(zip(runs, cut))],
        "windows": [dict(w.as_json(), **scores) for w, scores in zip(windows, per_window)],
        "windows_used": len(windows),
        "windows_skipped": sum(len(c.skipped) for c in cut),
        "scores": {"selection_seeds": list(SELECT_SEEDS), "chains_log_J": selection,
                   "selected_chain": best, "candidate": [float(x) for x in candidate]},
        "guard": guard,
        "diagnostics": diag,
        "wall_s": wall,
        "warnings": warnings,
    }
    theta_doc = {
        "policy": policy, "theta": [float(x) for x in theta], "version": version,
        "stage": "relearn", "parent": parent, "parent_version": version0,
        "command": cfg.command, "seed": cfg.seed, "iterations": cfg.iterations,
        "chains": cfg.chains, "selected_chain": best, "reward": cfg.reward,
        "q": settings.q_value,
        "normalisation": NORMALISATION[cfg.reward]
                         + (" with E_elec + KE_end - KE_start" if cfg.reward == "energy" else ""),
        "step": cfg.step, "adaptive": cfg.adaptive, "noise": cfg.noise, "plant": cfg.plant,
        "twin": twin_record,
        "logs": [[str(f) for f in r.files] for r in runs],
        "window_s": cfg.window_s,
        "windows": [{"run": w.run, "start_s": round(w.start_s, 2)} for w in windows],
        "smoothing": cfg.smoothing,
        "log_J": guard["log_J_candidate" if guard["passed"] else "log_J_input"],
        "log_J_theta0": guard["log_J_input"],
        "log_J_candidate": guard["log_J_candidate"],
        "guard": {k: guard[k] for k in ("passed", "kept_input", "seeds", "note")},
        "energy_gain": guard["energy_gain_candidate"] if guard["passed"] else 0.0,
        "acceptance": diag["acceptance"][best], "acceptance_all": diag["acceptance"],
        "rhat_max": diag.get("rhat_max"), "ess_min": diag.get("ess_min"),
        "wall_s": wall, "report": str(cfg.report_dir),
    }
    write_report(cfg.report_dir, report, chains, theta0, cut, runs)
    if twin is not None:
        write_atomic(cfg.twin_out, twin.to_json().encode())
    write_atomic(Path(cfg.out), (json.dumps(theta_doc, indent=1) + "\n").encode())
    return report


def _identified(cfg: RelearnConfig, runs: list[LoggedRun], windows: list[Window],
                twin: Twin) -> list[str]:
    """Refuse (SpecError) a twin that is not identified (learner.twin.identified), unless
    ``accept_unidentified_twin``: then one warning. The check goes into the twin's fit record."""
    t0 = time.perf_counter()
    fits = per_run_fits(runs, windows, twin)
    problems = identification_problems(twin, fits)
    twin.fit["identification"] = {
        "identified": not problems, "problems": problems, "se_limits": SE_LIMITS,
        "per_run": fits, "accepted": bool(problems) and cfg.accept_unidentified_twin,
        "wall_s": round(time.perf_counter() - t0, 3)}
    if not problems:
        return []
    if not cfg.accept_unidentified_twin:
        raise SpecError("the twin the logs give is not identified: " + "; ".join(problems)
                        + " (nothing written; `accept_unidentified_twin` relearns on it anyway)")
    return ["twin: not identified (relearned on it as `accept_unidentified_twin` asks): "
            + "; ".join(problems)]


def _unpinned(twin: Twin) -> list[str]:
    """One warning naming the knobs the logs do not pin to PINNED_SE, each with about the
    fitted log that would (SE ~ 1 / sqrt(length); none when every knob is pinned)."""
    need = twin.log_needed()
    if not need:
        return []
    knobs = "; ".join(f"{k} SE {twin.se[k]:.2%} (about {_duration(s)} of log would pin it)"
                      for k, s in need.items())
    return [f"twin: above {PINNED_SE:.0%} SE from {_duration(twin.fit['fitted_s'])} of fitted "
            f"log: {knobs} (docs/learning.md \"The nominal rotor's friction\")"]


def _duration(seconds: float) -> str:
    """A log length for people: minutes up to 90, hours beyond."""
    if seconds < 5400.0:
        return f"{max(seconds / 60.0, 1.0):.0f} min"
    return f"{seconds / 3600.0:.1f} h"


def _twin_record(cfg: RelearnConfig, twin: Twin | None, wall_s: float) -> dict:
    """What OUT and the report say about the plant the theta was trained on: the mode, the TWIN
    file written beside OUT, where the twin came from, its knobs and standard errors."""
    if twin is None:
        return {"mode": "nominal", "file": None, "plant": cfg.plant}
    if cfg.twin == "identify":
        twin.provenance["relearn_out"] = cfg.out
    else:
        twin.provenance["reused_from"] = cfg.twin
    return {"mode": "identify" if cfg.twin == "identify" else "file",
            "file": str(cfg.twin_out), "source": "identified from the logs"
            if cfg.twin == "identify" else cfg.twin, "plant": twin.plant_text(),
            "knobs": dict(twin.knobs), "se": dict(twin.se),
            "residual_rms_rad_s": twin.residual_rms_rad_s,
            "truth": twin.truth, "identify_wall_s": round(wall_s, 3)}


def _rivals(make: Callable[[Policy | None], RolloutTarget], plant: PlantParams, on_twin: bool,
            guard: dict, per_window: list[dict]) -> dict:
    """The fair rivals on the relearning's windows, plant and guard seeds: the nominal kw2 and,
    on a twin, kw2 with K from the twin's C_p curve (controller.twin). Per entry (input theta,
    relearned candidate, kw2, kw2_twin): mean log J, summed energy E_elec + KE_end - KE_start [J]
    and its ratio to the nominal kw2's; the kw2 entries also give their gain K [N m s^2/rad^2]."""
    out = {"input": {"log_J": guard["log_J_input"],
                     "energy_J": float(sum(w["energy_J_input"] for w in per_window))},
           "relearned": {"log_J": guard["log_J_candidate"],
                         "energy_J": float(sum(w["energy_J_candidate"] for w in per_window))}}
    policies = {"kw2": kw2_policy(plant)}
    if on_twin:
        policies["kw2_twin"] = kw2_twin_policy(plant, plant)
    for name, policy in policies.items():
        log_j, energy = _per_window(make(policy), np.zeros(0), GUARD_SEEDS)
        out[name] = {"log_J": float(log_j.mean()), "energy_J": float(energy.sum()),
                     "gain_K": float(policy.prm[1])}
    kw2_energy = out["kw2"]["energy_J"]
    for entry in out.values():
        entry["vs_kw2"] = entry["energy_J"] / kw2_energy if kw2_energy > 0 else None
    return out


