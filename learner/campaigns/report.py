"""`bench reproduce`: the evaluation protocol of docs/learning.md, as report.md,
PNG figures and results.json.

Sections: (1) step 10 m/s onset, rlmcmc(theta_S2) vs mppt1 vs kw2 vs oracle; (2) the paper's
Dryden realistic wind (seed 1, 600 s): efficiency table with each controller's ratio to the
oracle; (3) the 10-seed table (seeds 1..10): energy_error_J per seed, mean and SD; (4) S0, S1,
S2, S3, S4 side by side; (5) held-out winds (Dryden seeds 11..20, gusty Kaimal) vs kw2 and the
oracle; (6) the paper's numbers beside ours; (7) with a shipped DDPG actor, its rows and the
training cost of DDPG and RL-MCMC (docs/ddpg.md); (8) with ``gusts`` (a `bench gusts` report),
its table per wind class (docs/learning.md, "Capturing the gusts"). A learned controller is
judged only on winds it was not trained on (training used step 8, the sine, and random winds
with seeds >= 1000).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from controller.ddpg.actor import SHIPPED_ACTOR
from controller.policies import THETA_S0
from controller.thetas import DATA_DIR, load_theta, shipped_stage
from dbc.errors import SpecError
from learner.campaigns import report_figures, report_markdown
from learner.sim.evaluate import Case, evaluate
from learner.sim.scores import vs_oracle

BASELINES = ("mppt1", "mppt2", "kw2")
PAPER = {"dryden_eff_rlmcmc": 0.89, "dryden_eff_mppt": 0.78,
         "ten_mean": {"rlmcmc": 7816, "mppt1": 28278, "mppt2": 23889},
         "ten_sd": {"rlmcmc": 732, "mppt1": 15309, "mppt2": 27411}}

REPO_ROOT = Path(__file__).resolve().parents[2]
STAGES = ("S1", "S2", "S3", "S4")  # the training stages' theta files a theta folder may hold


def _shown(path: Path) -> str:
    """A path as a report names it: relative to the repository when inside it (committed
    reports never name a machine's absolute path), else as given."""
    try:
        return str(Path(path).resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


def _load_thetas(theta_dir: Path, extra: dict[str, str]) -> dict[str, list[float]]:
    thetas = {"S0": [float(x) for x in THETA_S0]}
    for s in STAGES:
        p = theta_dir / f"theta_{s}.json"
        if p.exists():
            thetas[s] = [float(x) for x in load_theta(p)[0]]
    for name, path in extra.items():
        thetas[name] = [float(x) for x in load_theta(path)[0]]
    return thetas


def _stats(vals):
    v = np.asarray(vals, dtype=float)
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0}


def _slim(m: dict) -> dict:
    return {k: v for k, v in m.items() if k != "trace"}


class Runner:
    """Collects cases, runs the oracle cases first (slow, one per task), then the rest."""

    def __init__(self, processes, progress, oracle_ok):
        self.processes, self.progress, self.oracle_ok = processes, progress, oracle_ok

    def run(self, cases: list[Case], desc: str) -> list[dict]:
        idx_o = [i for i, c in enumerate(cases) if c.controller == "oracle"]
        idx_r = [i for i, c in enumerate(cases) if c.controller != "oracle"]
        out: list = [None] * len(cases)
        if idx_o and self.oracle_ok:
            try:
                res = evaluate([cases[i] for i in idx_o], self.processes, self.progress,
                               desc + " (oracle)")
            except Exception as exc:  # the oracle is another module; report, do not die
                res = [{"error": f"{type(exc).__name__}: {exc}"}] * len(idx_o)
            for i, m in zip(idx_o, res):
                out[i] = m
        for i in idx_o:
            if out[i] is None:
                out[i] = {"error": "oracle not run"}
        res = evaluate([cases[i] for i in idx_r], self.processes, self.progress, desc)
        for i, m in zip(idx_r, res):
            out[i] = m
        return out


def training_cost(theta_dir: Path) -> dict:
    """Wall time [s] and environment steps (10 ms control periods simulated) of each learner's
    training: RL-MCMC from the theta files (iterations x chains x winds x ticks per rollout, the
    selection's rollouts not counted), DDPG from the shipped actor's provenance."""
    cost: dict = {}
    for s in STAGES:
        p = Path(theta_dir) / f"theta_{s}.json"
        if p.exists():
            doc = load_theta(p)[1]
            ticks = round(doc.get("duration_s", 0) / 0.01)
            cost[f"rlmcmc {s}"] = {"wall_s": doc.get("wall_s"), "env_steps": doc.get(
                "iterations", 0) * doc.get("chains", 0) * len(doc.get("winds", [])) * ticks}
    if SHIPPED_ACTOR.exists():
        doc = json.loads(SHIPPED_ACTOR.read_text())
        cost["ddpg"] = {"wall_s": doc.get("wall_s"), "env_steps": doc.get("env_steps"),
                        "episodes": doc.get("episodes"), "command": doc.get("command")}
    return cost


def _ctrl(name: str, thetas: dict):
    return tuple(thetas[name]) if name in thetas else name


def reproduce(out: Path, quick: bool = False, theta_dir: Path | None = None,
              extra: dict[str, str] | None = None, processes: int | None = None,
              progress: bool = True, oracle: str = "auto", *, duration_s: float | None = None,
              seeds: list[int] | None = None, held: list[str] | None = None,
              onset_s: float = 150.0, gusts: Path | None = None) -> dict:
    """Run the protocol and write report.md, results.json and the PNGs into ``out``.

    The keyword-only overrides (shorter winds, fewer seeds) exist for the tests."""
    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    theta_dir = Path(theta_dir) if theta_dir else DATA_DIR
    thetas = _load_thetas(theta_dir, extra or {})
    if "S2" not in thetas:
        raise SpecError(f"no theta_S2.json in {theta_dir} (run `bench train --stage all` first)")
    shipped = shipped_stage(thetas)
    thetas["rlmcmc"] = thetas[shipped]
    ddpg = ["ddpg"] if SHIPPED_ACTOR.exists() else []  # the DDPG baseline's rows
    oracle_ok = oracle != "none"
    runner = Runner(processes, progress, oracle_ok)
    dur = duration_s or (200.0 if quick else 600.0)
    seeds = seeds or ([1, 2, 3] if quick else list(range(1, 11)))
    seed_noise = 1
    results: dict = {"quick": quick, "theta_dir": _shown(theta_dir), "shipped": shipped,
                     "thetas": thetas, "duration_s": dur, "seeds": seeds,
                     "onset_s": onset_s}

    # 1. onset at step 10 m/s
    onset_ctrls = ["S2", "mppt1", "kw2", "oracle"] + ddpg
    cases = [Case("step:10", onset_s, _ctrl(c, thetas), seed_noise, record=True) for c in onset_ctrls]
    res = runner.run(cases, "onset")
    results["onset"] = {("rlmcmc(theta_S2)" if c == "S2" else c): _slim(m)
                        for c, m in zip(onset_ctrls, res)}
    report_figures.plot_onset(out / "onset_step10.png", onset_ctrls, res)
    results["onset_traces_file"] = "onset_step10.png"

    # 2 + 3 + 4. Dryden seeds: all controllers and stages
    stage_names = [s for s in ("S0", *STAGES) if s in thetas] + list(extra or {})
    ctrls = ["rlmcmc", "mppt1", "mppt2", "kw2", "oracle"] + stage_names + ddpg
    oracle_seeds = seeds if (oracle == "all" or (oracle == "auto" and not quick)) else seeds[:1]
    cases, keys = [], []
    for s in seeds:
        for c in ctrls:
            if (c == "oracle" and s not in oracle_seeds) or c == shipped:
                continue  # the shipped stage is rlmcmc's theta: its rows are copied below
            cases.append(Case(f"dryden:seed={s}", dur, _ctrl(c, thetas), seed_noise,
                              record=(s == seeds[0] and c in ("rlmcmc", "mppt1", "kw2", "oracle", "ddpg"))))
            keys.append((s, c))
    res = runner.run(cases, "dryden seeds")
    table: dict = {}
    traces = {}
    for (s, c), m in zip(keys, res):
        if "trace" in m:
            traces[c] = m.pop("trace")
        table.setdefault(c, {})[s] = m
    table[shipped] = {s: dict(m) for s, m in table["rlmcmc"].items()}
    results["dryden_seeds"] = {c: {str(s): m for s, m in v.items()} for c, v in table.items()}
    report_figures.plot_dryden(out / "dryden_seed1.png", traces)

    def ok(m):
        return m is not None and "error" not in m

    # paper's Dryden wind = seed 1 table
    s1 = seeds[0]
    o1 = table.get("oracle", {}).get(s1)
    dry = {}
    for c in ["rlmcmc", "mppt1", "kw2", "oracle"] + ddpg:
        m = table[c].get(s1)
        if not ok(m):
            dry[c] = {"error": (m or {}).get("error", "missing")}
            continue
        row = {k: m[k] for k in ("energy_star_J", "energy_aero_J", "energy_elec_J",
                                 "efficiency_aero", "efficiency_elec")}
        if ok(o1):
            row["ratio_elec_to_oracle"] = vs_oracle(m, o1, with_ke=False)
            row["ratio_aero_to_oracle"] = m["energy_aero_J"] / o1["energy_aero_J"]
        dry[c] = row
    results["dryden_paper_wind"] = dry

    # 10-seed energy error table
    ten = {}
    for c in ["rlmcmc", "mppt1", "mppt2", "kw2", "oracle"] + stage_names + ddpg:
        vals = {s: table[c][s]["energy_error_J"] for s in seeds if ok(table[c].get(s))}
        if vals:
            ten[c] = {"per_seed": {str(s): v for s, v in vals.items()}, **_stats(list(vals.values())),
                      "efficiency_aero": _stats([table[c][s]["efficiency_aero"] for s in vals]),
                      "efficiency_elec": _stats([table[c][s]["efficiency_elec"] for s in vals])}
    results["ten_seeds"] = ten
    report_figures.plot_ten(out / "ten_seeds_energy_error.png", ten, seeds)
    # the learning check: S2 beats S0 and mppt1 on every seed, aero and elec
    checks = {}
    for name in [n for n in STAGES[1:] if n in thetas]:
        checks[name] = {other: all(
            table[name][s][k] > table[other][s][k] for s in seeds
            for k in ("efficiency_aero", "efficiency_elec")) for other in ("S0", "mppt1")}
    results["learning_check"] = checks
    if ddpg:  # the acceptance of docs/ddpg.md: above mppt1 in efficiency_elec on every seed
        results["ddpg_check"] = {"beats_mppt1_elec_every_seed": all(
            table["ddpg"][s]["efficiency_elec"] > table["mppt1"][s]["efficiency_elec"]
            for s in seeds)}

    # 5. held-out winds vs kw2 and the oracle
    held = held or ([f"dryden:seed={s}" for s in (range(11, 14) if quick else range(11, 21))]
            + [f"kaimal:mean=8,ti=0.25,seed={s}" for s in (range(1, 3) if quick else range(1, 6))]
            + [f"kaimal:mean=7,ti=0.35,seed={s}" for s in (range(6, 7) if quick else range(6, 11))])
    held_ctrls = [c for c in STAGES[1:] if c in thetas] + list(extra or {}) + ["kw2", "mppt1",
                                                                                "oracle"] + ddpg
    oracle_held = set(held if oracle == "all" else [held[0], held[-1]] if (quick or len(held) < 16)
                      else [held[0], held[1], held[2], held[10], held[11], held[15]])
    cases, keys = [], []
    for w in held:
        for c in held_ctrls:
            if c == "oracle" and w not in oracle_held:
                continue
            cases.append(Case(w, dur, _ctrl(c, thetas), seed_noise))
            keys.append((w, c))
    res = runner.run(cases, "held-out")
    ht: dict = {}
    for (w, c), m in zip(keys, res):
        ht.setdefault(w, {})[c] = m
    held_rows = {}
    for w, row in ht.items():
        k = row["kw2"]["energy_elec_J"]
        o = row.get("oracle")
        held_rows[w] = {c: {"efficiency_elec": m["efficiency_elec"],
                            "efficiency_aero": m["efficiency_aero"],
                            "ratio_elec_to_kw2": m["energy_elec_J"] / k,
                            **({"ratio_elec_to_oracle": vs_oracle(m, o, with_ke=False)}
                               if ok(o) else {})}
                        for c, m in row.items() if ok(m)}
    summary = {}
    for group, pref in (("dryden", "dryden"), ("kaimal", "kaimal")):
        rows = [r for w, r in held_rows.items() if w.startswith(pref)]
        for c in held_ctrls:
            rk = [r[c]["ratio_elec_to_kw2"] for r in rows if c in r]
            ro = [r[c]["ratio_elec_to_oracle"] for r in rows if c in r and "ratio_elec_to_oracle" in r[c]]
            if rk:
                summary.setdefault(group, {})[c] = {
                    "ratio_elec_to_kw2_mean": float(np.mean(rk)), "ratio_elec_to_kw2_min": float(np.min(rk)),
                    **({"ratio_elec_to_oracle_mean": float(np.mean(ro)),
                        "ratio_elec_to_oracle_min": float(np.min(ro))} if ro else {})}
    results["heldout"] = {"winds": held_rows, "summary": summary}
    results["paper"] = PAPER
    results["training_cost"] = training_cost(theta_dir)
    if gusts is not None:
        results["gusts"] = gusts_table(Path(gusts))
    results["wall_s"] = time.perf_counter() - t_start
    (out / "results.json").write_text(json.dumps(results, indent=1, default=_json_default) + "\n")
    (out / "report.md").write_text(report_markdown.markdown(results, stage_names, held_ctrls))
    return results


def gusts_table(folder: Path) -> dict:
    """The per-class table of a `bench gusts` report (``folder``/report.json): its settings, and
    per wind class the winds and each controller's mean, min and share of the oracle's gain."""
    path = folder / "report.json"
    try:
        doc = json.loads(path.read_text())
        classes = {name: {"winds": row["winds"], "controllers": row["controllers"]}
                   for name, row in doc["classes"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise SpecError(f"`gusts` {_shown(folder)}: not a `bench gusts` report ({path.name}: "
                        f"{exc})") from None
    return {"source": _shown(folder), "duration_s": doc.get("duration_s"),
            "mpc": doc.get("mpc"), "classes": classes}


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))
