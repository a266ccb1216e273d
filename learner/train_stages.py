"""`bench train`'s job: one or more RL-MCMC stages in a row, each from the previous one's theta.

A stage with no theta from an earlier stage of this run starts from ``init`` (the first stage
only), else theta_S0 (stage 1), else theta_S<k-1>.json in the output folder, else the shipped one
in controller/data/. Defaults per stage: 400 MH iterations and proposal sd 1.0 (the paper's Sigma)
for S1 and S2, 300 and 0.5 for S3. ``ship`` copies each stage's theta file to controller/data/
(what ``--controller rlmcmc`` uses).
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
from learner.train import StageConfig, theta_s0, train_stage


@dataclass(frozen=True)
class TrainPlan:
    """The stages to run and their settings (None: the stage's default)."""

    stages: tuple[int, ...]
    out: Path
    iterations: int | None = None
    chains: int = 2
    seed: int = 1
    policy: str = "paper"
    reward: str = "paper"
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


@dataclass(frozen=True)
class StageDone:
    """One finished stage: train_stage's theta document, its diagnostics file, its theta file."""

    stage: int
    doc: dict
    diagnostics: dict
    theta_path: Path


def start_theta(stage: int, policy: str, out: Path) -> np.ndarray:
    """The theta a stage starts from when no earlier stage of the run gave one (no ``init``)."""
    if stage == 1:
        return theta_s0(policy)
    prev = out / f"theta_S{stage - 1}.json"
    if not prev.exists():
        prev = DATA_DIR / f"theta_S{stage - 1}.json"
    if not prev.exists():
        raise SpecError(f"stage {stage} starts from theta_S{stage - 1}: none in {out} "
                        f"or {DATA_DIR} (run stage {stage - 1} first or give --init)")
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
        if theta is None:
            theta = start_theta(stage, plan.policy, out)
        iters = plan.iterations or (300 if stage == 3 else 400)
        step = plan.step or (0.5 if stage == 3 else 1.0)
        cfg = StageConfig(stage, iterations=iters, chains=plan.chains, seed=plan.seed,
                          policy=plan.policy, reward=plan.reward, q=plan.q,
                          adaptive=plan.adaptive, step=step, rehearse=plan.rehearse,
                          winds=plan.winds, duration_s=plan.duration_s, noise=plan.noise,
                          processes=plan.processes, progress=plan.progress,
                          command=plan.command)
        doc = train_stage(cfg, theta, out)
        theta = doc["theta"]
        diag = json.loads((out / f"diagnostics_S{stage}.json").read_text())
        yield StageDone(stage, doc, diag, out / f"theta_S{stage}.json")
        if plan.ship:
            shutil.copy(out / f"theta_S{stage}.json", DATA_DIR / f"theta_S{stage}.json")
