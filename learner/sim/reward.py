"""The rollout as a black box theta -> log J-hat, and the two rewards.

:class:`RewardSettings` names the reward: ``paper``, log J = -Q mean_t(s_t^2) with s_t the
power deficit (P_star - P_aero) per unit of P_star(10 m/s), Q = 1e5 by default; or ``energy``,
log J = Q_E mean_t(P_elec) / P_star(10 m/s), Q_E = 2000 by default, with ``count_ke`` also the
rotor's kinetic-energy change (``aggregate`` ``mean`` or ``sum`` over the 10 ms ticks).
:class:`RolloutTarget` scores a theta on its winds with fresh sensor-noise seeds (a random
estimate, never exponentiated); a theta outside the policy's valid values or a rollout the plant
cannot integrate gives -inf. An unknown reward or aggregate, or initial states that do not match
the winds, raise ValueError. Why these units: docs/learning.md "Decisions", "The rewards"."""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.policies import rbf_policy
from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.noise import NoiseStream
from plant_emulator.params import P_J, PlantParams, p_star_w

REWARDS = ("paper", "energy")
Q_PAPER = 1.0e5
Q_ENERGY = 2.0e3
# sum over control ticks of (P_star - P_aero)^2 * dt_ctrl [W^2 s], if the simulator provides it
DEFICIT_METRIC = "power_deficit_sq_W2s"


@dataclass
class RewardSettings:
    reward: str = "paper"
    q: float | None = None           # None: Q_PAPER or Q_ENERGY
    aggregate: str = "mean"          # "mean" | "sum" over ticks (and the mean over training winds)
    count_ke: bool = False           # energy reward: E_elec + KE_end - KE_start instead of E_elec

    def __post_init__(self) -> None:
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}")
        if self.aggregate not in ("mean", "sum"):
            raise ValueError("aggregate must be 'mean' or 'sum'")

    @property
    def q_value(self) -> float:
        if self.q is not None:
            return float(self.q)
        return Q_PAPER if self.reward == "paper" else Q_ENERGY


class RolloutTarget:
    """theta, rng -> log J-hat over one or more training winds (the learner's only view of the plant).

    Args:
        winds: wind specs or Wind objects; each is a training scenario of ``duration_s``.
        duration_s: rollout length [s].
        plant: plant parameters (sensor noise as wanted; the noise seed is drawn per rollout).
        settings: reward settings.
        policy_factory: theta -> Policy (default: controller.policies.rbf_policy).
        noise: draw a fresh sensor-noise seed per rollout (True, the pseudo-marginal setting) or use
            seed 0 every time (False: a deterministic J).
        initial: per wind, the rotor speed [rad/s] and load current [A] the rollout starts from
            (default: the plant's omega0_rad_s and i_l0_a), e.g. the logged state at the start of
            a window cut from a log.

    With several winds, log J-hat is the mean of the per-wind log J (the sum with aggregate="sum").
    ``last_metrics`` holds the metrics of each wind's latest rollout; ``ke_start_J`` the rotor's kinetic energy at the start
    of each wind's rollout [J].
    """

    def __init__(self, winds, duration_s: float, plant: PlantParams | None = None,
                 settings: RewardSettings | None = None, policy_factory=None, noise: bool = True,
                 initial: Sequence[tuple[float, float]] | None = None):
        self.plant = plant or PlantParams()
        self.settings = settings or RewardSettings()
        self.policy_factory = policy_factory or (lambda th: rbf_policy(th, self.plant))
        self.noise = noise
        self.duration_s = float(duration_s)
        self.winds = list(winds)
        if initial is None:
            plants = [self.plant] * len(self.winds)
        else:
            if len(initial) != len(self.winds):
                raise ValueError("initial needs one (omega0, i_l0) per wind")
            plants = [dataclasses.replace(self.plant, omega0_rad_s=float(w0), i_l0_a=float(i0))
                      for w0, i0 in initial]
        self.scenarios = [Scenario(w, duration_s, p, seed=0) for w, p in zip(self.winds, plants)]
        self.ke_start_J = [0.5 * sc.p[P_J] * sc.plant.omega0_rad_s ** 2 for sc in self.scenarios]
        self.p_norm = float(p_star_w(10.0, self.plant))
        self.last_metrics: list[dict] = []

    def _scenario(self, base, seed: int):
        if seed == base.seed:
            return base
        sc = copy.copy(base)
        sc.seed = seed
        sc.draws = NoiseStream(seed).draws(base.n_ticks)
        return sc

    def evaluate(self, theta: np.ndarray, seeds: list[int]) -> float:
        """log J with the given sensor-noise seeds (one per wind)."""
        out = self.evaluate_each(theta, seeds)
        total = float(np.sum(out))
        return total / len(out) if self.settings.aggregate == "mean" else total

    def evaluate_each(self, theta: np.ndarray, seeds: list[int]) -> list[float]:
        """log J of each wind with the given sensor-noise seeds (one per wind)."""
        policy = self.policy_factory(np.asarray(theta, dtype=float))
        out = []
        self.last_metrics = []
        q = self.settings.q_value
        for base, seed, ke0 in zip(self.scenarios, seeds, self.ke_start_J):
            sc = self._scenario(base, int(seed))
            m = sc.run(policy).metrics
            self.last_metrics.append(m)
            if self.settings.reward == "energy":
                energy = m["energy_elec_J"]
                if self.settings.count_ke:
                    energy += m["ke_end_J"] - ke0
                mean_r = q * energy / (self.duration_s * self.p_norm)
            else:
                mean_r = -q * m[DEFICIT_METRIC] / (self.duration_s * self.p_norm**2)
            out.append(mean_r if self.settings.aggregate == "mean" else mean_r * sc.n_ticks)
        return out

    def __call__(self, theta: np.ndarray, rng: np.random.Generator) -> float:
        if self.noise:
            seeds = [int(s) for s in rng.integers(1, 2**31 - 1, size=len(self.scenarios))]
        else:
            seeds = [0] * len(self.scenarios)
        try:
            val = self.evaluate(theta, seeds)
        except SpecError:  # a theta the policy refuses, or a rollout the model cannot integrate
            return -math.inf  # (NumericalFailure): zero likelihood, the proposal is rejected
        return val if math.isfinite(val) else -math.inf
