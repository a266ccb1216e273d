"""`bench fleet relearn`: every turbine of a fleet identified and relearned from its own logs.

:func:`turbine_folders` finds one folder of MCAP logs per turbine (a folder without logs stands
for its sub-folders that have some); :func:`relearn_fleet` runs one job per turbine on an
engine (learner/engine/engine.py): :func:`relearn_turbine` is bench relearn's logic (twin identified,
chains, guard; OUT/<turbine>/theta.json, theta.twin.json, relearn/), then :func:`heldout`, the
E_elec [J] of the new theta, the old one, kw2 and kw2 on the twin over held-out winds, with
``gain_vs_old`` and ``gain_vs_kw2`` (ratios - 1). A turbine whose logs are unusable or whose
relearning fails is reported with the reason and skipped; bad folders raise SpecError. The
report is bench/fleet/fleet_report.py; the rules: docs/fleet.md "bench fleet"."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from bench.commands.common import with_flags  # a turbine's error, as the CLI says it
from dbc.errors import SpecError
from learner.engine.engine import Engine, LocalPool, using
from controller.specs import theta_controller
from learner.relearn.relearn import RelearnConfig, check_relearn_settings, relearn
from learner.sim.scores import check_heldout_s, heldout_energies
from learner.sim.simulator import Scenario
from learner.twin.twin import Twin
from plant_emulator.params import PlantParams
from plant_emulator.ratios import rel_diff
from plant_emulator.winds.wind import parse_wind

HELDOUT_WINDS = ("dryden:seed=1500",)   # docs/learning.md's held-out wind of the aged rotors
LOG_GLOB = "*.mcap"


@dataclass(frozen=True)
class TurbineLogs:
    """One turbine: its name (the folder's), folder and the logs in it."""

    name: str
    folder: str
    logs: tuple[str, ...]


@dataclass(frozen=True)
class FleetConfig:
    """Inputs of `bench fleet relearn` (units in the names); ``chains_engine``: where each
    turbine's chains run (None: a local pool of ``processes`` workers)."""

    out: Path
    theta: str = "rlmcmc"
    heldout_winds: tuple[str, ...] = HELDOUT_WINDS
    heldout_s: float = 600.0
    seed: int = 1
    window_s: float = RelearnConfig.window_s       # a turbine's relearning: bench relearn's
    iterations: int = RelearnConfig.iterations     # defaults
    chains: int = RelearnConfig.chains
    max_windows: int | None = None
    processes: int | None = None
    chains_engine: Engine | None = None
    command: str = ""

    def __post_init__(self) -> None:
        """SpecError naming the field for a setting out of its range: the relearning's
        (check_relearn_settings), the held-out duration (check_heldout_s) and winds."""
        check_relearn_settings(self.window_s, self.iterations, self.chains, self.max_windows)
        check_heldout_s(self.heldout_s, "`heldout_s`")
        for wind in self.heldout_winds:
            parse_wind(wind)


def turbine_folders(dirs: list[str]) -> list[TurbineLogs]:
    """The turbines of the given folders (module docstring); SpecError (one line) for a folder
    that is missing, holds no MCAP log (nor sub-folders with logs), or a name given twice."""
    if not dirs:
        raise SpecError("no turbine folder given")
    out: list[TurbineLogs] = []
    for given in dirs:
        folder = Path(given)
        if not folder.is_dir():
            raise SpecError(f"turbine folder {given}: not a directory")
        logs = sorted(str(p) for p in folder.glob(LOG_GLOB) if p.is_file())
        if logs:
            out.append(TurbineLogs(folder.resolve().name, str(folder), tuple(logs)))
            continue
        subs = [TurbineLogs(sub.name, str(sub), tuple(sorted(str(p) for p in sub.glob(LOG_GLOB))))
                for sub in sorted(folder.iterdir()) if sub.is_dir()]
        subs = [t for t in subs if t.logs]
        if not subs:
            raise SpecError(f"turbine folder {given}: no MCAP log ({LOG_GLOB}) in it nor in a "
                            "sub-folder")
        out += subs
    names = [t.name for t in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SpecError(f"turbine name '{twice[0]}' given twice (the folder's name is the "
                        "turbine's)")
    return out


def heldout(cfg: FleetConfig, new_theta: str, twin_file: str, truth: dict | None) -> dict:
    """The held-out score (module docstring) on the twin and, with ``truth``, the true plant:
    {plant: {``energy_J`` {controller: E_elec summed over the winds}, ``gain_vs_old``,
    ``gain_vs_kw2``, ``gain_vs_kw2_twin``}}."""
    twin_plant = Twin.load(twin_file).plant_params(PlantParams.from_knobs("", noise=True))
    plants = {"twin": twin_plant}
    if truth is not None:
        text = ",".join(f"{k}={v!r}" for k, v in truth.items())
        plants["truth"] = PlantParams.from_knobs(text, noise=True)
    controllers = {"new": theta_controller(new_theta), "old": theta_controller(cfg.theta),
                   "kw2": "kw2", "kw2_twin": f"kw2:twin={twin_file}"}
    out = {}
    for name, plant in plants.items():
        scenarios = [Scenario(wind, cfg.heldout_s, plant, seed=cfg.seed)
                     for wind in cfg.heldout_winds]
        energy = {c: row["energy_elec_J"]
                  for c, row in heldout_energies(scenarios, controllers).items()}
        # a gain against 0 J (a wind below cut-in) is null, never an exception after the theta
        # was written (the report must not contradict the files)
        out[name] = {"energy_J": energy, "gain_vs_old": rel_diff(energy["new"], energy["old"]),
                     "gain_vs_kw2": rel_diff(energy["new"], energy["kw2"]),
                     "gain_vs_kw2_twin": rel_diff(energy["new"], energy["kw2_twin"])}
    return out


def relearn_turbine(cfg: FleetConfig, turbine: TurbineLogs) -> dict:
    """One job: the turbine's relearning and held-out score, or why it was skipped."""
    t0 = time.perf_counter()
    folder = cfg.out / turbine.name
    row = {"name": turbine.name, "folder": turbine.folder, "logs": list(turbine.logs)}
    try:
        with using(cfg.chains_engine or LocalPool(cfg.processes)):
            report = relearn(RelearnConfig(
                logs=list(turbine.logs), theta=cfg.theta, out=str(folder / "theta.json"),
                window_s=cfg.window_s, iterations=cfg.iterations, chains=cfg.chains,
                seed=cfg.seed, twin="identify", max_windows=cfg.max_windows,
                report=str(folder / "relearn"), progress=False,
                command=f"{cfg.command} (turbine {turbine.name})"))
        info = report["twin_info"]
        scores = heldout(cfg, str(folder / "theta.json"), info["file"], info["truth"])
    except Exception as exc:  # noqa: BLE001 (a turbine's failure must not stop the fleet)
        why = with_flags(str(exc)) if isinstance(exc, SpecError) else f"{type(exc).__name__}: {exc}"
        return dict(row, status="skipped", error=why.splitlines()[0] if why else type(exc).__name__,
                    wall_s=time.perf_counter() - t0)
    guard = report["guard"]
    return dict(row, status="relearned" if guard["passed"] else "kept", error=None,
                theta=str(folder / "theta.json"), version=report["version"],
                twin=info["file"], knobs=info["knobs"], se=info["se"], truth=info["truth"],
                windows_used=report["windows_used"], windows_skipped=report["windows_skipped"],
                guard={k: guard[k] for k in ("passed", "log_J_input", "log_J_candidate",
                                             "energy_gain_candidate", "note")},
                rivals_on_windows={k: e["vs_kw2"] for k, e in report["rivals"].items()},
                heldout=scores, warnings=report["warnings"], chains_wall_s=report["wall_s"],
                wall_s=time.perf_counter() - t0)


def relearn_fleet(cfg: FleetConfig, turbines: list[TurbineLogs], engine: Engine,
                  on_done: Callable[[dict], None] | None = None) -> dict:
    """Every turbine on ``engine`` (module docstring); returns report.json's object.
    ``on_done(row)`` after each turbine (the progress bar)."""
    t0 = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    rows: list = [None] * len(turbines)
    for k, row in engine.run(relearn_turbine, turbines, shared=cfg):
        rows[k] = row
        if on_done is not None:
            on_done(row)
    return {"command": cfg.command, "engine": engine.name, "turbines": rows,
            "relearned": sum(r["status"] == "relearned" for r in rows),
            "kept": sum(r["status"] == "kept" for r in rows),
            "skipped": sum(r["status"] == "skipped" for r in rows),
            "heldout": {"winds": list(cfg.heldout_winds), "duration_s": cfg.heldout_s,
                        "noise_seed": cfg.seed},
            "settings": {"theta": cfg.theta, "seed": cfg.seed, "window_s": cfg.window_s,
                         "iterations": cfg.iterations, "chains": cfg.chains,
                         "max_windows": cfg.max_windows},
            "wall_s": time.perf_counter() - t0}
