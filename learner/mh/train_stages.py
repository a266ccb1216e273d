"""`bench train`'s job: one or more RL-MCMC stages in a row, each from the previous one's theta.

A stage with no theta from an earlier stage of this run starts from ``init`` (the first stage
only), else theta_S0 (stage 1), else theta_S<k-1>.json in the output folder, else the shipped one
in controller/data/. Stage 4 does not continue stage 3: it starts from ``init``, else from the
rich RBF fitted to the causal MPC's law (learner/mh/imitation.py; imitation_S4.json and .png beside
its theta). Defaults per stage: 400 MH iterations and proposal sd 1.0 (the paper's Sigma) for S1
and S2, 300 and 0.5 for S3 and S4; the paper's policy and reward for S1..S3, the rich policy and
the energy reward for S4 (STAGE_DEFAULTS). ``ship`` copies each stage's theta file to
controller/data/ (what ``--controller rlmcmc`` uses).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.thetas import DATA_DIR, load_theta
from dbc.errors import SpecError
from learner.mh.imitation import imitation_theta, law_figure
from learner.mh.train import StageConfig, check_mh_settings, theta_s0, train_stage
from plant_emulator.params import PlantParams

# (policy, reward, MH iterations, proposal sd) of each stage unless the plan gives them
STAGE_DEFAULTS = {1: ("paper", "paper", 400, 1.0), 2: ("paper", "paper", 400, 1.0),
                  3: ("paper", "paper", 300, 0.5), 4: ("rich", "energy", 300, 0.5)}
IMITATION_FILES = ("imitation_S4.json", "imitation_S4.png")


@dataclass(frozen=True)
class TrainPlan:
    """The stages to run and their settings (None: the stage's default)."""

    stages: tuple[int, ...]
    out: Path
    iterations: int | None = None
    chains: int = StageConfig.chains      # a stage's own defaults, read, not re-typed
    seed: int = StageConfig.seed
    policy: str | None = None  # None: the stage's default (STAGE_DEFAULTS)
    reward: str | None = None
    q: float | None = None
    step: float | None = None
    adaptive: bool = False
    rehearse: bool = False
    winds: list[str] | None = None
    duration_s: float | None = None
    noise: bool = True
    processes: int | None = None
    progress: bool = True
    command: str = ""
    init: str | None = None
    ship: bool = False

    def __post_init__(self) -> None:
        """SpecError naming the field for MH settings out of range (check_mh_settings)."""
        check_mh_settings(self.iterations, self.chains, self.step, self.q)


@dataclass(frozen=True)
class StageDone:
    """One finished stage: train_stage's theta document, its diagnostics file, its theta file."""

    stage: int
    doc: dict
    diagnostics: dict
    theta_path: Path


def imitation_start(out: Path, winds: list[str], duration_s: float, noise: bool) -> np.ndarray:
    """Stage 4's start: the rich RBF fitted to the MPC's law, weighted by the MPC's visits on
    the stage's training winds; writes out/imitation_S4.json (the fit's provenance and theta)
    and imitation_S4.png (law against fit)."""
    theta, doc, law = imitation_theta(winds, duration_s, theta_s0("rich"),
                                      PlantParams.from_knobs(noise=noise))
    out.mkdir(parents=True, exist_ok=True)
    (out / IMITATION_FILES[0]).write_text(json.dumps(
        {"policy": "rbf-rich", "theta": [float(x) for x in theta], "version": 4,
         "stage": "S4 start", **doc}, indent=1) + "\n")
    law_figure(theta, law, out / IMITATION_FILES[1])
    return theta


def start_theta(stage: int, policy: str, out: Path) -> np.ndarray:
    """The theta a stage starts from when no earlier stage of the run gave one (no ``init``);
    not stage 4 (imitation_start)."""
    if stage == 1:
        return theta_s0(policy)
    prev = out / f"theta_S{stage - 1}.json"
    if not prev.exists():
        prev = DATA_DIR / f"theta_S{stage - 1}.json"
    if not prev.exists():
        raise SpecError(f"stage {stage} starts from theta_S{stage - 1}: none in {out} "
                        f"or {DATA_DIR} (run stage {stage - 1} first or give `init`)")
    theta, _ = load_theta(prev)
    return theta


def train_stages(plan: TrainPlan) -> Iterator[StageDone]:
    """Run the stages in order; yields each one when done, before shipping its theta (so the
    caller reports a stage before its copy to controller/data/)."""
    out = plan.out
    theta = None
    if plan.init:
        theta, _ = load_theta(plan.init)
    for stage in plan.stages:
        policy, reward, iters, step = STAGE_DEFAULTS[stage]
        policy, reward = plan.policy or policy, plan.reward or reward
        iters, step = plan.iterations or iters, plan.step or step
        extra = {}
        if stage == 4 and (theta is None or stage != plan.stages[0]):
            if policy != "rich":
                raise SpecError("stage 4 trains the rich RBF: `policy` rich (its default)")
            cfg = StageConfig(stage, winds=plan.winds, duration_s=plan.duration_s)
            theta = imitation_start(out, *cfg.training_winds(), plan.noise)
            extra = {"init": f"the MPC's law fitted by the rich RBF ({IMITATION_FILES[0]})"}
        elif theta is None:
            theta = start_theta(stage, policy, out)
        cfg = StageConfig(stage, iterations=iters, chains=plan.chains, seed=plan.seed,
                          policy=policy, reward=reward, q=plan.q,
                          adaptive=plan.adaptive, step=step, rehearse=plan.rehearse,
                          winds=plan.winds, duration_s=plan.duration_s, noise=plan.noise,
                          processes=plan.processes, progress=plan.progress,
                          command=plan.command, extra=extra)
        doc = train_stage(cfg, theta, out)
        theta = doc["theta"]
        diag = json.loads((out / f"diagnostics_S{stage}.json").read_text())
        yield StageDone(stage, doc, diag, out / f"theta_S{stage}.json")
        if plan.ship:
            shutil.copy(out / f"theta_S{stage}.json", DATA_DIR / f"theta_S{stage}.json")
