"""The training stages of the paper (S1, S2) and site adaptation (S3), written as theta files.

S1: step 8 m/s, 150 s, from theta_S0.  S2: sine 10 + 2 sin(0.2 t) m/s, 150 s, from theta_S1.
S3: site adaptation from theta_S2 on TRAINING winds only (Dryden and Kaimal seeds >= 1000).
S4: capturing the gusts: the rich RBF on gusty training winds with the energy reward, from the
rich RBF fitted to the causal MPC's feedback law (learner/mh/imitation.py).

Each stage runs K pseudo-marginal MH chains in parallel; each chain's point estimate is the
mean of its last 50 samples (the paper). The stage's theta is the point estimate of the chain
whose estimate scores best on the training winds with fixed selection seeds (SELECT_SEEDS, sensor
noise on); every chain is kept in chains_S<k>.npz.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from controller.policies import THETA_S0
from dbc.database import THETA_SIZES
from dbc.errors import SpecError
from learner.mh.diagnostics import chain_diagnostics, trace_plot
from learner.mh.mh import POINT_ESTIMATE_LAST, Chain
from learner.mh.parallel import run_chains
from learner.sim.reward import RewardSettings, RolloutTarget
from plant_emulator.params import PlantParams, check_memory
from plant_emulator.winds.wind import parse_wind

STAGE_WINDS = {
    1: (["step:8"], 150.0),
    2: (["sine:10,2,0.2"], 150.0),
    3: (["dryden:seed=1000", "dryden:seed=1001",
         "kaimal:mean=8,ti=0.25,seed=1000", "kaimal:mean=7,ti=0.3,seed=1001",
         "kaimal:mean=6,ti=0.2,seed=1002"], 150.0),
    4: (["kaimal:mean=5,ti=0.35,seed=1040", "kaimal:mean=6,ti=0.3,seed=1041",
         "kaimal:mean=7,ti=0.35,seed=1042", "kaimal:mean=8,ti=0.25,seed=1043",
         "kaimal:mean=9,ti=0.3,seed=1044", "dryden:seed=1045"], 150.0),
}
TRAINING_SEED_MIN = 1000  # random winds with seeds below this are reserved for evaluation
SELECT_SEEDS = (101, 102, 103)
POLICY_NAMES = {name.removeprefix("rbf-"): name for name in THETA_SIZES}  # --policy paper|rich
NORMALISATION = {  # how each reward's log J is scaled (written into every theta file)
    "paper": "s_t = (P_star - P_aero) / P_star(10 m/s), log J = -Q mean_t s_t^2",
    "energy": "log J = Q_E mean_t P_elec / P_star(10 m/s)",
}


def theta_s0(policy: str = "paper") -> np.ndarray:
    return THETA_S0.copy() if policy == "paper" else expand_to_rich(THETA_S0)


def expand_to_rich(theta: np.ndarray) -> np.ndarray:
    """The paper theta as a rich theta with the same output: w_ij = w_i for every input j."""
    theta = np.asarray(theta, dtype=float)
    if theta.size == 42:
        return theta.copy()
    return np.concatenate((theta[:6], np.repeat(theta[6:12], 6)))


# Memory of one chain per MH iteration [bytes]: samples (8 per parameter, the rich policy's
# 42 at most), kept and proposed log J, step (8 each), accepted (1); three copies of every chain
# are alive at the end (the worker's, its pickle, the parent's).
CHAIN_BYTES_PER_ITERATION = 8 * max(THETA_SIZES.values()) + 25
CHAIN_COPIES = 3


def check_mh_settings(iterations: int | None, chains: int, step: float | None,
                      q: float | None = None) -> None:
    """SpecError for MH settings a chain cannot run with (None: the default), the one rule of
    `bench train` and `bench relearn`: iterations >= POINT_ESTIMATE_LAST, chains >= 1, step and
    q finite and > 0, and the chains' samples within this machine's memory."""

    if iterations is not None and iterations < POINT_ESTIMATE_LAST:
        raise SpecError(f"`iterations` must be >= {POINT_ESTIMATE_LAST} (the point estimate is "
                        f"the last-{POINT_ESTIMATE_LAST} mean)")
    if chains < 1:
        raise SpecError("`chains` must be >= 1")
    if step is not None and not (math.isfinite(step) and step > 0):
        raise SpecError(f"`step` must be a finite number > 0, got {step:g}")
    if q is not None and not (math.isfinite(q) and q > 0):
        raise SpecError(f"`q` must be a finite number > 0, got {q:g}")
    if iterations is not None:
        need_mb = iterations * chains * CHAIN_BYTES_PER_ITERATION * CHAIN_COPIES / 1e6
        check_memory(need_mb, f"`iterations` {iterations} with `chains` {chains}",
                     f"{CHAIN_BYTES_PER_ITERATION * CHAIN_COPIES} bytes per iteration and chain "
                     "for the samples")


def check_training_winds(winds: list[str]) -> None:
    """SpecError if any random wind (Dryden, Kaimal; a missing seed is seed 0) has a seed
    reserved for evaluation (< TRAINING_SEED_MIN); bad specs raise parse_wind's SpecError."""

    for w in winds:
        seed = getattr(parse_wind(w), "seed", None)
        if seed is not None and seed < TRAINING_SEED_MIN:
            raise SpecError(f"training wind '{w}': random winds with seed < "
                            f"{TRAINING_SEED_MIN} are reserved for evaluation")


@dataclass
class StageConfig:
    stage: int
    iterations: int = 400
    chains: int = 2
    seed: int = 1
    policy: str = "paper"
    reward: str = "paper"
    q: float | None = None
    adaptive: bool = False
    step: float = 1.0
    noise: bool = True
    rehearse: bool = False       # S2: keep the S1 wind in the training set (not the paper's)
    winds: list[str] | None = None
    duration_s: float | None = None
    processes: int | None = None
    progress: bool = True
    command: str = ""
    extra: dict = field(default_factory=dict)

    def training_winds(self) -> tuple[list[str], float]:
        winds, duration = STAGE_WINDS[self.stage]
        winds = list(self.winds or winds)
        if self.rehearse and self.stage == 2 and not self.winds:
            winds = STAGE_WINDS[1][0] + winds
        return winds, float(self.duration_s or duration)


def _make_target_factory(winds, duration, cfg: StageConfig):
    settings = RewardSettings(cfg.reward, cfg.q)

    def make():
        return RolloutTarget(winds, duration, PlantParams.from_knobs(noise=cfg.noise), settings,
                             noise=cfg.noise)

    return make


def score_theta(target: RolloutTarget, theta: np.ndarray,
                seeds: tuple[int, ...] = SELECT_SEEDS) -> float:
    """Mean log J of theta over fixed sensor-noise seeds (seed s for every training wind)."""
    n = len(target.scenarios)
    return float(np.mean([target.evaluate(theta, [s] * n) for s in seeds]))


def select_chain(target: RolloutTarget, chains: list[Chain]) -> tuple[int, np.ndarray, list[float]]:
    """The chain whose last-50 mean scores best (score_theta, SELECT_SEEDS): (index, its point
    estimate, every chain's score)."""
    estimates = [c.point_estimate(POINT_ESTIMATE_LAST) for c in chains]
    scores = [score_theta(target, th) for th in estimates]
    best = int(np.argmax(scores))
    return best, estimates[best], scores


def save_chains(path: Path | BinaryIO, chains: list[Chain], theta0: np.ndarray) -> None:
    """Every chain (samples, kept log J, proposal log J, accepted, step) and theta0 as .npz
    (to a path or a binary file)."""
    np.savez_compressed(path,
                        samples=np.stack([c.samples for c in chains]),
                        log_j=np.stack([c.log_j for c in chains]),
                        log_j_prop=np.stack([c.log_j_prop for c in chains]),
                        accepted=np.stack([c.accepted for c in chains]),
                        step=np.stack([c.step for c in chains]),
                        theta0=theta0)


def train_stage(cfg: StageConfig, theta0: np.ndarray, out_dir: Path) -> dict:
    """Run one stage; write theta_S<k>.json, chains_S<k>.npz, diagnostics_S<k>.json/.png."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    winds, duration = cfg.training_winds()
    check_training_winds(winds)
    theta0 = np.asarray(theta0, dtype=float)
    if cfg.policy == "rich":
        theta0 = expand_to_rich(theta0)
    make = _make_target_factory(winds, duration, cfg)
    t0 = time.perf_counter()
    chains = run_chains(make, theta0, cfg.iterations, cfg.chains, cfg.seed, tag=cfg.stage,
                        processes=cfg.processes, progress=cfg.progress,
                        desc=f"train S{cfg.stage}", step=cfg.step, adaptive=cfg.adaptive)
    wall = time.perf_counter() - t0
    # selection: each chain's last-50 mean on the training winds with fixed noise seeds
    target = make()
    best, theta, scores = select_chain(target, chains)
    score0 = score_theta(target, theta0)
    diag = chain_diagnostics(chains)
    total_iters = cfg.iterations * cfg.chains
    diag.update({
        "stage": cfg.stage, "winds": winds, "duration_s": duration, "reward": cfg.reward,
        "q": RewardSettings(cfg.reward, cfg.q).q_value, "policy": POLICY_NAMES[cfg.policy],
        "adaptive": cfg.adaptive, "step": cfg.step, "seed": cfg.seed,
        "wall_s_total": wall, "iterations_per_s": total_iters / wall,
        "point_estimate_log_J": scores, "selected_chain": best, "log_J_theta0": score0,
        "final_step_scale": [float(c.step[-1]) for c in chains],
    })
    doc = {
        "policy": POLICY_NAMES[cfg.policy],
        "theta": [float(x) for x in theta],
        "version": int(cfg.stage),
        "stage": f"S{cfg.stage}",
        "command": cfg.command,
        "seed": cfg.seed,
        "iterations": cfg.iterations,
        "chains": cfg.chains,
        "selected_chain": best,
        "reward": cfg.reward,
        "q": diag["q"],
        "normalisation": NORMALISATION[cfg.reward],
        "adaptive": cfg.adaptive,
        "rehearse": cfg.rehearse,
        "step": cfg.step,
        "noise": cfg.noise,
        "winds": winds,
        "duration_s": duration,
        "acceptance": diag["acceptance"][best],
        "acceptance_all": diag["acceptance"],
        "log_J": scores[best],
        "log_J_theta0": score0,
        "point_estimate": f"mean of the last {POINT_ESTIMATE_LAST} samples",
        "rhat_max": diag.get("rhat_max"),
        "ess_min": diag.get("ess_min"),
        "wall_s": wall,
        **cfg.extra,
    }
    tag = f"S{cfg.stage}"
    (out_dir / f"theta_{tag}.json").write_text(json.dumps(doc, indent=1) + "\n")
    save_chains(out_dir / f"chains_{tag}.npz", chains, theta0)
    (out_dir / f"diagnostics_{tag}.json").write_text(json.dumps(diag, indent=1) + "\n")
    trace_plot(chains, out_dir / f"trace_{tag}.png",
               f"{tag} {POLICY_NAMES[cfg.policy]} reward={cfg.reward} K={cfg.chains} "
               f"acc={diag['acceptance_mean']:.2f}")
    return doc
