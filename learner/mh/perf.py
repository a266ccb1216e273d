"""Throughput of the sampler for `bench perf`: MH iterations per second per core, stage 1."""

from __future__ import annotations

import time

import numpy as np

from controller.policies import THETA_S0
from learner.mh.mh import run_chain
from learner.sim.reward import RolloutTarget


def mh_iterations_per_s(iterations: int = 40, seed: int = 0) -> float:
    """Stage-1 iterations (one 150 s step-8 rollout each, paper reward, sensor noise on) per second
    on one core, after a warm-up rollout (numba compile/load excluded)."""

    target = RolloutTarget(["step:8"], 150.0)
    target.evaluate(THETA_S0, [0])                       # warm-up
    rng = np.random.default_rng(seed)
    log_j0 = target.evaluate(THETA_S0, [1])
    t0 = time.perf_counter()
    run_chain(target, THETA_S0, iterations, rng, log_j0=log_j0)
    return iterations / (time.perf_counter() - t0)
