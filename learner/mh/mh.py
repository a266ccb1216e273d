"""The paper's Algorithm 1: pseudo-marginal Metropolis-Hastings over the policy weights theta.

The target is mu(theta) J(theta), with mu the prior N(0, 1e4 I) restricted to sigma_j > 0 and
J the (noisy) total reward of one rollout, handled as log J. The proposal is a Gaussian random
walk theta' = theta + step * N(0, I) (the paper: Sigma = diag(1)), symmetric, so a proposal is
accepted with probability min(1, mu(theta') J'(theta') / (mu(theta) J(theta))), evaluated in log
space. Pseudo-marginal rule: the current state's estimate log J-hat is kept, never recomputed,
while its theta is kept. A proposal with any sigma_j <= 0 has zero prior density and is rejected
without a rollout.

The sampler knows nothing about the plant: ``log_target(theta, rng) -> log J-hat`` is a black box
which may draw whatever randomness it needs (fresh sensor-noise seeds) from the chain's ``rng``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

PRIOR_VAR = 1.0e4
N_SIGMA = 6  # theta[:6] are the RBF widths sigma_1..6 (the positivity constraint)
POINT_ESTIMATE_LAST = 50
ADAPT_LOG_RANGE = (math.log(20.0), math.log(5.0))


def log_prior(theta: np.ndarray, n_sigma: int = N_SIGMA, var: float = PRIOR_VAR) -> float:
    """log mu(theta) up to a constant: N(0, var I), -inf where any sigma_j <= 0."""
    theta = np.asarray(theta, dtype=float)
    if n_sigma and np.any(theta[:n_sigma] <= 0.0):
        return -math.inf
    return -0.5 * float(theta @ theta) / var


@dataclass
class Chain:
    """One chain: samples[0] is theta_0, samples[k] the state after iteration k (the full chain)."""

    samples: np.ndarray          # (n_iter + 1, d)
    log_j: np.ndarray            # (n_iter + 1,) the kept log J-hat of each state
    log_j_prop: np.ndarray       # (n_iter,) log J-hat of each proposal (-inf: rejected by prior)
    accepted: np.ndarray         # (n_iter,) bool
    step: np.ndarray             # (n_iter,) proposal scale used at each iteration
    n_rollouts: int = 0
    seed: int | None = None
    meta: dict = field(default_factory=dict)

    @property
    def acceptance(self) -> float:
        return float(self.accepted.mean()) if len(self.accepted) else 0.0

    @property
    def prior_rejections(self) -> int:
        return int(np.sum(np.isneginf(self.log_j_prop)))

    def point_estimate(self, last: int = POINT_ESTIMATE_LAST) -> np.ndarray:
        """The paper's point estimate: the mean of the last ``last`` samples."""
        return self.samples[-last:].mean(axis=0)


def run_chain(log_target: Callable[[np.ndarray, np.random.Generator], float],
              theta0: np.ndarray, n_iter: int, rng: np.random.Generator,
              step: float | np.ndarray = 1.0, adaptive: bool = False,
              target_acceptance: float = 0.234, n_sigma: int = N_SIGMA,
              prior_var: float = PRIOR_VAR, log_j0: float | None = None,
              progress: Callable[[int], None] | None = None) -> Chain:
    """Pseudo-marginal MH from theta0 for n_iter iterations.

    Args:
        log_target: theta, rng -> log J-hat (one noisy rollout estimate).
        step: proposal standard deviation, a scalar or one per parameter (Sigma = diag(step^2)).
        adaptive: Robbins-Monro scaling of the step towards ``target_acceptance`` (an option, the
            paper uses a fixed Sigma; adaptation makes the chain non-Markov, so it is reported beside
            the fixed-Sigma chains, never in their place).
        log_j0: log J-hat of theta0 if already known (else one rollout is spent on it).
        progress: called with the iteration count every few iterations.
    """
    theta = np.array(theta0, dtype=float)
    d = theta.size
    base = np.broadcast_to(np.asarray(step, dtype=float), (d,)).copy()
    lp = log_prior(theta, n_sigma, prior_var)
    if not math.isfinite(lp):
        raise ValueError("theta0 has zero prior density (some sigma <= 0)")
    n_rollouts = 0
    if log_j0 is None:
        log_j = float(log_target(theta, rng))
        n_rollouts += 1
    else:
        log_j = float(log_j0)
    samples = np.empty((n_iter + 1, d))
    log_js = np.empty(n_iter + 1)
    log_j_prop = np.empty(n_iter)
    accepted = np.zeros(n_iter, dtype=bool)
    steps = np.empty(n_iter)
    samples[0] = theta
    log_js[0] = log_j
    log_scale = 0.0
    for k in range(n_iter):
        scale = math.exp(log_scale)
        steps[k] = scale
        prop = theta + scale * base * rng.standard_normal(d)
        lp_prop = log_prior(prop, n_sigma, prior_var)
        u = rng.random()  # drawn every iteration so the stream does not depend on the branch
        if not math.isfinite(lp_prop):
            lj_prop = -math.inf          # zero prior density: rejected, no rollout
            acc = False
        else:
            lj_prop = float(log_target(prop, rng))
            n_rollouts += 1
            log_alpha = (lp_prop + lj_prop) - (lp + log_j)
            acc = bool(math.isfinite(lj_prop) and (log_alpha >= 0.0 or math.log(u) < log_alpha))
        if acc:
            theta, lp, log_j = prop, lp_prop, lj_prop   # pseudo-marginal: keep this estimate
        samples[k + 1] = theta
        log_js[k + 1] = log_j
        log_j_prop[k] = lj_prop
        accepted[k] = acc
        if adaptive:   # diminishing Robbins-Monro steps, scale kept within [1/20, 5] x step
            log_scale += (float(acc) - target_acceptance) / math.sqrt(k + 1.0)
            log_scale = min(max(log_scale, -ADAPT_LOG_RANGE[0]), ADAPT_LOG_RANGE[1])
        if progress is not None and ((k + 1) % 5 == 0 or k + 1 == n_iter):
            progress(k + 1)
    return Chain(samples, log_js, log_j_prop, accepted, steps, n_rollouts)
