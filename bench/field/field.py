"""`bench field`: the field loop of docs/learning.md "bench field" as one job (:func:`run_field`).

:func:`check_field` checks a :class:`FieldConfig` before anything runs (SpecError, one line:
rounds, window [s] against the round's length, a held-out wind a round runs, a theta version
that would overflow the bus's 16-bit ParamVersion) and returns the :class:`Plan`. Each round k
runs the bus in lockstep on the aged plant (DIR/round-k.mcap; :func:`round_winds` advances a
random wind's seed by k - 1), relearns on the identified twin (DIR/theta-k.json, its twin and
DIR/relearn-k/), scores the held-out yardsticks [J] (bench/field/field_heldout.py) and pushes the
theta as an authenticated parameter block at the start of the next round's run. The steps, and
why the push rides on the next run: docs/cli.md "bench field"."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from bench.field.field_heldout import HeldOut, check_heldout_s
from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from bench.push import push
from dbc.auth import ParamKey, controller_key_file, load_key
from dbc.bus import BusConfig, resolve_bus
from dbc.errors import SpecError
from learner.logs.logwindows import DT_TICK_S
from learner.mh.train import check_mh_settings, check_training_winds
from learner.relearn.relearn import MAX_VERSION, RelearnConfig, load_input_theta, relearn
from plant_emulator.params import PlantParams, check_duration, check_seed
from plant_emulator.winds.wind import parse_wind

FINAL_PUSH_S = 1.0            # the run after the last round that carries its push [simulated s]
SEEDED_WINDS = ("dryden", "kaimal")
HELDOUT_KIND = "dryden"       # the default held-out wind: Dryden, the seed after the rounds'


@dataclass(frozen=True)
class FieldConfig:
    """Inputs of one field campaign (the options of `bench field`; units in the names)."""

    out: Path
    plant: str
    rounds: int
    round_s: float
    wind: str
    theta: str = "rlmcmc"
    heldout_wind: str | None = None
    heldout_s: float = 600.0
    seed: int = 1
    key_file: str | None = None
    interface: str | None = None
    channel: str | None = None
    lockstep_timeout_s: float = 1.0
    window_s: float = 150.0
    iterations: int = 300
    chains: int = 2
    max_windows: int | None = None
    processes: int | None = None
    progress: bool = True
    command: str = ""

    def log(self, k: int) -> Path:
        return self.out / f"round-{k}.mcap"

    def theta_out(self, k: int) -> Path:
        return self.out / f"theta-{k}.json"

    def twin_out(self, k: int) -> Path:
        return self.out / f"theta-{k}.twin.json"  # learner.relearn.relearn: OUT's stem + TWIN_SUFFIX

    def relearn_dir(self, k: int) -> Path:
        return self.out / f"relearn-{k}"


@dataclass(frozen=True)
class Plan:
    """What :func:`check_field` found: the rounds' winds, the held-out wind, the bus, the key."""

    winds: list[str]
    heldout_wind: str
    bus: BusConfig
    key: ParamKey | None
    start_version: int


def _wind_kind_args(spec: str) -> tuple[str, dict[str, str]]:
    kind, _, args = spec.strip().partition(":")
    pairs = [a.partition("=") for a in args.split(",") if a.strip()]
    return kind.strip(), {k.strip(): v.strip() for k, _, v in pairs}


def _with_seed(kind: str, args: dict[str, str], seed: int) -> str:
    return f"{kind}:" + ",".join(f"{k}={v}" for k, v in {**args, "seed": str(seed)}.items())


def round_winds(spec: str, rounds: int) -> list[str]:
    """The wind of each round: a Dryden or Kaimal spec with its seed advanced by k - 1 (a
    missing seed is seed 0, plant_emulator/winds/wind.py), any other spec unchanged. SpecError if bad."""
    parse_wind(spec)
    kind, args = _wind_kind_args(spec)
    if kind not in SEEDED_WINDS:
        return [spec] * rounds
    base = int(args.get("seed", "0"))
    winds = [_with_seed(kind, args, base + k) for k in range(rounds)]
    for w in winds:
        parse_wind(w)  # the last seeds must still be seeds
    return winds


def default_heldout(winds: list[str]) -> str:
    """A Dryden wind with the first seed (>= 1000) after every seed the rounds ran."""
    seeds = [getattr(parse_wind(w), "seed", None) for w in winds]
    used = [s for s in seeds if s is not None]
    return f"{HELDOUT_KIND}:seed={max([999, *used]) + 1}"


def check_field(cfg: FieldConfig) -> Plan:
    """Every input of a campaign, before anything runs or is written; SpecError (one line) for
    bad plant knobs, rounds < 1, a round shorter than a window, a window not of whole ticks, an
    evaluation wind (seed < 1000) for the field, a held-out wind a round runs, bad relearning
    settings, a theta whose versions would not fit the bus, a bad key file or bus."""
    PlantParams.from_knobs(cfg.plant)
    if cfg.rounds < 1:
        raise SpecError(f"--rounds must be >= 1, got {cfg.rounds}")
    check_duration(cfg.round_s, "--round-minutes")
    check_heldout_s(cfg.heldout_s, "--heldout-duration")
    check_duration(cfg.window_s, "--window")  # a window is one rollout (1e308: no round(inf))
    if abs(cfg.window_s / DT_TICK_S - round(cfg.window_s / DT_TICK_S)) > 1e-6:
        raise SpecError("--window must be a whole number of 10 ms control ticks")
    if cfg.window_s > cfg.round_s:
        raise SpecError(f"--window {cfg.window_s:g} s is longer than a round "
                        f"({cfg.round_s:g} s): no log would have a window")
    check_seed(cfg.seed + cfg.rounds - 1, "--seed + rounds - 1")
    check_mh_settings(cfg.iterations, cfg.chains, None)
    winds = round_winds(cfg.wind, cfg.rounds)
    check_training_winds(winds)
    heldout = cfg.heldout_wind or default_heldout(winds)
    parse_wind(heldout)
    if heldout in winds:
        raise SpecError(f"--heldout-wind {heldout}: a round runs that wind, so it is not "
                        "held out")
    _theta, doc, _source = load_input_theta(cfg.theta)
    start_version = int(doc.get("version", 0))
    if start_version + cfg.rounds > MAX_VERSION:
        raise SpecError(f"--theta {cfg.theta}: version {start_version} + {cfg.rounds} rounds "
                        "does not fit the bus's 16-bit ParamVersion")
    key_file = controller_key_file(cfg.key_file)
    key = load_key(key_file) if key_file else None
    bus = resolve_bus(cfg.interface or "virtual", cfg.channel)
    return Plan(winds, heldout, bus, key, start_version)


def controller_spec(theta: str) -> str:
    """The controller spec of a theta: ``rlmcmc`` or ``rbf:FILE``."""
    return theta if theta == "rlmcmc" else f"rbf:{theta}"


def push_at_start(theta_file: Path | None, bus: BusConfig, key: ParamKey | None,
                  record: dict) -> Callable[[int], None] | None:
    """The plant's tick hook that pushes ``theta_file`` (bench.push.push) before tick 0 is
    published, its result into ``record``; None when there is nothing to push."""
    if theta_file is None:
        return None

    def hook(tick: int) -> None:
        if tick == 0 and not record:
            record.update(push(theta_file, bus, None, key=key))

    return hook


def bus_run(cfg: FieldConfig, plan: Plan, wind: str, controller: str, duration_s: float,
            seed: int, log: Path | None, pending: Path | None) -> tuple[dict, dict]:
    """One lockstep run with ``pending`` pushed at its start: (run_bench's result, the push's
    result, {} without a push). KeyboardInterrupt if the run was interrupted."""
    spec = BenchSpec(wind, controller, duration_s, cfg.plant, "on", seed,
                     lockstep_timeout_s=cfg.lockstep_timeout_s,
                     key_file=None if plan.key is None else str(plan.key.path))
    pushed: dict = {}
    result = run_bench(spec, plan.bus, log=None if log is None else str(log),
                       tick_hook=push_at_start(pending, plan.bus, plan.key, pushed))
    if result["interrupted"]:
        raise KeyboardInterrupt
    return result, pushed


def controller_report(result: dict) -> dict:
    """What the controller said in a run: the ParamVersion of the last CtrlStatus the plant heard,
    the ticks it applied blocks at, its rejects by reason."""
    plant = next(n for n in result["nodes"] if n.get("role") == "plant")
    ctrl = [n for n in result["nodes"] if n.get("role") == "controller"]
    status = plant.get("controller_status") or {}
    return {"ctrl_status_version": status.get("ParamVersion"),
            "param_applied_ticks": ctrl[-1].get("param_applied_ticks", []) if ctrl else [],
            "param_rejects": ctrl[-1].get("param_rejects", {}) if ctrl else {}}


def push_record(pushed: dict, ran: dict, run_name: str) -> dict:
    """A round's push as the report keeps it: the block sent and what the controller answered."""
    return {"version": pushed["version"], "freshness": pushed["freshness"],
            "authenticated": pushed["authenticated"], "frames": pushed["frames"],
            "frames_sent": pushed["frames_sent"], "ran_in": run_name, **ran,
            "confirmed": ran["ctrl_status_version"] == pushed["version"]}


def relearn_round(cfg: FieldConfig, k: int, running: str) -> dict:
    """Round k's relearning from every log so far, from the running theta (learner/relearn/relearn.py)."""
    report = relearn(RelearnConfig(
        logs=[str(cfg.log(i)) for i in range(1, k + 1)], theta=running, out=str(cfg.theta_out(k)),
        window_s=cfg.window_s, iterations=cfg.iterations, chains=cfg.chains, seed=cfg.seed,
        twin="identify", max_windows=cfg.max_windows, report=str(cfg.relearn_dir(k)),
        processes=cfg.processes, progress=cfg.progress, command=f"{cfg.command} (round {k})"))
    info = report["twin_info"]
    return {"theta": str(cfg.theta_out(k)), "version": report["version"],
            "relearned": report["relearned"], "guard_note": report["guard"]["note"],
            "twin": info["file"], "knobs": info["knobs"], "se": info["se"],
            "truth": info["truth"], "residual_rms_rad_s": info["residual_rms_rad_s"],
            "identify_wall_s": info["identify_wall_s"], "windows_used": report["windows_used"],
            "windows_skipped": report["windows_skipped"], "chains_wall_s": report["wall_s"],
            "warnings": report["warnings"], "rivals_on_windows": {
                name: e["vs_kw2"] for name, e in report["rivals"].items()}}


def run_field(cfg: FieldConfig, plan: Plan,
              on_round: Callable[[dict], None] | None = None) -> dict:
    """The campaign (module docstring); returns the report.json object. ``on_round(row)`` is
    called after each round (the command prints the round's line).
    A progress bar over the rounds on stderr unless ``cfg.progress`` is False."""
    t0 = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=cfg.rounds, desc="field", unit="round", file=sys.stderr,
               disable=not cfg.progress, dynamic_ncols=True)
    try:
        bar.set_postfix_str("held-out reference (kw2, start, oracle)")
        heldout = HeldOut(plan.heldout_wind, cfg.heldout_s, cfg.plant, cfg.seed)
        heldout.run_reference(controller_spec(cfg.theta))
        running, pending = cfg.theta, None
        rows: list[dict] = []
        for k in range(1, cfg.rounds + 1):
            bar.set_postfix_str(f"round {k}: bus")
            started = controller_spec(running)
            result, pushed = bus_run(cfg, plan, plan.winds[k - 1], started,
                                     cfg.round_s, cfg.seed + k - 1, cfg.log(k), pending)
            ran = controller_report(result)
            if pushed:
                rows[-1]["push"] = push_record(pushed, ran, f"round {k}")
                if rows[-1]["push"]["confirmed"]:
                    running = str(pending)
            bar.set_postfix_str(f"round {k}: identify + relearn")
            relearned = relearn_round(cfg, k, running)
            bar.set_postfix_str(f"round {k}: held-out")
            scores = heldout.score(relearned["theta"], relearned["twin"])
            row = {"round": k, "wind": plan.winds[k - 1], "noise_seed": cfg.seed + k - 1,
                   "started_with": started, "ran_version": ran["ctrl_status_version"],
                   "log": result["log"],
                   "bus": {"energy_elec_J": result["energy_elec_J"],
                           "command_timeouts": result["command_timeouts"],
                           "frames_rejected": result["frames_rejected"],
                           "wall_s": result["wall_s"]},
                   "relearn": relearned, "heldout": scores, "push": None}
            rows.append(row)
            if on_round is not None:
                on_round(row)
            pending = Path(relearned["theta"])
            bar.update(1)
        bar.set_postfix_str("final push")
        result, pushed = bus_run(cfg, plan, plan.winds[-1], controller_spec(running),
                                 FINAL_PUSH_S, cfg.seed + cfg.rounds, None, pending)
        rows[-1]["push"] = push_record(pushed, controller_report(result),
                                       f"final {FINAL_PUSH_S:g} s run")
    finally:
        bar.close()
    reference = {name: heldout.ratios(row) for name, row in heldout.reference.items()}
    return {"command": cfg.command, "plant": cfg.plant, "rounds": rows,
            "heldout": {"wind": plan.heldout_wind, "duration_s": cfg.heldout_s,
                        "noise_seed": cfg.seed, "reference": reference},
            "settings": {"round_s": cfg.round_s, "wind": cfg.wind, "theta": cfg.theta,
                         "start_version": plan.start_version, "seed": cfg.seed,
                         "window_s": cfg.window_s, "iterations": cfg.iterations,
                         "chains": cfg.chains, "max_windows": cfg.max_windows,
                         "lockstep_timeout_s": cfg.lockstep_timeout_s,
                         "authenticated": plan.key is not None},
            "bus": plan.bus.as_json(), "wall_s": time.perf_counter() - t0}
